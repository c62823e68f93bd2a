"""Stable-Baselines3 interop (`multihyrl.sb3`, `multihyrl import sb3`): the Gymnasium image is an
SB3 image, `paper_policy_kwargs` builds App. A.2's network under the project's parameter names,
and an SB3 model comes back as an agent that acts as `model.predict(deterministic=True)` does."""

import warnings

import gymnasium as gym
import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")  # the optional `sb3` extra
torch = pytest.importorskip("torch")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.env_checker import check_env  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402
from stable_baselines3.common.preprocessing import is_image_space  # noqa: E402

import multihyrl  # noqa: E402,F401  (registers the env id)
from multihyrl import sim  # noqa: E402
from multihyrl.cli import main  # noqa: E402
from multihyrl.env.gym_adapter import ENV_ID, IMAGE_SCALE  # noqa: E402
from multihyrl.learning.networks import param_shapes  # noqa: E402
from multihyrl.learning.ppo import PPOConfig  # noqa: E402
from multihyrl.sb3 import (  # noqa: E402
    action_difference,
    paper_policy_kwargs,
    paper_ppo_kwargs,
    random_observations,
    without_aliases,
)


def test_the_gymnasium_image_is_an_sb3_image():
    env = gym.make(ENV_ID, layout="paper-8")
    assert is_image_space(env.observation_space["image"])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    obs, _ = env.reset(seed=0)
    assert set(np.unique(obs["image"])) <= {0, IMAGE_SCALE}


def test_paper_kwargs_build_the_app_a2_network_with_table_1():
    env = gym.make(ENV_ID)
    model = PPO("MultiInputPolicy", env, policy_kwargs=paper_policy_kwargs(), device="cpu", **paper_ppo_kwargs())
    state = without_aliases("model", {k: v.numpy() for k, v in model.policy.state_dict().items()})
    assert {k: tuple(v.shape) for k, v in state.items()} == param_shapes()
    cfg = PPOConfig()
    assert (model.learning_rate, model.n_steps, model.batch_size, model.n_epochs) == (
        cfg.learning_rate, cfg.n_steps, cfg.minibatch_size, cfg.n_epochs)
    assert (model.gamma, model.gae_lambda, model.ent_coef, model.vf_coef, model.max_grad_norm) == (
        cfg.gamma, cfg.gae_lambda, cfg.ent_coef, cfg.vf_coef, cfg.max_grad_norm)
    assert model.clip_range(1.0) == cfg.clip_range
    assert model.policy.optimizer.defaults["eps"] == cfg.adam_eps


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A short SB3 training of the paper's network (two rollouts of 2 x 64 steps), saved and imported."""
    folder = tmp_path_factory.mktemp("sb3")
    env = make_vec_env(ENV_ID, n_envs=2, seed=0, env_kwargs={"layout": "paper-8"})
    kwargs = {**paper_ppo_kwargs(), "n_steps": 64, "batch_size": 32, "n_epochs": 2}
    model = PPO("MultiInputPolicy", env, policy_kwargs=paper_policy_kwargs(), seed=0, device="cpu", **kwargs)
    model.learn(256)
    model.save(folder / "model.zip")
    assert main(["import", "sb3", str(folder / "model.zip"), "--out", str(folder / "agent")]) == 0
    return model, folder / "agent" / "agent.npz"


def test_an_imported_model_acts_as_sb3_predicts(trained):
    model, agent = trained
    observations = random_observations(1000, seed=1)
    assert (observations["image"] > 0).any(axis=(1, 2, 3)).mean() > 0.1  # obstacles are in view in some of them
    assert action_difference(model, agent, observations) < 1e-5
    info = multihyrl.learning.checkpoint.read_sidecar(agent)
    assert info["imported_from"] == "stable-baselines3" and info["sb3"]["num_timesteps"] == 256


def test_an_imported_agent_runs_in_the_harness_alone_and_as_pi0(trained):
    _, agent = trained
    from multihyrl.agents import make_controller

    layout = multihyrl.layouts.load("paper-8")
    ics = sim.parse_ics("circle:2:3", (0, 0))
    for spec in (str(agent), f"hybrid:pi0={agent}"):
        ev = sim.evaluate(make_controller(spec), layout, [sim.SquareWave(0.0, 0.0)], ics)
        assert sum(ev.counts(0).values()) == 3


def test_another_architecture_is_refused_in_one_line(tmp_path, capsys):
    PPO("MultiInputPolicy", gym.make(ENV_ID), n_steps=64, batch_size=32, device="cpu").save(tmp_path / "default.zip")
    assert main(["import", "sb3", str(tmp_path / "default.zip"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "not PaperFeaturesExtractor" in err
    kwargs = {**paper_policy_kwargs(), "activation_fn": torch.nn.Tanh}
    PPO("MultiInputPolicy", gym.make(ENV_ID), n_steps=64, batch_size=32, policy_kwargs=kwargs,
        device="cpu").save(tmp_path / "tanh.zip")
    assert main(["import", "sb3", str(tmp_path / "tanh.zip"), "--out", str(tmp_path / "out")]) == 2
    assert "activation_fn is 'Tanh'" in capsys.readouterr().err
    (tmp_path / "junk.zip").write_text("not a zip")
    assert main(["import", "sb3", str(tmp_path / "junk.zip"), "--out", str(tmp_path / "out")]) == 2
    assert "not a readable SB3 model" in capsys.readouterr().err
    assert not (tmp_path / "out" / "agent.npz").exists()


def test_bench_sb3_times_both_trainers_and_checks_the_round_trip(tmp_path):
    path = tmp_path / "bench.json"
    assert main(["bench", "sb3", "--set", "n_steps=16", "--set", "n_epochs=1", "--json", str(path)]) == 0
    import json

    data = json.loads(path.read_text())
    assert data["steps_per_update"] == 8 * 16 and data["sb3_env_steps"] == 128
    assert data["sb3_env_steps_per_s"] > 0 and data["multihyrl_env_steps_per_s"] > 0
    assert data["round_trip_observations"] == 1000 and data["round_trip_max_action_difference"] < 1e-5
