"""Stopping a training run (SIGTERM/SIGHUP/Ctrl-C) and resuming it reproduces the uninterrupted run.

The end-to-end test runs `multihyrl train normal` the way docs/CHECKPOINTS.md tells users to run
it in the background (`nohup ... &` from a shell, then `kill PID`), resumes it, and compares
the result byte for byte with an uninterrupted run of the same config and seed.
"""

import csv
import io
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
import zipfile

import jax
import numpy as np
import pytest

from multihyrl.errors import CheckpointError, TrainingInterrupted
from multihyrl.learning import ppo, train
from multihyrl.learning.checkpoint import has_run, load_run, save_agent, save_run
from multihyrl.learning.ppo import PPOConfig
from multihyrl.learning.train import read_curve, run_training

UPDATES = 20
ROLLOUT = 2 * 64
# a checkpoint every 5 updates, so the stop (after update 2 or so) falls between two of them
TINY = ["--set", "n_envs=2", "--set", "n_steps=64", "--set", "n_epochs=1", "--steps", str(UPDATES * ROLLOUT),
        "--checkpoint-every", "5", "--snapshot-every", "3", "--no-progress"]
WALL_CLOCK = {"wall_s", "env_steps_per_s"}  # the only curve.csv columns that depend on timing
STOPPED = re.compile(rf"multihyrl: stopped by SIGTERM after update (\d+) of {UPDATES}; checkpoint in (.+); "
                     r"continue with --resume")


def _train_command(out, *extra) -> list[str]:
    return [sys.executable, "-m", "multihyrl.cli", "train", "normal", "--out", str(out), *TINY, *extra]


def _curve_without_wall_clock(path) -> list[dict]:
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    assert rows and WALL_CLOCK <= set(rows[0])
    return [{k: v for k, v in row.items() if k not in WALL_CLOCK} for row in rows]


