"""Training pi_0 and pi_1 (Sec. 4.4; docs/METHOD.md §12): the canonical task restricted to M^ext_q.

Z \\ M^ext_q joins the collision set: in the barrier of eq. 5 the clearance d becomes
min(distance to the obstacle boundary, distance to the boundary of M^ext_q) inside the set
and 0 outside it. Episodes start inside M^ext_q within 2 w_bev of the obstacle (and satisfy
the other start conditions of docs/METHOD.md §4.2); heading towards p* plus U(-pi/2, pi/2). Training
starts from the normal agent's parameters (footnote 8).

`set_barrier="outside"` is the authors' released training reward instead (docs/METHOD.md §12.1,
a deviation from Sec. 4.4's text): no barrier from the set inside it (d = the obstacle
clearance), and outside it d = min(obstacle clearance, distance to the set clipped to
[1/32, 1]) plus a flat cost of 1 per second.

`clutter` (beyond the paper, docs/METHOD.md §12.3) adds up to `Clutter.max_partners` obstacles
per episode around the focused one, so that pi_q also learns to pass between two obstacles, a
view the one-obstacle task never shows and where the pipeline's pi_q stalled on dense layouts.
The focus, the sets and p* stay the canonical ones; the partners only add images, collisions
and barrier terms. Each episode's partners ride in its state (`ClutteredState`), so PPO's
update re-renders the same images it acted on.

`pursuit` (beyond the paper, docs/METHOD.md §12.5) moves p* in a fraction of the episodes at a
constant velocity away from the focused obstacle, as the carrier moves that a chaser follows in
capture the flag; the sets' clearance is then taken about the current p*, through h^trans as the
supervisor does in evaluation.

`sway` (beyond the paper, docs/METHOD.md §12.8) makes the focused obstacle oscillate in a fraction
of the episodes, as App. C.1's obstacles do; the sets' clearance is then taken in the frame of the
obstacle's current place, again through h^trans.

The set's distance grid is baked into the compiled step as a constant (one 1201 x 1201
float32 array, 5.8 MB).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp

from .. import env as E
from .. import layouts
from ..config import PAPER, EnvConfig
from ..layouts import Layout
from ..learning.ppo import Task
from ..parsing import ranged
from .sets import Sets, transform


def set_clearance(sets: Sets, q: int, position, layout, t=0.0):
    """d for the barrier of the set-restricted reward: min(obstacle clearance, distance to the
    boundary of M^ext_q) inside M^ext_q, 0 outside (Sec. 4.4)."""
    to_set = sets.distance_to_boundary(q, position)
    return jnp.where(to_set > 0, jnp.minimum(E.boundary_distance(layout, position, t), to_set), 0.0)


def world_clearance(position, env: EnvConfig = PAPER):
    """Distance from `position` to the world's edge (the square |x|, |y| <= world_bound), negative
    outside it: with `set_task(..., world_barrier=True)` the edge joins the barrier's boundaries
    (docs/METHOD.md §12.6)."""
    return env.world_bound - jnp.max(jnp.abs(position), axis=-1)


def inflated(layout: Layout, margin: float) -> Layout:
    """`layout` with every radius grown by `margin` (the barrier of `set_task(obstacle_margin=...)`)."""
    return dataclasses.replace(layout, radii=jnp.asarray(layout.radii, jnp.float32) + margin)


SET_BARRIERS = ("inside", "outside")
"""`inside`: Sec. 4.4's barrier on the set's boundary from inside; `outside`: the authors' release."""


def outside_clearance(sets: Sets, q: int, position, layout, outside_grid, t=0.0):
    """d for the authors' reward (module docstring): the obstacle clearance inside M^ext_q;
    outside, min(obstacle clearance, distance to M^ext_q clipped to [1/32, 1])."""
    obstacle = E.boundary_distance(layout, position, t)
    to_set = jnp.clip(sets._lookup(outside_grid, sets.distance_extent, position), 1.0 / 32, 1.0)
    inside = sets.distance_to_boundary(q, position) > 0
    return jnp.where(inside, obstacle, jnp.minimum(obstacle, to_set)), inside


