"""The hybrid supervisor of Sec. 4.5 (eqs. 7-14) as a sample-and-hold controller (App. B.4, eqs. 36-40).

Logic state (q, lambda): q in {0, 1} picks the policy pi_q, lambda the focused obstacle.
At every sample the jump map G is applied to the *perceived* position p':

- focus (eqs. 12-13): if p' is in D^fcs_lambda = M^ext_{0,lambda} ∪ M^ext_{1,lambda}, lambda
  stays; otherwise Gamma picks lambda uniformly among the obstacles l with p' in D^fcs_l;
- hysteresis (eqs. 10-11): if p' is in M^ext_{q,lambda'}, q stays; otherwise q jumps to the
  other value h, p' being in D^hyst = M^ext_{h,lambda'} \\ M^ext_{q,lambda'}.

One application of G lands in the flow set C (eq. 9) whenever the sets cover the world
(then some D^fcs_l holds p', and M^ext_{0,l} ∪ M^ext_{1,l} = D^fcs_l), so there is at
most one jump of each variable per sample: no Zeno behaviour. The initial (q, lambda) are
uniformly random and passed once through G. The input is then pi_q(z + m), held for dt.

Beyond the paper (docs/METHOD.md §10.1), `turn_band` adds a second hysteresis, on the heading
error: near e_theta = +-pi the wrapped error is discontinuous, so heading noise flips its sign
from one sample to the next and with it the turn; inside the band |e_theta| > pi - turn_band the
supervisor keeps the side it last saw, until a reading on the other side has stayed `TURN_SETTLE`
samples (`held_heading_error`). `turn_band = 0` is the paper's supervisor exactly. `e_p_cap` (§10.2)
saturates the distance e_p that pi_q sees at the largest one it was trained on (`capped_distance`);
0, off, is the paper's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..learning.policy import Policy
from .sets import Sets, transform
from .voronoi import boundary_gaps


class HybridLogic(NamedTuple):
    """The supervisor's logic state for B episodes (Sec. 4.5)."""

    q: jax.Array  # (B,) int32 in {0, 1}: the active policy pi_q
    lam: jax.Array  # (B,) int32 in [0, N): lambda, the focused obstacle
    key: jax.Array  # (B, 2) uint32: PRNG key of Gamma's next choice
    q_switches: jax.Array  # (B,) int32: jumps of q so far
    lambda_switches: jax.Array  # (B,) int32: jumps of lambda so far
    side: jax.Array  # (B,) int32 in {-1, 0, 1}: the held sign of e_theta (0: none yet; `held_heading_error`)
    turn_holds: jax.Array  # (B,) int32: samples at which the held side overrode the measured sign
    against: jax.Array  # (B,) int32: consecutive samples measured on the other side of the held one
    relative: jax.Array  # (B, 2) float32: the perceived p - p* at the last sample (`new_setpoint`)


JUMP_MAPS = ("eq11", "eq37")
"""`eq11`: G of Sec. 4.5, q+ tested against the new focus lambda'(x). `eq37`: App. B.4's
sample-and-hold G_Hy, every component computed from the state before the jump, so q+ is
tested against the current lambda (a q that does not fit the new lambda is fixed one sample later)."""


def jump_map(members, q, lam, key, variant: str = "eq11", nearest=None):
    """G of eq. 11 (or eq. 37) for one episode. members (2, N) bool: p' in M^ext_{q,l}.

    Returns (q+, lambda+). If p' lies in no focus set (the sets do not cover it) the logic
    keeps its values. Gamma is uniform among the admissible obstacles, or, given `nearest` >= 0
    (the band rule of `voronoi`), that obstacle (`nearest` = -1: uniform, as without it).
    """
    if variant not in JUMP_MAPS:
        raise ValueError(f"jump map '{variant}': expected one of {JUMP_MAPS}")
    focus = members[0] | members[1]  # D^fcs_l, (N,)
    keep_focus = focus[lam]
    n = focus.shape[0]
    # Gamma: uniform among the admissible obstacles (random priorities, the largest admissible wins)
    priority = jnp.where(focus, jax.random.uniform(key, (n,)), -1.0)
    uniform = jnp.argmax(priority)
    pick = uniform if nearest is None else jnp.where(nearest >= 0, nearest, uniform)  # -1: no nearest rule
    gamma = jnp.where(jnp.any(focus), pick, lam)
    lam_new = jnp.where(keep_focus, lam, gamma).astype(jnp.int32)
    lam_q = lam_new if variant == "eq11" else lam  # the obstacle whose D^hyst decides q
    in_q = members[q, lam_q]
    in_other = members[1 - q, lam_q]
    q_new = jnp.where(in_q | ~in_other, q, 1 - q).astype(jnp.int32)
    return q_new, lam_new


TURN_BAND = 0.5
"""The default `turn_band` of the MultiHyRL agents (radians; 0: the paper's supervisor), chosen on
random layouts and scored on others: docs/METHOD.md §10.1 gives the rule and its measured effect."""


