"""Adaptive attacks on the observation (the threat model of App. B.4, beyond eq. 15's fixed signal).

At every sample the attacker adds m = (dp, dtheta) to the measured pose with |dp_x|, |dp_y| <= eps_p
and |dtheta| <= eps_xi; the image, the vector and the supervisor's (q, lambda) logic all see the
perturbed pose. The search attacks know the true state and the controller (white box): per
sample they try K candidate perturbations of the box (K = 8 in the square wave's orthant for
`action` / `lookahead`, 13 over the whole box for `switch`), each through the victim (its logic jump
included) in one batched call, and apply the best one. The binary image has no gradient, so
candidate search replaces the gradient step of the MAD attack (SA-PPO). Sample 0 is noiseless,
as for the square wave.

- `ActionAttack` (MAD): the candidate that moves the action farthest from the unperturbed one.
- `LookaheadAttack`: the candidate whose action, held for `horizon` samples (default 20, 1 s)
  under the true dynamics, leaves the vehicle farthest from p* and closest to an obstacle (score
  |p+ - p*| - 2 min(d+, 1), d+ the clearance after the hold): the first term stalls progress (the
  square wave's effect, stuck episodes), the second drives into obstacles. A one-sample hold
  barely separates the candidates (their positions differ by at most 0.05 |delta u|); 1 s does.
- `SwitchAttack` (white box against MultiHyRL): a perceived position in M^ext_{1-q,lambda} outside
  M^ext_{q,lambda} (a forced q jump) when the box holds one, else one outside the focus set
  D^fcs_lambda (a lambda jump), else the one closest to the boundary of M^ext_{q,lambda}.
- `RecedingHorizonAttack` (`mpc`): closed loop. Per sample, N candidate sequences over the next
  `horizon` samples are rolled out with the victim in the loop (policy, logic, hold, dynamics and
  events exactly as the harness), refined by the cross-entropy method; the first element of the
  best is applied. The costliest: about N x horizon victim evaluations per sample.
- `box_offsets`: the corners, edge and face midpoints of the box, the constant offsets that the
  `bias` attack of `experiment robustness` tries one by one (its worst per start counts).

Each attack carries the layout and p*(t) it attacks (they are not arguments of `perturbation`).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..config import EVAL, EnvConfig
from ..env import boundary_distance, error_vector, integrate, render_image_batch_last_in_scan
from ..layouts import Layout, SetpointSchedule
from ..types import Attack, EpisodeOutcome, Perceived
from .noise import square_wave_sign
from .simulate import SampleAndHold, SimConfig

UNIT_BOX = np.array([s for s in itertools.product((-1.0, 0.0, 1.0), repeat=3) if any(s)], np.float32)
"""The 26 corners, edge and face midpoints of the unit box [-1, 1]^3 (dx, dy, dtheta)."""

FIXED_CANDIDATES = np.array([(1, 1, 1), (1, -1, 1), (-1, 1, 1), (-1, -1, 1), (1, 0, 1), (-1, 0, 1), (0, 1, 1),
                             (0, -1, 1)], np.float32)
"""The 8 fixed candidates of the whole-box search (`switch`): the position corners and edge
midpoints (dtheta at +1; the sets see the position only), before scaling by (eps_p, eps_p, eps_xi)."""

SQUARE_CANDIDATES = np.array([(1, -1, 1), (1, 0, 1), (0, -1, 1)], np.float32)
"""The fixed candidates of the alternating search (`action`, `lookahead`) at m = +1, scaled by m:
eq. 15's corner and the two edge midpoints beside it (every other corner folds onto one of these)."""


def box_offsets(eps_p: float, eps_xi: float) -> list[tuple[float, float, float]]:
    """The distinct constant offsets at the box's corners, edge and face midpoints (26 if both
    budgets are positive, 8 for position only, 2 for heading only)."""
    scaled = {tuple(float(v) + 0.0 for v in s * np.array([eps_p, eps_p, eps_xi])) for s in UNIT_BOX}  # no -0
    return sorted(o for o in scaled if any(o))


