"""Initial conditions (x, y, theta) for evaluation (Sec. 5, DESIGN.md §7).

`paper`: 100 positions on the circle of radius 7 around p* (angle 2 pi k / 100), heading to p*.
Also `circle:R:N`, `grid:XMIN:XMAX:YMIN:YMAX:N` (N x N, heading to p*), and files: JSON
(list of [x, y] or [x, y, theta]) or CSV with the same columns.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import MultiHyRLError


def towards(setpoint, xy: np.ndarray) -> np.ndarray:
    """Headings pointing from each position at p*."""
    d = np.asarray(setpoint, np.float64) - xy
    return np.arctan2(d[:, 1], d[:, 0])


def circle(setpoint, radius: float = 7.0, count: int = 100, phase: float = 0.0) -> np.ndarray:
    """`count` starts on the circle about p*, at angles 2 pi (k + phase) / count, facing p*.
    The paper's (Sec. 5) are radius 7, count 100, phase 0; e.g. count 300, phase 0.5 gives 300
    starts none of which is one of the paper's (for validation on the paper's layouts)."""
    angles = 2 * np.pi * (np.arange(count) + phase) / count
    xy = np.asarray(setpoint, np.float64) + radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return np.column_stack([xy, towards(setpoint, xy)]).astype(np.float32)


def grid(setpoint, xmin, xmax, ymin, ymax, count: int) -> np.ndarray:
    xs, ys = np.meshgrid(np.linspace(xmin, xmax, count), np.linspace(ymin, ymax, count))
    xy = np.column_stack([xs.ravel(), ys.ravel()])
    return np.column_stack([xy, towards(setpoint, xy)]).astype(np.float32)


def from_file(setpoint, path: str | Path) -> np.ndarray:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise MultiHyRLError(f"cannot read initial conditions '{path}': {exc.strerror}") from None
    try:
        rows = json.loads(text) if path.suffix.lower() == ".json" else [
            [float(v) for v in line.split(",")] for line in text.splitlines()
            if line.strip() and not line.lstrip().startswith("#") and not line[0].isalpha()]
        arr = np.asarray(rows, np.float64)
    except (ValueError, TypeError) as exc:
        raise MultiHyRLError(f"initial conditions '{path}' are malformed ({exc})") from None
    if arr.ndim != 2 or arr.shape[1] not in (2, 3) or len(arr) == 0 or not np.all(np.isfinite(arr)):
        raise MultiHyRLError(f"initial conditions '{path}' must be rows of finite [x, y] or [x, y, theta]")
    if arr.shape[1] == 2:
        arr = np.column_stack([arr, towards(setpoint, arr)])
    return arr.astype(np.float32)


def parse(spec: str, setpoint) -> np.ndarray:
    """`paper`, `circle:R:N[:PHASE]`, `grid:XMIN:XMAX:YMIN:YMAX:N` or a file path."""
    try:
        if spec == "paper":
            return circle(setpoint, 7.0, 100)
        if spec.startswith("circle:"):
            _, r, n, *phase = spec.split(":")
            if len(phase) > 1 or int(n) < 1:
                raise ValueError(spec)
            return circle(setpoint, float(r), int(n), *map(float, phase))
        if spec.startswith("grid:"):
            _, x0, x1, y0, y1, n = spec.split(":")
            return grid(setpoint, float(x0), float(x1), float(y0), float(y1), int(n))
    except ValueError:
        raise MultiHyRLError(f"--ics '{spec}': expected paper, circle:R:N[:PHASE] or grid:XMIN:XMAX:YMIN:YMAX:N") from None
    return from_file(setpoint, spec)
