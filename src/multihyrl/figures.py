"""Matplotlib, lazily and safely: the pyplot module on the Agg backend, the lock that figures drawn
from threads hold, one way to write a figure, and the colours every figure uses, each for one thing. The
base of every module that draws (`plots`, `animate`, `ctf`, the robustness and study figures, the training
curves of `learning.train`), so that none of them imports another's figures.
"""

from __future__ import annotations

import threading
from pathlib import Path

# ----------------------------------------------------------------------------- colours, one meaning each
AGENT_COLOURS = ("tab:red", "tab:blue", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:gray")
"""The normal agent red, the package's MultiHyRL (`hybrid`) blue, every other agent the next of the rest
(`agent_colours`); capture the flag's red and blue players are the first two."""
OBSTACLE = "0.5"
"""Obstacles: grey discs."""
SETPOINT = dict(marker="*", color="gold", markeredgecolor="k", markeredgewidth=0.8)
"""p*: a gold star edged in black (`ax.plot(x, y, ls="", ms=12, **SETPOINT)`)."""
MODE_COLOURS = ("tab:cyan", "tab:green")
"""The active policy pi_q of a MultiHyRL trajectory, q = 0, 1."""
SET_COLOURS = ((0.62, 0.88, 0.95), (0.68, 0.9, 0.62), (0.97, 0.88, 0.55))
"""M^ext_{0,l} only (light cyan, as pi_0), M^ext_{1,l} only (light green, as pi_1), their overlap (sand)."""
OUTCOME_COLOURS_BY_LABEL = {"reached": "0.35", "settled": "tab:olive", "stuck": "tab:orange", "collision": "m",
                            "out_of_bounds": "tab:purple"}
"""A memoryless agent's trajectory by its episode's outcome."""
REFERENCE_COLOURS = ("tab:olive", "tab:pink", "tab:gray")
"""Reference lines (other agents, one run each) drawn beside a plotted quantity."""


def agent_colours(names) -> list[str]:
    """A colour per agent name (`AGENT_COLOURS`): `normal` red, the first `hybrid...` spec blue, the others in
    turn from the rest, so that an agent keeps its colour from one figure to the next."""
    fixed = {"normal": AGENT_COLOURS[0]}
    rest, out, blue_taken = iter(AGENT_COLOURS[2:] * (1 + len(names))), [], False
    for name in names:
        if name in fixed:
            out.append(fixed[name])
        elif name.partition(":")[0].partition("@")[0] == "hybrid" and not blue_taken:
            out.append(AGENT_COLOURS[1])
            blue_taken = True
        else:
            out.append(next(rest))
    return out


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
