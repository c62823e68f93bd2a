"""PPO (App. A.1, Table 1, docs/METHOD.md §5), PureJaxRL style, readable top to bottom.

`make_train(config)` returns `init(key) -> Runner`, `update(runner) -> (runner, metrics)`
(one rollout of n_envs x n_steps plus n_epochs of minibatch updates, all jitted) and
`train(key)` (every update in one `lax.scan`). The semantics are Stable-Baselines3's PPO,
the authors' stack: clipped surrogate, GAE, value MSE, entropy bonus, advantages
normalised per minibatch (unbiased std), global grad-norm clipping, Adam(eps 1e-5),
orthogonal init; sampled actions are clipped by the env while the log-probability is that
of the unclipped sample. The horizon ends an episode without bootstrapping, as in the
authors' env (docs/METHOD.md §4.1).

Observations are a function of the env state (gymnax): a `Transition` stores the state and
the update re-renders the image, batch-last, from it. That is exact (the same function
produced the rollout's observation) and cheaper than storing and gathering 4 KB per step:
the images' row / column terms are computed once per update, each epoch's images from them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from .. import env as E
from .. import layouts
from ..config import PAPER, EnvConfig, config_from_dict
from ..parsing import hyperparameter as _hp
from .losses import ppo_objective
from .networks import NetworkConfig, Params, actor_critic_batch_last, gaussian_log_prob, init_params


@dataclass(frozen=True)
class PPOConfig:
    """Every PPO hyper-parameter (Table 1 + the SB3 defaults the authors ran with; docs/METHOD.md §5).

    Each scalar field can be overridden on the command line with `--set FIELD=VALUE`.
    """

    total_steps: int = _hp(5_000_000, "env steps in all (rounded up to whole rollouts)", 1)
    n_envs: int = _hp(8, "parallel environments per rollout", 1)
    n_steps: int = _hp(2048, "steps per environment per rollout", 1)
    n_epochs: int = _hp(10, "passes over each rollout", 1)
    minibatch_size: int = _hp(64, "transitions per gradient step (must divide n_envs * n_steps)", 1)
    learning_rate: float = _hp(1e-4, "Adam step size (Table 1)", 0, exclusive=True)
    adam_eps: float = _hp(1e-5, "Adam epsilon", 0, exclusive=True)
    gamma: float = _hp(0.99, "discount factor", 0, maximum=1)
    gae_lambda: float = _hp(0.95, "GAE lambda", 0, maximum=1)
    clip_range: float = _hp(0.2, "PPO ratio clip", 0, exclusive=True)
    ent_coef: float = _hp(0.001, "entropy bonus weight", 0)
    vf_coef: float = _hp(0.5, "value loss weight", 0)
    max_grad_norm: float = _hp(0.5, "global gradient-norm clip", 0, exclusive=True)
    normalize_advantage: bool = _hp(True, "normalise advantages per minibatch")
    layout: str = _hp("canonical", "training layout (a name or file)")
    obs_noise_p: float = _hp(0.0, "uniform position noise on the observation in training, |dp_x|, |dp_y| <= this "
                                  "(the noise-trained baseline: 0.2)", 0)
    obs_noise_xi: float = _hp(0.0, "uniform heading noise on the observation in training, |dtheta| <= this "
                                   "(the noise-trained baseline: 0.1)", 0)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    env: EnvConfig = PAPER

    @classmethod
    def overridable(cls) -> dict[str, dataclasses.Field]:
        """The fields `--set FIELD=VALUE` may change (the scalar ones), by name."""
        return {f.name: f for f in dataclasses.fields(cls) if "help" in f.metadata}

    def with_overrides(self, assignments: list[str]) -> "PPOConfig":
        """This config with `FIELD=VALUE` assignments applied, each checked against the field's type."""
        from ..parsing import with_overrides

        return with_overrides(self, assignments, self.overridable())

    @property
    def rollout_size(self) -> int:
        return self.n_envs * self.n_steps

    @property
    def n_minibatches(self) -> int:
        return self.rollout_size // self.minibatch_size

    @property
    def n_updates(self) -> int:
        """Rollouts needed to reach total_steps (SB3 stops at the first rollout past it)."""
        return max(1, math.ceil(self.total_steps / self.rollout_size))

    def replace(self, **changes) -> "PPOConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "PPOConfig":
        return config_from_dict(cls, data)


