"""End-to-end smoke runs of the CLI pipeline on small settings (shipped or authors' artefacts)."""

import json

import jax
import numpy as np
import pytest

from conftest import assert_figure
from multihyrl.artifacts import AGENTS, ROOT
from multihyrl.cli import main
from multihyrl.hybrid import partition as P
from multihyrl.hybrid.sets import from_arrays
from multihyrl.types import COUNTED, FAILURES


def test_evaluate_cli(tmp_path, capsys):
    out = tmp_path / "e.json"
    assert main(["evaluate", "--layout", "paper-4", "--agent", "authors-normal", "--noise", "0,0", "--noise",
                 "0.2,0", "--ics", "circle:7:8", "--json", str(out), "--plot", str(tmp_path / "e.png")]) == 0
    doc = json.loads(out.read_text())
    assert doc["layout"] == "paper-4" and [s["noise"] for s in doc["settings"]] == [[0.0, 0.0], [0.2, 0.0]]
    s = doc["settings"][0]
    assert sum(s["counts"].values()) == 8 and len(s["episodes"]) == 8
    assert set(s["episodes"][0]) >= {"outcome", "start", "final_position", "final_distance", "time", "path_length",
                                     "min_clearance", "u_r_sign_changes"}
    for setting in doc["settings"]:  # the summary is the episodes', counted by outcome name
        names = [e["outcome"] for e in setting["episodes"]]
        assert setting["counts"] == {o.label: names.count(o.label) for o in COUNTED}
        assert setting["success_rate"] == (names.count("reached") + names.count("settled")) / 8
    assert_figure(tmp_path / "e.png", min_width=600)  # two panels side by side


def test_evaluate_rejects_bad_input(tmp_path):
    assert main(["evaluate", "--layout", "paper-4", "--agent", "nope"]) == 2
    assert main(["evaluate", "--layout", "paper-4", "--agent", "authors-normal", "--noise", "0.1"]) == 2
    assert main(["evaluate", "--layout", "paper-4", "--agent", "authors-normal", "--ics", str(tmp_path / "x.csv")]) == 2


def test_hybrid_controller_runs(tmp_path):
    out = tmp_path / "h.json"
    assert main(["evaluate", "--layout", "paper-4", "--agent", "authors-hybrid", "--noise", "0.2,0",
                 "--ics", "circle:7:8", "--json", str(out)]) == 0
    s = json.loads(out.read_text())["settings"][0]
    assert "q_switches" in s["episodes"][0] and "mean_lambda_switches" in s


def test_hybrid_agent_spec(tmp_path):
    """hybrid:pi0=...,pi1=...,sets=... mixes policies and sets; a malformed spec is refused."""
    from multihyrl.agents import make_controller

    spec = f"hybrid:pi0=authors-pi0,pi1=authors-pi1,sets={ROOT / 'authors' / 'sets.npz'}"
    mixed, authors = make_controller(spec), make_controller("authors-hybrid")
    np.testing.assert_array_equal(mixed.sets.labels, authors.sets.labels)
    for a, b in zip(jax.tree.leaves((mixed.pi0, mixed.pi1)), jax.tree.leaves((authors.pi0, authors.pi1))):
        np.testing.assert_array_equal(a, b)
    assert main(["evaluate", "--layout", "paper-4", "--agent", spec, "--noise", "0,0", "--ics", "circle:7:4"]) == 0
    assert main(["evaluate", "--layout", "paper-4", "--agent", "hybrid:pi2=x", "--ics", "circle:7:4"]) == 2
    assert main(["evaluate", "--layout", "paper-4", "--agent", "hybrid:pi0=nope", "--ics", "circle:7:4"]) == 2


