"""Critical points of a policy (Sec. 4.2, App. B.1, Algorithms 1-2; docs/METHOD.md §6).

A point is (potentially) critical when two starts placed symmetrically around it, at most
delta away, evolve in divergent directions under the deterministic policy. Starts are
positions; each start's heading points at p*. The divergence of a pair is

    d = sum_t max(|phi1(t) - phi2(t)| - |phi1(0) - phi2(0)|, 0) * dt    (positions, t = 0..T)

and d > eta marks the pair's centre (and, except in the last iteration, the pair) as
critical. Pairs whose rollout collides or leaves the world are dropped. Between iterations
k-means summarises the marked points into n_cp centres, delta shrinks by beta, and once
delta < dt so does dt (the horizon T = horizon_steps x the initial dt stays fixed in
seconds, so a smaller dt takes more steps).

All rollouts of one iteration run in one jitted, vmapped call.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import env as E
from .. import layouts
from ..config import PAPER, EnvConfig
from ..parsing import ranged


@dataclass(frozen=True)
class CriticalConfig:
    """Algorithm 1's parameters as the authors ran it (docs/METHOD.md §6)."""

    x_range: tuple[float, float] = (-5.0, -2.5)
    y_range: tuple[float, float] = (-1.0, 1.0)
    grid: int = ranged(20, 2)
    n_rp: int = ranged(4, 1)
    horizon_steps: int = ranged(100, 1)
    eta: float = ranged(5.0, 0, exclusive=True)
    beta: float = ranged(0.8, 0, exclusive=True, maximum=1)
    n_it: int = ranged(20, 1)
    n_cp: int = ranged(50, 1)
    layout: str = "canonical"
    env: EnvConfig = field(default_factory=lambda: PAPER)

    @property
    def delta0(self) -> float:
        """The initial grid's diagonal spacing."""
        dx = (self.x_range[1] - self.x_range[0]) / (self.grid - 1)
        dy = (self.y_range[1] - self.y_range[0]) / (self.grid - 1)
        return math.hypot(dx, dy)

    @property
    def horizon_s(self) -> float:
        return self.horizon_steps * self.env.dt

    def replace(self, **changes) -> "CriticalConfig":
        return dataclasses.replace(self, **changes)


CRITICAL_FORMAT = "multihyrl-critical-points/1"


def symmetric_pairs(key, centres, delta: float, n_rp: int):
    """Algorithm 2, n_rp times per centre: nu ~ U(-delta, delta)^2, z1 = z_c + nu, z2 = z_c - nu.

    Returns (z1, z2), each (len(centres), n_rp, 2).
    """
    centres = jnp.asarray(centres, jnp.float32)
    nu = jax.random.uniform(key, (centres.shape[0], n_rp, 2), minval=-delta, maxval=delta)
    return centres[:, None] + nu, centres[:, None] - nu


def divergence(traj1, traj2, dt):
    """d = sum_t max(|phi1(t) - phi2(t)| - |phi1(0) - phi2(0)|, 0) dt over trajectories (T+1, ..., 2)."""
    gap = jnp.linalg.norm(traj1 - traj2, axis=-1)
    return jnp.sum(jnp.maximum(gap - gap[0], 0.0), axis=0) * dt


class PairRollout(NamedTuple):
    """The carry of `_pair_divergence`: both starts of P pairs rolled out together."""

    step: jax.Array  # () int32
    position: jax.Array  # (2P, 2): first starts, then their mirror images
    heading: jax.Array  # (2P,)
    divergence: jax.Array  # (P,): the running sum of max(|phi1 - phi2| - |phi1(0) - phi2(0)|, 0) dt
    invalid: jax.Array  # (P,) bool: a start of the pair collided or left the world


def _pair_divergence(policy, params: E.EnvParams, env: EnvConfig, z1, z2, dt, n_steps):
    """Roll both starts of every pair out together; divergence and validity per pair.

    z1, z2 (P, 2). dt and n_steps are traced (one compilation for every iteration).
    """
    starts = jnp.concatenate([z1, z2])
    heading = jnp.arctan2(*(params.setpoint - starts).T[::-1])
    n = z1.shape[0]
    d0 = jnp.linalg.norm(z1 - z2, axis=-1)

    def body(c: PairRollout) -> PairRollout:
        vector = E.error_vector(params.setpoint, c.position, c.heading)
        image_t = E.render_image_batch_last(params.layout, c.position, c.heading, 0.0, env)
        action = policy.act_batch_last(image_t, vector)
        pos, head = E.integrate(c.position, c.heading, action, dt)
        hit = (E.boundary_distance(params.layout, pos) <= 0) | jnp.any(jnp.abs(pos) > env.world_bound, axis=-1)
        gap = jnp.linalg.norm(pos[:n] - pos[n:], axis=-1)
        return PairRollout(c.step + 1, pos, head, c.divergence + jnp.maximum(gap - d0, 0.0) * dt,
                           c.invalid | hit[:n] | hit[n:])

    start_inside = (E.boundary_distance(params.layout, z1) <= 0) | (E.boundary_distance(params.layout, z2) <= 0)
    init = PairRollout(jnp.int32(0), starts, heading, jnp.zeros(n), start_inside)
    final = jax.lax.while_loop(lambda c: c.step < n_steps, body, init)
    return final.divergence, ~final.invalid