PRESETS = {"paper": PPOConfig()}
"""Named configurations (`--config paper`)."""


class Transition(NamedTuple):
    """One env step of a rollout. The observation is `get_obs(state)`: the perceived state."""

    state: E.EnvState  # leaves (n_envs, ...): the perceived state the action was taken from
    action: Any  # (n_envs, 2) float32: the unclipped sample
    log_prob: Any  # (n_envs,) float32
    value: Any  # (n_envs,) float32
    reward: Any  # (n_envs,) float32: eq. 5 times dt
    done: Any  # (n_envs,) bool: the episode ended at this step
    # statistics of the episodes that ended at this step (masked by `done`)
    episode_return: Any  # (n_envs,) float32
    episode_length: Any  # (n_envs,) int32
    episode_reached: Any  # (n_envs,) bool
    episode_touched: Any  # (n_envs,) bool


class Runner(NamedTuple):
    """Everything a training run carries between updates (saved whole for `--resume`)."""

    params: Params  # name -> array, SB3 names and layouts (learning.networks)
    opt_state: Any  # optax Adam state
    env_state: E.EnvState  # leaves (n_envs, ...): the true states
    obs_state: E.EnvState  # the perceived state obs is rendered from (env_state unless obs noise is on)
    obs: Any  # (image (H, W, n_envs) uint8, vector (n_envs, 2)) of obs_state
    key: Any  # (2,) uint32
    episode_return: Any  # (n_envs,) float32: of the running episodes
    episode_length: Any  # (n_envs,) int32
    episode_touched: Any  # (n_envs,) bool
    update: Any  # () int32: updates done


@dataclass(frozen=True)
class Task:
    """What PPO trains on: the env step (with auto-reset) and the start distribution.

    The default is the paper's canonical task; Sec. 4.4's set-restricted tasks replace both.
    """

    params: E.EnvParams
    env: EnvConfig
    initial_state: Callable  # (key) -> EnvState
    transition: Callable  # (state, action) -> (next_state, reward, terminated, truncated, info)

    @classmethod
    def standard(cls, layout: str | layouts.Layout, env: EnvConfig = PAPER) -> "Task":
        params = E.EnvParams.of(layouts.load(layout))
        return cls(params=params, env=env,
                   initial_state=lambda key: E.initial_state(key, params, env),
                   transition=lambda s, a: E.transition(s, a, params, env))

    def image_terms(self, state: E.EnvState):
        """The separable row / column terms of the images of a batch of states (`env.image_terms`)."""
        return E.image_terms(self.params.layout, state.position, state.heading, state.step * self.env.dt, self.env)

    def images_batch_last(self, state: E.EnvState):
        """Images of a batch of states, laid out (H, W, B), uint8 0/1."""
        return E.image_from_terms_batch_last(*self.image_terms(state)).astype(jnp.uint8)

    def vectors(self, state: E.EnvState):
        return E.error_vector(self.params.setpoint, state.position, state.heading)


def gae(rewards, values, dones, last_value, gamma: float, lam: float):
    """Generalised advantage estimation (eqs. 21-22), time-major arrays (T, n_envs).

    dones[t] = the episode ended at step t, so nothing after it is bootstrapped.
    Returns (advantages, returns = advantages + values).
    """

    def backward(carry, x):
        next_advantage, next_value = carry
        reward, value, done = x
        alive = 1.0 - done
        delta = reward + gamma * next_value * alive - value
        advantage = delta + gamma * lam * alive * next_advantage
        return (advantage, value), advantage

    _, advantages = jax.lax.scan(backward, (jnp.zeros_like(last_value), last_value),
                                 (rewards, values, dones.astype(jnp.float32)), reverse=True)
    return advantages, advantages + values


