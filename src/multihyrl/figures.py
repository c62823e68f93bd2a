"""Matplotlib, lazily and safely: the pyplot module on the Agg backend, the lock that figures drawn
from threads hold, and one way to write a figure. The base of every module that draws (`plots`,
`animate`, the training curves of `learning.train`), so that none of them imports another's figures.
"""

from __future__ import annotations

import threading
from pathlib import Path

FIGURE_LOCK = threading.RLock()
"""Held while a figure is drawn from a thread that may run beside another (a training's curve in
`multihyrl reproduce`): matplotlib is not thread-safe (its mathtext parser fails when two threads
lay out tick labels at once)."""


def pyplot():
    """matplotlib.pyplot on the Agg backend (imported on first use: nothing on the hot paths pays for it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, out: str | Path, dpi: int = 110, tight: bool = True) -> Path:
    """tight_layout (unless the caller laid it out), create the folder, write the PNG, close the figure."""
    plt = pyplot()
    if tight:
        fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
