"""`multihyrl results`: the tables of the results pages, written from the committed raw results.

A Markdown page marks each generated table with two comments:

    <!-- results: docs/results/fig6/fig6.json summary fields=agent,layout,eps_p,eps_xi,success_rate -->
    | agent | layout | ... |
    <!-- /results -->

The opening comment names the JSON file (a path from the repository's root), the kind of table (`KINDS`) and,
optionally, the columns in order (`fields=`) and the rows kept (`where=attack:worst,facing:away`). A kind of
`FILES_KINDS` reads several files instead: its source is one or more glob patterns joined by `|`
(`docs/results/band-rule/release/hybrid_band_*_r8-*.json`), every match
read in sorted order, and a pattern that matches nothing is an error. `write_pages` replaces what stands
between the two comments by the table as the file gives it; `check_pages` compares instead and reports the
first line that differs, so that a number on a page can never drift from its raw file. Prose around the
tables is hand-written and left alone.

A documented command that takes seconds can be marked to be run again:

    <!-- rerun: multihyrl sets certify --layout paper-8 --band 0.57 --json docs/results/x/certify.json -->

`rerun_pages` runs each such command (`--json` pointed at a temporary file) and compares what it writes with
the committed file, so a documented command keeps giving its documented number (`compare_json`: every key and
value, numbers to a relative 1e-4).
"""

from __future__ import annotations

import dataclasses
import json
import re
import shlex
import subprocess
import sys
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from .errors import MultiHyRLError
from .report import failure_rows, failures, markdown_table, table_fields

PAGES = ("README.md", "docs/RESULTS.md")
"""The pages `multihyrl results` writes by default, from the repository's root."""

OPEN = re.compile(r"^<!-- results: (?P<spec>.*?) -->$")
CLOSE = "<!-- /results -->"
RERUN = re.compile(r"^<!-- rerun: (?P<command>.*?) -->$")


@dataclasses.dataclass(frozen=True)
class TableSpec:
    """One generated table: its raw file, its kind (`KINDS`), its columns (None: every column, in the order
    the rows first give them) and the rows kept (`where`: (column, value) pairs a row must all match, the
    value compared as text)."""

    source: str
    kind: str
    fields: tuple[str, ...] | None = None
    where: tuple[tuple[str, str], ...] = ()


@dataclasses.dataclass(frozen=True)
class Difference:
    """The first line where a page differs from what `multihyrl results` would write."""

    page: str
    line: int  # 1-based
    spec: TableSpec
    expected: str
    found: str

    def __str__(self) -> str:
        return (f"{self.page}:{self.line}: the table from {self.spec.source} ({self.spec.kind}) differs; it would "
                f"write {self.expected!r}, the page has {self.found!r}")


def summary_rows(doc: Mapping) -> list[dict]:
    """An experiment's `summary`: one row per agent, layout and noise setting (`sim.evaluate`)."""
    return list(doc["summary"])


def failure_total_rows(doc: Mapping) -> list[dict]:
    """The `summary` summed per agent and layout: episodes, failures, collisions, failures without noise
    (`report.failure_rows`)."""
    return failure_rows(doc["summary"])


def _pooled_failures(docs: Sequence[Mapping], column: Callable[[Mapping, Mapping], str]) -> list[dict]:
    """`multihyrl evaluate --json` files pooled per agent: the failures of each setting of each file summed
    into the column `column(doc, setting)` names, then the failures and episodes in all."""
    rows: dict[str, dict] = {}
    for doc in docs:
        row = rows.setdefault(doc["agent"], {"agent": f"`{doc['agent']}`"})
        for setting in doc["settings"]:
            counts, name = setting["counts"], column(doc, setting)
            row[name] = row.get(name, 0) + failures(counts)
            row["failures"] = row.get("failures", 0) + failures(counts)
            row["episodes"] = row.get("episodes", 0) + sum(counts.values())
    for row in rows.values():  # the totals last
        row["failures"], row["episodes"] = row.pop("failures"), row.pop("episodes")
    return list(rows.values())


def setting_failure_rows(docs: Sequence[Mapping]) -> list[dict]:
    """Evaluations pooled per agent, a column per setting (its attack's label) summed over the files."""
    return _pooled_failures(docs, lambda doc, setting: setting["attack"])