_pair_divergence_jit = jax.jit(_pair_divergence, static_argnames=("env",))


def initial_grid(cfg: CriticalConfig) -> np.ndarray:
    xs = np.linspace(*cfg.x_range, cfg.grid)
    ys = np.linspace(*cfg.y_range, cfg.grid)
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel()]).astype(np.float32)


def find_critical_points(policy, cfg: CriticalConfig = CriticalConfig(), seed: int = 0, progress: bool = True) -> dict:
    """Algorithm 1. Returns the critical points (K, 2) and each iteration's history."""
    from sklearn.cluster import KMeans
    from tqdm import tqdm

    params = E.EnvParams.of(layouts.load(cfg.layout))
    points = initial_grid(cfg)
    points = points[np.asarray(E.boundary_distance(params.layout, points)) > 0]
    delta, dt = cfg.delta0, cfg.env.dt
    key = jax.random.PRNGKey(seed)
    history = []
    t0 = time.perf_counter()
    bar = tqdm(range(cfg.n_it), desc="critical points", disable=not progress)
    for it in bar:
        last = it == cfg.n_it - 1
        key, sub = jax.random.split(key)
        z1, z2 = symmetric_pairs(sub, points, delta, cfg.n_rp)
        n_steps = int(round(cfg.horizon_s / dt))
        div, valid = _pair_divergence_jit(policy, params, cfg.env, z1.reshape(-1, 2), z2.reshape(-1, 2),
                                          jnp.float32(dt), jnp.int32(n_steps))
        div, valid = np.asarray(div).reshape(len(points), cfg.n_rp), np.asarray(valid).reshape(len(points), cfg.n_rp)
        hit = (div > cfg.eta) & valid
        marked = [points[np.any(hit, axis=1)]]
        if not last:
            marked += [np.asarray(z1)[hit], np.asarray(z2)[hit]]
        found = np.concatenate(marked).astype(np.float32)
        history.append({"iteration": it, "delta": delta, "dt": dt, "steps": n_steps, "centres": points.tolist(),
                        "n_pairs": int(valid.size), "n_valid": int(valid.sum()), "n_divergent": int(hit.sum()),
                        "found": found.tolist()})
        bar.set_postfix(points=len(points), divergent=int(hit.sum()), delta=f"{delta:.4f}", dt=f"{dt:.4f}")
        if len(found) == 0:
            break  # nothing critical left at this resolution: keep the previous points
        if len(found) > cfg.n_cp:
            km = KMeans(n_clusters=cfg.n_cp, n_init=10, random_state=seed).fit(found)
            points = km.cluster_centers_.astype(np.float32)
        else:
            points = found  # footnote 14: fewer points than clusters, no clustering
        delta *= cfg.beta
        if delta < dt:
            dt *= cfg.beta
    return {"critical_points": points, "history": history, "config": dataclasses.asdict(cfg), "seed": seed,
            "seconds": time.perf_counter() - t0}


def save_critical_points(result: dict, path, agent: str = "") -> Path:
    """`FILE.npz` (critical points, per-iteration found points) + `FILE.json` (config, seed,
    agent and its hash, per-iteration statistics)."""
    from ..artifacts import agent_path
    from ..files import seal
    from ..learning.checkpoint import git_commit, params_hash, read_sidecar

    path = Path(path).with_suffix(".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {"critical_points": np.asarray(result["critical_points"], np.float32)}
    for h in result["history"]:
        arrays[f"found_{h['iteration']:02d}"] = np.asarray(h["found"], np.float32).reshape(-1, 2)
    np.savez_compressed(path, **arrays)
    sha = read_sidecar(agent_path(agent)).get("params_sha256") if agent else None
    info = {"format": CRITICAL_FORMAT, "sha256": params_hash(arrays), "agent": str(agent), "agent_sha256": sha,
            "seed": result["seed"], "config": json.loads(json.dumps(result["config"])),
            "seconds": result.get("seconds"), "git_commit": git_commit(),
            "history": [{k: v for k, v in h.items() if k not in ("centres", "found")} for h in result["history"]]}
    info = seal(json.loads(json.dumps(info)))
    path.with_suffix(".json").write_text(json.dumps(info, indent=2) + "\n")
    return path


def load_critical_points(path=None) -> dict:
    """Critical points saved by `save_critical_points` (default: the shipped ones)."""
    from ..artifacts import ROOT
    from ..errors import CheckpointError
    from ..files import check_seal, read_json, read_npz
    from ..learning.checkpoint import params_hash

    path = (Path(path) if path is not None else ROOT / "sets" / "critical_points.npz").with_suffix(".npz")
    info = read_json(path.with_suffix(".json"), "critical-points sidecar")
    arrays = read_npz(path, "critical-points")
    if info.get("format") != CRITICAL_FORMAT:
        raise CheckpointError(f"'{path}': unknown format {info.get('format')!r}, expected {CRITICAL_FORMAT!r}")
    check_seal(info, path.with_suffix(".json"))
    if params_hash(arrays) != info.get("sha256"):
        raise CheckpointError(f"'{path}' does not match its sidecar's hash (corrupt or replaced)")
    points = arrays.get("critical_points")
    if points is None or points.ndim != 2 or points.shape[1] != 2 or not np.all(np.isfinite(points)):
        raise CheckpointError(f"'{path}' holds no finite (K, 2) critical_points array")
    return {**info, "critical_points": points}