TURN_GATE = 1.0
"""Metres: `held_heading_error` acts only farther than this from p* (w_bev / 2, the settle radius)."""


TURN_SETTLE = 3
"""Samples: a held side gives way after this many consecutive measurements of the other sign
(0.15 s): a crossing of the wrap that stays is the vehicle's own; chatter flips back sooner."""


SETPOINT_JUMP = 1.0
"""Metres: a change of the perceived p - p* larger than this from one sample to the next is a new
set point (App. C.1's switch, a grab in capture the flag), not motion: the vehicle covers at most
0.05 m per sample, and eq. 15's eps_p = 0.2 moves the reading by at most 2 sqrt(2) 0.2 = 0.57 m."""


def new_setpoint(relative, last_relative, jump: float = SETPOINT_JUMP):
    """(B,) bool: the set point moved since the last sample (docs/METHOD.md §10.1). relative and
    last_relative (B, 2) are the perceived p - p* now and at the last sample."""
    return jnp.linalg.norm(relative - last_relative, axis=-1) > jump


def held_heading_error(vector, side, against, band: float, gate: float = TURN_GATE, settle: int = TURN_SETTLE):
    """The heading error with hysteresis on its sign (docs/METHOD.md §10.1). vector (..., 2) is
    [e_p, e_theta] with e_theta wrapped to [-pi, pi); side (...) the held sign (0: none yet);
    against (...) how many samples running it has been measured on the other side.

    The band is |e_theta| > pi - band at e_p > gate; outside it the side follows the measured
    sign (near p* a position perturbation moves the measured bearing arbitrarily, so a side held
    there would be the noise's choice). Inside the band the side is kept, and a measured e_theta
    of the other sign (the same direction seen across the wrap) is replaced by side * pi, the
    nearest value on the held side, until it has been measured on the other side `settle`
    samples running: then the vehicle itself has crossed the wrap, and the side follows. With
    band > eps_xi, a heading perturbation of at most eps_xi cannot flip the side while the true
    error is within band - eps_xi of pi, unless it keeps the reading across the wrap `settle`
    samples running. Returns (vector with the held e_theta, the new side, the new count)."""
    e = vector[..., 1]
    sign = jnp.where(e >= 0, 1, -1).astype(jnp.int32)
    in_band = (jnp.abs(e) > jnp.pi - band) & (vector[..., 0] > gate)
    against = jnp.where(in_band & (side != 0) & (sign != side), against + 1, 0)
    settled = against >= settle
    side = jnp.where(in_band & (side != 0) & ~settled, side, sign).astype(jnp.int32)
    held = jnp.where(sign == side, e, side * jnp.pi).astype(vector.dtype)
    return vector.at[..., 1].set(held), side, jnp.where(settled, 0, against).astype(jnp.int32)


E_P_CAP = 0.0
"""The default `e_p_cap` of the MultiHyRL agents (metres; 0: off, the paper's supervisor)."""


def capped_distance(vector, cap: float):
    """[e_p, e_theta] with e_p saturated at `cap` (docs/METHOD.md §10.2; cap 0: unchanged). The pi_q
    are trained from starts at most `EnvConfig.start_setpoint_max` (6 m) from p*; farther, their e_p
    input lies outside anything they saw, and from set points far behind the vehicle they were
    measured to drive on out of the world. Capped, a far p* reads as one at the cap in the same
    direction, so the policy steers as it learned to from there; nearer than the cap nothing changes."""
    if cap <= 0:
        return vector
    return vector.at[..., 0].set(jnp.minimum(vector[..., 0], cap))


def memoryless_mode(sets: Sets, centre_line, layout, setpoint, position, lam, t=0.0):
    """The ablation's q: the side of the partition's centre line y_c (Sec. 4.3) of the perceived
    position in the canonical frame of obstacle lambda: 0 above it (S4's side), 1 below. No
    memory and no overlap: the value depends on the perceived position (and lambda) alone."""
    centres, lam = layout.centres_at(t), jnp.asarray(lam)
    if centres.ndim == 2:
        centre = jnp.take(centres, lam, axis=-2)
    else:  # one layout per position (capture the flag): obstacle lam of each
        centre = jnp.take_along_axis(centres, lam[..., None, None], axis=-2)[..., 0, :]
    canon = transform(centre, setpoint, position, sets.partition.obstacle, sets.partition.setpoint)
    return (canon[..., 1] < jnp.polyval(centre_line, canon[..., 0])).astype(jnp.int32)


def centre_line_of(sets: Sets) -> jax.Array:
    """The centre line y_c(x) = a x^2 + b x + c of the partition that made `sets` (a, b, c)."""
    from .partition import centre_line, smoothed_hull

    _, p_c = smoothed_hull(np.asarray(sets.critical_points), sets.partition)
    return jnp.asarray(centre_line(p_c, sets.partition), jnp.float32)


