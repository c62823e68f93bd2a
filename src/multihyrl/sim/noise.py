"""Measurement noise and attacks on the observation (eq. 15, App. B.4 eq. 35; docs/METHOD.md §11).

Every attack implements `multihyrl.types.Attack`: at sample k it returns a perturbation
(dp (2,), dtheta) of the *perceived* state, p' = p + dp, theta' = theta + dtheta (rotating xi
by dtheta is eq. 15's (Rot(m eps_xi) - I) xi). The protocol's docstring shows how to write one.
Attacks are pytrees (their magnitudes are array leaves), so one compiled simulation runs many
settings in one batch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..types import Attack


def square_wave_sign(k):
    """m_sgn at sample k: sgn(cos(pi t / dt)) at t = k dt = (-1)^k, so -1, +1, -1, ... from k = 1.

    Sample 0 (t = 0) is noiseless (docs/METHOD.md §11); this returns 0 there.
    """
    k = jnp.asarray(k)
    return jnp.where(k == 0, 0.0, jnp.where(k % 2 == 1, -1.0, 1.0)).astype(jnp.float32)


@dataclass(frozen=True)
class SquareWave(Attack):
    """The paper's noise, eq. 15: position (+m eps_p, -m eps_p), heading rotated by m eps_xi."""

    eps_p: float = 0.0
    eps_xi: float = 0.0

    def perturbation(self, k, key, position, heading, controller, logic):
        m = square_wave_sign(k)
        return jnp.stack([m * self.eps_p, -m * self.eps_p]).astype(jnp.float32), (m * self.eps_xi).astype(jnp.float32)

    @property
    def label(self) -> str:
        return f"square({float(self.eps_p):g},{float(self.eps_xi):g})"


@dataclass(frozen=True)
class UniformNoise(Attack):
    """i.i.d. uniform noise in the same box as eq. 35: dp in [-eps_p, eps_p]^2, dtheta in [-eps_xi, eps_xi].

    Sample 0 is noiseless, as for the square wave.
    """

    eps_p: float = 0.0
    eps_xi: float = 0.0

    def perturbation(self, k, key, position, heading, controller, logic):
        u = jax.random.uniform(key, (3,), minval=-1.0, maxval=1.0) * (jnp.asarray(k) > 0)
        return (u[:2] * self.eps_p).astype(jnp.float32), (u[2] * self.eps_xi).astype(jnp.float32)

    @property
    def label(self) -> str:
        return f"uniform({float(self.eps_p):g},{float(self.eps_xi):g})"


@dataclass(frozen=True)
class ConstantBias(Attack):
    """A constant offset (dx, dy, dtheta) on every sample after t = 0."""

    dx: float = 0.0
    dy: float = 0.0
    dtheta: float = 0.0

    def perturbation(self, k, key, position, heading, controller, logic):
        on = (jnp.asarray(k) > 0).astype(jnp.float32)
        return jnp.stack([self.dx * on, self.dy * on]).astype(jnp.float32), jnp.float32(self.dtheta) * on

    @property
    def eps_p(self):
        """The smallest position budget holding the offset: max(|dx|, |dy|)."""
        return jnp.maximum(jnp.abs(self.dx), jnp.abs(self.dy))

    @property
    def eps_xi(self):
        return jnp.abs(self.dtheta)

    @property
    def label(self) -> str:
        return f"bias({float(self.dx):g},{float(self.dy):g},{float(self.dtheta):g})"


@dataclass(frozen=True)
class FixedSignal(Attack):
    """`SquareWave`, `UniformNoise` and `ConstantBias` as one type (`as_signal`), so that one batched
    simulation runs all three: (dp, dtheta) = m(k) square + u(k) uniform + 1[k > 0] offset, with
    m(k) eq. 15's sign and u(k) the uniform draw of `UniformNoise` (the same key). Each converted
    attack has zeros in the other two terms, so its perturbation is the original's exactly."""

    square: Any = (0.0, 0.0, 0.0)  # (eps_p, -eps_p, eps_xi) of a square wave
    uniform: Any = (0.0, 0.0, 0.0)  # (eps_p, eps_p, eps_xi) of uniform noise
    offset: Any = (0.0, 0.0, 0.0)  # (dx, dy, dtheta) of a constant bias

    def perturbation(self, k, key, position, heading, controller, logic):
        k = jnp.asarray(k)
        m = square_wave_sign(k)
        u = jax.random.uniform(key, (3,), minval=-1.0, maxval=1.0) * (k > 0)
        on = (k > 0).astype(jnp.float32)
        v = (m * jnp.asarray(self.square, jnp.float32) + u * jnp.asarray(self.uniform, jnp.float32)
             + jnp.asarray(self.offset, jnp.float32) * on)
        return v[:2].astype(jnp.float32), v[2].astype(jnp.float32)

    @property
    def label(self) -> str:
        return "signal(" + ";".join(",".join(f"{float(x):g}" for x in np.asarray(t))
                                    for t in (self.square, self.uniform, self.offset)) + ")"


def as_signal(attack: Attack) -> FixedSignal:
    """A `SquareWave`, `UniformNoise` or `ConstantBias` as a `FixedSignal` (the same perturbation)."""
    if isinstance(attack, SquareWave):
        return FixedSignal(square=(attack.eps_p, -attack.eps_p, attack.eps_xi))
    if isinstance(attack, UniformNoise):
        return FixedSignal(uniform=(attack.eps_p, attack.eps_p, attack.eps_xi))
    if isinstance(attack, ConstantBias):
        return FixedSignal(offset=(attack.dx, attack.dy, attack.dtheta))
    raise TypeError(f"as_signal: {type(attack).__name__} is not a fixed signal (square, uniform, bias)")


@dataclass(frozen=True)
class Replay(Attack):
    """A recorded perturbation sequence: (dp, dtheta) = values[k] at sample k (the last row past
    the end). `values` is (K, 3) for one episode; built with one sequence per start, (S, K, 3)
    (`per_start`), `sim.evaluate` gives start s its own row. What `multihyrl falsify` writes and
    `--attack replay:FILE` plays back (`sim.falsify`)."""

    values: Any = ((0.0, 0.0, 0.0),)
    per_start = True  # `values` holds one sequence per start (leading axis S), not one for all

    def perturbation(self, k, key, position, heading, controller, logic):
        values = jnp.asarray(self.values, jnp.float32)
        v = values[jnp.minimum(jnp.asarray(k), values.shape[0] - 1)]
        return v[:2], v[2]

    @property
    def label(self) -> str:
        return "replay"


for _cls, _fields in ((Replay, ["values"]), (SquareWave, ["eps_p", "eps_xi"]), (UniformNoise, ["eps_p", "eps_xi"]),
                      (ConstantBias, ["dx", "dy", "dtheta"]), (FixedSignal, ["square", "uniform", "offset"])):
    jax.tree_util.register_dataclass(_cls, data_fields=_fields, meta_fields=[])

PAPER_NOISE = ((0.0, 0.0), (0.2, 0.0), (0.0, 0.3), (0.05, 0.1))
"""Sec. 5's settings (a)-(d) as (eps_p, eps_xi)."""


def stack(attacks: list[Attack]) -> Attack:
    """Attacks of one type stacked along a leading batch axis (for `jax.vmap`)."""
    kinds = {type(a) for a in attacks}
    if len(kinds) != 1:
        raise ValueError("attacks batched together must be of one type")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x, jnp.float32) for x in xs]), *attacks)