def test_hybrid_is_the_cluttered_pair_with_the_cap_and_its_parts_can_be_replaced(capsys):
    """`hybrid` (the default) = the shipped cluttered pi_0 / pi_1, the shipped sets and e_p capped at
    the training range of its starts (6 m); `hybrid-one-obstacle` the pair trained on the paper's one
    obstacle; the old name `hybrid-clutter` is refused with the new one."""
    from multihyrl.agents import make_controller
    from multihyrl.config import PAPER

    pi0, pi1 = (ROOT / "clutter" / f"pi{q}" / "agent.npz" for q in (0, 1))
    default, spelled = make_controller("hybrid"), make_controller(f"hybrid-one-obstacle:pi0={pi0},pi1={pi1},e_p_cap=6")
    assert default.e_p_cap == spelled.e_p_cap == PAPER.start_setpoint_max
    for a, b in zip(jax.tree.leaves((default.pi0, default.pi1, default.sets.labels)),
                    jax.tree.leaves((spelled.pi0, spelled.pi1, spelled.sets.labels))):
        np.testing.assert_array_equal(a, b)
    one_obstacle = make_controller("hybrid-one-obstacle")
    assert one_obstacle.e_p_cap == 0.0
    assert not np.array_equal(jax.tree.leaves(default.pi0)[0], jax.tree.leaves(one_obstacle.pi0)[0])
    assert make_controller("hybrid:e_p_cap=0,turn_band=0").e_p_cap == 0.0
    from multihyrl.robustness import band_of  # the robustness grid certifies the band of any MultiHyRL agent

    assert band_of("hybrid:band=0.5") == band_of("authors-hybrid:band=0.5") == 0.5 and band_of("normal") == 0
    assert main(["evaluate", "--layout", "paper-4", "--agent", "hybrid:pi3=x", "--ics", "circle:7:4"]) == 2
    capsys.readouterr()
    assert main(["evaluate", "--layout", "paper-4", "--agent", "hybrid-clutter", "--ics", "circle:7:4"]) == 2
    assert "'hybrid-clutter' is now called 'hybrid'" in capsys.readouterr().err


def test_select_ranks_pairs_by_their_failures(tmp_path):
    """`multihyrl select`: every (pi_0, pi_1) pair, its failures the same as `evaluate` gives the
    corresponding `hybrid:pi0=...,pi1=...` agent, rows sorted best first."""
    from multihyrl.agents import make_controller
    from multihyrl.artifacts import agent_path
    from multihyrl.experiments import select_hybrid
    from multihyrl.layouts import load
    from multihyrl.learning.checkpoint import read_sidecar
    from multihyrl.sim import SquareWave, evaluate, parse_ics

    noise = [(0.2, 0.0), (0.0, 0.3)]
    rows = select_hybrid(["authors-pi0", "pi0"], ["authors-pi1", "pi1"], ["paper-4"], noise, ics="circle:7:6",
                         progress=False)
    assert len(rows) == 4 and {(r["pi0"], r["pi1"]) for r in rows} == {(a, b) for a in ("authors-pi0", "pi0")
                                                                         for b in ("authors-pi1", "pi1")}
    assert [(r["failures"], r["collision"]) for r in rows] == sorted((r["failures"], r["collision"]) for r in rows)
    layout = load("paper-4")
    for r in rows:
        ev = evaluate(make_controller(f"hybrid:pi0={r['pi0']},pi1={r['pi1']}"), layout,
                      [SquareWave(*e) for e in noise], parse_ics("circle:7:6", layout.setpoint))
        failing = [o.label for o in FAILURES]
        assert r["failures"] == r["failures:paper-4"] == sum(r[k] for k in failing)
        assert r["failures"] == sum(sum(ev.counts(i)[k] for k in failing) for i in range(len(noise)))
        assert r["failures"] == int(np.isin(ev.raw.outcome, list(FAILURES)).sum())
    out = tmp_path / "sel.json"
    assert main(["select", "--pi0", "pi0", "--pi1", "pi1", "--layout", "paper-4", "--noise", "0.2,0", "--ics",
                 "circle:7:4", "--json", str(out), "--no-progress"]) == 0
    row = json.loads(out.read_text())["rows"][0]
    assert row["pi0"] == "pi0" and row["pi1_sha256"] == read_sidecar(agent_path("pi1"))["params_sha256"]
    from multihyrl.agents import expand_layouts, portable_layout_name

    val, hold = expand_layouts(["validation"]), expand_layouts(["holdout"])
    assert len(val) == len(hold) == 6 and not set(val) & set(hold) and expand_layouts(["paper-8"]) == ["paper-8"]
    recorded = [portable_layout_name(n) for n in hold]  # no install path in a record
    assert all(r.startswith("layouts/holdout/") for r in recorded) and portable_layout_name("paper-8") == "paper-8"
    assert portable_layout_name("/tmp/mine.json") == "/tmp/mine.json"
    assert main(["select", "--pi0", "nope", "--pi1", "pi1", "--layout", "paper-4", "--no-progress"]) == 2


