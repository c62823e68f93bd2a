"""`multihyrl results` (`multihyrl.results_page`): the results pages' generated tables, written from and checked
against the committed raw results."""

import json
from pathlib import Path

import pytest

from multihyrl.cli import main
from multihyrl.results_page import check_pages

ROOT = Path(__file__).resolve().parents[1]

SUMMARY = {"summary": [
    {"agent": "normal", "layout": "paper-8", "eps_p": 0.0, "eps_xi": 0.0, "reached": 9, "settled": 0, "stuck": 1,
     "collision": 0, "out_of_bounds": 0},
    {"agent": "normal", "layout": "paper-8", "eps_p": 0.2, "eps_xi": 0.0, "reached": 2, "settled": 3, "stuck": 4,
     "collision": 1, "out_of_bounds": 0}]}


def _page(tmp_path, marker="<!-- results: raw/x.json summary fields=agent,eps_p,stuck -->", body=""):
    (tmp_path / "raw").mkdir(exist_ok=True)
    (tmp_path / "raw" / "x.json").write_text(json.dumps(SUMMARY))
    page = tmp_path / "page.md"
    page.write_text(f"# Title\n\nProse before.\n\n{marker}\n{body}<!-- /results -->\n\nProse after, 141 failures.\n")
    return page


def test_a_table_that_drifted_from_its_file_is_named_then_rewritten_and_the_prose_is_left_alone(tmp_path, capsys):
    drifted = "| agent | eps_p | stuck |\n|---|---|---|\n| normal | 0.0 | 1 |\n| normal | 0.2 | 5 |\n"
    page = _page(tmp_path, body=drifted)
    args = ["results", "page.md", "--root", str(tmp_path)]
    assert main([*args, "--check"]) == 1
    err = capsys.readouterr().err
    assert "page.md:9:" in err and "'| normal | 0.2 | 4 |'" in err and "'| normal | 0.2 | 5 |'" in err
    assert "| normal | 0.2 | 5 |" in page.read_text()  # --check writes nothing
    assert main(args) == 0
    text = page.read_text()
    assert "| normal | 0.2 | 4 |" in text and "| normal | 0.2 | 5 |" not in text
    assert text.startswith("# Title\n\nProse before.\n\n") and text.endswith("Prose after, 141 failures.\n")
    assert main([*args, "--check"]) == 0


def test_the_failures_table_sums_each_agent_and_layout(tmp_path):
    page = _page(tmp_path, marker="<!-- results: raw/x.json failures -->")
    assert main(["results", "page.md", "--root", str(tmp_path)]) == 0
    rows = [line for line in page.read_text().splitlines() if line.startswith("| normal")]
    assert rows == ["| normal | paper-8 | 20 | 6 | 1 | 1 |"]  # 2 x 10 episodes; 1 + 5 failures, 1 without noise


def test_where_keeps_the_rows_that_match_every_condition(tmp_path):
    marker = "<!-- results: raw/x.json summary fields=eps_p,stuck where=agent:normal,eps_p:0.2 -->"
    page = _page(tmp_path, marker=marker)
    assert main(["results", "page.md", "--root", str(tmp_path)]) == 0
    assert [line for line in page.read_text().splitlines() if line.startswith("| 0")] == ["| 0.2 | 4 |"]


