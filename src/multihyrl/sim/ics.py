"""Initial conditions (x, y, theta) for evaluation (Sec. 5, docs/METHOD.md §4.3).

`for_layout` is what commands use: it parses the spec and keeps only starts in free space.

`paper`: 100 positions on the circle of radius 7 around p* (angle 2 pi k / 100), heading to p*.
Also `circle:R:N[:PHASE[:TURN]]` (TURN: radians added to the heading to p*, e.g. pi faces away),
`grid:XMIN:XMAX:YMIN:YMAX:N` (N x N, heading to p*), and files: JSON
(list of [x, y] or [x, y, theta]) or CSV with the same columns.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from ..config import EVAL, EnvConfig
from ..errors import MultiHyRLError
from ..parsing import number


def towards(setpoint, xy: np.ndarray) -> np.ndarray:
    """Headings pointing from each position at p*."""
    d = np.asarray(setpoint, np.float64) - xy
    return np.arctan2(d[:, 1], d[:, 0])


def single(setpoint, values) -> np.ndarray:
    """One start (1, 3) from (x, y) or (x, y, theta); without theta it faces p*."""
    values = [float(v) for v in values]
    if len(values) not in (2, 3):
        raise MultiHyRLError(f"a start is x,y or x,y,theta, got {len(values)} numbers")
    if len(values) == 2:
        values.append(float(towards(setpoint, np.array([values]))[0]))
    return np.array([values], np.float32)


def circle(setpoint, radius: float = 7.0, count: int = 100, phase: float = 0.0, turn: float = 0.0) -> np.ndarray:
    """`count` starts on the circle about p*, at angles 2 pi (k + phase) / count, facing p* turned
    by `turn` radians (0: facing p*, pi: facing away). The paper's (Sec. 5) are radius 7, count
    100, phase 0, turn 0; e.g. count 300, phase 0.5 gives 300 starts none of which is one of the
    paper's (for validation on the paper's layouts)."""
    angles = 2 * np.pi * (np.arange(count) + phase) / count
    xy = np.asarray(setpoint, np.float64) + radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    heading = towards(setpoint, xy)
    if turn:
        from ..env.dynamics import wrap_angle

        heading = np.asarray(wrap_angle(heading + turn))
    return np.column_stack([xy, heading]).astype(np.float32)


def grid(setpoint, xmin, xmax, ymin, ymax, count: int) -> np.ndarray:
    xs, ys = np.meshgrid(np.linspace(xmin, xmax, count), np.linspace(ymin, ymax, count))
    xy = np.column_stack([xs.ravel(), ys.ravel()])
    return np.column_stack([xy, towards(setpoint, xy)]).astype(np.float32)


def _is_header(fields: list[str]) -> bool:
    """A CSV header names its columns: no field of it reads as a number (nan and inf do)."""
    def numeric(v: str) -> bool:
        try:
            float(v)
            return True
        except ValueError:
            return False

    return not any(numeric(v.strip()) for v in fields)


def csv_rows(text: str, path) -> list[list[float]]:
    """The rows of a start file in CSV: blank lines and `#` comments skipped, one header line allowed first
    (`x,y,theta`); every other line must be numbers, or the file is refused naming the line (never a row
    silently dropped)."""
    rows, first = [], True
    for number_, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split(",")
        if first and _is_header(fields):
            first = False
            continue
        first = False
        try:
            rows.append([float(v) for v in fields])
        except ValueError:
            raise MultiHyRLError(f"initial conditions '{path}', line {number_}: '{line.strip()}' is not "
                                 "comma-separated numbers") from None
        if len(rows[-1]) != len(rows[0]):
            raise MultiHyRLError(f"initial conditions '{path}', line {number_}: {len(rows[-1])} value(s) where the "
                                 f"first row has {len(rows[0])}")
    return rows


def from_file(setpoint, path: str | Path) -> np.ndarray:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise MultiHyRLError(f"cannot read initial conditions '{path}': {exc.strerror}") from None
    try:
        rows = json.loads(text) if path.suffix.lower() == ".json" else csv_rows(text, path)
        arr = np.asarray(rows, np.float64)
    except (ValueError, TypeError) as exc:
        raise MultiHyRLError(f"initial conditions '{path}' are malformed ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] not in (2, 3) or len(arr) == 0:
        raise MultiHyRLError(f"initial conditions '{path}' must be rows of finite [x, y] or [x, y, theta]")
    if not np.all(np.isfinite(arr)):
        row = int(np.flatnonzero(~np.all(np.isfinite(arr), axis=1))[0])
        raise MultiHyRLError(f"initial conditions '{path}': start {row + 1} of {len(arr)} "
                             f"({', '.join(f'{v:g}' for v in arr[row])}) is not finite (rows of finite [x, y] or "
                             "[x, y, theta])")
    if arr.shape[1] == 2:
        arr = np.column_stack([arr, towards(setpoint, arr)])
    return arr.astype(np.float32)


def parse(spec: str, setpoint) -> np.ndarray:
    """`paper`, `circle:R:N[:PHASE[:TURN]]`, `grid:XMIN:XMAX:YMIN:YMAX:N` or a file path: (S, 3) starts."""
    if spec == "paper":
        return circle(setpoint, 7.0, 100)
    kind, _, rest = spec.partition(":")
    if kind in GENERATORS and not Path(spec).exists():
        values = rest.split(":")
        counts, build = GENERATORS[kind]
        if len(values) not in counts:
            raise MultiHyRLError(f"--ics '{spec}': expected paper, circle:R:N[:PHASE[:TURN]] or "
                                 f"grid:XMIN:XMAX:YMIN:YMAX:N")
        return build(setpoint, values, f"--ics {spec}")
    return from_file(setpoint, spec)


def _circle_spec(setpoint, values, what):
    radius = number(values[0], f"{what}: R", minimum=0.0, exclusive=True)
    count = number(values[1], f"{what}: N", integer=True, minimum=1)
    phase = number(values[2], f"{what}: PHASE") if len(values) >= 3 else 0.0
    turn = number(values[3], f"{what}: TURN") if len(values) == 4 else 0.0
    return circle(setpoint, radius, count, phase, turn)


def _grid_spec(setpoint, values, what):
    x0, x1, y0, y1 = (number(v, f"{what}: bounds") for v in values[:4])
    count = number(values[4], f"{what}: N", integer=True, minimum=1)
    if x1 < x0 or y1 < y0:
        raise MultiHyRLError(f"{what}: needs XMIN <= XMAX and YMIN <= YMAX")
    return grid(setpoint, x0, x1, y0, y1, count)


GENERATORS = {"circle": ((2, 3, 4), _circle_spec), "grid": ((5,), _grid_spec)}
"""Generated start sets: their number of ':'-separated values and their builder."""


def free(layout, starts: np.ndarray, env: EnvConfig = EVAL) -> np.ndarray:
    """bool (S,): the start lies inside the world box and outside every obstacle at t = 0."""
    xy = np.asarray(starts, np.float64)[:, :2]
    centres = np.asarray(layout.centres_at(0.0), np.float64)
    gap = np.min(np.linalg.norm(xy[:, None] - centres[None], axis=-1) - np.asarray(layout.radii), axis=1)
    return np.all(np.abs(xy) < env.world_bound, axis=1) & (gap > 0)


def for_layout(spec: str, layout, setpoint=None, env: EnvConfig = EVAL) -> np.ndarray:
    """The starts of `spec` about p* for `layout`, checked: a file (or explicit start) holding a
    start outside the world or inside an obstacle is an error; a generated set (`paper`,
    `circle`, `grid`) drops such starts with a warning saying how many, and is an error if none
    is left."""
    setpoint = layout.setpoint if setpoint is None else setpoint
    starts = parse(spec, setpoint)
    ok = free(layout, starts, env)
    if ok.all():
        return starts
    bad = starts[~ok]
    generated = spec == "paper" or spec.partition(":")[0] in GENERATORS
    if not generated:
        rows = "; ".join(f"({x:g}, {y:g})" for x, y in bad[:3, :2])
        raise MultiHyRLError(f"--ics {spec}: {len(bad)} start(s) outside the world or inside an obstacle of "
                             f"'{layout.name}', e.g. {rows}")
    if not ok.any():
        raise MultiHyRLError(f"--ics {spec}: every one of the {len(starts)} starts is outside the world or inside "
                             f"an obstacle of '{layout.name}'")
    warnings.warn(f"--ics {spec}: skipped {len(bad)} of {len(starts)} starts outside the world or inside an "
                  f"obstacle of '{layout.name}'", stacklevel=2)
    return starts[ok]
