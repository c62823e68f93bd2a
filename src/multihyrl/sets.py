"""`multihyrl.sets`: the extended overlapping sets (Sec. 4.3). See `multihyrl.hybrid.sets`."""

from .hybrid.sets import Sets, from_arrays, load, transform

__all__ = ["Sets", "from_arrays", "load", "transform"]