def test_critical_points_cli(tmp_path):
    out = tmp_path / "cp.npz"
    assert main(["critical-points", "--agent", "authors-normal", "--iterations", "1", "--grid", "8", "--out", str(out),
                 "--no-progress"]) == 0
    info = json.loads(out.with_suffix(".json").read_text())
    assert info["agent"] == "authors-normal" and len(info["history"]) == 1 and info["config"]["grid"] == 8
    with np.load(out) as d:
        cp = d["critical_points"]
    assert len(cp) > 0 and np.all(cp[:, 0] < -2.0)  # in front of the obstacle at (-2, 0)


def test_partition_build_small():
    cfg = P.PartitionConfig(grid=60, cache_resolution=0.1, cache_extent=8.0)
    cp = np.array([[-4.0, 0.0], [-3.5, 0.1], [-4.5, -0.1], [-3.8, 0.2]])
    built = P.build(cp, cfg)
    assert built["stats"]["training_accuracy"] > 0.95 and built["stats"]["support_vectors"] > 0
    sets = from_arrays(built["labels"], cp, cfg, distance_extent=6.0)
    assert np.all(np.asarray(sets.label(cp)) == 2)


@pytest.mark.skipif(not AGENTS["normal"].exists(), reason="normal agent not shipped")
def test_check_normal_cli(tmp_path):
    out = tmp_path / "c.json"
    assert main(["check", "normal", "--episodes", "20", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    # the shipped agent reaches p* from 99.3% of 300 starts; a broken env, policy or loop gets near 0
    assert doc["episodes"] == 20 and doc["reached"] >= 0.95 and doc["touched_obstacle"] == 0.0
    assert round(doc["reached"] * 20) == doc["reached"] * 20


def test_arc_plot(tmp_path):
    out = tmp_path / "arc.png"
    assert main(["arc", "--layout", "paper-4", "--agent", "authors-hybrid", "--start=-7,0.3", "--out", str(out)]) == 0
    assert_figure(out)
    assert main(["arc", "--layout", "paper-4", "--agent", "authors-normal", "--start=-7,0", "--out", str(out)]) == 2


def test_trajectory_panels_widen_to_show_a_path_beyond_the_papers_frame(monkeypatch, tmp_path):
    from multihyrl import layouts, plots
    from multihyrl.agents import make_controller
    from multihyrl.sim import SimConfig, SquareWave, evaluate

    assert plots.view_extent(np.array([[1.0, -2.0]])) == plots.PANEL_EXTENT  # the paper's frame by default
    layout = layouts.load("canonical")
    starts = np.array([[9.5, 0.0, 0.0], [-3.0, 2.0, 0.0]], np.float32)  # the first starts beyond x = 8
    ev = evaluate(make_controller("normal"), layout, [SquareWave(0.0, 0.0)], starts,
                  cfg=SimConfig(horizon=4, record_trajectory=True))
    shown = {}
    monkeypatch.setattr(plots, "save_figure", lambda fig, out, **kw: shown.setdefault("axes", fig.axes) and out)
    plots.plot_evaluations([ev], tmp_path / "t.png")
    lo, hi = shown["axes"][0].get_xlim()
    assert hi >= 9.5 + 0.5 - 1e-6 and lo == -hi


def test_every_shipped_agent_loads_and_records_what_made_it():
    """Each name of `artifacts.AGENTS` loads (its sidecar matches its arrays), and this project's
    agents record the command, seed and steps that trained them."""
    from multihyrl.artifacts import load_policy
    from multihyrl.learning.checkpoint import read_sidecar

    for name, path in AGENTS.items():
        load_policy(name)
        if not name.startswith("authors-"):
            meta = read_sidecar(path)
            assert meta["command"].startswith("multihyrl ") and meta["steps"] > 0 and "seed" in meta, name


def test_each_agent_keeps_one_colour_across_figures():
    """`figures.agent_colours`: the normal agent red and the package's MultiHyRL blue wherever they appear, in
    any order; p*, the sets and the modes use none of the agents' colours."""
    from multihyrl import figures as F

    assert F.agent_colours(["normal", "hybrid"]) == ["tab:red", "tab:blue"]
    assert F.agent_colours(["hybrid:band=0.57", "normal"]) == ["tab:blue", "tab:red"]
    others = F.agent_colours(["authors-hybrid", "normal-noise", "hybrid", "hybrid:hysteresis=off"])
    assert others[2] == "tab:blue" and len(set(others)) == 4 and "tab:red" not in others
    assert not {F.SETPOINT["color"], *F.MODE_COLOURS} & set(F.AGENT_COLOURS)
