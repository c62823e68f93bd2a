"""Gymnasium adapter: `gymnasium.make("MultiHyRL/BirdsEyeView-v0")`.

A thin, single-environment wrapper over the functional env (jitted reset/step). Observations
are {"image": uint8 (1, 64, 64), "vector": float32 (2,)}; actions Box([-1, 1]^2) (clipped
by the env). Reaching p* is `terminated`; the 200-step horizon is `truncated`.

The image follows Stable-Baselines3's image convention: uint8 in [0, 255], channels first, an
obstacle pixel 255 (`IMAGE_SCALE` times the env's 0/1 pixel), so SB3 sees an image and divides
it by 255 before the network (`multihyrl.sb3`). The project's own `Policy` takes the 0/1 image:
divide the Gymnasium image by `IMAGE_SCALE` before calling it.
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
IMAGE_SCALE = 255
"""The Gymnasium image's value of an obstacle pixel (the env's own image is 0/1, Sec. 3.1)."""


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
            "image": spaces.Box(0, IMAGE_SCALE, shape=(1, n, n), dtype=np.uint8),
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
        image = np.asarray(obs.image, np.uint8) * np.uint8(IMAGE_SCALE)
        return {"image": image[None], "vector": np.asarray(obs.vector, np.float32)}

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
        state = None if self._state is None else (np.asarray(self._state.position), float(self._state.heading))
        return render_rgb(self.layout, np.asarray(self.params.setpoint), state, self.config)


def render_rgb(layout: Layout, setpoint, pose=None, config: EnvConfig = PAPER, size: int = 400, t: float = 0.0):
    """An RGB uint8 (size, size, 3) picture of the world: obstacles grey, p* red, vehicle orange,
    its bird's-eye-view square yellow (the Gymnasium `render()`)."""
    b = config.world_bound
    axis = np.linspace(-b, b, size)
    x, y = np.meshgrid(axis, axis[::-1])
    rgb = np.full((size, size, 3), 255, np.uint8)
    centres = np.asarray(layout.centres_at(t))
    for c, r in zip(centres, np.asarray(layout.radii)):
        rgb[(x - c[0]) ** 2 + (y - c[1]) ** 2 < r**2] = (128, 128, 128)
    sp = np.asarray(setpoint)
    rgb[(x - sp[0]) ** 2 + (y - sp[1]) ** 2 < (3 * 2 * b / size) ** 2] = (220, 0, 0)
    if pose is not None:
        p, theta = np.asarray(pose[0]), float(pose[1])
        cos, sin = np.cos(theta), np.sin(theta)
        bx = cos * (x - p[0]) + sin * (y - p[1])
        by = -sin * (x - p[0]) + cos * (y - p[1])
        h = config.half_width
        edge = 2 * 2 * b / size
        on_square = (np.maximum(np.abs(bx), np.abs(by)) <= h) & (np.maximum(np.abs(bx), np.abs(by)) > h - edge)
        rgb[on_square] = (230, 190, 0)
        body = (bx > -0.3) & (bx < 0.3) & (np.abs(by) < 0.5 * (0.3 - bx))
        rgb[body] = (255, 120, 0)
    return rgb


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