@pytest.mark.parametrize(("marker", "expected"), [
    ("<!-- results: raw/x.json pivot -->", "unknown table kind 'pivot'; kinds: summary, failures"),
    ("<!-- results: raw/none.json summary -->", "the results file raw/none.json does not exist"),
    ("<!-- results: raw/x.json summary fields=agent,speed -->", "has no column 'speed'"),
    ("<!-- results: raw/x.json -->", "a results marker reads 'SOURCE KIND [fields=A,B,...] [where="),
    ("<!-- results: raw/x.json summary where=speed:1 -->", "has no column 'speed' to select rows by"),
    ("<!-- results: raw/x.json summary where=agent -->", "where=COLUMN:VALUE"),
])
def test_a_bad_marker_is_refused_naming_its_line_and_nothing_is_written(tmp_path, capsys, marker, expected):
    page = _page(tmp_path, marker=marker)
    before = page.read_text()
    assert main(["results", "page.md", "--root", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "page.md:" in err and expected in err
    assert page.read_text() == before


def test_a_marker_without_its_close_is_refused(tmp_path, capsys):
    page = tmp_path / "page.md"
    page.write_text("<!-- results: raw/x.json summary -->\n| a |\n")
    assert main(["results", "page.md", "--root", str(tmp_path), "--check"]) == 2
    assert "page.md:1: a results marker without its closing '<!-- /results -->'" in capsys.readouterr().err


def test_the_committed_pages_agree_with_their_raw_files():
    """README.md and docs/RESULTS.md as committed: every generated table is what its JSON file gives."""
    differences = check_pages(root=ROOT)
    assert not differences, str(differences[0])


def _evaluation(agent, layout, counts):
    return {"layout": layout, "agent": agent, "seed": 0,
            "settings": [{"attack": attack, "counts": {"reached": 10 - f, "settled": 0, "stuck": f, "collision": 0,
                                                        "out_of_bounds": 0}} for attack, f in counts.items()]}


def test_several_evaluations_pool_per_agent_by_setting_or_by_layout_and_an_empty_pattern_is_refused(tmp_path):
    """`setting_failures` / `layout_failures` read every file of `|`-joined glob patterns (`evaluate --json`
    outputs) and sum each agent's failures per setting or per layout."""
    from multihyrl.errors import MultiHyRLError
    from multihyrl.results_page import TableSpec, table

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    docs = {"a/x-1.json": _evaluation("x", "L1", {"square(0,0)": 0, "square(0.2,0)": 2}),
            "a/x-2.json": _evaluation("x", "L2", {"square(0,0)": 1, "square(0.2,0)": 3}),
            "b/y-1.json": _evaluation("y", "L1", {"square(0,0)": 0, "square(0.2,0)": 0})}
    for name, doc in docs.items():
        (tmp_path / name).write_text(json.dumps(doc))
    by_setting = table(TableSpec("a/x-*.json|b/*.json", "setting_failures"), tmp_path, "here")
    assert by_setting.split("\n") == ["| agent | square(0,0) | square(0.2,0) | failures | episodes |",
                                      "|---|---|---|---|---|", "| `x` | 1 | 5 | 6 | 40 |", "| `y` | 0 | 0 | 0 | 20 |"]
    by_layout = table(TableSpec("a/*.json", "layout_failures"), tmp_path, "here")
    assert by_layout.split("\n")[2] == "| `x` | 2 | 4 | 6 | 40 |"
    with pytest.raises(MultiHyRLError, match="no results file matches c/"):
        table(TableSpec("a/*.json|c/*.json", "setting_failures"), tmp_path, "here")


def test_json_comparison_allows_the_last_bits_of_another_cpu_and_names_the_first_difference():
    from multihyrl.results_page import compare_json

    doc = {"a": [1, 2.0, {"b": "x"}], "c": 0.30051}
    assert compare_json(json.loads(json.dumps(doc)), doc) is None
    assert compare_json({"a": [1, 2.0 + 1e-7, {"b": "x"}], "c": 0.30051}, doc) is None
    assert compare_json({"a": [1, 2.5, {"b": "x"}], "c": 0.30051}, doc) == "/a/1: 2.5 instead of 2.0"
    assert compare_json({"a": [1, 2.0, {"b": "y"}], "c": 0.30051}, doc) == "/a/2/b: 'y' instead of 'x'"
    assert compare_json({"a": [1, 2.0], "c": 0.30051}, doc) == "/a: 2 items instead of 3"
    assert "keys" in compare_json({"a": [1, 2.0, {"b": "x"}]}, doc)


def test_a_marked_command_is_run_again_and_a_number_that_drifted_is_named(tmp_path, capsys):
    """`multihyrl results --rerun` runs each '<!-- rerun: multihyrl ... --json PATH -->' command and compares
    its output with the committed PATH: a tampered number is named with its path in the JSON, exit 1."""
    from multihyrl.results_page import reruns

    committed = json.loads((ROOT / "docs/results/band-rule/release/certify_band_0.57_paper-8.json").read_text())
    tampered = {**committed, "eps_star_lambda": committed["eps_star_lambda"] + 0.05}
    (tmp_path / "c.json").write_text(json.dumps(tampered))
    marker = "<!-- rerun: multihyrl sets certify --layout paper-8 --band 0.57 --json c.json -->"
    (tmp_path / "page.md").write_text(f"# Page\n\n{marker}\n")
    assert [m.argv[:2] for m in reruns([marker], "page.md")] == [("sets", "certify")]
    assert main(["results", "page.md", "--root", str(tmp_path), "--rerun"]) == 1
    err = capsys.readouterr().err
    assert "page.md:3:" in err and "/eps_star_lambda:" in err
    with pytest.raises(Exception, match="a rerun marker reads"):
        reruns(["<!-- rerun: multihyrl sets certify --layout paper-8 -->"], "page.md")


def test_the_documented_commands_marked_on_the_committed_pages_give_their_committed_files(capsys):
    assert main(["results", "--rerun", "--root", str(ROOT)]) == 0, capsys.readouterr().err


def test_falsify_records_give_a_row_each_with_the_broken_starts_by_outcome(tmp_path):
    from multihyrl.results_page import TableSpec, table

    doc = {"agent": "hybrid", "layout": "paper-8", "eps_p": 0.3, "eps_xi": 0.0, "starts": 3, "falsified": 2,
           "rollouts_per_start": 12.5, "seconds": 61.2,
           "per_start": [{"falsified": True, "outcome": "stuck"}, {"falsified": True, "outcome": "collision"},
                         {"falsified": False, "outcome": "reached"}]}
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "falsify.json").write_text(json.dumps(doc))
    lines = table(TableSpec("*/falsify.json", "falsified"), tmp_path, "here").split("\n")
    assert lines[2] == "| `hybrid` | paper-8 | 0.3 | 0.0 | 2 of 3 | 1 | 1 | 0 | 12.5 | 61 |"


def test_minimal_budget_records_give_the_starts_broken_within_each_budget_and_the_median(tmp_path):
    from multihyrl.results_page import TableSpec, table

    for name, median in (("a", None), ("b", 0.2)):
        (tmp_path / name).mkdir()
        doc = {"agent": "hybrid", "layout": "paper-8", "eps_xi": 0.0, "starts": 4, "grid": [0.1, 0.2],
               "broken_at": {"0.1": 1, "0.2": 1 if median is None else 3}, "median_minimal_eps_p": median}
        (tmp_path / name / "minimal_budget.json").write_text(json.dumps(doc))
    lines = table(TableSpec("*/minimal_budget.json", "minimal_budget"), tmp_path, "here").split("\n")
    assert lines[0] == ("| agent | layout | eps_xi | starts | broken within eps_p 0.1 | broken within eps_p 0.2 "
                        "| median minimal eps_p |")
    assert lines[2:] == ["| `hybrid` | paper-8 | 0.0 | 4 | 1 | 1 | above the grid |",
                         "| `hybrid` | paper-8 | 0.0 | 4 | 1 | 3 | 0.2 |"]