@dataclass(frozen=True)
class HybridController:
    """MultiHyRL: pi_0 / pi_1 supervised by (q, lambda) with hysteresis (a sim controller).

    `hysteresis=False` is the ablation: the same policies, sets and focus rule, but q taken at
    every sample from `memoryless_mode` (the side of the centre line), so the overlap of
    M^ext_0 and M^ext_1 no longer holds q; `centre_line` must then be `centre_line_of(sets)`.
    `turn_band` (radians; default `TURN_BAND`, 0: the paper's supervisor) holds the sign of e_theta near +-pi
    (`held_heading_error`); `e_p_cap` (metres, 0: off) saturates the e_p the policies see
    (`capped_distance`).
    """

    pi0: Policy
    pi1: Policy
    sets: Sets
    name: str = "hybrid"
    jump: str = "eq11"  # JUMP_MAPS
    hysteresis: bool = True
    centre_line: jax.Array | None = None  # (3,) float32, for hysteresis=False
    turn_band: float = TURN_BAND  # radians: the heading error's hysteresis band (0: off, the paper's)
    e_p_cap: float = E_P_CAP  # metres: the largest e_p the policies see (0: off)

    def __post_init__(self):
        if isinstance(self.hysteresis, bool) and not self.hysteresis and self.centre_line is None:
            raise ValueError("hysteresis=False needs centre_line=centre_line_of(sets)")
        if self.centre_line is None:  # unused with hysteresis; an array keeps one pytree structure
            object.__setattr__(self, "centre_line", jnp.zeros(3, jnp.float32))

    def _jump(self, logic: HybridLogic, position, t, layout, setpoint) -> HybridLogic:
        # `sets.voronoi.band` and `hysteresis` are data (traced), so the focus rules and the ablation
        # share one compilation; each branch is computed and the flag selects
        members = self.sets.members(layout, setpoint, position, t)  # (B, 2, N)
        keys = jax.vmap(lambda k: jax.random.split(k, 2))(logic.key)
        nearest = jnp.where(self.sets.voronoi.nearest_first,
                            jnp.argmin(boundary_gaps(layout.centres_at(t), layout.radii, position), axis=-1), -1)
        q, lam = jax.vmap(lambda m, q, l, k, n: jump_map(m, q, l, k, self.jump, n))(
            members, logic.q, logic.lam, keys[:, 0], nearest)
        memoryless = memoryless_mode(self.sets, self.centre_line, layout, setpoint, position, lam, t)
        q = jnp.where(self.hysteresis, q, memoryless)
        return logic._replace(q=q, lam=lam, key=keys[:, 1], q_switches=logic.q_switches + (q != logic.q),
                              lambda_switches=logic.lambda_switches + (lam != logic.lam))

    def init(self, keys, position, heading, layout, setpoint) -> HybridLogic:
        """Uniformly random (q, lambda), passed once through G (not counted as switches)."""
        n = position.shape[0]
        k_q, k_l, k_next = jax.vmap(lambda k: jax.random.split(k, 3))(keys).transpose(1, 0, 2)
        zeros = jnp.zeros(n, jnp.int32)
        logic = HybridLogic(q=jax.vmap(lambda k: jax.random.randint(k, (), 0, 2))(k_q).astype(jnp.int32),
                            lam=jax.vmap(lambda k: jax.random.randint(k, (), 0, layout.n_obstacles))(k_l).astype(
                                jnp.int32),
                            key=k_next, q_switches=zeros, lambda_switches=zeros, side=zeros, turn_holds=zeros,
                            against=zeros, relative=(position - setpoint).astype(jnp.float32))
        return self._jump(logic, position, 0.0, layout, setpoint)._replace(q_switches=zeros, lambda_switches=zeros)

    def act(self, logic: HybridLogic, obs, position, heading, t, layout, setpoint):
        logic = self._jump(logic, position, t, layout, setpoint)
        vector = obs.vector
        if self.turn_band > 0:
            relative = (position - setpoint).astype(jnp.float32)
            fresh = new_setpoint(relative, logic.relative)  # a side held for the old p* is forgotten
            vector, side, against = held_heading_error(vector, jnp.where(fresh, 0, logic.side),
                                                       jnp.where(fresh, 0, logic.against), self.turn_band)
            logic = logic._replace(side=side, against=against, relative=relative,
                                   turn_holds=logic.turn_holds + (vector[:, 1] != obs.vector[:, 1]))
        vector = capped_distance(vector, self.e_p_cap)
        a0 = self.pi0.act_batch_last(obs.image_t, vector)
        a1 = self.pi1.act_batch_last(obs.image_t, vector)
        return jnp.where(logic.q[:, None] == 0, a0, a1), logic

    def summary(self, logic: HybridLogic) -> dict:
        held = {"turn_holds": logic.turn_holds} if self.turn_band > 0 else {}
        return {"q_switches": logic.q_switches, "lambda_switches": logic.lambda_switches,
                "final_q": logic.q, "final_lambda": logic.lam, **held}


jax.tree_util.register_dataclass(HybridController, data_fields=["pi0", "pi1", "sets", "hysteresis", "centre_line"],
                                 meta_fields=["name", "jump", "turn_band", "e_p_cap"])
