"""Batched sample-and-hold closed-loop simulation (App. B.4, eqs. 31-40; docs/METHOD.md §11).

At every sample t_k = k dt the attack perturbs the measured state, the controller maps the
perceived observation to an input (and updates its logic), and the input is held over
[t_k, t_k + dt] with the exact integrator of eq. 4. Events inside a hold are found as in
continuous time: the hold is cut into `substeps` chords of the arc (5 ms by default, chord
error < 4e-6) and each chord is tested exactly against the obstacles, the 0.1-ball around p*
and the world's box; the episode ends at the first crossing along the chord.

Outcomes (`multihyrl.types.EpisodeOutcome`, kept apart): reached, collision, out_of_bounds,
and at the horizon settled (within the settle radius w_bev / 2 of p*) or stuck (farther).

Everything is written for an explicit leading batch axis B (episodes = starts x settings), so
one jitted call simulates a whole experiment.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ..config import EVAL, EnvConfig
from ..env import error_vector, integrate, render_image_batch_last_in_scan
from ..layouts import Layout, as_schedule
from ..types import Array, Attack, Controller, EpisodeOutcome, Perceived


@dataclass(frozen=True)
class SimConfig:
    """Sample-and-hold settings (docs/METHOD.md §11). The horizon and the settle radius come
    from `env` (`EnvConfig.horizon` samples, w_bev / 2) unless `horizon` is given."""

    horizon: int | None = None  # samples; None: env.horizon (200 = 10 s at dt = 0.05)
    substeps: int = 10  # chords per hold: 5 ms
    record_trajectory: bool = False
    env: EnvConfig = field(default_factory=lambda: EVAL)
    stop_at_setpoint: bool = True  # False (App. C.1): entering the ball is an arrival, the run goes on

    @property
    def n_samples(self) -> int:
        return self.env.horizon if self.horizon is None else self.horizon

    @property
    def settle_radius(self) -> float:
        """w_bev / 2: an episode that ends the horizon this close to p* is `settled`."""
        return self.env.half_width


class Motion(NamedTuple):
    """The true state of B episodes while they are simulated (one hold's carry)."""

    position: Array  # (B, 2) float32
    heading: Array  # (B,) float32
    done: Array  # (B,) bool: an event ended the episode
    outcome: Array  # (B,) int32 EpisodeOutcome (RUNNING until an event)
    end_time: Array  # (B,) float32 s: time of the event, the horizon if none
    path_length: Array  # (B,) float32 m
    min_clearance: Array  # (B,) float32 m: smallest distance to an obstacle boundary
    hit_obstacle: Array  # (B,) int32: the obstacle of a collision, -1 if none
    arrival_time: Array  # (B, W) float32 s: first entry into the ball of window w's p* (inf: none)
    window_distance: Array  # (B, W) float32 m: |p - p*_w| after the last hold of window w (inf: not reached)


class SampleCarry(NamedTuple):
    """What one sample passes to the next."""

    motion: Motion
    logic: Any  # the controller's logic state
    last_turn_sign: Array  # (B,) float32: sign of the last non-zero u_r
    turn_sign_changes: Array  # (B,) int32


class Trace(NamedTuple):
    """Per-sample records of every episode (with `SimConfig.record_trajectory`), K samples."""

    position: Array  # (B, K + 1, 2): the start, then the position after each hold
    heading: Array  # (B, K + 1)
    action: Array  # (B, K, 2)
    perceived: Array  # (B, K, 2): the perceived position
    logic: Any  # the logic state after each sample, each leaf (B, K, ...)
    perturbation: Array  # (B, K, 3): the attack's (dp_x, dp_y, dtheta) at each sample


class Episodes(NamedTuple):
    """What `simulate` returns: one entry per episode (B), plus the controller's statistics."""

    outcome: Array  # (B,) int32 EpisodeOutcome
    time: Array  # (B,) float32 s: end time (the horizon if no event)
    final_position: Array  # (B, 2)
    final_heading: Array  # (B,)
    final_distance: Array  # (B,): |p - p*| at the end
    path_length: Array  # (B,)
    min_clearance: Array  # (B,)
    u_r_sign_changes: Array  # (B,) int32: sign flips of the turn rate
    start: Array  # (B, 3): (x, y, theta)
    hit_obstacle: Array  # (B,) int32: the obstacle of a collision (0-based), -1 if none
    arrival_time: Array  # (B, W) float32 s: first entry into the ball of each set-point window's p* (inf: none)
    window_distance: Array  # (B, W) float32 m: distance to each window's p* at the window's last sample
    stats: dict[str, Array]  # `Controller.summary` of the final logic, each (B,)
    trace: Trace | None  # None unless recorded


def perceive(layout: Layout, setpoint, position, heading, t, env: EnvConfig) -> Perceived:
    """The observation of Sec. 3.1 at perceived poses, batch-last."""
    return Perceived(error_vector(setpoint, position, heading),
                     render_image_batch_last_in_scan(layout, position, heading, t, env))


def first_entry(a, d, centre, radius):
    """Smallest s in [0, 1] with |a + s d - centre| <= radius (inf if none), and the chord's
    closest distance to centre. Batched over leading axes; a, d, centre (..., 2)."""
    rel = a - centre
    dd = jnp.maximum(jnp.sum(d * d, axis=-1), 1e-20)
    b = jnp.sum(rel * d, axis=-1)
    c = jnp.sum(rel * rel, axis=-1) - radius**2
    disc = b * b - dd * c
    s_hit = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / dd
    inside0 = c <= 0
    hit = inside0 | ((disc >= 0) & (s_hit >= 0) & (s_hit <= 1))
    s = jnp.where(inside0, 0.0, jnp.where(hit, s_hit, jnp.inf))
    s_close = jnp.clip(-b / dd, 0.0, 1.0)
    closest = jnp.linalg.norm(rel + s_close[..., None] * d, axis=-1)
    return s, closest


def box_exit(a, d, bound):
    """Smallest s in [0, 1] at which a + s d leaves [-bound, bound]^2 (inf if it does not)."""
    b = a + d
    out_end = jnp.abs(b) > bound
    # linear crossing per coordinate: |a_i + s d_i| = bound with sign of the end point
    target = jnp.sign(b) * bound
    s = jnp.where(out_end, (target - a) / jnp.where(d == 0, 1.0, d), jnp.inf)
    return jnp.min(jnp.clip(s, 0.0, 1.0) + jnp.where(out_end, 0.0, jnp.inf), axis=-1)


@dataclass(frozen=True)
class SampleAndHold:
    """The loop of App. B.4 for B episodes, one sample at a time, given each sample's perturbation.

    `simulate` drives it with an `Attack`; a learned adversary's training rollout
    (`multihyrl.adversary`) drives it with its policy's outputs. Built inside a traced function
    (its fields may be tracers); `layout` must be the same for the whole batch.
    """

    controller: Controller
    layout: Layout
    schedule: Any  # layouts.SetpointSchedule
    cfg: SimConfig

    @property
    def n_windows(self) -> int:
        return self.schedule.n_windows(self.cfg.n_samples * self.cfg.env.dt)

    def start(self, starts, keys) -> tuple[SampleCarry, Array]:
        """The carry at t = 0 (the controller's logic from its share of `keys`) and the (B, 2)
        per-episode keys left for the attacker."""
        k_ctrl, k_attack = jax.vmap(lambda k: jax.random.split(k, 2))(keys).transpose(1, 0, 2)
        position, heading = starts[:, :2], starts[:, 2]
        logic = self.controller.init(k_ctrl, position, heading, self.layout, self.schedule.at(0.0))
        return self.carry_at(position, heading, logic, 0.0), k_attack

    def carry_at(self, position, heading, logic, t) -> SampleCarry:
        """A fresh carry for B episodes in the given true state and logic at time t: nothing has
        happened yet (no event, no path, no arrival). `start` at t = 0; a receding-horizon attack
        (`sim.attacks.RecedingHorizonAttack`) from the state of the episode it attacks."""
        n = position.shape[0]
        radii = jnp.asarray(self.layout.radii, jnp.float32)
        clear = jnp.min(jnp.linalg.norm(position[:, None] - self.layout.centres_at(t), axis=-1) - radii, axis=-1)
        nw = self.n_windows
        motion = Motion(position=position, heading=heading, done=jnp.zeros(n, bool),
                        outcome=jnp.zeros(n, jnp.int32),
                        end_time=jnp.full(n, self.cfg.n_samples * self.cfg.env.dt, jnp.float32),
                        path_length=jnp.zeros(n, jnp.float32), min_clearance=clear,
                        hit_obstacle=jnp.full(n, -1, jnp.int32), arrival_time=jnp.full((n, nw), jnp.inf, jnp.float32),
                        window_distance=jnp.full((n, nw), jnp.inf, jnp.float32))
        return SampleCarry(motion, logic, jnp.zeros(n, jnp.float32), jnp.zeros(n, jnp.int32))

    def _hold(self, m: Motion, j, action, t0, target, window):
        """One chord of the held arc; ends the episode at the first event on it."""
        cfg, env, layout = self.cfg, self.cfg.env, self.layout
        h = env.dt / cfg.substeps
        radii = jnp.asarray(layout.radii, jnp.float32)
        nxt, nhead = integrate(m.position, m.heading, action, h)
        d = nxt - m.position
        centres = layout.centres_at(t0 + (j + 0.5) * h)  # (N, 2), at the chord's mid-time
        s_obs, close_obs = first_entry(m.position[:, None, :], d[:, None, :], centres, radii)
        s_col = jnp.min(s_obs, axis=-1)
        s_goal, _ = first_entry(m.position, d, target, env.setpoint_radius)
        s_out = box_exit(m.position, d, env.world_bound)
        goal_first = s_goal <= jnp.minimum(s_col, s_out)
        s_event = jnp.minimum(s_col, s_out)
        if cfg.stop_at_setpoint:
            s_event = jnp.minimum(s_event, s_goal)
        event = jnp.isfinite(s_event) & ~m.done
        code = jnp.where(s_col <= s_out, EpisodeOutcome.COLLISION, EpisodeOutcome.OUT_OF_BOUNDS)
        if cfg.stop_at_setpoint:
            code = jnp.where(goal_first, EpisodeOutcome.REACHED, code)
        frac = jnp.where(event, s_event, 1.0)
        live = ~m.done
        end = m.position + frac[:, None] * d
        seg_clear = jnp.min(close_obs - radii, axis=-1)
        arrive = live & jnp.isfinite(s_goal) & goal_first
        this_window = jnp.arange(self.n_windows) == window
        first_arrival = arrive[:, None] & this_window & ~jnp.isfinite(m.arrival_time)
        return Motion(position=jnp.where(live[:, None], end, m.position),
                      heading=jnp.where(live & ~event, nhead, m.heading),
                      done=m.done | event,
                      outcome=jnp.where(event, code, m.outcome),
                      end_time=jnp.where(event, t0 + (j + frac) * h, m.end_time),
                      path_length=m.path_length + jnp.where(live, frac * jnp.linalg.norm(d, axis=-1), 0.0),
                      min_clearance=jnp.where(live, jnp.minimum(m.min_clearance, seg_clear), m.min_clearance),
                      hit_obstacle=jnp.where(event & (code == EpisodeOutcome.COLLISION),
                                             jnp.argmin(s_obs, axis=-1).astype(jnp.int32), m.hit_obstacle),
                      arrival_time=jnp.where(first_arrival, (t0 + (j + s_goal) * h)[:, None], m.arrival_time),
                      window_distance=m.window_distance), None

    def advance(self, c: SampleCarry, k, dp, dth):
        """Sample k: the controller sees the pose perturbed by (dp (B, 2), dth (B,)), its input is
        held over [t_k, t_k + dt]. Returns the next carry and the sample's record
        (position, heading, action, perceived position, logic, perturbation) after the hold."""
        cfg, env = self.cfg, self.cfg.env
        m = c.motion
        t = k * env.dt
        target, window = self.schedule.at(t), self.schedule.window(t)
        p_seen, th_seen = m.position + dp, m.heading + dth
        obs = perceive(self.layout, target, p_seen, th_seen, t, env)
        action, new_logic = self.controller.act(c.logic, obs, p_seen, th_seen, t, self.layout, target)
        action = jnp.clip(action, -1.0, 1.0)
        done = m.done
        logic = jax.tree_util.tree_map(lambda a, b: jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), b, a),
                                       new_logic, c.logic)
        sign = jnp.sign(action[:, 1])
        flip = (sign != 0) & (c.last_turn_sign != 0) & (sign != c.last_turn_sign) & ~done
        last_sign = jnp.where((sign != 0) & ~done, sign, c.last_turn_sign)
        m, _ = jax.lax.scan(lambda mm, j: self._hold(mm, j, action, t, target, window), m, jnp.arange(cfg.substeps))
        in_window = (jnp.arange(self.n_windows) == window)[None, :] & ~done[:, None]
        distance = jnp.linalg.norm(m.position - target, axis=-1)[:, None]
        m = m._replace(window_distance=jnp.where(in_window, distance, m.window_distance))
        record = (m.position, m.heading, action, p_seen, logic, jnp.concatenate([dp, dth[:, None]], axis=-1))
        return SampleCarry(m, logic, last_sign, c.turn_sign_changes + flip), record

    def outcome(self, m: Motion):
        """(B,) EpisodeOutcome at the horizon: the event's, else settled / stuck by the distance
        to p* of the last sample; and that distance."""
        last_target = self.schedule.at(jnp.minimum(m.end_time, (self.cfg.n_samples - 1) * self.cfg.env.dt))
        final_distance = jnp.linalg.norm(m.position - last_target, axis=-1)
        outcome = jnp.where(m.done, m.outcome, jnp.where(final_distance <= self.cfg.settle_radius,
                                                         EpisodeOutcome.SETTLED, EpisodeOutcome.STUCK))
        return outcome, final_distance

    def finish(self, final: SampleCarry, starts, records) -> Episodes:
        """The `Episodes` of a finished batch; `records` stacked over samples (or () unrecorded)."""
        m = final.motion
        outcome, final_distance = self.outcome(m)
        trace = None
        if self.cfg.record_trajectory:
            positions, headings, actions, perceived, logics, perturbations = records
            batch_first = lambda x: jnp.moveaxis(x, 0, 1)  # noqa: E731
            trace = Trace(position=jnp.concatenate([starts[:, None, :2], batch_first(positions)], axis=1),
                          heading=jnp.concatenate([starts[:, None, 2], batch_first(headings)], axis=1),
                          action=batch_first(actions), perceived=batch_first(perceived),
                          logic=jax.tree_util.tree_map(batch_first, logics), perturbation=batch_first(perturbations))
        return Episodes(outcome=outcome, time=m.end_time, final_position=m.position, final_heading=m.heading,
                        final_distance=final_distance, path_length=m.path_length, min_clearance=m.min_clearance,
                        u_r_sign_changes=final.turn_sign_changes, start=starts, hit_obstacle=m.hit_obstacle,
                        arrival_time=m.arrival_time, window_distance=m.window_distance,
                        stats=self.controller.summary(final.logic), trace=trace)


def simulate(controller: Controller, layout: Layout, setpoint, starts, attack: Attack, keys,
             cfg: SimConfig = SimConfig()) -> Episodes:
    """Simulate B episodes: starts (B, 3) = (x, y, theta), a batched attack (leading axis B),
    keys (B, 2) per episode. `setpoint` is p* (2,) or a `layouts.SetpointSchedule` p*(t): each
    sample's observation, controller and events use p* at that sample (App. C.1)."""
    starts = jnp.asarray(starts, jnp.float32)
    loop = SampleAndHold(controller, layout, as_schedule(setpoint), cfg)
    carry, k_attack = loop.start(starts, keys)

    def sample(c: SampleCarry, k):
        m = c.motion
        dp, dth = jax.vmap(lambda a, key, p, th, lg: a.perturbation(k, jax.random.fold_in(key, k), p, th,
                                                                    controller, lg))(
            attack, k_attack, m.position, m.heading, c.logic)
        c, record = loop.advance(c, k, dp, dth)
        return c, record if cfg.record_trajectory else ()

    final, records = jax.lax.scan(sample, carry, jnp.arange(cfg.n_samples))
    return loop.finish(final, starts, records)
