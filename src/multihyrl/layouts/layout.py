"""The `Layout` type: circular obstacles, a default set point, optional motion (Sec. 3.1, App. C).

A `Layout` is a JAX pytree: centres, radii and the set point are array leaves, so one
compiled function serves every layout with the same number of obstacles; the name, the
motion law, the declared relaxations and `max_visible` are static metadata.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..config import PAPER, EnvConfig
from ..errors import LayoutError

PROPERTIES = ("O1", "O2", "O3")
"""The obstacle properties of Sec. 3.1 (read as in docs/METHOD.md §9)."""


@dataclass(frozen=True)
class Oscillation:
    """Obstacle motion c_i(t) = c_i + amplitude_i * sin(omega t + phase_i) (App. C.1)."""

    amplitude: tuple[tuple[float, float], ...]
    omega: float
    phase: tuple[float, ...]

    def __call__(self, t):
        amplitude = jnp.asarray(self.amplitude, jnp.float32)
        phase = jnp.asarray(self.phase, jnp.float32)
        t = jnp.asarray(t, jnp.float32)
        return amplitude * jnp.sin(self.omega * t[..., None] + phase)[..., None]

    @property
    def period(self) -> float:
        return 2 * math.pi / self.omega


@dataclass(frozen=True)
class SetpointSchedule:
    """p*(t): `points[k mod M]` during [k T, (k + 1) T), T = `period` (App. C.1 switches between
    (3, 0.1) and (-3, -0.1) every 10 s). One point with an infinite period is a fixed p*. The
    controllers, the observation and the events of a sample all use p* at that sample."""

    points: Any  # (M, 2) float32
    period: float = math.inf  # seconds each point holds

    @classmethod
    def fixed(cls, setpoint) -> "SetpointSchedule":
        return cls(points=jnp.asarray(setpoint, jnp.float32).reshape(1, 2))

    @property
    def n_points(self) -> int:
        return int(np.shape(self.points)[0])

    def window(self, t):
        """The index k of the set-point window holding time t (0 for a fixed p*)."""
        if self.n_points == 1:
            return jnp.zeros(jnp.shape(t), jnp.int32)
        return jnp.floor(jnp.asarray(t, jnp.float32) / self.period).astype(jnp.int32)

    def at(self, t):
        """p* at time t, (..., 2)."""
        points = jnp.asarray(self.points, jnp.float32)
        return points[self.window(t) % self.n_points]

    def n_windows(self, duration: float) -> int:
        """How many set-point windows a run of `duration` seconds meets."""
        return 1 if self.n_points == 1 else max(1, math.ceil(duration / self.period - 1e-9))


jax.tree_util.register_dataclass(SetpointSchedule, data_fields=["points"], meta_fields=["period"])


def as_schedule(setpoint) -> SetpointSchedule:
    """A `SetpointSchedule` as it is, or a fixed one from a point (2,)."""
    return setpoint if isinstance(setpoint, SetpointSchedule) else SetpointSchedule.fixed(setpoint)


def pose_facing_obstacle(layout: "Layout", setpoint, index: int = 0, gap: float = 0.6,
                         turn: float = 0.4) -> tuple[np.ndarray, float]:
    """A pose `gap` in front of obstacle `index`'s boundary on the side of p*, looking at the
    obstacle turned by `turn` rad: where the image shows it (`multihyrl layout show`'s default)."""
    c = np.asarray(layout.centres[index], np.float64)
    away = np.asarray(setpoint, np.float64) - c
    away = away / (np.linalg.norm(away) or 1.0)
    p = c + (float(np.atleast_1d(layout.radii)[index]) + gap) * away
    return p, float(np.arctan2(*(c - p)[::-1])) + turn


def _is_concrete(x: Any) -> bool:
    """Not a JAX array or tracer (those are used as they are, inside jitted code)."""
    return not isinstance(x, jax.Array)  # a tracer is a jax.Array too


def _floats(value, label: str, name: str) -> np.ndarray:
    """`value` as float64, or a `LayoutError` naming the field (a string, a ragged list)."""
    if isinstance(value, str | bytes | bool) or (isinstance(value, np.ndarray) and value.dtype == bool):
        raise LayoutError(f"layout '{name}': {label} must be numbers, got {value!r}"[:300])
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise LayoutError(f"layout '{name}': {label} must be numbers ({exc})") from None


@dataclass(frozen=True)
class Layout:
    """N circular obstacles (centres (N, 2), radii (N,)) and a default set point p*.

    `Layout(centres=..., radii=...)` accepts lists or arrays; a scalar radius applies to every
    obstacle. Malformed input (wrong shapes, NaN, radius <= 0, overlapping obstacles, a set
    point inside an obstacle) raises `LayoutError` at construction. The obstacle properties
    (O1)-(O3) are checked by `multihyrl.layouts.validate`; `relaxes` names the ones this
    layout deliberately gives up (App. C scenarios).
    """

    centres: Any
    radii: Any = 0.5
    setpoint: Any = (0.0, 0.0)
    name: str = "custom"
    motion: Callable | None = None
    relaxes: tuple[str, ...] = ()
    max_visible: int | None = None
    setpoint_cycle: tuple[tuple[float, float], ...] = ()  # App. C.1: p* visited in turn (first = setpoint)
    setpoint_period: float = math.inf  # seconds each point of the cycle holds

    def __post_init__(self):
        if not (_is_concrete(self.centres) and _is_concrete(self.radii) and _is_concrete(self.setpoint)):
            return  # JAX arrays given directly: used as they are, not checked
        centres = _floats(self.centres, "centres", self.name)
        if centres.ndim != 2 or centres.shape[-1] != 2 or centres.shape[0] < 1:
            raise LayoutError(f"layout '{self.name}': centres must have shape (N, 2) with N >= 1, got {centres.shape}")
        radii = _floats(self.radii, "radii", self.name)
        radii = np.broadcast_to(radii, centres.shape[:1]).copy() if radii.ndim == 0 else radii
        if radii.shape != centres.shape[:1]:
            raise LayoutError(f"layout '{self.name}': {radii.shape[0]} radii for {centres.shape[0]} obstacles")
        setpoint = _floats(self.setpoint, "setpoint", self.name)
        if setpoint.shape != (2,):
            raise LayoutError(f"layout '{self.name}': setpoint must be two numbers, got shape {setpoint.shape}")
        for label, arr in (("centres", centres), ("radii", radii), ("setpoint", setpoint)):
            if not np.all(np.isfinite(arr)):
                raise LayoutError(f"layout '{self.name}': {label} contain NaN or infinite values")
        bad = np.flatnonzero(radii <= 0)
        if bad.size:
            raise LayoutError(f"layout '{self.name}': radius must be > 0 (obstacles {_names(bad)})")
        unknown = [p for p in self.relaxes if p not in PROPERTIES]
        if unknown:
            raise LayoutError(f"layout '{self.name}': unknown properties in 'relaxes': {unknown}; "
                              f"known: {list(PROPERTIES)}")
        object.__setattr__(self, "centres", centres.astype(np.float32))
        object.__setattr__(self, "radii", radii.astype(np.float32))
        object.__setattr__(self, "setpoint", setpoint.astype(np.float32))
        object.__setattr__(self, "relaxes", tuple(self.relaxes))
        cycle = _floats(self.setpoint_cycle, "setpoint_cycle", self.name).reshape(-1, 2) \
            if len(self.setpoint_cycle) else np.zeros((0, 2))
        cycle = tuple(tuple(float(v) for v in p) for p in cycle)
        if cycle and (len(cycle) != len(self.setpoint_cycle) or not np.allclose(cycle[0], setpoint)):
            raise LayoutError(f"layout '{self.name}': setpoint_cycle must be [x, y] points starting at the setpoint")
        period = _floats(self.setpoint_period, "setpoint_period", self.name)
        if cycle and not (period.ndim == 0 and math.isfinite(period) and period > 0):
            raise LayoutError(f"layout '{self.name}': setpoint_period must be a finite number > 0")
        object.__setattr__(self, "setpoint_cycle", cycle)
        _check_geometry(self)
        if self.max_visible is None:
            object.__setattr__(self, "max_visible", visible_bound(self))

    # ------------------------------------------------------------------ geometry
    @property
    def n_obstacles(self) -> int:
        return int(np.shape(self.centres)[0])

    @property
    def is_static(self) -> bool:
        return self.motion is None

    def centres_at(self, t=0.0):
        """Obstacle centres at time t (App. C.1); the constant centres for a static layout."""
        if self.motion is None:
            return jnp.asarray(self.centres)
        return jnp.asarray(self.centres) + self.motion(t)

    def sample_times(self, n: int = 64) -> np.ndarray:
        """Times at which a moving layout is checked (one period of an `Oscillation`)."""
        if self.motion is None:
            return np.zeros(1)
        period = getattr(self.motion, "period", 20.0)
        return np.linspace(0.0, period, n, endpoint=False)

    def schedule(self) -> SetpointSchedule:
        """p*(t) of this scenario: the cycle if it has one, else the fixed set point."""
        if not self.setpoint_cycle:
            return SetpointSchedule.fixed(self.setpoint)
        return SetpointSchedule(points=np.asarray(self.setpoint_cycle, np.float32), period=self.setpoint_period)

    def replace(self, **changes) -> "Layout":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """The JSON schema of `multihyrl.layouts.load` (see docs/LAYOUTS.md)."""
        out = {
            "name": self.name,
            "centres": _shortest(self.centres),
            "radii": _shortest(self.radii),
            "setpoint": _shortest(self.setpoint),
        }
        if self.relaxes:
            out["relaxes"] = list(self.relaxes)
        if self.setpoint_cycle:
            out["setpoint_cycle"] = [list(p) for p in self.setpoint_cycle]
            out["setpoint_period"] = self.setpoint_period
        if isinstance(self.motion, Oscillation):
            out["motion"] = {"type": "oscillation", "amplitude": [list(a) for a in self.motion.amplitude],
                             "period": self.motion.period, "phase": list(self.motion.phase)}
        return out


def _shortest(values) -> list:
    """float32 values as the shortest decimals that round-trip (0.1, not 0.10000000149011612)."""
    arr = np.asarray(values, np.float32)
    flat = [float(np.format_float_positional(np.float32(v), unique=True)) for v in arr.ravel()]
    return np.asarray(flat, np.float64).reshape(arr.shape).tolist()


_DATA = ("centres", "radii", "setpoint")
_META = ("name", "motion", "relaxes", "max_visible", "setpoint_cycle", "setpoint_period")


def _flatten(layout: Layout):
    return tuple(getattr(layout, f) for f in _DATA), tuple(getattr(layout, f) for f in _META)


def _unflatten(meta, data) -> Layout:
    """Rebuild without `__init__`: leaves may be tracers, and a checked layout stays checked."""
    layout = object.__new__(Layout)
    for name, value in zip(_DATA + _META, tuple(data) + tuple(meta)):
        object.__setattr__(layout, name, value)
    return layout


jax.tree_util.register_pytree_node(Layout, _flatten, _unflatten)


def unnamed(layout: Layout) -> Layout:
    """The same layout named '' (its name is a static pytree field: as a jit argument, two layouts
    that differ only in name would compile twice)."""
    data, meta = _flatten(layout)
    return _unflatten(("",) + meta[1:], data)


def _names(indices) -> str:
    return ", ".join(str(int(i) + 1) for i in indices)


def _centre_samples(layout: Layout) -> np.ndarray:
    """Centres at the check times, shape (T, N, 2)."""
    times = layout.sample_times()
    with jax.ensure_compile_time_eval():
        return np.stack([np.asarray(layout.centres_at(float(t))) for t in times]).astype(np.float64)


def check_setpoint(layout: Layout, setpoint, config: EnvConfig = PAPER) -> np.ndarray:
    """The set point as a (2,) array, if it is finite, inside the world box and outside every
    obstacle (at every check time of a moving layout); a `LayoutError` saying which otherwise."""
    p = np.asarray(setpoint, np.float64).reshape(-1)
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise LayoutError(f"layout '{layout.name}': the set point must be two finite numbers, got {setpoint}")
    b = config.world_bound
    if np.any(np.abs(p) >= b):
        raise LayoutError(f"layout '{layout.name}': the set point ({p[0]:g}, {p[1]:g}) is outside the world "
                          f"[-{b:g}, {b:g}]^2")
    inside = np.min(np.linalg.norm(_centre_samples(layout) - p, axis=-1), axis=0) - np.asarray(layout.radii)
    bad = np.flatnonzero(inside <= 0)
    if bad.size:
        raise LayoutError(f"layout '{layout.name}': the set point ({p[0]:g}, {p[1]:g}) lies inside obstacle(s) "
                          f"{_names(bad)}")
    return p


def check_inside_world(layout: Layout, config: EnvConfig = PAPER) -> None:
    """A `LayoutError` naming the first obstacle that is not wholly inside the world box [-b, b]^2
    (at every check time of a moving layout). Part of `validate`, not of `Layout(...)`: internal
    layouts park unused obstacle slots far outside the world (`adversary.layout_pool`)."""
    centres = _centre_samples(layout)
    radii = np.asarray(layout.radii, np.float64)
    b = config.world_bound
    outside = np.flatnonzero(np.max(np.abs(centres), axis=(0, 2)) + radii >= b)
    if outside.size:
        i = int(outside[0])
        c = np.asarray(layout.centres, np.float64)[i]
        raise LayoutError(f"layout '{layout.name}': obstacle {i + 1} (centre ({c[0]:g}, {c[1]:g}), radius "
                          f"{radii[i]:g}) is not inside the world [-{b:g}, {b:g}]^2"
                          + (f"; also obstacle(s) {_names(outside[1:])}" if outside.size > 1 else ""))


def _check_geometry(layout: Layout) -> None:
    """Hard errors: obstacles that overlap, or a set point outside the world or inside an obstacle."""
    centres = _centre_samples(layout)
    radii = np.asarray(layout.radii, np.float64)
    for i, j in itertools.combinations(range(layout.n_obstacles), 2):
        gap = np.min(np.linalg.norm(centres[:, i] - centres[:, j], axis=-1)) - radii[i] - radii[j]
        if gap <= 0:
            raise LayoutError(
                f"layout '{layout.name}': obstacles {i + 1} and {j + 1} overlap (boundary gap {gap:.3f} <= 0)")
    for point in layout.setpoint_cycle or (layout.setpoint,):
        check_setpoint(layout, point)


def visible_bound(layout: Layout, config: EnvConfig = PAPER) -> int:
    """An upper bound on how many obstacles the image can show at once.

    An obstacle can appear in the image only if it meets the disc of radius sqrt(2) w_bev / 2
    around the vehicle. Obstacles that meet one such disc are pairwise closer than
    r_i + r_j + sqrt(2) w_bev; the largest clique of that "can be seen together" graph bounds
    the count. The renderer draws the `max_visible` nearest obstacles, which is then exact.
    Moving layouts use all obstacles.
    """
    n = layout.n_obstacles
    if layout.motion is not None or n <= 1:
        return n
    centres = np.asarray(layout.centres, np.float64)
    radii = np.asarray(layout.radii, np.float64)
    reach = 2 * config.visibility_radius
    dist = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    close = dist < radii[:, None] + radii[None] + reach
    np.fill_diagonal(close, False)
    return _max_clique(close)


def _max_clique(adjacent: np.ndarray) -> int:
    """Size of the largest clique (simple branch and bound; layouts are small)."""
    n = adjacent.shape[0]
    best = 1

    def grow(size: int, candidates: list[int]) -> None:
        nonlocal best
        best = max(best, size)
        for k, v in enumerate(candidates):
            if size + len(candidates) - k <= best:
                return
            grow(size + 1, [u for u in candidates[k + 1:] if adjacent[v, u]])

    grow(0, list(range(n)))
    return max(best, 1)


@dataclass(frozen=True)
class Violation:
    """One violated obstacle property: which one, why, and the obstacles involved (1-based)."""

    prop: str
    message: str
    obstacles: tuple[int, ...] = field(default=())

    def __str__(self) -> str:
        return f"({self.prop}) {self.message}"


def validate(layout: Layout, setpoint=None, config: EnvConfig = PAPER) -> list[Violation]:
    """Every violation of (O1)-(O3) (Sec. 3.1, read as docs/METHOD.md §9), for the given set point
    (a `LayoutError` if an obstacle is not inside the world, or that set point is outside the world
    or inside an obstacle)."""
    check_inside_world(layout, config)
    setpoint = check_setpoint(layout, layout.setpoint if setpoint is None else setpoint, config)
    radii = np.asarray(layout.radii, np.float64)
    centres = _centre_samples(layout)
    found: list[Violation] = []
    if layout.motion is not None:
        found.append(Violation("O1", "obstacles move (O1 asks for static obstacles)"))
    if np.ptp(radii) > 1e-9:
        odd = np.flatnonzero(np.abs(radii - radii[0]) > 1e-9)
        found.append(Violation("O1", f"radii differ ({sorted(set(np.round(radii, 4).tolist()))})",
                               tuple(int(i) + 1 for i in odd)))
    spacing = math.sqrt(2) * config.w_bev
    for i, j in itertools.combinations(range(layout.n_obstacles), 2):
        d = np.min(np.linalg.norm(centres[:, i] - centres[:, j], axis=-1))
        if d <= spacing:
            found.append(Violation("O2", f"obstacles {i + 1} and {j + 1} are {d:.3f} apart "
                                   f"(centre distance must exceed sqrt(2) w_bev = {spacing:.3f})", (i + 1, j + 1)))
    clearance = config.visibility_radius
    gaps = np.min(np.linalg.norm(centres - setpoint, axis=-1), axis=0) - radii
    for i in np.flatnonzero(gaps <= clearance):
        found.append(Violation("O3", f"obstacle {i + 1}'s boundary is {gaps[i]:.3f} from the set point "
                               f"(must exceed sqrt(2) w_bev / 2 = {clearance:.3f})", (int(i) + 1,)))
    return found


def check(layout: Layout, setpoint=None, config: EnvConfig = PAPER) -> list[Violation]:
    """Raise `LayoutError` naming every violated property the layout does not declare relaxed.

    Returns the violations it does declare (callers show them as warnings).
    """
    violations = validate(layout, setpoint, config)
    undeclared = [v for v in violations if v.prop not in layout.relaxes]
    if undeclared:
        lines = "\n  ".join(str(v) for v in undeclared)
        raise LayoutError(
            f"layout '{layout.name}' violates obstacle properties it does not declare relaxed:\n  {lines}\n"
            f"(declare them with \"relaxes\": [...] in the layout file if this is intended)")
    return [v for v in violations if v.prop in layout.relaxes]
