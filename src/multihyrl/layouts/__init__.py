"""Obstacle layouts (Sec. 3.1 obstacle properties, Sec. 5 and App. C scenarios)."""

from .layout import (
    PROPERTIES,
    Layout,
    Oscillation,
    SetpointSchedule,
    Violation,
    as_schedule,
    check,
    check_setpoint,
    pose_facing_obstacle,
    validate,
    visible_bound,
)
from .library import NAMED, from_dict, load, names, random_layout, read_file

__all__ = ["PROPERTIES", "Layout", "Oscillation", "SetpointSchedule", "as_schedule", "Violation", "check",
           "check_setpoint", "pose_facing_obstacle", "validate", "visible_bound", "NAMED", "from_dict", "load", "names",
           "random_layout", "read_file"]
