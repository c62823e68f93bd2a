"""K seeds vmapped in one jitted update (`learning.multi_seed`, `train ... --seeds --vmap`): each seed
is its single-seed run to float tolerance, a stopped K-seed run resumes bit for bit, and the CLI
refuses several seeds without `--vmap`."""

import json
import signal

import jax
import numpy as np
import pytest

from multihyrl import cli
from multihyrl.errors import CheckpointError, TrainingInterrupted
from multihyrl.learning.checkpoint import load_agent
from multihyrl.learning.multi_seed import seed_keys, stacked_init, vmapped
from multihyrl.learning.ppo import PPOConfig
from multihyrl.learning.train import StopSignals, drive, ppo_trainer, read_curve

SEEDS = (0, 1)
TINY = dict(n_envs=2, n_steps=64, n_epochs=1, minibatch_size=64)
CFG = PPOConfig(total_steps=2 * 2 * 64, **TINY)  # 2 updates
CLI_TINY = [*(a for k, v in TINY.items() for a in ("--set", f"{k}={v}")), "--steps", str(CFG.total_steps),
            "--no-progress"]
WALL_CLOCK = {"wall_s", "env_steps_per_s"}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Each seed's single-seed run and the K = 2 run of both, from the CLI (`--seeds 0,1 --vmap`)."""
    root = tmp_path_factory.mktemp("multi")
    trainer = ppo_trainer(CFG)
    for s in SEEDS:
        drive(trainer, s, root / f"single-{s}", progress=False)
    assert cli.main(["train", "normal", "--seeds", "0,1", "--vmap", "--out", str(root / "multi"), *CLI_TINY]) == 0
    return root, trainer


def _params(path) -> dict:
    return {k: np.asarray(v) for k, v in load_agent(path)[0].items()}


def test_seed_s_starts_from_its_single_seed_runner_bit_for_bit(runs):
    init = runs[1].init  # after `runs`, which ran the same op-by-op programs
    stacked = stacked_init(init)(seed_keys(SEEDS))
    for i, s in enumerate(SEEDS):
        single = init(jax.random.PRNGKey(s))
        for a, b in zip(jax.tree_util.tree_leaves(stacked), jax.tree_util.tree_leaves(single), strict=True):
            assert np.array_equal(np.asarray(a)[i], np.asarray(b))


def test_each_seed_of_a_vmapped_run_is_its_single_seed_run(runs):
    root, _ = runs
    info = json.loads((root / "multi" / "checkpoint" / "run.json").read_text())
    assert info["seeds"] == list(SEEDS) and info["update"] == CFG.n_updates and "seed" not in info
    assert not (root / "multi" / "agent.npz").exists() and not (root / "multi" / "curve.csv").exists()
    for s in SEEDS:
        single, multi = root / f"single-{s}", root / "multi" / f"seed-{s}"
        a, b = _params(single / "agent.npz"), _params(multi / "agent.npz")
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_allclose(b[k], a[k], rtol=1e-5, atol=1e-6, err_msg=k)
        sidecar = json.loads((multi / "agent.json").read_text())
        assert sidecar["seed"] == s and sidecar["trained_with_seeds"] == list(SEEDS)
        assert sidecar["updates"] == CFG.n_updates and sidecar["ppo_config"] == json.loads(json.dumps(CFG.to_dict()))
        rows_a, rows_b = read_curve(single / "curve.csv"), read_curve(multi / "curve.csv")
        assert (single / "curve.csv").read_text().splitlines()[0] == (multi / "curve.csv").read_text().splitlines()[0]
        assert [r["update"] for r in rows_b] == list(range(1, CFG.n_updates + 1))
        for ra, rb in zip(rows_a, rows_b, strict=True):
            for k in ra.keys() - WALL_CLOCK:
                assert rb[k] == pytest.approx(ra[k], rel=1e-4, abs=1e-5), (s, ra["update"], k)
        assert (multi / "curve.png").stat().st_size > 0
    weights = [_params(root / f"single-{s}" / "agent.npz")["action_net.weight"] for s in SEEDS]
    assert not np.allclose(*weights)  # the seeds really differ


def test_a_stopped_vmapped_run_resumes_to_the_uninterrupted_one_bit_for_bit(runs, tmp_path):
    root, trainer = runs
    out = tmp_path / "split"
    multi = vmapped(trainer)  # one trainer for both calls: the update compiles once
    stop = StopSignals()
    stop.signum = signal.SIGTERM  # as if `kill PID` came during the first update
    with pytest.raises(TrainingInterrupted, match=r"^stopped by SIGTERM after update 1 of 2; checkpoint in "):
        drive(multi, SEEDS, out, checkpoint_every=1, progress=False, stop=stop)
    assert json.loads((out / "checkpoint" / "run.json").read_text())["update"] == 1
    assert not (out / "seed-0" / "agent.npz").exists()
    with pytest.raises(CheckpointError, match=r"its seeds differ from this command's \(\[0, 1\] vs \[1, 0\]\)"):
        drive(multi, (1, 0), out, resume=True, progress=False)
    paths = drive(multi, SEEDS, out, resume=True, progress=False)
    assert paths == [out / f"seed-{s}" / "agent.npz" for s in SEEDS]
    for s in SEEDS:
        # the CLI's run and this one are the same program: equal parameters, equal bytes
        assert (out / f"seed-{s}" / "agent.npz").read_bytes() == \
            (root / "multi" / f"seed-{s}" / "agent.npz").read_bytes()
        strip = lambda rows: [{k: v for k, v in r.items() if k not in WALL_CLOCK} for r in rows]  # noqa: E731
        assert strip(read_curve(out / f"seed-{s}" / "curve.csv")) == \
            strip(read_curve(root / "multi" / f"seed-{s}" / "curve.csv"))


@pytest.mark.parametrize("argv", [["train", "normal", "--seeds", "0-4"],
                                  ["train", "hybrid", "--mode", "0", "--seeds", "1,3"]])
def test_several_seeds_without_vmap_are_refused_in_one_line(argv, tmp_path, capsys):
    assert cli.main([*argv, "--out", str(tmp_path / "run"), *CLI_TINY]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("multihyrl: error: --seeds ") and "--vmap" in err[0]
    assert "separate processes are faster" in err[0] and "reproduce --seeds" in err[0]
    assert not (tmp_path / "run").exists()


def test_bench_train_n_seeds_rows(runs):
    from multihyrl.bench import bench_train_seeds

    overrides = tuple(f"{k}={v}" for k, v in TINY.items())
    result = bench_train_seeds((2,), updates=1, overrides=overrides)  # the program `runs` compiled
    (row,) = result["rows"]
    assert result["benchmark"] == "train_seeds" and result["cpu_count"] and result["versions"]["jax"]
    assert row["n_seeds"] == 2 and row["seeds"] == [0, 1] and len(row["update_seconds"]) == 1
    assert row["aggregate_env_steps_per_s"] == pytest.approx(2 * row["per_seed_env_steps_per_s"])
    assert row["per_seed_env_steps_per_s"] == pytest.approx(CFG.rollout_size / row["seconds_per_update"])


def test_bench_n_seeds_is_parsed_and_checked(capsys):
    parser = cli.build_parser()
    assert parser.parse_args(["bench", "train", "--n-seeds", "1,2,4,8"]).n_seeds == (1, 2, 4, 8)
    assert parser.parse_args(["bench", "train"]).n_seeds is None
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(["bench", "train", "--n-seeds", "1,0"])
    assert exc.value.code == 2 and "--n-seeds must be >= 1" in capsys.readouterr().err
