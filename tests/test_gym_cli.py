"""The Gymnasium adapter (env checker) and the CLI's layout and bench commands."""

import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import multihyrl  # noqa: F401  (registers the env id)
from conftest import assert_figure
from multihyrl.cli import main


def test_env_checker_passes():
    env = gym.make("MultiHyRL/BirdsEyeView-v0", layout="paper-8", render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (1, 64, 64) and obs["image"].dtype == np.uint8
    assert obs["vector"].dtype == np.float32
    frame = env.render()
    assert frame.shape[-1] == 3 and frame.dtype == np.uint8
    total = 0
    for _ in range(210):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        total += r
        if term or trunc:
            break
    assert term or trunc


def test_layout_show_and_validate(tmp_path, capsys):
    out = tmp_path / "l.png"
    assert main(["layout", "show", "paper-10", "--out", str(out)]) == 0
    assert_figure(out, min_width=800)  # the layout and the image side by side
    assert main(["layout", "validate", "paper-8"]) == 0


def test_bad_input_exits_cleanly(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"centres": [[0, 0], [0.5, 0]]}))
    for args in (["layout", "validate", str(bad)], ["layout", "show", "nope", "--out", str(tmp_path / "x.png")]):
        proc = subprocess.run([sys.executable, "-m", "multihyrl.cli", *args], capture_output=True, text=True)
        assert proc.returncode == 2
        assert "Traceback" not in proc.stderr and proc.stderr.startswith("multihyrl: error:")


def test_bench_env_json(tmp_path):
    path = tmp_path / "b.json"
    assert main(["bench", "env", "--batch-size", "32", "--steps", "10", "--repeats", "1", "--json", str(path)]) == 0
    data = json.loads(path.read_text())
    assert data["batch_size"] == 32 and data["steps_per_env"] == 10 and "versions" in data
    assert data["env_steps_per_s"] == pytest.approx(32 * 10 / data["seconds"])


def test_bench_train_times_the_pi_task_among_partners(tmp_path, capsys):
    """`bench train --task pi0 --clutter N` times pi_0's set-restricted task (what `reproduce`'s pi
    stages train), with PPO fields overridden; partners are refused on the normal agent's task."""
    path = tmp_path / "t.json"
    tiny = ["--set", "n_envs=2", "--set", "n_steps=32", "--set", "n_epochs=1", "--updates", "1"]
    assert main(["bench", "train", "--task", "pi0", "--clutter", "2", *tiny, "--json", str(path)]) == 0
    data = json.loads(path.read_text())
    assert (data["task"], data["clutter"], data["steps_per_update"]) == ("pi0", 2, 64)
    assert data["gradient_steps_per_update"] == 1
    assert data["env_steps_per_s"] == pytest.approx(64 / data["update_seconds"][0])
    capsys.readouterr()
    assert main(["bench", "train", "--task", "normal", "--clutter", "2", *tiny]) == 2
    assert "clutter applies to the pi tasks only" in capsys.readouterr().err


def test_compilation_cache_dir_resolution(tmp_path):
    from multihyrl.cli import compilation_cache_dir

    assert compilation_cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == str(tmp_path / "multihyrl" / "jax")
    assert compilation_cache_dir({"MULTIHYRL_COMPILATION_CACHE": str(tmp_path / "c")}) == str(tmp_path / "c")
    for off in ("off", "OFF", "0"):
        assert compilation_cache_dir({"MULTIHYRL_COMPILATION_CACHE": off}) is None
    # a JAX_COMPILATION_CACHE_DIR the user set is JAX's own business: the CLI leaves it alone
    assert compilation_cache_dir({"JAX_COMPILATION_CACHE_DIR": str(tmp_path)}) is None


def test_the_clis_cache_keeps_every_program(tmp_path, monkeypatch):
    """`cli._enable_compilation_cache` keeps programs however fast they compiled (a training's ~140
    op-by-op set-up programs), in the folder `compilation_cache_dir` names."""
    import jax

    from multihyrl import cli

    before = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv("MULTIHYRL_COMPILATION_CACHE", str(tmp_path / "cache"))
    try:
        cli._enable_compilation_cache()
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "cache")
        assert jax.config.jax_persistent_cache_min_compile_time_secs == cli.CACHE_MIN_COMPILE_SECONDS == 0.0
    finally:
        jax.config.update("jax_compilation_cache_dir", before[0])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", before[1])