def layout_failure_rows(docs: Sequence[Mapping]) -> list[dict]:
    """Evaluations pooled per agent, a column per layout summed over its settings."""
    return _pooled_failures(docs, lambda doc, setting: doc["layout"])


def falsified_rows(docs: Sequence[Mapping]) -> list[dict]:
    """`multihyrl falsify --out DIR` records (`DIR/falsify.json`), one row each: the agent, layout and budget,
    the starts falsified by outcome, the rollouts per start and the seconds."""
    rows = []
    for doc in docs:
        broken = [p["outcome"] for p in doc["per_start"] if p["falsified"]]
        rows.append({"agent": f"`{doc['agent']}`", "layout": doc["layout"], "eps_p": doc["eps_p"],
                     "eps_xi": doc["eps_xi"], "falsified": f"{doc['falsified']} of {doc['starts']}",
                     "stuck": broken.count("stuck"), "collision": broken.count("collision"),
                     "out_of_bounds": broken.count("out_of_bounds"), "rollouts per start": doc["rollouts_per_start"],
                     "seconds": round(doc["seconds"])})
    return rows


def minimal_budget_rows(docs: Sequence[Mapping]) -> list[dict]:
    """`multihyrl falsify --min-budget ... --out DIR` records (`DIR/minimal_budget.json`), one row each: the agent,
    layout and heading budget, the starts broken within each eps_p of the grid, and the median minimal eps_p
    ("above the grid" when half of the starts or more were never broken)."""
    rows = []
    for doc in docs:
        median = doc["median_minimal_eps_p"]
        rows.append({"agent": f"`{doc['agent']}`", "layout": doc["layout"], "eps_xi": doc["eps_xi"],
                     "starts": doc["starts"],
                     **{f"broken within eps_p {e}": n for e, n in doc["broken_at"].items()},
                     "median minimal eps_p": "above the grid" if median is None else median})
    return rows


KINDS: dict[str, Callable[[Mapping], list[dict]]] = {"summary": summary_rows, "failures": failure_total_rows}
"""The kinds of generated table, each from a raw results file to its rows."""

FILES_KINDS: dict[str, Callable[[Sequence[Mapping]], list[dict]]] = {"setting_failures": setting_failure_rows,
                                                                      "layout_failures": layout_failure_rows,
                                                                      "falsified": falsified_rows,
                                                                      "minimal_budget": minimal_budget_rows}
"""The kinds of generated table made from several raw files (a source of glob patterns)."""


def parse_spec(text: str, where: str) -> TableSpec:
    """`SOURCE KIND [fields=A,B,...] [where=COLUMN:VALUE,...]` of an opening comment; `where` names it in errors."""
    words = text.split()
    options = dict(w.split("=", 1) for w in words[2:] if "=" in w)
    if len(words) < 2 or len(options) != len(words) - 2 or set(options) - {"fields", "where"}:
        raise MultiHyRLError(f"{where}: a results marker reads 'SOURCE KIND [fields=A,B,...] "
                             f"[where=COLUMN:VALUE,...]', got {text!r}")
    if words[1] not in KINDS and words[1] not in FILES_KINDS:
        raise MultiHyRLError(f"{where}: unknown table kind {words[1]!r}; kinds: {', '.join([*KINDS, *FILES_KINDS])}")
    fields = tuple(options["fields"].split(",")) if "fields" in options else None
    conditions = tuple(tuple(c.split(":", 1)) for c in options["where"].split(",")) if "where" in options else ()
    if any(len(c) != 2 for c in conditions):
        raise MultiHyRLError(f"{where}: where=COLUMN:VALUE,..., got {options['where']!r}")
    return TableSpec(source=words[0], kind=words[1], fields=fields, where=conditions)


def _read(path: Path, name: str, where: str) -> Mapping:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise MultiHyRLError(f"{where}: the results file {name} does not exist") from None
    except json.JSONDecodeError as exc:
        raise MultiHyRLError(f"{where}: {name} is not JSON ({exc})") from None