@dataclass(frozen=True)
class Clutter:
    """Partner obstacles around the focused one in pi_q's training (docs/METHOD.md §12.3).

    Per episode, the number of partners is uniform on {0, ..., max_partners}; each partner's
    centre is at a distance uniform in [min_separation, max_separation] from the focused
    obstacle's centre, at a uniform angle, and is kept only if it satisfies (O2) against the
    obstacles already placed (centre distance > min_separation) and (O3) (its boundary more
    than sqrt(2) w_bev / 2 from p*); otherwise (after `tries` candidates) the slot stays empty.
    max_partners = 0 is the paper's one-obstacle task.
    """

    max_partners: int = ranged(0, 0)
    min_separation: float = ranged(2.9, 0, exclusive=True)
    max_separation: float = ranged(4.2, 0, exclusive=True)
    tries: int = ranged(8, 1)

    def __post_init__(self):
        if self.max_partners < 0:
            raise ValueError(f"max_partners must be >= 0, got {self.max_partners}")
        if not 0 < self.min_separation <= self.max_separation:
            raise ValueError(f"need 0 < min_separation <= max_separation, got {self.min_separation}, "
                             f"{self.max_separation}")
        if self.tries < 1:
            raise ValueError(f"tries must be >= 1, got {self.tries}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


PARKED = 1.0e3
"""Where an empty partner slot sits: far outside the world, never seen, never touched."""


@dataclass(frozen=True)
class ClutteredState(E.EnvState):
    """An `EnvState` plus the episode's partner obstacles (`Clutter`)."""

    partners: Any = None  # (..., max_partners, 2) float32 centres; PARKED for an empty slot


jax.tree_util.register_dataclass(ClutteredState, data_fields=["position", "heading", "step", "partners"],
                                 meta_fields=[])


def sample_partners(key, clutter: Clutter, obstacle, radius: float, setpoint, env: EnvConfig = PAPER):
    """One episode's partner centres (max_partners, 2), see `Clutter`."""
    k_count, k_slots = jax.random.split(key)
    count = jax.random.randint(k_count, (), 0, clutter.max_partners + 1)
    o3 = math.sqrt(2) * env.w_bev / 2 + radius
    placed = jnp.zeros((0, 2), jnp.float32)
    for i, k in enumerate(jax.random.split(k_slots, clutter.max_partners)):
        k_r, k_a = jax.random.split(k)
        dist = jax.random.uniform(k_r, (clutter.tries,), minval=clutter.min_separation, maxval=clutter.max_separation)
        angle = jax.random.uniform(k_a, (clutter.tries,), maxval=2 * jnp.pi)
        cand = obstacle + dist[:, None] * jnp.stack([jnp.cos(angle), jnp.sin(angle)], axis=-1)
        ok = jnp.linalg.norm(cand - setpoint, axis=-1) > o3
        ok &= jnp.all(jnp.abs(cand) < env.world_bound - radius, axis=-1)
        if i:
            ok &= jnp.all(jnp.linalg.norm(cand[:, None] - placed[None], axis=-1) > clutter.min_separation, axis=-1)
        keep = jnp.any(ok) & (i < count)
        centre = jnp.where(keep, cand[jnp.argmax(ok)], jnp.full(2, PARKED, jnp.float32))
        placed = jnp.concatenate([placed, centre[None]], axis=0)
    return placed


def with_partners(base: Layout, partners) -> Layout:
    """`base` (one obstacle) plus the partner obstacles, as a traced layout (not re-checked)."""
    centres = jnp.concatenate([jnp.asarray(base.centres, jnp.float32), partners], axis=0)
    radii = jnp.full(centres.shape[:1], jnp.asarray(base.radii, jnp.float32)[0])
    return Layout(centres=centres, radii=radii, setpoint=jnp.asarray(base.setpoint, jnp.float32), name=base.name)


@dataclass(frozen=True)
class ClutteredTask(Task):
    """A `Task` whose states carry their episode's partner obstacles (`ClutteredState`)."""

    def episode_layout(self, state: ClutteredState) -> Layout:
        """The layout one episode's state sees: the focused obstacle and its partners."""
        return with_partners(self.params.layout, state.partners)

    def image_terms(self, state: ClutteredState):
        def one(episode):
            return E.image_terms(self.episode_layout(episode), episode.position, episode.heading,
                                 episode.step * self.env.dt, self.env)

        row_room, col_sq = jax.vmap(one)(state)
        return jnp.moveaxis(row_room, 0, 1), jnp.moveaxis(col_sq, 0, 1)  # (k, B, n_res)


@dataclass(frozen=True)
class Pursuit:
    """A moving set point in pi_q's training (docs/METHOD.md §12.5).

    With probability `fraction` an episode's p* moves at a constant velocity: speed uniform in
    [0, max_speed], direction uniform within pi/2 of the direction from the focused obstacle to
    p* (so p* never comes nearer the focused obstacle and h^trans stays defined). If the path
    over the horizon would bring p* within the (O3) distance of a partner obstacle, or within
    `world_margin` of the world's edge, that episode's p* stays put. fraction = 0 is the paper's
    fixed set point.
    """

    fraction: float = 0.0
    max_speed: float = 0.8
    world_margin: float = 1.0
    path_checks: int = 11  # points of the path tested against the partners and the world

    def __post_init__(self):
        if not 0.0 <= self.fraction <= 1.0:
            raise ValueError(f"pursuit fraction must be in [0, 1], got {self.fraction}")
        if self.max_speed < 0:
            raise ValueError(f"pursuit max_speed must be >= 0, got {self.max_speed}")
        if self.path_checks < 2:
            raise ValueError(f"pursuit path_checks must be >= 2, got {self.path_checks}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def sample_drift(key, pursuit: Pursuit, obstacle, setpoint, partners, radius: float, env: EnvConfig = PAPER):
    """One episode's p* velocity (2,) (`Pursuit`): zero unless the episode moves and its path
    stays clear of the partners (O3) and of the world's edge."""
    k_on, k_speed, k_dir = jax.random.split(key, 3)
    away = jnp.arctan2(setpoint[1] - obstacle[1], setpoint[0] - obstacle[0])
    angle = away + jax.random.uniform(k_dir, minval=-jnp.pi / 2, maxval=jnp.pi / 2)
    speed = jax.random.uniform(k_speed, maxval=pursuit.max_speed)
    drift = speed * jnp.stack([jnp.cos(angle), jnp.sin(angle)])
    times = jnp.linspace(0.0, env.horizon * env.dt, pursuit.path_checks)
    path = setpoint + times[:, None] * drift  # (K, 2)
    o3 = math.sqrt(2) * env.w_bev / 2 + radius
    clear = jnp.all(jnp.linalg.norm(path[:, None] - partners[None], axis=-1) > o3)
    clear &= jnp.all(jnp.abs(path) < env.world_bound - pursuit.world_margin)
    moving = (jax.random.uniform(k_on) < pursuit.fraction) & clear
    return jnp.where(moving, drift, 0.0).astype(jnp.float32)


def setpoint_at(setpoint, drift, step, dt: float):
    """p* at a step of a pursuit episode: p*_0 + drift t."""
    return setpoint + drift * (step * dt)[..., None]


def moving_set_clearance(sets: Sets, q: int, position, layout, obstacle, setpoint, t):
    """`set_clearance` about a moving p*: the distance to the boundary of M^ext_q is read in the
    canonical frame of (obstacle, p*) through h^trans (eqs. 27-30) and scaled back to the world
    (h^trans scales radii about p* by |p_ob,can - p*_can| / |p_ob - p*|)."""
    canonical = transform(obstacle, setpoint, position, sets.partition.obstacle, sets.partition.setpoint)
    scale = (jnp.linalg.norm(jnp.asarray(sets.partition.obstacle, jnp.float32)
                             - jnp.asarray(sets.partition.setpoint, jnp.float32))
             / jnp.linalg.norm(obstacle - setpoint))
    to_set = sets.distance_to_boundary(q, canonical) / scale
    return jnp.where(to_set > 0, jnp.minimum(E.boundary_distance(layout, position, t), to_set), 0.0)


@dataclass(frozen=True)
class PursuitState(ClutteredState):
    """A `ClutteredState` plus the episode's p* velocity (`Pursuit`)."""

    drift: Any = None  # (..., 2) float32


jax.tree_util.register_dataclass(PursuitState, data_fields=["position", "heading", "step", "partners", "drift"],
                                 meta_fields=[])


@dataclass(frozen=True)
class PursuitTask(ClutteredTask):
    """A `ClutteredTask` whose p* moves (`PursuitState.drift`): the observation's [e_p, e_theta]
    are about the current p*."""

    def vectors(self, state: PursuitState):
        here = setpoint_at(self.params.setpoint, state.drift, state.step, self.env.dt)
        return E.error_vector(here, state.position, state.heading)


@dataclass(frozen=True)
class Sway:
    """The focused obstacle oscillating in pi_q's training (docs/METHOD.md §12.8).

    With probability `fraction` an episode's focused obstacle moves as App. C.1's obstacles do,
    c(t) = c_0 + a u (sin(omega t + phi) - sin(phi)) with omega = 2 pi / `period`: it is at its
    canonical place c_0 at t = 0 (so the starts and the sets' frame at the start are the static
    task's), its speed is at most a omega; a is uniform on [0, `max_amplitude`], phi on [0, 2 pi),
    and the unit vector u within pi/4 of the normal to the line from c_0 to p* (C.1's obstacles
    move across that line). An episode whose path over the horizon (`path_checks` points) would
    bring the obstacle's boundary within the (O3) distance sqrt(2) w_bev / 2 of p* (the episode's
    p*(t) if it moves) or of a partner's boundary keeps its obstacle still. fraction = 0 is the
    paper's static obstacle.
    """

    fraction: float = 0.0
    max_amplitude: float = 1.0
    period: float = 12.0
    path_checks: int = 41

    def __post_init__(self):
        if not 0.0 <= self.fraction <= 1.0:
            raise ValueError(f"sway fraction must be in [0, 1], got {self.fraction}")
        if not (math.isfinite(self.max_amplitude) and self.max_amplitude >= 0):
            raise ValueError(f"sway max_amplitude must be a finite number >= 0, got {self.max_amplitude}")
        if not (math.isfinite(self.period) and self.period > 0):
            raise ValueError(f"sway period must be a finite number > 0, got {self.period}")
        if self.path_checks < 2:
            raise ValueError(f"sway path_checks must be >= 2, got {self.path_checks}")

    @property
    def omega(self) -> float:
        return 2 * math.pi / self.period

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def swayed_centre(obstacle, amplitude, phase, t, sway: Sway):
    """c(t) of `Sway`: the focused obstacle's centre at time t, amplitude = a u (..., 2)."""
    return obstacle + amplitude * (jnp.sin(sway.omega * t + phase) - jnp.sin(phase))[..., None]


def sample_sway(key, sway: Sway, obstacle, setpoint, drift, partners, radius: float, env: EnvConfig = PAPER):
    """One episode's (a u (2,), phi) of `Sway`: a u = 0 unless the episode sways and its path stays
    (O3)-clear of p*(t) and of the partners' boundaries."""
    k_on, k_amp, k_dir, k_phase = jax.random.split(key, 4)
    across = jnp.arctan2(setpoint[1] - obstacle[1], setpoint[0] - obstacle[0]) + jnp.pi / 2
    angle = across + jax.random.uniform(k_dir, minval=-jnp.pi / 4, maxval=jnp.pi / 4)
    amplitude = jax.random.uniform(k_amp, maxval=sway.max_amplitude) * jnp.stack([jnp.cos(angle), jnp.sin(angle)])
    phase = jax.random.uniform(k_phase, maxval=2 * jnp.pi)
    times = jnp.linspace(0.0, env.horizon * env.dt, sway.path_checks)
    path = swayed_centre(obstacle, amplitude, phase, times, sway)  # (K, 2)
    o3 = math.sqrt(2) * env.w_bev / 2 + radius
    clear = jnp.all(jnp.linalg.norm(path - (setpoint + times[:, None] * drift), axis=-1) > o3)
    clear &= jnp.all(jnp.linalg.norm(path[:, None] - partners[None], axis=-1) > o3 + radius)
    swaying = (jax.random.uniform(k_on) < sway.fraction) & clear
    return jnp.where(swaying, amplitude, 0.0).astype(jnp.float32), phase.astype(jnp.float32)


@dataclass(frozen=True)
class SwayState(PursuitState):
    """A `PursuitState` plus the focused obstacle's oscillation (`Sway`)."""

    sway_amplitude: Any = None  # (..., 2) float32: a u, zero for a still obstacle
    sway_phase: Any = None  # (...,) float32: phi


jax.tree_util.register_dataclass(
    SwayState, data_fields=["position", "heading", "step", "partners", "drift", "sway_amplitude", "sway_phase"],
    meta_fields=[])


def with_focused_at(layout: Layout, centre) -> Layout:
    """`layout` (a traced one of `with_partners`) with its first, focused obstacle moved to `centre`."""
    return dataclasses.replace(layout, centres=jnp.asarray(layout.centres, jnp.float32).at[0].set(centre))


@dataclass(frozen=True)
class SwayTask(PursuitTask):
    """A `PursuitTask` whose focused obstacle may oscillate (`SwayState`): the images show it where it is."""

    sway: Sway = Sway()

    def episode_layout(self, state: SwayState) -> Layout:
        obstacle = self.params.layout.centres_at(0.0)[0]
        return with_focused_at(super().episode_layout(state),
                               swayed_centre(obstacle, state.sway_amplitude, state.sway_phase,
                                             state.step * self.env.dt, self.sway))


FAR_START_HEADINGS = ("towards", "away")
"""Headings of the far starts: §4.2's (towards p* plus U(-pi/2, pi/2)), or those turned by pi (p* behind)."""


def far_start(key, params: E.EnvParams, inside: Callable, env: EnvConfig = PAPER):
    """A start uniform on the far region (docs/METHOD.md §12.4): the points of the start box
    [-start_box, start_box]^2 farther from p* than `start_setpoint_max` (up to the box's corners)
    that pass the training start test and `inside` (membership of M^ext_q)."""
    reach = math.sqrt(2) * env.start_box
    far_env = env.replace(start_setpoint_max=reach)

    def accept(cand):
        return (E.valid_start(cand, params, far_env) & inside(cand)
                & jnp.all(jnp.abs(cand) < env.start_box, axis=-1))

    return E.sample_annulus(key, params.setpoint, env.start_setpoint_max, reach, accept, 4 * env.start_candidates)


def set_task(sets: Sets, q: int, env: EnvConfig = PAPER, layout: str = "canonical",
             critical_start_fraction: float = 0.0, set_barrier: str = "inside",
             clutter: Clutter = Clutter(), far_start_fraction: float = 0.0, far_start_heading: str = "towards",
             pursuit: Pursuit = Pursuit(), world_barrier: bool = False, obstacle_margin: float = 0.0,
             sway: Sway = Sway()) -> Task:
    """The PPO task of pi_q in the canonical setting.

    Starts: uniform on M^ext_q within 2 w_bev of the obstacle (docs/METHOD.md §12). With
    `critical_start_fraction` f > 0, a fraction f of the starts is drawn instead uniformly from
    the disc of radius rho around a random critical point (inside M^sigma, hence in the
    overlap, on both sides of the centre line), the same support but more weight on the
    region where pi_q must commit to one side. f = 0 is the authors' distribution (docs/METHOD.md §12).
    With `far_start_fraction` g > 0, a fraction g of the starts is drawn instead from the far
    region: uniform on M^ext_q within the start box, farther from p* than
    `EnvConfig.start_setpoint_max` (the set points farther than the paper's training starts, as in
    capture the flag; docs/METHOD.md §12.4). `far_start_heading="away"` turns those starts' headings
    by pi, so that p* lies behind them (the headings of a chase's start, or of C.1's switch).
    With `clutter.max_partners` > 0 the episodes also hold partner obstacles (`Clutter`), drawn
    before the start, which must then be valid in the cluttered layout.
    With `pursuit.fraction` > 0, p* moves in that fraction of the episodes (`Pursuit`); the
    starts are drawn about p* at t = 0, the reward, the observation and "reached" follow the
    current p*, and the set's clearance is taken about it (`moving_set_clearance`).
    With `world_barrier`, the clearance d is also at most the distance to the world's edge
    (`world_clearance`), so that leaving the world costs what leaving the set costs (a project
    option, docs/METHOD.md §12.6; the paper's reward has no such term).
    With `obstacle_margin` m > 0, the barrier sees every obstacle's clearance less m, as if the
    obstacles were m larger (`inflated`), so that grazing an obstacle costs what touching one
    costs; "left" / collision and everything else keep the true clearance (a project option,
    docs/METHOD.md §12.7; the paper's reward is m = 0).
    With `sway.fraction` > 0, the focused obstacle oscillates in that fraction of the episodes
    (`Sway`): the images, collisions, the barrier and the set's frame (through h^trans, as with a
    moving p*) follow its current place (a project option, docs/METHOD.md §12.8).
    """
    if not (math.isfinite(obstacle_margin) and obstacle_margin >= 0.0):
        raise ValueError(f"obstacle_margin must be a finite number >= 0, got {obstacle_margin}")
    for name, fraction in (("critical_start_fraction", critical_start_fraction),
                           ("far_start_fraction", far_start_fraction)):
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {fraction}")
    if far_start_heading not in FAR_START_HEADINGS:
        raise ValueError(f"far_start_heading must be one of {FAR_START_HEADINGS}, got {far_start_heading!r}")
    if set_barrier not in SET_BARRIERS:
        raise ValueError(f"set_barrier must be one of {SET_BARRIERS}, got {set_barrier!r}")
    outside_grid = None
    if set_barrier == "outside":
        import numpy as np

        from .sets import outside_distances

        outside_grid = jnp.asarray(outside_distances(np.asarray(sets.labels), sets.partition,
                                                     sets.distance_extent)[q])
    params = E.EnvParams.of(layouts.load(layout))
    reach = 2 * env.w_bev
    critical = jnp.asarray(sets.critical_points, jnp.float32)
    obstacle = params.layout.centres_at(0.0)[0]

    swaying = sway.fraction > 0
    moving = pursuit.fraction > 0 or swaying
    if moving and set_barrier != "inside":
        raise ValueError("a moving set point (pursuit) or obstacle (sway) supports set_barrier='inside' only")
    cluttered = clutter.max_partners > 0 or moving  # a pursuit state carries its (maybe no) partners
    radius = float(params.layout.radii[0])

    def episode_params(partners) -> E.EnvParams:
        """The env parameters of one episode: the canonical ones, plus its partners if cluttered."""
        return dataclasses.replace(params, layout=with_partners(params.layout, partners)) if cluttered else params

    def initial_state(key):
        k_pos, k_head = jax.random.split(key)
        partners = sample_partners(jax.random.fold_in(key, 2), clutter, obstacle, radius, params.setpoint, env) \
            if cluttered else None
        here = episode_params(partners)

        def accept(cand):
            near = jnp.linalg.norm(cand - obstacle, axis=-1) < reach  # for the critical-point discs
            return E.valid_start(cand, here, env) & (sets.distance_to_boundary(q, cand) > 0) & near

        position = E.sample_annulus(k_pos, obstacle, 0.0, reach, accept, 4 * env.start_candidates)
        if critical_start_fraction > 0:
            k_mix, k_pick, k_crit = jax.random.split(jax.random.fold_in(key, 1), 3)
            centre = critical[jax.random.randint(k_pick, (), 0, critical.shape[0])]
            near_critical = E.sample_annulus(k_crit, centre, 0.0, sets.partition.rho, accept, 4 * env.start_candidates)
            position = jnp.where(jax.random.uniform(k_mix) < critical_start_fraction, near_critical, position)
        turn = 0.0
        if far_start_fraction > 0:
            k_mix, k_far = jax.random.split(jax.random.fold_in(key, 3))
            far = far_start(k_far, here, lambda cand: sets.distance_to_boundary(q, cand) > 0, env)
            use_far = jax.random.uniform(k_mix) < far_start_fraction
            position = jnp.where(use_far, far, position)
            if far_start_heading == "away":
                turn = jnp.where(use_far, jnp.pi, 0.0)
        heading = E.wrap_angle(E.heading_towards(k_head, params.setpoint, position, env.start_heading_spread) + turn)
        if moving:
            drift = sample_drift(jax.random.fold_in(key, 4), pursuit, obstacle, params.setpoint, partners, radius, env)
            if swaying:
                amplitude, phase = sample_sway(jax.random.fold_in(key, 5), sway, obstacle, params.setpoint, drift,
                                               partners, radius, env)
                return SwayState(position=position, heading=heading, step=jnp.int32(0), partners=partners,
                                 drift=drift, sway_amplitude=amplitude, sway_phase=phase)
            return PursuitState(position=position, heading=heading, step=jnp.int32(0), partners=partners, drift=drift)
        if cluttered:
            return ClutteredState(position=position, heading=heading, step=jnp.int32(0), partners=partners)
        return E.EnvState(position=position, heading=heading, step=jnp.int32(0))

    def transition(state, action):
        here = episode_params(state.partners if cluttered else None)
        if moving:  # p* after the hold: the terms of E.transition (errors, reached) follow it
            here = dataclasses.replace(here, setpoint=setpoint_at(params.setpoint, state.drift, state.step + 1, env.dt))
        focused = obstacle
        if swaying:  # the obstacle after the hold: collisions, the barrier and the set's frame follow it
            focused = swayed_centre(obstacle, state.sway_amplitude, state.sway_phase, (state.step + 1) * env.dt, sway)
            here = dataclasses.replace(here, layout=with_focused_at(here.layout, focused))
        nxt, _, terminated, truncated, info = E.transition(state, action, here, env)
        errors = E.error_vector(here.setpoint, nxt.position, nxt.heading)
        t = nxt.step * env.dt

        def clearance_in(layout):
            """d for the barrier with the obstacles of `layout`, and whether p is inside M^ext_q."""
            if moving:
                d, inside = moving_set_clearance(sets, q, nxt.position, layout, focused, here.setpoint, t), None
            elif set_barrier == "inside":
                d, inside = set_clearance(sets, q, nxt.position, layout, t), None
            else:
                d, inside = outside_clearance(sets, q, nxt.position, layout, outside_grid, t)
            if world_barrier:  # the world's edge bounds d like the obstacle's and the set's boundaries
                d = jnp.minimum(d, jnp.maximum(world_clearance(nxt.position, env), 0.0))
            return d, inside

        clearance, inside = clearance_in(here.layout)
        barrier_clearance = clearance_in(inflated(here.layout, obstacle_margin))[0] if obstacle_margin else clearance
        if set_barrier == "outside":
            left = ~inside | (world_clearance(nxt.position, env) <= 0) if world_barrier else ~inside
            reward = E.reward_terms(errors, barrier_clearance, env) - env.dt * (~inside)
        else:
            reward, left = E.reward_terms(errors, barrier_clearance, env), clearance <= 0
        if swaying:
            nxt = SwayState(position=nxt.position, heading=nxt.heading, step=nxt.step, partners=state.partners,
                            drift=state.drift, sway_amplitude=state.sway_amplitude, sway_phase=state.sway_phase)
        elif moving:
            nxt = PursuitState(position=nxt.position, heading=nxt.heading, step=nxt.step, partners=state.partners,
                               drift=state.drift)
        elif cluttered:
            nxt = ClutteredState(position=nxt.position, heading=nxt.heading, step=nxt.step, partners=state.partners)
        return nxt, reward, terminated, truncated, {**info, "collision": info["collision"] | left}

    if swaying:
        return SwayTask(params=params, env=env, initial_state=initial_state, transition=transition, sway=sway)
    kind = PursuitTask if moving else ClutteredTask if cluttered else Task
    return kind(params=params, env=env, initial_state=initial_state, transition=transition)
