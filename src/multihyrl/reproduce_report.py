"""`DIR/report.md` of `multihyrl reproduce`: every stage's figure and table, the paper's claims
beside the numbers, and the wall time per stage (docs/METHOD.md §17)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

from . import report


def fine_tune_dirs(here: Path) -> list[Path]:
    """A pi stage's fine-tune folders `here/tune-K/`, in order of K."""
    found = [p for p in here.glob("tune-*") if p.name.removeprefix("tune-").isdigit()]
    return sorted(found, key=lambda p: int(p.name.removeprefix("tune-")))


PAPER_CLAIMS = {
    "check": "the normal agent reaches p* from the training starts (Sec. 3.2)",
    "fig3": "no noise: every start reaches p*; eps_p = 0.2: chattering, stuck in front of an obstacle (Fig. 3)",
    "fig6": "MultiHyRL reaches p* from every start under every setting; the normal agent: a select few stuck "
            "without noise, many with noise (Fig. 6)",
    "fig9": "MultiHyRL reaches p* for radii 0.4-0.9 with the sets of radius 0.5 (App. C.2)",
    "fig8": "MultiHyRL tracks the switching set point past moving obstacles under noise (App. C.1)",
    "random_layouts": "not in the paper (layouts nobody tuned on)",
    "random_layouts_away": "not in the paper (the same layouts, starts facing away from p*)",
    "ctf": "the MultiHyRL agent scores points easily against the normal agent under noise (App. C.3, Fig. 10)",
    "select": "not in the paper (a fixed rule among PPO seeds, on random layouts of its own seeds)",
    "pi_curve": "not in the paper (MultiHyRL from pi_q's snapshots along training, random layouts of other seeds)",
    "robustness": "not in the paper (adaptive attacks, docs/METHOD.md §15)",
}


