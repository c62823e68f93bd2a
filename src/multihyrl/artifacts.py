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


SEEDS = ROOT / "seeds"
"""The seed study's agents (docs/ARTIFACTS.md): `seeds/FAMILY/seed-K/{pi0,pi1}/agent.npz` for a MultiHyRL family's
pair at training seed K (`hybrid@K`, its parts `hybrid@K.pi0`, `hybrid@K.pi1`), `seeds/normal/seed-K/agent.npz`
for `normal@K`. Seed 0 of `hybrid` and `normal` is the default agent itself."""

SEED_ZERO = {"hybrid.pi0": "clutter-pi0", "hybrid.pi1": "clutter-pi1", "normal": "normal"}
"""The shipped agent that is training seed 0 of a seeded name (`reproduce --seed 0` computes it)."""


def split_seed(name: str) -> tuple[str, int] | None:
    """`NAME@K` as (NAME, K) (`hybrid@2`, `hybrid@2.pi0` as ("hybrid.pi0", 2)); None without '@K'."""
    base, at, rest = name.partition("@")
    if not at:
        return None
    seed, dot, part = rest.partition(".")
    if not seed.isdigit() or (dot and part not in ("pi0", "pi1")):
        raise CheckpointError(f"'{name}': a seeded agent is NAME@K (K = 0, 1, ...), a part NAME@K.pi0 or NAME@K.pi1")
    return (f"{base}.{part}" if dot else base), int(seed)


def seeded_agent_path(name: str, seed: int) -> Path:
    """The file of `name` (`normal`, `FAMILY.pi0`, `FAMILY.pi1`) at training seed `seed`."""
    if seed == 0 and name in SEED_ZERO:
        return agent_path(SEED_ZERO[name])
    family, _, part = name.partition(".")
    here = SEEDS / family / f"seed-{seed}"
    path = here / part / "agent.npz" if part else here / "agent.npz"
    if not path.exists():
        shipped = sorted(int(p.name.removeprefix("seed-")) for p in (SEEDS / family).glob("seed-*"))
        shipped = sorted({0, *shipped}) if f"{family}.pi0" in SEED_ZERO or family in SEED_ZERO else shipped
        label = f"{family}@{seed}" + (f".{part}" if part else "")
        raise CheckpointError(f"no shipped '{label}': the seeds of '{family}' in this installation are "
                              f"{shipped or 'none'} (docs/ARTIFACTS.md)")
    return path


def agent_path(name_or_path: str | Path) -> Path:
    """The file of a shipped agent name (`NAME@K` a training seed's, `seeded_agent_path`), or the given path."""
    if isinstance(name_or_path, str) and "/" not in name_or_path and (seeded := split_seed(name_or_path)) is not None:
        return seeded_agent_path(*seeded)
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