def _matches(source: str, root: Path, where: str) -> list[Path]:
    """Every file of a `|`-joined list of glob patterns under `root`, each pattern's in sorted order."""
    paths = []
    for pattern in source.split("|"):
        found = sorted(root.glob(pattern))
        if not found:
            raise MultiHyRLError(f"{where}: no results file matches {pattern}")
        paths += found
    return paths


def table(spec: TableSpec, root: Path, where: str) -> str:
    """The Markdown table that `spec` asks for, from its file(s) under `root`."""
    try:
        if spec.kind in FILES_KINDS:
            rows = FILES_KINDS[spec.kind]([_read(p, str(p.relative_to(root)), where)
                                           for p in _matches(spec.source, root, where)])
        else:
            rows = KINDS[spec.kind](_read(root / spec.source, spec.source, where))
    except (KeyError, TypeError):
        raise MultiHyRLError(f"{where}: {spec.source} has no rows for a {spec.kind!r} table") from None
    for column, value in spec.where:
        if column not in table_fields(rows):
            raise MultiHyRLError(f"{where}: {spec.source} has no column {column!r} to select rows by")
        rows = [r for r in rows if str(r.get(column)) == value]
    if spec.fields is not None:
        unknown = [f for f in spec.fields if f not in table_fields(rows)]
        if unknown:
            raise MultiHyRLError(f"{where}: {spec.source} has no column {unknown[0]!r}; it has "
                                 f"{', '.join(table_fields(rows))}")
    return markdown_table(rows, spec.fields)


@dataclasses.dataclass(frozen=True)
class Region:
    """A marked table of a page: its spec, the lines between the two comments (0-based, end excluded)."""

    spec: TableSpec
    start: int
    end: int


def regions(lines: Sequence[str], page: str) -> list[Region]:
    """Every marked table of a page, in order; an opening comment without its close is refused."""
    found, i = [], 0
    while i < len(lines):
        match = OPEN.match(lines[i])
        if match is None:
            i += 1
            continue
        where = f"{page}:{i + 1}"
        spec = parse_spec(match["spec"], where)
        end = next((j for j in range(i + 1, len(lines)) if lines[j] == CLOSE), None)
        if end is None or any(OPEN.match(line) for line in lines[i + 1:end]):
            raise MultiHyRLError(f"{where}: a results marker without its closing '{CLOSE}'")
        found.append(Region(spec, i + 1, end))
        i = end + 1
    return found


def render_page(text: str, page: str, root: Path) -> tuple[str, list[Difference]]:
    """The page with every marked table rewritten from its file, and the first difference of each table."""
    lines = text.split("\n")
    out, last, differences = [], 0, []
    for region in regions(lines, page):
        new = table(region.spec, root, f"{page}:{region.start}").split("\n")
        old = lines[region.start:region.end]
        if new != old:
            k = next((k for k, (a, b) in enumerate(zip(new, old, strict=False)) if a != b), min(len(new), len(old)))
            differences.append(Difference(page, region.start + k + 1, region.spec,
                                          new[k] if k < len(new) else "", old[k] if k < len(old) else ""))
        out += lines[last:region.start] + new
        last = region.end
    out += lines[last:]
    return "\n".join(out), differences


def _pages(pages: Sequence[str | Path] | None, root: Path) -> list[Path]:
    paths = [Path(p) for p in (pages or PAGES)]
    missing = [p for p in paths if not (root / p).is_file()]
    if missing:
        raise MultiHyRLError(f"no page {missing[0]} under {root} (run from the repository's root, or pass --root)")
    return paths


def check_pages(pages: Sequence[str | Path] | None = None, root: str | Path = ".") -> list[Difference]:
    """The first difference of every marked table whose page differs from its raw file (empty: all agree)."""
    root = Path(root)
    differences = []
    for page in _pages(pages, root):
        differences += render_page((root / page).read_text(), str(page), root)[1]
    return differences


def write_pages(pages: Sequence[str | Path] | None = None, root: str | Path = ".") -> list[Difference]:
    """Rewrite every marked table from its raw file; returns what differed before (each page is checked whole
    before any is written, so a bad marker leaves every page as it was)."""
    root = Path(root)
    rendered = [(page, *render_page((root / page).read_text(), str(page), root)) for page in _pages(pages, root)]
    for page, text, differences in rendered:
        if differences:
            (root / page).write_text(text)
    return [d for _, _, differences in rendered for d in differences]