def _read(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _image(out: Path, path: Path, alt: str) -> str:
    return f"![{alt}]({path.relative_to(out)})" if path.exists() else f"({alt}: no figure)"


def _agent_label(agent: str, out: Path) -> str:
    """`normal` / `hybrid` for the pipeline's own agents, the name for shipped ones."""
    if agent.startswith("hybrid:pi0=" + str(out)):
        rest = agent.split("sets=", 1)[1].partition(",")[2]
        return "hybrid (this run)" + (f" {rest}" if rest else "")
    if agent.startswith(str(out)):
        return "normal (this run)"
    return f"{agent} (shipped)"


def _grid_section(out: Path, stage: str, stems: list[str], by_layout: bool = True) -> list[str]:
    lines = []
    rows = []
    for stem in stems:
        doc = _read(out / stage / f"{stem}.json")
        if doc is None:
            continue
        summary = [{**r, "agent": _agent_label(r["agent"], out)} for r in doc["summary"]]
        seed = {"seed": doc["seed"]} if len(stems) > 1 else {}
        rows += [{**seed, **r} for r in report.failure_rows(summary, ("agent", "layout") if by_layout else ("agent",))]
    if rows:
        lines += [report.markdown_table(rows), ""]
    for stem in stems[:1]:
        lines += [_image(out, out / stage / f"{stem}.png", f"{stage} ({stem})") if by_layout else "", "",
                  f"Every outcome class per setting: [{stem}.md]({stage}/{stem}.md).", ""]
    return lines


def _ctf_section(out: Path) -> list[str]:
    """Each tournament's table (`ctf/ctf.md`, a compared agent's `ctf/NAME/ctf.md`) and game 0's frames."""
    lines = []
    for md in sorted((out / "ctf").rglob("ctf.md")):
        lines += [md.read_text(), "", _image(out, md.with_suffix(".png"), "capture the flag, game 0"), ""]
    return lines


def _pi_section(out: Path, q: int) -> list[str]:
    """pi_q's base run's training curve, then each fine-tune's (whose final weights MultiHyRL uses)."""
    lines = [_image(out, out / f"pi{q}" / "curve.png", f"pi_{q}'s training curve"), ""]
    for tune in fine_tune_dirs(out / f"pi{q}"):
        k = tune.name.removeprefix("tune-")
        lines += [f"Fine-tune {k} (from the weights before it; `{tune.relative_to(out)}/agent.json`):", "",
                  _image(out, tune / "curve.png", f"pi_{q}'s fine-tune {k}"), ""]
    return lines


def _selection_rule(out: Path) -> str:
    return (_read(out / "select" / "selection.json") or {}).get("rule", "(no selection.json)")


def stages_wall_time(records: dict[str, dict], with_continued: bool = False) -> float:
    """The stages' wall time: each group run side by side counts by its longest stage. `with_continued`:
    a continued training also counts the run it carried on (`continued_run_seconds`), so the sum is
    the chain's from nothing."""
    groups: dict[frozenset, float] = {}
    for name, r in records.items():
        group = frozenset([name, *r.get("side_by_side", [])])
        seconds = r["seconds"] + (r.get("continued_run_seconds", 0.0) if with_continued else 0.0)
        groups[group] = max(groups.get(group, 0.0), seconds)
    return sum(groups.values())


def _continued(record: dict) -> str:
    """A training stage's 'continued' cell: the update it carried on from and the earlier run's seconds."""
    if "continued_from_update" not in record:
        return ""
    earlier = record.get("continued_run_seconds")
    return f"update {record['continued_from_update']}" + ("" if earlier is None else f" (+{earlier:.1f} s before)")


def write_report(out: Path, cfg, records: dict[str, dict]) -> Path:
    """Write `out/report.md` from the stages' files."""
    lines = ["# multihyrl reproduce", "",
             f"Seed {cfg.seed}; configuration in [config.json](config.json), provenance (commit, hashes, machine) in "
             "[provenance.json](provenance.json).", "", "## Stages", ""]
    stage_rows = [{"stage": name, "seconds": r["seconds"], "this run": "ran" if r["ran"] else "cached",
                   "resumed": r.get("resumed", False), "continued from": _continued(r),
                   "side by side with": ", ".join(r.get("side_by_side", [])),
                   "key": r["key"][:12]} for name, r in records.items()]
    total, whole = stages_wall_time(records), stages_wall_time(records, with_continued=True)
    chain = f" With the runs the continued trainings carried on: {whole:.1f} s." if whole > total else ""
    lines += [report.markdown_table(stage_rows),
              "", f"Total wall time of the stages: {total:.1f} s "
              "(a cached stage shows the time it took when it ran; stages run side by side count once, "
              "by the longest; a resumed stage adds its earlier parts, each timed from its start to the last file it "
              "wrote)." + chain,
              ""]
    sections = {
        "normal": lambda: [_image(out, out / "normal" / "curve.png", "normal agent's training curve"), ""],
        "check": lambda: [f"`{json.dumps(_read(out / 'check' / 'check.json'))}`", ""],
        "critical": lambda: [_image(out, out / "critical" / "critical_points.png", "critical points"), ""],
        "partition": lambda: [f"`{json.dumps((_read(out / 'partition' / 'sets.json') or {}).get('stats'))}`", ""],
        "pi0": lambda: _pi_section(out, 0),
        "pi1": lambda: _pi_section(out, 1),
        "select": lambda: [f"The pair among the pi stages' seeds; rule: {_selection_rule(out)}", "",
                           *([(out / "select" / "selection.md").read_text(), ""]
                             if (out / "select" / "selection.md").exists() else [])],
        "fig3": lambda: _grid_section(out, "fig3", ["fig3"]),
        "fig6": lambda: _grid_section(out, "fig6", [f"fig6-seed{s}" for s in cfg.experiments.fig6_seeds]),
        "fig9": lambda: _grid_section(out, "fig9", ["fig9"]),
        "fig8": lambda: [_image(out, out / "fig8" / "fig8.png", "Fig. 8"), "",
                         "Tables: [fig8.md](fig8/fig8.md).", ""],
        "random_layouts": lambda: _grid_section(out, "random_layouts", ["random_layouts"], by_layout=False),
        "random_layouts_away": lambda: _grid_section(out, "random_layouts_away", ["random_layouts"], by_layout=False),
        "ctf": lambda: _ctf_section(out),
        "pi_curve": lambda: [_image(out, out / "pi_curve" / "pi_curve.png", "MultiHyRL along training"), "",
                             *([(out / "pi_curve" / "pi_curve.md").read_text(), ""]
                               if (out / "pi_curve" / "pi_curve.md").exists() else [])],
        "robustness": lambda: [_image(out, out / "robustness" / "robustness.png", "robustness"), "",
                               "Tables: [robustness.md](robustness/robustness.md).", ""],
    }
    for name in records:
        lines += [f"## {name}", ""]
        if name in PAPER_CLAIMS:
            lines += [f"Paper: {PAPER_CLAIMS[name]}.", ""]
        lines += sections[name]()
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


EXPORTED_ARTEFACTS = ("normal/agent.npz", "normal/agent.json", "critical/critical_points.npz",
                      "critical/critical_points.json", "partition/sets.npz", "partition/sets.json",
                      "pi0/agent.npz", "pi0/agent.json", "pi1/agent.npz", "pi1/agent.json",
                      "select/pi0/agent.npz", "select/pi0/agent.json", "select/pi1/agent.npz", "select/pi1/agent.json")
"""The run's agents, critical points and sets, copied with its report (`export_report`), with the
fine-tunes' agents (`piQ/tune-K/agent.*`)."""

_LINK = re.compile(r"\]\(([^)\s]+)\)")


def linked_files(out: Path, markdown: Path) -> set[Path]:
    """The files under `out` that `markdown` links to, and those their Markdown links to."""
    seen: set[Path] = set()
    todo = [markdown]
    while todo:
        page = todo.pop()
        for target in _LINK.findall(page.read_text()):
            path = (page.parent / target).resolve()
            if "://" in target or not path.is_file() or not path.is_relative_to(out.resolve()) or path in seen:
                continue
            seen.add(path)
            if path.suffix == ".md":
                todo.append(path)
    return seen


def export_report(out: str | Path, dest: str | Path) -> list[Path]:
    """Copy `out/report.md`, the files it links to, `config.json`, `provenance.json` and the
    run's agents and sets (`EXPORTED_ARTEFACTS`, the fine-tunes' agents) to `dest`, keeping their relative paths (the
    links keep working): what `docs/reproduce/` holds. Returns the copied files."""
    out, dest = Path(out), Path(dest)
    report_md = out / "report.md"
    if not report_md.is_file():
        raise FileNotFoundError(f"no report in '{out}': run `multihyrl reproduce --out {out}` first")
    files = {report_md.resolve(), *linked_files(out, report_md)}
    files |= {(out / name).resolve() for name in ("config.json", "provenance.json", *EXPORTED_ARTEFACTS)
              if (out / name).is_file()}
    files |= {(tune / name).resolve() for q in (0, 1) for tune in fine_tune_dirs(out / f"pi{q}")
              for name in ("agent.npz", "agent.json") if (tune / name).is_file()}
    copied = []
    for path in sorted(files):
        target = dest / path.relative_to(out.resolve())
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, target)
        copied.append(target)
    return copied