def test_background_run_killed_with_sigterm_resumes_to_the_same_agent(tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    env = dict(os.environ)  # with the test run's compilation cache (conftest): only the first run compiles
    reference = subprocess.run(_train_command(straight), capture_output=True, text=True, timeout=240, env=env)
    assert reference.returncode == 0, reference.stdout + reference.stderr
    # `nohup multihyrl train ... > LOG 2>&1 &` from a non-interactive shell (SIGINT and SIGHUP
    # ignored, as for a real background job), the shell reporting the job's PID and exit status
    log, pid_file = tmp_path / "split.log", tmp_path / "split.pid"
    script = (f"nohup {shlex.join(_train_command(split))} > {shlex.quote(str(log))} 2>&1 & "
              f"echo $! > {shlex.quote(str(pid_file))}; wait $!")
    shell = subprocess.Popen(["bash", "-c", script], env=env)
    deadline = time.monotonic() + 240
    while not (log.exists() and f"update 2/{UPDATES} " in log.read_text()):
        assert shell.poll() is None, f"training ended before it could be stopped:\n{log.read_text()}"
        assert time.monotonic() < deadline, "no second update within the time limit"
        time.sleep(0.01)
    os.kill(int(pid_file.read_text()), signal.SIGTERM)  # `kill PID`
    rc = shell.wait(timeout=120)
    output = log.read_text()
    assert rc > 0, f"exit status {rc}:\n{output}"  # the last line below tells a stop from death by the signal
    last = output.strip().splitlines()[-1]
    match = STOPPED.fullmatch(last)
    assert match, f"unexpected last line {last!r}:\n{output}"
    stopped_at = int(match.group(1))
    assert 2 <= stopped_at < UPDATES and match.group(2) == str(split / "checkpoint")
    # the checkpoint and the curve agree
    info = json.loads((split / "checkpoint" / "run.json").read_text())
    assert info["update"] == stopped_at
    assert [r["update"] for r in read_curve(split / "curve.csv")] == list(range(1, stopped_at + 1))
    assert not (split / "agent.npz").exists()

    resumed = subprocess.run(_train_command(split, "--resume"), capture_output=True, text=True, timeout=240,
                             env=env)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert f"update {stopped_at + 1}/{UPDATES} " in resumed.stdout
    assert f"update {stopped_at}/{UPDATES} " not in resumed.stdout

    assert (split / "agent.npz").read_bytes() == (straight / "agent.npz").read_bytes()
    sidecars = [json.loads((d / "agent.json").read_text()) for d in (straight, split)]
    assert sidecars[0]["params_sha256"] == sidecars[1]["params_sha256"] and sidecars[1]["updates"] == UPDATES
    assert _curve_without_wall_clock(split / "curve.csv") == _curve_without_wall_clock(straight / "curve.csv")
    assert [r["update"] for r in read_curve(split / "curve.csv")] == list(range(1, UPDATES + 1))
    snapshots = sorted(p.name for p in (straight / "snapshots").glob("*.npz"))
    assert snapshots == [f"agent-u{u:05d}.npz" for u in range(3, UPDATES + 1, 3)]
    for name in snapshots:
        assert (split / "snapshots" / name).read_bytes() == (straight / "snapshots" / name).read_bytes()


# ---------------------------------------------------------------------------- in-process


DEVICE_GET = jax.device_get


def _interrupt_on_call(monkeypatch, n, action):
    """Run `action` inside the n-th `jax.device_get` (the wait for an update's metrics)."""
    calls = [0]

    def device_get(x):
        calls[0] += 1
        if calls[0] == n:
            action()
        return DEVICE_GET(x)

    monkeypatch.setattr(jax, "device_get", device_get)


def _compile_once(monkeypatch):
    """The same `update` function for every run_training call, so that jax.jit compiles it once."""
    made = {}

    def make_train(cfg, task=None, init_from=None):
        assert task is None and init_from is None
        if cfg not in made:
            made[cfg] = ppo.make_train(cfg)
        return made[cfg]

    monkeypatch.setattr(train, "make_train", make_train)


def _checkpoint_update(out) -> int:
    return json.loads((out / "checkpoint" / "run.json").read_text())["update"]


def test_interrupts_leave_the_checkpoint_and_the_curve_in_agreement(tmp_path, monkeypatch):
    cfg = PPOConfig(total_steps=6 * 128, n_envs=2, n_steps=64, n_epochs=1, minibatch_size=64)
    out = tmp_path / "run"
    kwargs = dict(checkpoint_every=100, progress=False)  # no periodic checkpoint: only the stops write one
    previous = signal.getsignal(signal.SIGTERM)
    _compile_once(monkeypatch)

    # SIGTERM while update 3 runs: update 3 completes, then the stop
    _interrupt_on_call(monkeypatch, 3, lambda: signal.raise_signal(signal.SIGTERM))
    with pytest.raises(TrainingInterrupted, match=r"^stopped by SIGTERM after update 3 of 6; checkpoint in ") as exc:
        run_training(cfg, 0, out, **kwargs)
    assert exc.value.exit_code == 143 and exc.value.signum == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is previous  # handlers restored
    assert _checkpoint_update(out) == len(read_curve(out / "curve.csv")) == 3

    # Ctrl-C while waiting for update 5 (the 2nd after resuming): update 5 is abandoned, the
    # checkpoint stays at update 4, the update the curve ends with (it used to say 5)
    _interrupt_on_call(monkeypatch, 2, lambda: (_ for _ in ()).throw(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        run_training(cfg, 0, out, resume=True, **kwargs)
    assert _checkpoint_update(out) == len(read_curve(out / "curve.csv")) == 4

    monkeypatch.setattr(jax, "device_get", DEVICE_GET)
    # a curve behind its checkpoint (what the Ctrl-C bug left) is refused, not resumed with a gap
    curve = (out / "curve.csv").read_text()
    (out / "curve.csv").write_text("".join(curve.splitlines(keepends=True)[:-1]))
    with pytest.raises(CheckpointError, match="at update 4 but curve.csv does not hold updates 1-4"):
        run_training(cfg, 0, out, resume=True, **kwargs)
    (out / "curve.csv").write_text(curve)
    run_training(cfg, 0, out, resume=True, **kwargs)
    assert [r["update"] for r in read_curve(out / "curve.csv")] == list(range(1, 7)) == \
        list(range(1, _checkpoint_update(out) + 1))


def test_the_curve_plot_is_redrawn_at_most_every_curve_redraw_seconds_and_always_at_the_end(tmp_path, monkeypatch):
    """Periodic checkpoints redraw curve.png only when the last drawing is `CURVE_REDRAW_SECONDS` old;
    the run's last checkpoint always does (curve.csv and the checkpoint are written every time)."""
    cfg = PPOConfig(total_steps=6 * 128, n_envs=2, n_steps=64, n_epochs=1, minibatch_size=64)
    _compile_once(monkeypatch)
    drawn = []
    monkeypatch.setattr(train, "plot_curve", lambda rows, out, title: drawn.append(len(rows)))
    run_training(cfg, 0, tmp_path / "slow", checkpoint_every=1, progress=False)  # 6 updates in seconds
    assert drawn == [1, 6]  # the first checkpoint, then nothing until the end
    drawn.clear()
    monkeypatch.setattr(train, "CURVE_REDRAW_SECONDS", 0.0)
    run_training(cfg, 0, tmp_path / "every", checkpoint_every=2, progress=False)
    assert drawn == [2, 4, 6, 6]  # every checkpoint, and the end's
    assert len(read_curve(tmp_path / "every" / "curve.csv")) == 6


def test_run_checkpoint_killed_between_its_two_renames_is_completed_on_load(tmp_path):
    old = {"a": np.zeros(3, np.float32), "b": np.arange(2)}
    new = {"a": np.ones(3, np.float32), "b": np.arange(2) + 7}
    save_run(tmp_path / "old", old, update=1)
    save_run(tmp_path / "new", new, update=2)
    # the state after `os.replace(run.npz.tmp, run.npz)` and before `os.replace(run.json.next, run.json)`
    crashed = tmp_path / "crashed"
    crashed.mkdir()
    (crashed / "run.json").write_bytes((tmp_path / "old" / "run.json").read_bytes())
    (crashed / "run.npz").write_bytes((tmp_path / "new" / "run.npz").read_bytes())
    (crashed / "run.json.next").write_bytes((tmp_path / "new" / "run.json").read_bytes())
    assert has_run(crashed)
    restored, info = load_run(crashed, old)
    assert info["update"] == 2 and np.array_equal(restored["a"], new["a"]) and np.array_equal(restored["b"], new["b"])
    assert not (crashed / "run.json.next").exists() and json.loads((crashed / "run.json").read_text())["update"] == 2
    # a stale run.json.next beside a consistent pair (killed before the first rename) is ignored
    (crashed / "run.json.next").write_bytes((tmp_path / "old" / "run.json").read_bytes())
    assert load_run(crashed, old)[1]["update"] == 2


def test_agent_files_have_no_timestamps(tmp_path):
    params = {"w": np.arange(6, dtype=np.float32).reshape(2, 3)}
    path = save_agent(tmp_path / "a.npz", params)
    with zipfile.ZipFile(path) as zf:
        assert [i.date_time for i in zf.infolist()] == [(1980, 1, 1, 0, 0, 0)]
    with np.load(path) as data:
        np.testing.assert_array_equal(data["w"], params["w"])
