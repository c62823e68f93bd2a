"""Reporting: outcome counts, success rates, confidence intervals and the table / JSON writers.

The one home for how results are counted and written; `evaluate`, `experiment`, `select` and
`check` all report through it. An outcome is a `multihyrl.types.EpisodeOutcome`; a success is
REACHED or SETTLED (docs/METHOD.md §11).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from .errors import MultiHyRLError
from .types import COUNTED, FAILURES, SUCCESSES, EpisodeOutcome


def outcome_counts(outcomes: np.ndarray) -> dict[str, int]:
    """Episodes per finished outcome, keyed by label, in table order (every label present)."""
    outcomes = np.asarray(outcomes)
    return {o.label: int(np.sum(outcomes == o)) for o in COUNTED}


def successes(counts: Mapping[str, int]) -> int:
    return sum(counts[o.label] for o in SUCCESSES)


def failures(counts: Mapping[str, int]) -> int:
    return sum(counts[o.label] for o in FAILURES)


def fraction(k: int, n: int, what: str = "episodes") -> float:
    """k / n, refusing n = 0 (a rate of no episodes is not a number)."""
    if n <= 0:
        raise MultiHyRLError(f"a rate needs at least one of the {what}, got {n}")
    return k / n


def success_rate(counts: Mapping[str, int]) -> float:
    """(reached + settled) / episodes."""
    return fraction(successes(counts), sum(counts[o.label] for o in COUNTED))


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k / n (95% for the default z).

    Unlike the normal approximation it stays inside [0, 1] and is not empty at k = 0 or k = n.
    """
    if n <= 0 or not 0 <= k <= n:
        raise MultiHyRLError(f"a Wilson interval needs 0 <= k <= n and n > 0, got k = {k}, n = {n}")
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def failure_totals(outcome_arrays: Iterable[np.ndarray]) -> dict[str, int]:
    """Failures over several outcome arrays: total and per failing outcome."""
    c = {o.label: 0 for o in FAILURES}
    for outcomes in outcome_arrays:
        counts = outcome_counts(outcomes)
        for o in FAILURES:
            c[o.label] += counts[o.label]
    return {"failures": sum(c.values()), **c}


def failure_rows(summary: Sequence[Mapping], keys: Sequence[str] = ("agent", "layout")) -> list[dict]:
    """A grid's summary rows (one per agent x layout x setting, `experiments.summary_rows`) pooled
    over the settings per `keys`: episodes, failures, collisions and failures without noise."""
    rows: dict[tuple, dict] = {}
    for r in summary:
        key = tuple(r[k] for k in keys)
        row = rows.setdefault(key, {**dict(zip(keys, key)), "episodes": 0, "failures": 0, "collision": 0,
                                    "failures_without_noise": 0})
        f = failures(r)
        row["episodes"] += f + successes(r)
        row["failures"] += f
        row["collision"] += r["collision"]
        row["failures_without_noise"] += f if r["eps_p"] == 0 and r["eps_xi"] == 0 else 0
    return list(rows.values())


def table_fields(rows: Sequence[Mapping]) -> list[str]:
    """Every key of the rows, in first-seen order."""
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    return fields


def markdown_table(rows: Sequence[Mapping], fields: Sequence[str] | None = None) -> str:
    """A Markdown table of the rows (missing cells empty)."""
    fields = list(fields) if fields is not None else table_fields(rows)
    lines = ["| " + " | ".join(fields) + " |", "|" + "---|" * len(fields)]
    lines += ["| " + " | ".join(str(r.get(k, "")) for k in fields) + " |" for r in rows]
    return "\n".join(lines)


def write_csv(rows: Sequence[Mapping], path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=table_fields(rows))
        writer.writeheader()
        writer.writerows(rows)
    return path


def write_tables(rows: Sequence[Mapping], out: str | Path, stem: str) -> tuple[Path, Path]:
    """`out/stem.csv` and `out/stem.md` of the same rows."""
    out = Path(out)
    md = out / f"{stem}.md"
    csv_path = write_csv(rows, out / f"{stem}.csv")
    md.write_text(markdown_table(rows) + "\n")
    return csv_path, md


def write_json(doc: Mapping, path: str | Path, indent: int = 1) -> Path:
    """Write a JSON document, refusing NaN and infinities (they are not JSON). A result is never lost to
    the file system: when `path` cannot be written, the document goes to a temporary file and the error
    (a `MultiHyRLError`) names both."""
    import tempfile

    from .errors import MultiHyRLError

    path, text = Path(path), json.dumps(doc, indent=indent, allow_nan=False) + "\n"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    except OSError as exc:
        fd, kept = tempfile.mkstemp(prefix="multihyrl-", suffix=".json")
        with open(fd, "w") as f:
            f.write(text)
        raise MultiHyRLError(f"cannot write '{path}' ({exc.strerror or exc}); the result is in '{kept}'") from None
    return path


def outcome_label(code: int) -> str:
    return EpisodeOutcome(int(code)).label