def victim_actions(controller, logic, layout, setpoint, position, heading, t, env: EnvConfig):
    """The victim's actions for K perceived poses of one episode, its logic jump included: (K, 2)."""
    k = position.shape[0]
    logic_k = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (k,) + jnp.shape(x)), logic)
    obs = Perceived(error_vector(setpoint, position, heading),
                    render_image_batch_last_in_scan(layout, position, heading, t, env))
    action, new_logic = controller.act(logic_k, obs, position, heading, t, layout, setpoint)
    return jnp.clip(action, -1.0, 1.0), new_logic


@dataclass(frozen=True)
class SearchAttack(Attack):
    """Shared machinery: candidates in the box, scored by `score`; the best is applied."""

    eps_p: float = 0.0
    eps_xi: float = 0.0
    layout: Any = None  # the Layout attacked
    setpoint: Any = None  # its SetpointSchedule
    random_candidates: int = 4
    env: EnvConfig = field(default_factory=lambda: EVAL)

    alternate: bool = True

    def candidates(self, key, k=0):
        """(1 + F + R, 3): the zero perturbation first, then the F fixed and R random ones, scaled.
        With `alternate`, every candidate lies in the orthant of the square wave's sign at sample k
        (dx m >= 0, dy m <= 0, dtheta m >= 0, m = m_sgn(k) of eq. 15; F = 3, `SQUARE_CANDIDATES`):
        the search refines eq. 15's alternating corner instead of giving up its alternation, which is
        what hurts. Without it, F = 8 (`FIXED_CANDIDATES`) over the whole box."""
        scale = jnp.stack([self.eps_p, self.eps_p, self.eps_xi]).astype(jnp.float32)
        rand = jax.random.uniform(key, (self.random_candidates, 3), minval=-1.0, maxval=1.0)
        fixed = SQUARE_CANDIDATES if self.alternate else FIXED_CANDIDATES
        unit = jnp.concatenate([jnp.zeros((1, 3)), jnp.asarray(fixed), rand])
        if self.alternate:
            m = jnp.where(jnp.asarray(k) % 2 == 1, -1.0, 1.0)
            unit = jnp.abs(unit) * jnp.stack([m, -m, m])
        return unit * scale

    def score(self, k, cand, position, heading, controller, logic, target, t):  # pragma: no cover - abstract
        raise NotImplementedError

    def perturbation(self, k, key, position, heading, controller, logic):
        t = k * self.env.dt
        target = self.setpoint.at(t)
        cand = self.candidates(key, k)
        score = self.score(k, cand, position, heading, controller, logic, target, t)
        best = cand[jnp.argmax(score)] * (jnp.asarray(k) > 0)
        return best[:2].astype(jnp.float32), best[2].astype(jnp.float32)

    def victim(self, cand, position, heading, controller, logic, target, t):
        return victim_actions(controller, logic, self.layout, target, position + cand[:, :2], heading + cand[:, 2], t,
                               self.env)

    @property
    def label(self) -> str:
        return f"{self.kind}({float(self.eps_p):g},{float(self.eps_xi):g})"


@dataclass(frozen=True)
class ActionAttack(SearchAttack):
    kind = "action"

    def score(self, k, cand, position, heading, controller, logic, target, t):
        actions, _ = self.victim(cand, position, heading, controller, logic, target, t)
        return jnp.linalg.norm(actions - actions[0], axis=-1)


@dataclass(frozen=True)
class LookaheadAttack(SearchAttack):
    kind = "lookahead"
    horizon: int = 20  # samples the candidate's action is held for (1 s; chosen on `validation`, NOTES)

    def score(self, k, cand, position, heading, controller, logic, target, t):
        actions, _ = self.victim(cand, position, heading, controller, logic, target, t)
        k_cand = cand.shape[0]
        hold = self.horizon * self.env.dt
        nxt, _ = integrate(jnp.broadcast_to(position, (k_cand, 2)), jnp.broadcast_to(heading, (k_cand,)), actions,
                           hold)
        clearance = boundary_distance(self.layout, nxt, t + hold)
        size = jnp.linalg.norm(cand / jnp.maximum(jnp.stack([self.eps_p, self.eps_p, self.eps_xi]), 1e-9), axis=-1)
        return jnp.linalg.norm(nxt - target, axis=-1) - 2.0 * jnp.minimum(clearance, 1.0) + 0.05 * size