# ----------------------------------------------------------------------------- documented commands run again
@dataclasses.dataclass(frozen=True)
class Rerun:
    """A documented command marked to be run again: its page and line, its words, its committed `--json` file."""

    page: str
    line: int  # 1-based
    argv: tuple[str, ...]  # without the leading `multihyrl`
    json: str


def reruns(lines: Sequence[str], page: str) -> list[Rerun]:
    """Every rerun marker of a page; one that is not `multihyrl ... --json PATH` is refused."""
    found = []
    for i, line in enumerate(lines):
        if (match := RERUN.match(line)) is None:
            continue
        words = shlex.split(match["command"])
        if not words or words[0] != "multihyrl" or "--json" not in words[:-1]:
            raise MultiHyRLError(f"{page}:{i + 1}: a rerun marker reads 'multihyrl COMMAND ... --json PATH', got "
                                 f"{match['command']!r}")
        found.append(Rerun(page, i + 1, tuple(words[1:]), words[words.index("--json") + 1]))
    return found


def compare_json(found, expected, where: str = "", rel: float = 1e-4) -> str | None:
    """The path of the first difference between two JSON values (None: the same), numbers within `rel`
    (relative, and absolute near 0), so that another CPU's last bits do not count."""
    if isinstance(expected, bool) or isinstance(found, bool) or isinstance(expected, str) or expected is None:
        return None if found == expected else f"{where or '/'}: {found!r} instead of {expected!r}"
    if isinstance(expected, (int, float)) and isinstance(found, (int, float)):
        ok = abs(found - expected) <= rel * max(1.0, abs(expected))
        return None if ok else f"{where or '/'}: {found!r} instead of {expected!r}"
    if isinstance(expected, dict) and isinstance(found, dict):
        if set(found) != set(expected):
            return f"{where or '/'}: keys {sorted(found)} instead of {sorted(expected)}"
        return next((d for k in expected if (d := compare_json(found[k], expected[k], f"{where}/{k}", rel))), None)
    if isinstance(expected, list) and isinstance(found, list):
        if len(found) != len(expected):
            return f"{where or '/'}: {len(found)} items instead of {len(expected)}"
        return next((d for i, (a, b) in enumerate(zip(found, expected)) if (d := compare_json(a, b, f"{where}/{i}",
                                                                                              rel))), None)
    return f"{where or '/'}: {found!r} instead of {expected!r}"


def rerun(marker: Rerun, root: Path) -> str | None:
    """Run a marked command from `root` (its `--json` to a temporary file); what differs from the committed
    file, or None."""
    committed = root / marker.json
    if not committed.is_file():
        raise MultiHyRLError(f"{marker.page}:{marker.line}: the committed file {marker.json} does not exist")
    with tempfile.TemporaryDirectory() as tmp:
        argv = list(marker.argv)
        argv[argv.index("--json") + 1] = str(Path(tmp) / "out.json")
        proc = subprocess.run([sys.executable, "-m", "multihyrl.cli", *argv, *(["--no-progress"] if
                              _takes_no_progress(argv) else [])], cwd=root, capture_output=True, text=True)
        if proc.returncode != 0:
            return f"exit {proc.returncode}: {proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ''}"
        found = json.loads((Path(tmp) / "out.json").read_text())
    return compare_json(found, json.loads(committed.read_text()))


def _takes_no_progress(argv: Sequence[str]) -> bool:
    return argv[0] in ("evaluate", "experiment", "falsify") and "--no-progress" not in argv


def rerun_pages(pages: Sequence[str | Path] | None = None, root: str | Path = ".", log=print) -> list[str]:
    """Run every marked command of the pages again; one line per command whose output differs from its file."""
    root = Path(root)
    failed = []
    for page in _pages(pages, root):
        for marker in reruns((root / page).read_text().split("\n"), str(page)):
            log(f"rerun {page}:{marker.line}: multihyrl {' '.join(marker.argv)}")
            if (difference := rerun(marker, root)) is not None:
                failed.append(f"{page}:{marker.line}: `multihyrl {' '.join(marker.argv)}` no longer gives "
                              f"{marker.json}: {difference}")
    return failed