def normalize(advantage):
    """Per-minibatch advantage normalisation (SB3: unbiased std, eps 1e-8)."""
    return (advantage - advantage.mean()) / (advantage.std(ddof=1) + 1e-8)


def ppo_loss(params: Params, batch, image_t, vector, cfg: PPOConfig):
    """The PPO objective (`losses.ppo_objective`, SB3's PPO loss) of the actor-critic on one minibatch."""
    mean, log_std, value = actor_critic_batch_last(params, image_t, vector, cfg.network)
    advantage = normalize(batch["advantage"]) if cfg.normalize_advantage else batch["advantage"]
    return ppo_objective(gaussian_log_prob(mean, log_std, batch["action"]), log_std, value, batch, advantage,
                         clip_range=cfg.clip_range, vf_coef=cfg.vf_coef, ent_coef=cfg.ent_coef)


def make_optimizer(cfg: PPOConfig):
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                       optax.adam(cfg.learning_rate, eps=cfg.adam_eps))


def make_train(cfg: PPOConfig, task: Task | None = None, init_from: Params | None = None):
    """(init, update, train) for one PPO configuration; see the module docstring.

    `init_from` starts from given parameters (footnote 8: pi_0 and pi_1 start from the normal agent).
    """
    task = task or Task.standard(cfg.layout, cfg.env)
    optimizer = make_optimizer(cfg)
    n_envs = cfg.n_envs

    def observe(state):
        return task.images_batch_last(state), task.vectors(state)

    def policy_value(params, obs):
        image_t, vector = obs
        return actor_critic_batch_last(params, image_t.astype(jnp.float32), vector, cfg.network)

    def batch_initial(key):
        return jax.vmap(task.initial_state)(jax.random.split(key, n_envs))

    noisy = cfg.obs_noise_p > 0 or cfg.obs_noise_xi > 0

    def perceive(state: E.EnvState, key) -> E.EnvState:
        """The state the policy observes: the true one, or one perturbed uniformly in the box
        |dp_x|, |dp_y| <= obs_noise_p, |dtheta| <= obs_noise_xi (the noise-trained baseline)."""
        if not noisy:
            return state
        u = jax.random.uniform(key, (n_envs, 3), minval=-1.0, maxval=1.0)
        return dataclasses.replace(state, position=state.position + cfg.obs_noise_p * u[:, :2],
                                   heading=state.heading + cfg.obs_noise_xi * u[:, 2])

    def init(key) -> Runner:
        k_params, k_env, key = jax.random.split(key, 3)
        params = init_params(k_params, cfg.network) if init_from is None else jax.tree_util.tree_map(
            jnp.asarray, init_from)
        env_state = batch_initial(k_env)
        obs_state = perceive(env_state, jax.random.fold_in(k_env, 1))
        zeros = jnp.zeros(n_envs, jnp.float32)
        return Runner(params, optimizer.init(params), env_state, obs_state, observe(obs_state), key,
                      zeros, jnp.zeros(n_envs, jnp.int32), jnp.zeros(n_envs, bool), jnp.int32(0))

    def env_step(runner: Runner, _):
        key, k_action, k_reset = jax.random.split(runner.key, 3)
        mean, log_std, value = policy_value(runner.params, runner.obs)
        action = mean + jnp.exp(log_std) * jax.random.normal(k_action, mean.shape)
        log_prob = gaussian_log_prob(mean, log_std, action)
        nxt, reward, terminated, truncated, info = jax.vmap(task.transition)(runner.env_state, action)
        done = terminated | truncated
        nxt = E.reset_where_done(done, lambda: batch_initial(k_reset), nxt)
        obs_state = perceive(nxt, jax.random.fold_in(k_reset, 1))
        obs = observe(obs_state)
        ep_return = runner.episode_return + reward
        ep_length = runner.episode_length + 1
        touched = runner.episode_touched | info["collision"]
        transition = Transition(runner.obs_state, action, log_prob, value, reward, done,
                                ep_return, ep_length, info["reached"], touched)
        runner = runner._replace(env_state=nxt, obs_state=obs_state, obs=obs, key=key,
                                 episode_return=jnp.where(done, 0.0, ep_return),
                                 episode_length=jnp.where(done, 0, ep_length),
                                 episode_touched=jnp.where(done, False, touched))
        return runner, transition

    def update(runner: Runner):
        runner, traj = jax.lax.scan(env_step, runner, None, length=cfg.n_steps)
        _, _, last_value = policy_value(runner.params, runner.obs)
        advantages, returns = gae(traj.reward, traj.value, traj.done, last_value, cfg.gamma, cfg.gae_lambda)
        flat = lambda x: x.reshape((cfg.rollout_size,) + x.shape[2:])  # noqa: E731
        data = {"state": jax.tree_util.tree_map(flat, traj.state), "action": flat(traj.action),
                "log_prob": flat(traj.log_prob), "advantage": flat(advantages), "return": flat(returns)}

        def minibatch_step(carry, xs):
            params, opt_state = carry
            idx, image_t = xs
            batch = jax.tree_util.tree_map(lambda x: x[idx], data)
            vector = task.vectors(batch["state"])
            grads, stats = jax.grad(ppo_loss, has_aux=True)(params, batch, image_t.astype(jnp.float32), vector, cfg)
            updates, opt_state = optimizer.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), stats

        # The images' row / column terms (2 k n_res floats per state), computed once per update
        # outside the epoch loop so they are materialised: fused into the per-pixel compare,
        # XLA recomputes their trigonometry for every pixel (~5x slower rendering).
        row_room, col_sq = task.image_terms(data["state"])  # (k, N, n_res) each

        def epoch(carry, key):
            perm = jax.random.permutation(key, cfg.rollout_size)
            idx = perm[: cfg.n_minibatches * cfg.minibatch_size].reshape(cfg.n_minibatches, cfg.minibatch_size)
            # Render every minibatch's images up front, batch-last: computed inside the
            # minibatch loop, XLA fuses the renderer into each of the convolution's shifted
            # reads (forward and backward) and the update runs ~4x slower.
            images = jax.vmap(lambda i: E.image_from_terms_batch_last(row_room[:, i], col_sq[:, i]))(idx)
            return jax.lax.scan(minibatch_step, carry, (idx, images.astype(jnp.uint8)))

        key, k_epochs = jax.random.split(runner.key)
        (params, opt_state), stats = jax.lax.scan(epoch, (runner.params, runner.opt_state),
                                                  jax.random.split(k_epochs, cfg.n_epochs))
        runner = runner._replace(params=params, opt_state=opt_state, key=key, update=runner.update + 1)
        n_done = jnp.sum(traj.done)
        per_episode = lambda x: jnp.sum(jnp.where(traj.done, x, 0)) / jnp.maximum(n_done, 1)  # noqa: E731
        values, rets = flat(traj.value), flat(returns)
        metrics = {k: v.mean() for k, v in stats.items()}
        metrics.update({
            "episodes": n_done,
            "mean_return": per_episode(traj.episode_return),
            "mean_length": per_episode(traj.episode_length.astype(jnp.float32)),
            "reached_fraction": per_episode(traj.episode_reached.astype(jnp.float32)),
            "touched_fraction": per_episode(traj.episode_touched.astype(jnp.float32)),
            "explained_variance": 1 - jnp.var(rets - values) / (jnp.var(rets) + 1e-8),
            "std": jnp.exp(params["log_std"]).mean(),
        })
        return runner, metrics

    def train(key):
        runner = init(key)
        return jax.lax.scan(lambda r, _: update(r), runner, None, length=cfg.n_updates)

    return init, update, train
