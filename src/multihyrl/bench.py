"""Benchmarks behind `multihyrl bench ...`. Each returns a JSON-ready dict.

Figures are wall-clock throughputs of the compiled function (compile excluded, best of
`repeats` runs), with the device and library versions recorded next to them.
"""

from __future__ import annotations

import platform
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import __version__, layouts
from . import env as E
from .config import PAPER
from .learning.checkpoint import cpu_model


def machine_info() -> dict:
    """Device, CPU count and library versions, recorded in every benchmark JSON."""
    import os

    return {
        "device": str(jax.devices()[0]),
        "platform": jax.default_backend(),
        "cpu_count": os.cpu_count(),
        "cpu_model": cpu_model(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "versions": {"multihyrl": __version__, "jax": jax.__version__, "numpy": np.__version__},
    }


def time_best(fn, *args, repeats: int = 3) -> float:
    """Best wall time of `fn(*args)` (blocked until ready) over `repeats` runs, after a warm-up."""
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return best


@dataclass(frozen=True)
class EnvBenchConfig:
    layout: str = "paper-8"
    batch_size: int = 1024
    steps: int = 200
    repeats: int = 3
    seed: int = 0


def make_env_rollout(cfg: EnvBenchConfig):
    """A jitted rollout: `steps` batched `step_autoreset` calls with uniform random actions.

    Every image is materialised: the per-pixel sum over the batch (uint8, wrapping) of each
    step's images is accumulated into a checksum that the function returns.
    """
    params = E.EnvParams.of(layouts.load(cfg.layout))
    config = PAPER
    batch_reset = jax.vmap(E.reset, in_axes=(0, None, None))

    def rollout(key):
        key, sub = jax.random.split(key)
        state, obs = batch_reset(jax.random.split(sub, cfg.batch_size), params, config)

        def body(carry, k):
            state, image_sum, reward_sum, vector_sum = carry
            k_act, k_reset = jax.random.split(k)
            action = jax.random.uniform(k_act, (cfg.batch_size, 2), minval=-1.0, maxval=1.0)
            state, obs, rew, done, _ = E.batch_step_autoreset(jax.random.split(k_reset, cfg.batch_size), state, action,
                                                  params, config)
            image_sum = image_sum + jnp.sum(obs.image, axis=0, dtype=jnp.uint8)
            return (state, image_sum, reward_sum + jnp.sum(rew), vector_sum + jnp.sum(obs.vector)), None

        init = (state, jnp.sum(obs.image, axis=0, dtype=jnp.uint8), jnp.float32(0), jnp.float32(0))
        (state, image_sum, reward_sum, vector_sum), _ = jax.lax.scan(body, init, jax.random.split(key, cfg.steps))
        checksum = jnp.sum(image_sum.astype(jnp.uint32) * jnp.arange(1, image_sum.size + 1, dtype=jnp.uint32)
                           .reshape(image_sum.shape))
        return checksum, reward_sum, vector_sum

    return jax.jit(rollout)


def bench_env(cfg: EnvBenchConfig = EnvBenchConfig()) -> dict:
    """Env-steps per second of batched reset+step with images (`multihyrl bench env`)."""
    rollout = make_env_rollout(cfg)
    key = jax.random.PRNGKey(cfg.seed)
    start = time.perf_counter()
    jax.block_until_ready(rollout(key))
    compile_s = time.perf_counter() - start
    seconds = time_best(rollout, key, repeats=cfg.repeats)
    checksum, reward_sum, vector_sum = rollout(key)
    steps = cfg.batch_size * cfg.steps
    return {
        "benchmark": "env",
        "env_steps_per_s": steps / seconds,
        "batch_size": cfg.batch_size,
        "steps_per_env": cfg.steps,
        "seconds": seconds,
        "first_call_s": compile_s,
        "layout": cfg.layout,
        "image_checksum": int(checksum),
        "reward_sum": float(reward_sum),
        "observation_vector_sum": float(vector_sum),
        "seed": cfg.seed,
        "repeats": cfg.repeats,
        **machine_info(),
    }


def _time_updates(init, update, updates: int, seed: int) -> tuple[float, list[float]]:
    """(seconds of the compile-and-warm-up update, seconds of each of `updates` timed updates)."""
    update = jax.jit(update)
    runner = init(jax.random.PRNGKey(seed))
    start = time.perf_counter()
    runner, metrics = update(runner)
    jax.block_until_ready(metrics)
    first = time.perf_counter() - start
    times = []
    for _ in range(updates):
        start = time.perf_counter()
        runner, metrics = update(runner)
        jax.block_until_ready(metrics)
        times.append(time.perf_counter() - start)
    return first, times


BENCH_TASKS = ("normal", "pi0", "pi1")
"""What `bench train --task` times: the normal agent's canonical task (Sec. 3.2) or pi_q's
set-restricted one (Sec. 4.4) with the shipped sets, as `reproduce`'s stages train them."""


def training_task(task: str, cfg, clutter: int):
    """The PPO task of a `bench train` run: None for the canonical one (`ppo.Task.standard`), or
    pi_q's among 0..`clutter` partner obstacles per episode (`hybrid.policies.set_task`)."""
    if task not in BENCH_TASKS:
        raise ValueError(f"task must be one of {BENCH_TASKS}, got {task!r}")
    if task == "normal":
        if clutter:
            raise ValueError("clutter applies to the pi tasks only (task pi0 or pi1)")
        return None
    from .hybrid.policies import Clutter, set_task
    from .hybrid.sets import load

    return set_task(load(), int(task[-1]), cfg.env, layout=cfg.layout, clutter=Clutter(max_partners=clutter))


def _ppo_update(config: str, task: str, clutter: int, overrides: tuple[str, ...]):
    """(PPOConfig, init, update) of a `bench train` run."""
    from .learning.ppo import PRESETS, make_train

    cfg = PRESETS[config].with_overrides(list(overrides))
    init, update, _ = make_train(cfg, training_task(task, cfg, clutter))
    return cfg, init, update


def bench_train(updates: int = 2, seed: int = 0, config: str = "paper", task: str = "normal", clutter: int = 0,
                overrides: tuple[str, ...] = ()) -> dict:
    """End-to-end PPO throughput with a named config (`multihyrl bench train`): rollout of
    8 x 2048 steps + 10 epochs of minibatch-64 updates, timed over `updates` updates after a
    compile-and-warm-up update. `task` picks the normal agent's task or pi_q's (`training_task`;
    `reproduce`'s pi stages train with `clutter` = 3); `overrides` are `FIELD=VALUE` PPO settings."""
    cfg, init, update = _ppo_update(config, task, clutter, overrides)
    first, times = _time_updates(init, update, updates, seed)
    seconds = sum(times)
    return {
        "benchmark": "train",
        "config": config,
        "task": task,
        "clutter": clutter,
        "overrides": list(overrides),
        "env_steps_per_s": updates * cfg.rollout_size / seconds,
        "best_update_env_steps_per_s": cfg.rollout_size / min(times),
        "updates_timed": updates,
        "steps_per_update": cfg.rollout_size,
        "gradient_steps_per_update": cfg.n_epochs * cfg.n_minibatches,
        "update_seconds": times,
        "first_update_s": first,
        "estimated_5M_minutes": 5_000_000 / (updates * cfg.rollout_size / seconds) / 60,
        "seed": seed,
        **machine_info(),
    }


ROUND_TRIP_OBSERVATIONS = 1000
"""Observations on which `bench sb3` compares SB3's actions with the imported agent's."""


def bench_sb3(updates: int = 1, seed: int = 0, overrides: tuple[str, ...] = ()) -> dict:
    """Stable-Baselines3's PPO on the paper's network and Table 1 (`multihyrl.sb3`) beside the
    project's trainer, in one run (`multihyrl bench sb3`): SB3 steps `n_envs` Gymnasium envs
    (`make_vec_env`, one process) and updates with PyTorch; the project's trainer is timed as
    `bench train` with the same PPO settings. Both time `updates` whole rollouts + epochs after
    a warm-up (SB3: the envs' jitted reset/step compiled first). The trained model is then imported
    (`multihyrl.sb3.import_model`) and its actions compared with SB3's on `ROUND_TRIP_OBSERVATIONS`
    observations. Needs the `sb3` extra."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from .env.gym_adapter import ENV_ID
    from .learning.ppo import PRESETS
    from .sb3 import action_difference, import_model, paper_policy_kwargs, paper_ppo_kwargs, random_observations

    cfg = PRESETS["paper"].with_overrides(list(overrides))
    env = make_vec_env(ENV_ID, n_envs=cfg.n_envs, seed=seed)
    model = PPO("MultiInputPolicy", env, policy_kwargs=paper_policy_kwargs(cfg.network), seed=seed, device="cpu",
                **paper_ppo_kwargs(cfg))
    env.reset()
    env.step(np.zeros((cfg.n_envs, 2), np.float32))  # compiles the envs' jitted reset / step
    start = time.perf_counter()
    model.learn(updates * cfg.rollout_size)
    sb3_seconds = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as folder:  # the trained model back as a project agent
        model.save(Path(folder) / "model.zip")
        agent = import_model(Path(folder) / "model.zip", Path(folder) / "agent")
        difference = action_difference(model, agent, random_observations(ROUND_TRIP_OBSERVATIONS, seed=seed))
    ours = bench_train(updates=updates, seed=seed, overrides=overrides)
    sb3_rate = model.num_timesteps / sb3_seconds
    return {"benchmark": "sb3", "overrides": list(overrides), "updates_timed": updates,
            "steps_per_update": cfg.rollout_size, "gradient_steps_per_update": cfg.n_epochs * cfg.n_minibatches,
            "sb3_env_steps_per_s": sb3_rate, "sb3_seconds": sb3_seconds, "sb3_env_steps": int(model.num_timesteps),
            "multihyrl_env_steps_per_s": ours["env_steps_per_s"], "multihyrl_update_seconds": ours["update_seconds"],
            "speedup": ours["env_steps_per_s"] / sb3_rate, "torch_threads": torch.get_num_threads(),
            "round_trip_observations": ROUND_TRIP_OBSERVATIONS, "round_trip_max_action_difference": difference,
            "seed": seed, **machine_info()}


def bench_train_seeds(n_seeds: tuple[int, ...] = (1, 2, 4, 8), updates: int = 2, seed: int = 0,
                      config: str = "paper", task: str = "normal", clutter: int = 0,
                      overrides: tuple[str, ...] = ()) -> dict:
    """K seeds vmapped in one jitted update (`learning.multi_seed`), for each K of `n_seeds`
    (`multihyrl bench train --n-seeds`): seeds `seed` .. `seed + K - 1`, each update timed after a
    compile-and-warm-up one, the best of `updates` kept. A row per K: seconds per update, env steps
    per second of all K seeds together (`aggregate_env_steps_per_s` = K x rollout / seconds) and
    per seed, gradient steps per second of all seeds."""
    from .learning.multi_seed import seed_keys, stacked_init

    cfg, init, update = _ppo_update(config, task, clutter, overrides)
    init_all, update_all = stacked_init(init), jax.vmap(update)
    gradient_steps = cfg.n_epochs * cfg.n_minibatches
    rows = []
    for k in n_seeds:
        keys = seed_keys(range(seed, seed + k))
        first, times = _time_updates(lambda _key, keys=keys: init_all(keys), update_all, updates, seed)
        best = min(times)
        rows.append({"n_seeds": k, "seeds": list(range(seed, seed + k)),
                     "aggregate_env_steps_per_s": k * cfg.rollout_size / best,
                     "per_seed_env_steps_per_s": cfg.rollout_size / best,
                     "aggregate_gradient_steps_per_s": k * gradient_steps / best,
                     "seconds_per_update": best, "update_seconds": times, "first_update_s": first})
    return {
        "benchmark": "train_seeds",
        "config": config,
        "task": task,
        "clutter": clutter,
        "overrides": list(overrides),
        "updates_timed": updates,
        "steps_per_update_per_seed": cfg.rollout_size,
        "gradient_steps_per_update_per_seed": gradient_steps,
        "rows": rows,
        **machine_info(),
    }


def bench_adversary(victim: str = "normal", updates: int = 3, seed: int = 0, kind: str = "sa-rl") -> dict:
    """The learned adversary's PPO throughput against one victim (`multihyrl bench adversary`):
    samples per second of a whole update (the victim's forward pass and logic, the holds, and the
    adversary's epochs), timed over `updates` updates after a compile-and-warm-up update."""
    from .adversary import AdversaryConfig, trainer
    from .agents import make_controller

    cfg = AdversaryConfig(victim=victim, kind=kind).checked()
    tr = trainer(cfg, make_controller(cfg.victim))
    first, times = _time_updates(tr.init, tr.update, updates, seed)
    seconds = sum(times)
    return {
        "benchmark": "adversary",
        "victim": victim,
        "kind": kind,
        "samples_per_s": updates * cfg.rollout_size / seconds,
        "best_update_samples_per_s": cfg.rollout_size / min(times),
        "updates_timed": updates,
        "samples_per_update": cfg.rollout_size,
        "update_seconds": times,
        "first_update_s": first,
        "estimated_1M_minutes": 1_000_000 / (updates * cfg.rollout_size / seconds) / 60,
        "seed": seed,
        **machine_info(),
    }


def bench_sets(layout: str = "paper-10", batch: int = 1_000_000, repeats: int = 3, sets_path=None) -> dict:
    """`Sets.contains` queries per second (`multihyrl bench sets`): one (q, l) over a batch of
    uniformly random world positions, and `members` (all 2 x N sets at once per position)."""
    from .hybrid.sets import load

    sets = load(sets_path)
    lay = layouts.load(layout)
    setpoint = jnp.asarray(lay.setpoint)
    positions = jax.random.uniform(jax.random.PRNGKey(0), (batch, 2), minval=-10, maxval=10)
    contains = jax.jit(lambda s, p: jnp.sum(s.contains(lay, setpoint, 0, 1, p)))
    members = jax.jit(lambda s, p: jnp.sum(s.members(lay, setpoint, p)))
    t_contains = time_best(contains, sets, positions, repeats=repeats)
    t_members = time_best(members, sets, positions, repeats=repeats)
    start = time.perf_counter()
    bound = sets.bind(lay, setpoint)
    bind_s = time.perf_counter() - start
    bound_contains = jax.jit(lambda b, p: jnp.sum(b.contains(0, 1, p)))
    t_bound = time_best(bound_contains, bound, positions, repeats=repeats)
    sample = positions[:200_000]
    exact = np.asarray(sets.contains(lay, setpoint, 0, 1, sample))
    agree = float(np.mean(np.asarray(bound.contains(0, 1, sample)) == exact))
    return {
        "benchmark": "sets",
        "layout": layout,
        "queries_per_s": batch / t_bound,
        "queries_per_s_note": "Sets.bind(layout, setpoint).contains: the raster precomputed for the layout",
        "bind_seconds": bind_s,
        "bound_vs_exact_agreement": agree,
        "exact_contains_queries_per_s": batch / t_contains,
        "members_positions_per_s": batch / t_members,
        "members_queries_per_s": batch * 2 * lay.n_obstacles / t_members,
        "batch": batch,
        "repeats": repeats,
        **machine_info(),
    }
