"""The paper's obstacle layouts by name, layout files (JSON/TOML) and a seeded random generator.

Coordinates are the ones the authors' experiments used (docs/METHOD.md §9, §13).
File schema (docs/LAYOUTS.md):

    {"name": "mine", "centres": [[x, y], ...], "radii": 0.5 | [r, ...],
     "setpoint": [x, y], "relaxes": ["O2", ...],
     "motion": {"type": "oscillation", "amplitude": [[ax, ay], ...], "period": T, "phase": [...]}}
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..config import CANONICAL_OBSTACLE, CANONICAL_SETPOINT, PAPER, EnvConfig
from ..errors import LayoutError
from .layout import Layout, Oscillation, check


def _canonical() -> Layout:
    """Sec. 3.2: one obstacle at (-2, 0), p* = (0, 0)."""
    return Layout(centres=[CANONICAL_OBSTACLE], radii=PAPER.obstacle_radius, setpoint=CANONICAL_SETPOINT,
                  name="canonical")


def _paper4() -> Layout:
    """Fig. 3 / Fig. 5: four obstacles."""
    return Layout(centres=[(-2, -2), (-2, 2), (2, 2), (2, -2)], radii=0.5, name="paper-4")


def _paper8() -> Layout:
    """Fig. 6, rows 1-2 (docs/METHOD.md §9)."""
    return Layout(centres=[(2.1, 2.1), (2.1, -2.1), (-2.1, -2.1), (-2.1, 2.1),
                           (4.5, 0), (0, -4.5), (-4.5, 0), (0, 4.5)], radii=0.5, name="paper-8")


def _paper10() -> Layout:
    """Fig. 6, rows 3-4 (docs/METHOD.md §9)."""
    return Layout(centres=[(0, 2), (2, -2.1), (-2, -2.1), (4.2, 2), (2.1, 4.7), (-2.1, 4.7),
                           (-4.2, 2), (0, -5), (5, -2.3), (-5, -2.3)], radii=0.5, name="paper-10")


def _radii_varied() -> Layout:
    """Fig. 9 / App. C.2: eight obstacles of different radii (relaxes O1)."""
    return Layout(centres=[(2.3, 2.3), (2.3, -2.3), (-2.3, -2.3), (-2.3, 2.3),
                           (5, 0), (0, -5), (-5, 0), (0, 5)],
                  radii=[0.5, 0.6, 0.4, 0.4, 0.75, 0.6, 0.9, 0.8], name="radii-varied", relaxes=("O1",))


def _ctf() -> Layout:
    """App. C.3 capture the flag: obstacles at (0, 0), (+-2.75, +-2.75); bases (-5, 0), (5, 0).

    The default set point is the MultiHyRL player's target, the normal player's base (-5, 0).
    """
    s = 2.75
    return Layout(centres=[(0, 0), (s, s), (s, -s), (-s, -s), (-s, s)], radii=0.5,
                  setpoint=(-5.0, 0.0), name="ctf")


def _moving() -> Layout:
    """App. C.1: two obstacles moving vertically, y = c_y + sin(2 pi t / 12 + phi), phi = (0, pi/2).

    The set point alternates between (3, 0.1) and (-3, -0.1) every 10 s, as the authors' scripts
    do (the paper's text says "(3, 0.1) to (3, -0.1)"; docs/METHOD.md §13). Moving obstacles
    relax O1, the set point close to them O3.
    """
    motion = Oscillation(amplitude=((0.0, 1.0), (0.0, 1.0)), omega=2 * math.pi / 12, phase=(0.0, math.pi / 2))
    return Layout(centres=[(-1.5, 0.0), (1.5, 0.0)], radii=0.5, setpoint=(3.0, 0.1), name="moving",
                  motion=motion, relaxes=("O1", "O3"), setpoint_cycle=((3.0, 0.1), (-3.0, -0.1)),
                  setpoint_period=10.0)


NAMED = {
    "canonical": _canonical,
    "paper-4": _paper4,
    "paper-8": _paper8,
    "paper-10": _paper10,
    "radii-varied": _radii_varied,
    "ctf": _ctf,
    "moving": _moving,
}
"""The paper's layouts; `multihyrl layout list` prints them."""


def names() -> list[str]:
    return list(NAMED)


def _is_real(x) -> bool:
    """A JSON / TOML number (a bool is not one)."""
    return isinstance(x, int | float) and not isinstance(x, bool)


def _is_point(x) -> bool:
    return isinstance(x, list | tuple) and len(x) == 2 and all(_is_real(v) for v in x)


LAYOUT_FIELDS = {
    "name": (lambda x: isinstance(x, str) and x != "", "a non-empty string"),
    "centres": (lambda x: isinstance(x, list | tuple) and len(x) > 0 and all(_is_point(c) for c in x),
                "a non-empty list of [x, y] number pairs"),
    "radii": (lambda x: _is_real(x) or (isinstance(x, list | tuple) and all(_is_real(r) for r in x)),
              "a number or a list of numbers, one per obstacle"),
    "setpoint": (_is_point, "an [x, y] pair of numbers"),
    "relaxes": (lambda x: isinstance(x, list | tuple) and all(isinstance(p, str) for p in x),
                "a list of property names such as [\"O2\"]"),
    "motion": (lambda x: isinstance(x, dict), "a table {\"type\": \"oscillation\", ...}"),
    "setpoint_cycle": (lambda x: isinstance(x, list | tuple) and all(_is_point(p) for p in x),
                       "a list of [x, y] number pairs"),
    "setpoint_period": (lambda x: _is_real(x) and x > 0, "a number > 0 (seconds)"),
}
"""Every field of a layout file: a check of its JSON / TOML value and what it must be (docs/LAYOUTS.md)."""


def check_fields(data: dict, name: str) -> None:
    """Refuse, with one `LayoutError` naming the field, a layout table with an unknown field, no
    `centres`, or a field whose value is not of its kind (`LAYOUT_FIELDS`); the numbers' values
    (finite, positive radii, inside the world) are `Layout`'s checks."""
    extra = sorted(set(data) - set(LAYOUT_FIELDS))
    if extra:
        raise LayoutError(f"unknown key(s) in layout: {extra}; known keys: {sorted(LAYOUT_FIELDS)}")
    if "centres" not in data:
        raise LayoutError("layout needs 'centres': a list of [x, y] pairs")
    for key, value in data.items():
        ok, expected = LAYOUT_FIELDS[key]
        if not ok(value):
            raise LayoutError(f"layout '{name}': '{key}' must be {expected}, got {value!r}"[:300])


def from_dict(data: dict, default_name: str = "custom") -> Layout:
    """A layout from the documented schema (see the module docstring), each field checked first (`check_fields`)."""
    if not isinstance(data, dict):
        raise LayoutError(f"layout file must hold a table/object, got {type(data).__name__}")
    name = data.get("name", default_name)
    check_fields(data, str(name))
    motion = None
    if "motion" in data:
        motion = _motion_from_dict(data["motion"], len(data["centres"]), name)
    return Layout(centres=data["centres"], radii=data.get("radii", PAPER.obstacle_radius),
                  setpoint=data.get("setpoint", (0.0, 0.0)), name=name, motion=motion,
                  relaxes=tuple(data.get("relaxes", ())),
                  setpoint_cycle=tuple(tuple(p) for p in data.get("setpoint_cycle", ())),
                  setpoint_period=float(data.get("setpoint_period", math.inf)))


MOTION_FIELDS = {"type", "amplitude", "period", "phase"}


def _motion_from_dict(m: dict, n: int, name: str) -> Oscillation:
    """App. C.1's oscillating obstacles from a layout file's `motion` table, every field checked."""
    extra = sorted(set(m) - MOTION_FIELDS)
    if m.get("type") != "oscillation" or extra:
        raise LayoutError(f"layout '{name}': motion must be {{\"type\": \"oscillation\", \"amplitude\": ..., "
                          f"\"period\": ..., \"phase\": ...}}" + (f" (unknown key(s) {extra})" if extra else ""))
    amplitude, phase, period = m.get("amplitude"), m.get("phase", [0.0] * n), m.get("period")
    if not (isinstance(amplitude, list | tuple) and len(amplitude) == n and all(_is_point(a) for a in amplitude)):
        raise LayoutError(f"layout '{name}': motion 'amplitude' must be one [ax, ay] number pair per obstacle ({n})")
    if not (isinstance(phase, list | tuple) and len(phase) == n and all(_is_real(v) for v in phase)):
        raise LayoutError(f"layout '{name}': motion 'phase' must be one number per obstacle ({n})")
    if not (_is_real(period) and math.isfinite(period) and period > 0):
        raise LayoutError(f"layout '{name}': motion 'period' must be a finite number > 0 (seconds), got {period!r}")
    values = [v for a in amplitude for v in a] + list(phase)
    if not all(math.isfinite(v) for v in values):
        raise LayoutError(f"layout '{name}': motion amplitudes and phases must be finite numbers")
    return Oscillation(amplitude=tuple(tuple(float(v) for v in a) for a in amplitude),
                       omega=2 * math.pi / float(period), phase=tuple(float(v) for v in phase))


def read_file(path: str | Path) -> Layout:
    """A layout from a `.json` or `.toml` file (schema in the module docstring)."""
    from ..files import read_settings

    return from_dict(read_settings(path, "layout file", LayoutError), default_name=Path(path).stem)


def load(name_or_path: str | Path | Layout, config: EnvConfig = PAPER, strict: bool = True) -> Layout:
    """A named layout, or one read from a JSON/TOML file, checked against (O1)-(O3).

    With `strict`, a violated property the layout does not declare in `relaxes` is an error.
    """
    if isinstance(name_or_path, Layout):
        layout = name_or_path
    elif str(name_or_path) in NAMED:
        layout = NAMED[str(name_or_path)]()
    elif Path(name_or_path).suffix.lower() in (".json", ".toml") or Path(name_or_path).exists():
        layout = read_file(name_or_path)
    else:
        raise LayoutError(f"unknown layout '{name_or_path}': not a file, and not one of {names()}")
    if strict:
        check(layout, config=config)
    return layout


def random_layout(seed: int, n_obstacles: int, radius: float = PAPER.obstacle_radius,
                  setpoint=(0.0, 0.0), extent: float = 7.0, config: EnvConfig = PAPER,
                  max_tries: int = 100_000, within: float | None = None) -> Layout:
    """A seeded random layout satisfying (O1)-(O3): equal radii, centres in [-extent, extent]^2
    (and, with `within`, no farther than that from p*).

    Obstacles are placed one at a time by rejection; raises `LayoutError` when `max_tries`
    candidates do not fit `n_obstacles` obstacles (too many for the area).
    """
    if n_obstacles < 1:
        raise LayoutError("n_obstacles must be >= 1")
    if not radius > 0:
        raise LayoutError("radius must be > 0")
    rng = np.random.default_rng(seed)
    setpoint = np.asarray(setpoint, np.float64)
    spacing = math.sqrt(2) * config.w_bev
    clearance = config.visibility_radius + radius
    placed: list[np.ndarray] = []
    for _ in range(max_tries):
        c = rng.uniform(-extent, extent, size=2)
        if np.linalg.norm(c - setpoint) <= clearance or (within is not None and np.linalg.norm(c - setpoint) > within):
            continue
        if any(np.linalg.norm(c - q) <= spacing for q in placed):
            continue
        placed.append(c)
        if len(placed) == n_obstacles:
            layout = Layout(centres=np.array(placed), radii=radius, setpoint=setpoint,
                            name=f"random-{n_obstacles}-seed{seed}")
            check(layout, config=config)
            return layout
    raise LayoutError(f"could not place {n_obstacles} obstacles in [-{extent}, {extent}]^2 "
                      f"after {max_tries} tries; use fewer obstacles or a larger extent")
