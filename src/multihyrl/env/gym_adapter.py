"""Gymnasium adapter: `gymnasium.make("MultiHyRL/BirdsEyeView-v0")`.

A thin, single-environment wrapper over the functional env (jitted reset/step). Observations
are {"image": uint8 (1, 64, 64), "vector": float32 (2,)}; actions Box([-1, 1]^2) (clipped
by the env). Reaching p* is `terminated`; the 200-step horizon is `truncated`.
"""

from __future__ import annotations

import gymnasium as gym
import jax
import numpy as np
from gymnasium import spaces

from ..config import PAPER, EnvConfig
from ..layouts import Layout, load
from .core import EnvParams, get_obs, initial_state, step

ENV_ID = "MultiHyRL/BirdsEyeView-v0"


class BirdsEyeViewEnv(gym.Env):
    """The bird's-eye-view obstacle-avoidance task of Sec. 3.1 as a Gymnasium environment."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, layout: str | Layout = "canonical", setpoint=None, config: EnvConfig = PAPER,
                 render_mode: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.layout = load(layout)
        self.config = config
        self.params = EnvParams.of(self.layout, setpoint)
        self.render_mode = render_mode
        n = config.n_res
        self.observation_space = spaces.Dict({
            "image": spaces.Box(0, 1, shape=(1, n, n), dtype=np.uint8),
            "vector": spaces.Box(np.array([0.0, -np.pi], np.float32),
                                 np.array([max_setpoint_distance(config), np.pi], np.float32), dtype=np.float32),
        })
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._reset = jax.jit(lambda key: initial_state(key, self.params, config))
        self._obs = jax.jit(lambda s: get_obs(s, self.params, config))
        self._step = jax.jit(lambda s, a: step(s, a, self.params, config))
        self._state = None
        self._key = jax.random.PRNGKey(0)

    def _to_gym(self, obs) -> dict:
        return {"image": np.asarray(obs.image, np.uint8)[None], "vector": np.asarray(obs.vector, np.float32)}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        self._key, sub = jax.random.split(self._key)
        self._state = self._reset(sub)
        return self._to_gym(self._obs(self._state)), {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, np.float32)
        self._state, obs, reward, terminated, truncated, info = self._step(self._state, action)
        info = {k: np.asarray(v).item() for k, v in info.items()}
        return self._to_gym(obs), float(reward), bool(terminated), bool(truncated), info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from ..plots import render_rgb

        state = None if self._state is None else (np.asarray(self._state.position), float(self._state.heading))
        return render_rgb(self.layout, np.asarray(self.params.setpoint), state, self.config)


def max_setpoint_distance(config: EnvConfig = PAPER) -> float:
    """A finite bound on e_p = |p - p*|: both start inside the world box (at most 2 sqrt(2) b
    apart), and the speed |u_v| <= 1 moves the vehicle at most horizon * dt in an episode."""
    return 2 * np.sqrt(2) * config.world_bound + config.horizon * config.dt


def register() -> None:
    """Register `MultiHyRL/BirdsEyeView-v0` with Gymnasium (idempotent). The env truncates at
    `EnvConfig.horizon` itself; the spec says so too."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="multihyrl.env.gym_adapter:BirdsEyeViewEnv",
                     max_episode_steps=PAPER.horizon)
