"""K training seeds in one jitted program (`jax.vmap`, the PureJaxRL pattern), for accelerators.

`vmapped(trainer)` turns a single-seed `train.Trainer` into one whose runner holds K runners
stacked (every leaf with a leading seed axis) and whose update is `jax.vmap` of the single-seed
update: each seed keeps its own parameters, optimiser state, env states, rollouts and PRNG stream,
and seed S starts from exactly `trainer.init(jax.random.PRNGKey(S))`. So K = 1 is a normal run and
each seed of a K-seed run is its single-seed run to float tolerance (the batched program may
round differently, docs/METHOD.md §5). `train.drive` runs it with the checkpoints, resume and
stop handling of a single-seed run; the run folder:

    checkpoint/run.{npz,json}   all K runners (leaves (K, ...)), the seeds in the sidecar
    seed-S/agent.{npz,json}     seed S's agent (sidecar: `seed` S, `trained_with_seeds`)
    seed-S/curve.{csv,png}      seed S's curve, the columns of a single-seed curve (`wall_s` and
                                `env_steps_per_s` are of the shared update: per seed, not summed)
    seed-S/snapshots/           with `snapshot_every`

On a CPU this is slower than K separate processes (XLA already keeps the cores busy with one
seed); `multihyrl reproduce --seeds` runs a seed study that way.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import jax.numpy as jnp

from .ppo import PPOConfig, Task
from .train import Trainer, drive, ppo_trainer


def seed_keys(seeds: Sequence[int]) -> jax.Array:
    """The (K, 2) stack of `jax.random.PRNGKey(S)` for each seed."""
    return jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])


def stacked_init(init: Callable) -> Callable:
    """`keys (K, 2) -> runner` of K single-seed runners stacked leaf by leaf. Each is `init(key)`
    run on its own (not vmapped), so that seed S's start is bit for bit its single-seed run's."""

    def init_all(keys):
        runners = [init(keys[i]) for i in range(keys.shape[0])]
        return jax.tree_util.tree_map(lambda *leaves: jnp.stack(leaves), *runners)

    return init_all


def vmapped(trainer: Trainer) -> Trainer:
    """`trainer` for K seeds at once: `init(seed_keys(seeds))`, one `jax.vmap`-ed update."""
    if trainer.stacked:
        raise ValueError("the trainer is already a K-seed one")
    return dataclasses.replace(trainer, init=stacked_init(trainer.init), update=jax.vmap(trainer.update), stacked=True)


def drive_seeds(trainer: Trainer, seeds: Sequence[int], out: str | Path, **kwargs) -> list[Path]:
    """Train `trainer` at every seed of `seeds` together into `out` (the module docstring's folder);
    `train.drive`'s keyword arguments. Returns the K agents' paths, in the order of `seeds`."""
    seeds = tuple(int(s) for s in seeds)
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct and at least one, got {seeds}")
    return drive(vmapped(trainer), seeds, out, **kwargs)


def run_training_seeds(cfg: PPOConfig, seeds: Sequence[int], out: str | Path, *, task: Task | None = None,
                       init_from=None, **kwargs) -> list[Path]:
    """`train.run_training` for K seeds in one vmapped program (`drive_seeds`)."""
    return drive_seeds(ppo_trainer(cfg, task, init_from), seeds, out, **kwargs)
