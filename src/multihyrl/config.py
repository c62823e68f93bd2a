"""Typed configuration: every constant of the environment (paper Sec. 3.1; docs/METHOD.md §1-4).

No other module writes these numbers as literals; they read them from an `EnvConfig`.
The dataclass is frozen (hashable), so it can be passed to `jax.jit` as a static argument.
`config_from_dict` rebuilds any of the package's config dataclasses from its JSON form.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass

from .parsing import ranged


def _tuples(value):
    """JSON lists back to the tuples a frozen config holds (recursively)."""
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


def _item_type(hint):
    """X for a `tuple[X, ...]` hint whose X is a config dataclass, else None."""
    args = typing.get_args(hint)
    if typing.get_origin(hint) is tuple and len(args) == 2 and args[1] is Ellipsis \
            and dataclasses.is_dataclass(args[0]):
        return args[0]
    return None


def config_from_dict(cls: type, data: Mapping):
    """A config dataclass from its `dataclasses.asdict` / JSON form.

    Nested config dataclasses are rebuilt from their dicts (a `tuple[Config, ...]` field from a
    list of dicts), other lists become tuples, missing
    fields take their defaults; an unknown field is a `TypeError` naming it.
    """
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - fields)
    if unknown:
        raise TypeError(f"{cls.__name__} has no field(s) {', '.join(unknown)}")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, value in data.items():
        kind = hints.get(name)
        item = _item_type(kind)
        if dataclasses.is_dataclass(kind) and isinstance(value, Mapping):
            kwargs[name] = config_from_dict(kind, value)
        elif item is not None and isinstance(value, (list, tuple)):
            kwargs[name] = tuple(config_from_dict(item, v) if isinstance(v, Mapping) else v for v in value)
        else:
            kwargs[name] = _tuples(value)
    return cls(**kwargs)


@dataclass(frozen=True)
class EnvConfig:
    """Constants of the bird's-eye-view environment (Sec. 3.1, eqs. 4-5; docs/METHOD.md §1-4)."""

    # Bird's-eye-view image (Sec. 3.1): w_bev x w_bev world square, n_res x n_res pixels.
    w_bev: float = ranged(2.0, 0, exclusive=True)
    n_res: int = ranged(64, 2)
    # Sampling time and training episode length (Table 1: 200 steps of 0.05 s = 10 s).
    dt: float = ranged(0.05, 0, exclusive=True)
    horizon: int = ranged(200, 1)
    # World [-world_bound, world_bound]^2; leaving it ends an evaluation episode.
    world_bound: float = ranged(10.0, 0, exclusive=True)
    # "Reached" when |p - p*| <= setpoint_radius.
    setpoint_radius: float = ranged(0.1, 0, exclusive=True)
    # Default obstacle radius r_ob.
    obstacle_radius: float = ranged(0.5, 0, exclusive=True)
    # Reward weights of eq. 5 and the clamp of the barrier argument.
    c1: float = ranged(1.0, 0)
    c2: float = ranged(1.0 / math.pi, 0)
    c3: float = ranged(1.0, 0)
    c4: float = ranged(5.0, 0)
    barrier_clamp: float = ranged(1e-6, 0, exclusive=True)
    # Training start distribution (docs/METHOD.md §4): p ~ U([-start_box, start_box]^2) rejected
    # until |p - p_ob,i| > start_obstacle_factor * r_i, |p - p*| > start_setpoint_min_factor
    # * obstacle_radius and |p - p*| < start_setpoint_max; heading towards p* + U(-s, s).
    start_box: float = ranged(9.0, 0, exclusive=True)
    start_obstacle_factor: float = ranged(1.1, 1)
    start_setpoint_min_factor: float = ranged(2.0, 0)
    start_setpoint_max: float = ranged(6.0, 0, exclusive=True)
    start_heading_spread: float = ranged(math.pi / 2, 0, maximum=math.pi)
    # Candidates drawn per rejection-sampling round (a performance knob, not a semantic one).
    start_candidates: int = ranged(4, 1)
    # Training mode (the authors' env): collisions and leaving the world do not terminate;
    # the vehicle pays the barrier. Evaluation sets both to True.
    terminate_on_collision: bool = False
    terminate_on_out_of_bounds: bool = False
    # Training dynamics only: the heading is frozen while |u_v| <= min_turn_speed (the authors'
    # training env uses 0.05; docs/METHOD.md §12.2). 0 is eq. 4; evaluation always uses eq. 4.
    min_turn_speed: float = ranged(0.0, 0)

    @property
    def half_width(self) -> float:
        """w_bev / 2: the image half-width and the barrier's reach (eq. 5)."""
        return self.w_bev / 2

    @property
    def pixel_coordinates(self) -> tuple[float, ...]:
        """Body-frame coordinates of the pixel centres: (w_bev/2) * linspace(-1, 1, n_res)."""
        n = self.n_res
        return tuple(self.half_width * (-1.0 + 2.0 * i / (n - 1)) for i in range(n))

    @property
    def visibility_radius(self) -> float:
        """Radius of the disc circumscribing the image square: sqrt(2) w_bev / 2."""
        return math.sqrt(2.0) * self.half_width

    def replace(self, **changes) -> "EnvConfig":
        return dataclasses.replace(self, **changes)


PAPER = EnvConfig()
"""The `paper` configuration (training mode, as the authors trained)."""

EVAL = PAPER.replace(terminate_on_collision=True, terminate_on_out_of_bounds=True)
"""Evaluation mode: a collision or leaving the world ends the episode (docs/METHOD.md §11)."""

CANONICAL_OBSTACLE: tuple[float, float] = (-2.0, 0.0)
"""The canonical setting (Sec. 4.2): one obstacle of radius `EnvConfig.obstacle_radius` here,
p* at the origin. The `canonical` layout, Algorithm 1 and the partition all use it."""

CANONICAL_SETPOINT: tuple[float, float] = (0.0, 0.0)


def samples_of(seconds: float, dt: float = PAPER.dt) -> int:
    """A duration in seconds as a number of samples of period `dt` (the paper's 0.05 s), rounded, at least one."""
    return max(1, int(round(seconds / dt)))