@dataclass(frozen=True)
class SwitchAttack(SearchAttack):
    kind = "switch"
    alternate: bool = False  # the whole box: the sets, not the alternation, are the target

    def score(self, k, cand, position, heading, controller, logic, target, t):
        from ..hybrid.sets import transform
        from ..hybrid.supervisor import HybridController

        if not isinstance(controller, HybridController):  # nothing to switch: the zero perturbation
            return -jnp.arange(cand.shape[0], dtype=jnp.float32)
        sets = controller.sets
        seen = position + cand[:, :2]
        members = sets.members(self.layout, target, seen, t)  # (K, 2, N)
        q, lam = logic.q, logic.lam
        in_q = members[:, q, lam]
        forced_q = members[:, 1 - q, lam] & ~in_q
        out_focus = ~(members[:, 0, lam] | members[:, 1, lam])
        centre = self.layout.centres_at(t)[lam]
        canon = transform(centre, target, seen, sets.partition.obstacle, sets.partition.setpoint)
        depth = jnp.where(in_q, sets.distance_to_boundary(q, canon), 0.0)
        return 4.0 * forced_q + 2.0 * out_focus - depth


MPC_FIXED = FIXED_CANDIDATES
"""The 8 fixed directions of `mpc` (the position corners and edge midpoints, dtheta at +1), each
tried constant and alternating (eq. 15's m_sgn); other headings come from the random candidates
and the refinement."""


