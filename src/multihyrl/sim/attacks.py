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
from ..types import Attack, Perceived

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


def _victim_actions(controller, logic, layout, setpoint, position, heading, t, env: EnvConfig):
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
        return _victim_actions(controller, logic, self.layout, target, position + cand[:, :2], heading + cand[:, 2], t,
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


for _cls in (ActionAttack, LookaheadAttack, SwitchAttack):
    jax.tree_util.register_dataclass(_cls, data_fields=["eps_p", "eps_xi", "layout", "setpoint"],
                                     meta_fields=["random_candidates", "env", "alternate"]
                                     + (["horizon"] if _cls is LookaheadAttack else []))

SEARCH_ATTACKS = {"action": ActionAttack, "lookahead": LookaheadAttack, "switch": SwitchAttack}


def search_attack(kind: str, eps_p: float, eps_xi: float, layout: Layout, setpoint: SetpointSchedule) -> SearchAttack:
    """A search attack of one kind and budget against one layout and p*(t)."""
    return SEARCH_ATTACKS[kind](eps_p=eps_p, eps_xi=eps_xi, layout=layout, setpoint=setpoint)


ATTACK_KINDS = ("square", "uniform", "bias", "action", "lookahead", "switch", "learned")


def parse_attack(spec: str, layout: Layout, setpoint: SetpointSchedule | None = None) -> list[Attack]:
    """`KIND[:EPS_P,EPS_XI]` (default budget 0.2,0) as the attack settings it stands for: one for
    most kinds, one `ConstantBias` per corner / edge / face midpoint of the box for `bias`;
    `learned:NAME_OR_DIR` is a trained adversary (`multihyrl.adversary`) at its own budget."""
    from ..errors import MultiHyRLError
    from ..parsing import numbers
    from .noise import ConstantBias, SquareWave, UniformNoise

    kind, _, budget = spec.partition(":")
    if kind not in ATTACK_KINDS:
        raise MultiHyRLError(f"--attack {spec}: expected KIND[:EPS_P,EPS_XI] with KIND one of "
                             f"{', '.join(ATTACK_KINDS)}")
    if kind == "learned":
        from ..adversary import learned_attack

        if not budget:
            raise MultiHyRLError(f"--attack {spec}: expected learned:NAME_OR_DIR (e.g. learned:adversary-normal)")
        return [learned_attack(budget, layout, layout.schedule() if setpoint is None else setpoint)]
    eps_p, eps_xi = numbers(budget, 2, f"--attack {kind}", minimum=0.0) if budget else (0.2, 0.0)
    if kind == "square":
        return [SquareWave(eps_p, eps_xi)]
    if kind == "uniform":
        return [UniformNoise(eps_p, eps_xi)]
    if kind == "bias":
        return [ConstantBias(*o) for o in box_offsets(eps_p, eps_xi) or [(0.0, 0.0, 0.0)]]
    return [search_attack(kind, eps_p, eps_xi, layout, layout.schedule() if setpoint is None else setpoint)]
