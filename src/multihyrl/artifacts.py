"""The trained artefacts shipped with the package (agents, critical points, sets).

Commands use them by default, so evaluation works right after install. Each folder under
`src/multihyrl/artifacts/` holds the files, their sidecars (config, seed, command, commit)
and the training curves; docs/ARTIFACTS.md lists how each was made.
"""

from __future__ import annotations

from pathlib import Path

from .errors import CheckpointError

ROOT = Path(__file__).resolve().parent / "artifacts"

AGENTS = {
    "normal": ROOT / "normal" / "agent.npz",
    # The authors' released agents (MIT License, Copyright (c) 2024 Jan de Priester), for
    # cross-checks only: clearly labelled, never a default.
    "authors-normal": ROOT / "authors" / "normal.npz",
    "authors-pi0": ROOT / "authors" / "pi0.npz",
    "authors-pi1": ROOT / "authors" / "pi1.npz",
    "normal-noise": ROOT / "normal-noise" / "agent.npz",
    "pi0": ROOT / "pi0" / "agent.npz",
    "pi1": ROOT / "pi1" / "agent.npz",
    # pi_0 / pi_1 trained among partner obstacles (the default `hybrid`'s; docs/ARTIFACTS.md)
    "clutter-pi0": ROOT / "clutter" / "pi0" / "agent.npz",
    "clutter-pi1": ROOT / "clutter" / "pi1" / "agent.npz",
}
"""Shipped agents by name: this project's (Sec. 3.2 normal agent, pi_0 / pi_1 and the cluttered
pair) and the authors' (`authors-*`)."""


def agent_path(name_or_path: str | Path) -> Path:
    """The file of a shipped agent name, or the given path."""
    if str(name_or_path) in AGENTS:
        path = AGENTS[str(name_or_path)]
        if not path.exists():
            raise CheckpointError(f"the shipped agent '{name_or_path}' is not in this installation ({path})")
        return path
    path = Path(name_or_path)
    if not (path.exists() or path.with_suffix(".npz").exists() or (path / "agent.npz").exists()):
        raise CheckpointError(f"no agent '{name_or_path}': not a shipped agent ({sorted(AGENTS)}) nor a file")
    return path


def load_policy(name_or_path: str | Path):
    from .learning.policy import Policy

    return Policy.load(agent_path(name_or_path))