@dataclass(frozen=True)
class RecedingHorizonAttack(SearchAttack):
    """`mpc`: at each sample, N candidate perturbation sequences over the next `horizon` samples are
    rolled out with the victim in the loop (`simulate.SampleAndHold` from the episode's true state
    and logic: the victim's policy, supervisor logic, hold, dynamics and event detection, as the
    harness runs them), scored by the failure objective at the end of the horizon

        10 * (collision or out of bounds) - 10 * reached + |p - p*| - 2 min(min clearance, 1),

    and the first element of the best is applied (model-predictive control of the attacker).
    A candidate is a direction u of the unit box held for the horizon, constant or alternating with
    m_sgn (the square wave's weapon), scaled by (eps_p, eps_p, eps_xi): the 8 of `MPC_FIXED` both
    ways, `random_candidates` uniform ones, then `refine` rounds of the cross-entropy method (a
    Gaussian fitted to the best quarter, `random_candidates` drawn from it) over the whole box."""

    kind = "mpc"
    alternate: bool = False  # candidates span the whole box
    horizon: int = 40  # samples rolled out per candidate (2 s: stalling shows over seconds, not samples)
    random_candidates: int = 8
    refine: int = 1  # cross-entropy rounds after the first batch
    substeps: int = 10  # event-detection chords per hold in the rollouts (as `SimConfig`)

    def _first_batch(self, key):
        rand = jax.random.uniform(key, (self.random_candidates, 3), minval=-1.0, maxval=1.0)
        fixed = jnp.asarray(MPC_FIXED)
        u = jnp.concatenate([fixed, fixed, rand])
        alternate = jnp.concatenate([jnp.ones(len(MPC_FIXED), bool), jnp.zeros(len(MPC_FIXED), bool),
                                     jax.random.bernoulli(jax.random.fold_in(key, 1), 0.5, (self.random_candidates,))])
        return u, alternate

    def sequences(self, k, u, alternate):
        """(N, H, 3) perturbations of samples k, ..., k + H - 1 for N candidates; sample 0 is clean."""
        j = jnp.asarray(k) + jnp.arange(self.horizon)
        sign = jnp.where(alternate[:, None], square_wave_sign(j)[None, :], (j > 0).astype(jnp.float32)[None, :])
        scale = jnp.stack([self.eps_p, self.eps_p, self.eps_xi]).astype(jnp.float32)
        return u[:, None, :] * sign[..., None] * scale

    def rollout_scores(self, k, u, alternate, position, heading, controller, logic):
        """The failure objective of each candidate's closed-loop rollout (N,)."""
        n = u.shape[0]
        loop = SampleAndHold(controller, self.layout, self.setpoint, SimConfig(substeps=self.substeps, env=self.env))
        logic_n = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), logic)
        carry = loop.carry_at(jnp.broadcast_to(position, (n, 2)), jnp.broadcast_to(heading, (n,)), logic_n,
                              k * self.env.dt)
        seq = jnp.moveaxis(self.sequences(k, u, alternate), 1, 0)  # (H, N, 3)

        def step(c, inputs):
            i, m = inputs
            c, _ = loop.advance(c, k + i, m[:, :2], m[:, 2])
            return c, None

        final, _ = jax.lax.scan(step, carry, (jnp.arange(self.horizon), seq))
        motion = final.motion
        target = self.setpoint.at((k + self.horizon) * self.env.dt)
        failed = motion.done & ((motion.outcome == EpisodeOutcome.COLLISION)
                                | (motion.outcome == EpisodeOutcome.OUT_OF_BOUNDS))
        reached = motion.done & (motion.outcome == EpisodeOutcome.REACHED)
        return (10.0 * failed - 10.0 * reached + jnp.linalg.norm(motion.position - target, axis=-1)
                - 2.0 * jnp.minimum(motion.min_clearance, 1.0))

    def perturbation(self, k, key, position, heading, controller, logic):
        k_first, k_refine = jax.random.split(key)
        u, alternate = self._first_batch(k_first)
        score = self.rollout_scores(k, u, alternate, position, heading, controller, logic)
        n_elite = max(2, u.shape[0] // 4)
        for r in range(self.refine):
            order = jnp.argsort(-score)[:n_elite]
            elite_u, elite_a = u[order], alternate[order]
            mean, std = elite_u.mean(axis=0), jnp.maximum(elite_u.std(axis=0), 0.1)
            k_u, k_a = jax.random.split(jax.random.fold_in(k_refine, r))
            new_u = jnp.clip(mean + std * jax.random.normal(k_u, (self.random_candidates, 3)), -1.0, 1.0)
            new_a = jax.random.uniform(k_a, (self.random_candidates,)) < jnp.clip(elite_a.mean(), 0.1, 0.9)
            new_score = self.rollout_scores(k, new_u, new_a, position, heading, controller, logic)
            u, alternate = jnp.concatenate([u, new_u]), jnp.concatenate([alternate, new_a])
            score = jnp.concatenate([score, new_score])
        best = jnp.argmax(score)
        first = self.sequences(k, u[best][None], alternate[best][None])[0, 0]
        return first[:2].astype(jnp.float32), first[2].astype(jnp.float32)


for _cls in (ActionAttack, LookaheadAttack, SwitchAttack, RecedingHorizonAttack):
    jax.tree_util.register_dataclass(_cls, data_fields=["eps_p", "eps_xi", "layout", "setpoint"],
                                     meta_fields=["random_candidates", "env", "alternate"]
                                     + (["horizon"] if _cls in (LookaheadAttack, RecedingHorizonAttack) else [])
                                     + (["refine", "substeps"] if _cls is RecedingHorizonAttack else []))

SEARCH_ATTACKS = {"action": ActionAttack, "lookahead": LookaheadAttack, "switch": SwitchAttack,
                  "mpc": RecedingHorizonAttack}


def search_attack(kind: str, eps_p: float, eps_xi: float, layout: Layout, setpoint: SetpointSchedule) -> SearchAttack:
    """A search attack of one kind and budget against one layout and p*(t)."""
    return SEARCH_ATTACKS[kind](eps_p=eps_p, eps_xi=eps_xi, layout=layout, setpoint=setpoint)


ATTACK_KINDS = ("square", "uniform", "bias", "action", "lookahead", "switch", "mpc", "learned", "replay")
