"""PPO pieces against hand-computed values, checkpoints, and a short training smoke run."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from multihyrl import layouts
from multihyrl.errors import CheckpointError
from multihyrl.files import seal
from multihyrl.learning import Policy, PPOConfig, Task, gae, init_params, load_agent, make_train, save_agent
from multihyrl.learning.losses import clipped_surrogate
from multihyrl.learning.ppo import normalize


def test_gae_by_hand():
    # one env, 3 steps, episode ends after step 1 (index 1)
    r = jnp.array([[1.0], [2.0], [3.0]])
    v = jnp.array([[0.5], [1.0], [1.5]])
    d = jnp.array([[False], [True], [False]])
    last = jnp.array([2.0])
    g, lam = 0.9, 0.8
    d2 = 3.0 + g * 2.0 - 1.5
    d1 = 2.0 - 1.0  # terminal: no bootstrap
    d0 = 1.0 + g * 1.0 - 0.5
    a2, a1 = d2, d1
    a0 = d0 + g * lam * a1
    adv, ret = gae(r, v, d, last, g, lam)
    np.testing.assert_allclose(np.asarray(adv[:, 0]), [a0, a1, a2], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ret[:, 0]), [a0 + 0.5, a1 + 1.0, a2 + 1.5], rtol=1e-6)


def test_clipped_surrogate_by_hand():
    ratio = jnp.array([1.5, 0.5, 1.1, 0.7])
    adv = jnp.array([2.0, 2.0, -1.0, -1.0])
    # min(1.5*2, 1.2*2)=2.4; min(0.5*2, 0.8*2)=1.0; min(-1.1, -1.1)=-1.1; min(-0.7, -0.8)=-0.8
    assert float(clipped_surrogate(ratio, adv, 0.2)) == pytest.approx(-(2.4 + 1.0 - 1.1 - 0.8) / 4, rel=1e-6)


def test_advantage_normalisation_uses_unbiased_std():
    a = jnp.array([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(np.asarray(normalize(a)), (np.arange(1, 5) - 2.5) / np.std(np.arange(1, 5), ddof=1),
                               rtol=1e-5)


def test_agent_checkpoint_roundtrip_and_errors(tmp_path):
    params = init_params(jax.random.PRNGKey(0))
    path = save_agent(tmp_path / "a.npz", params, name="t", seed=0)
    loaded, info = load_agent(path)
    assert info["format"] == "multihyrl-agent/1" and len(info["params_sha256"]) == 64
    for k in params:
        np.testing.assert_array_equal(np.asarray(loaded[k]), np.asarray(params[k]))
    policy = Policy.load(path)
    act = jax.jit(lambda p, i, v: p(i, v))(policy, jnp.zeros((3, 64, 64)), jnp.ones((3, 2)))
    assert act.shape == (3, 2) and float(jnp.max(jnp.abs(act))) <= 1.0
    # parameters replaced behind the sidecar's back: hash mismatch
    tampered = {k: np.asarray(v) for k, v in params.items()}
    tampered["log_std"] = tampered["log_std"] + 1.0
    np.savez(tmp_path / "bad.npz", **tampered)
    (tmp_path / "bad.json").write_text((tmp_path / "a.json").read_text())
    with pytest.raises(CheckpointError, match="hash"):
        load_agent(tmp_path / "bad.npz")
    # a truncated file
    (tmp_path / "cut.npz").write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    (tmp_path / "cut.json").write_text((tmp_path / "a.json").read_text())
    with pytest.raises(CheckpointError):
        load_agent(tmp_path / "cut.npz")
    # a wrong architecture, with a consistent hash
    small = dict(params)
    small["action_net.weight"] = jnp.zeros((3, 32))
    with pytest.raises(CheckpointError, match="action_net.weight"):
        load_agent(save_agent(tmp_path / "small.npz", small))
    # missing sidecar / garbage file
    (tmp_path / "lonely.npz").write_bytes(path.read_bytes())
    with pytest.raises(CheckpointError, match="sidecar"):
        load_agent(tmp_path / "lonely.npz")
    (tmp_path / "junk.npz").write_text("junk")
    (tmp_path / "junk.json").write_text(json.dumps(seal({"format": "multihyrl-agent/1", "params_sha256": "0"})))
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_agent(tmp_path / "junk.npz")
    # the same junk sidecar without its seal: refused before the arrays are read
    (tmp_path / "junk.json").write_text(json.dumps({"format": "multihyrl-agent/1", "params_sha256": "0"}))
    with pytest.raises(CheckpointError, match="no sidecar_sha256"):
        load_agent(tmp_path / "junk.npz")


def simple_task():
    """The canonical task with the obstacle moved far away: just drive to p*."""
    return Task.standard(layouts.Layout(centres=[(9.5, 9.5)], radii=0.3, name="far"))


def test_training_smoke_improves():
    cfg = PPOConfig(total_steps=40 * 1024, n_envs=8, n_steps=128, n_epochs=4, minibatch_size=64,
                    learning_rate=1e-3)
    init, update, _ = make_train(cfg, simple_task())
    update = jax.jit(update)
    runner = init(jax.random.PRNGKey(0))
    returns = []
    for _ in range(cfg.n_updates):
        runner, m = update(runner)
        returns.append(float(m["mean_return"]) if float(m["episodes"]) > 0 else np.nan)
    first, last = np.nanmean(returns[:8]), np.nanmean(returns[-8:])
    assert last > first + 5.0, (first, last)


def test_make_train_is_deterministic_and_jittable():
    cfg = PPOConfig(total_steps=2 * 256, n_envs=4, n_steps=64, n_epochs=1, minibatch_size=64)
    _, _, train = make_train(cfg, simple_task())
    train = jax.jit(train)
    (ra, ma), (rb, mb) = train(jax.random.PRNGKey(1)), train(jax.random.PRNGKey(1))
    np.testing.assert_array_equal(np.asarray(ma["mean_return"]), np.asarray(mb["mean_return"]))
    for k in ra.params:
        np.testing.assert_array_equal(np.asarray(ra.params[k]), np.asarray(rb.params[k]))


def test_train_cli_resume_is_bit_exact(tmp_path):
    from multihyrl.cli import main

    # the PPO settings of tests/test_stop_resume.py's runs: one compiled update for both modules
    small = ["--set", "n_envs=2", "--set", "n_steps=64", "--set", "n_epochs=1", "--no-progress",
             "--checkpoint-every", "1"]
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert main(["train", "normal", "--steps", "512", "--out", str(straight), *small]) == 0
    assert main(["train", "normal", "--steps", "256", "--out", str(split), *small]) == 0
    assert main(["train", "normal", "--steps", "512", "--out", str(split), *small]) == 2  # exists: needs --resume
    assert main(["train", "normal", "--steps", "512", "--out", str(split), "--seed", "5", "--resume", *small]) == 2
    assert main(["train", "normal", "--steps", "512", "--out", str(split), "--resume", *small]) == 0
    a, _ = load_agent(straight / "agent.npz")
    b, info = load_agent(split / "agent.npz")
    assert info["steps"] == 512
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]))
    assert (split / "curve.png").exists() and len((split / "curve.csv").read_text().splitlines()) == 5
    assert [line.split(",")[0] for line in (split / "curve.csv").read_text().splitlines()[1:]] == ["1", "2", "3", "4"]
