"""`multihyrl reproduce` (docs/METHOD.md §17): the chain at `--quick` budgets, its cache, its
provenance, and a stage killed with SIGKILL resuming to the same result."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from multihyrl import reproduce as R
from multihyrl.cli import main
from multihyrl.errors import MultiHyRLError


def _quiet(_msg):
    pass


CURVE_PLOTS = {"calls": 0, "inside": 0, "most": 0}
"""The fixture's curve plots: how many, and the most drawn at once (`figures.FIGURE_LOCK`)."""


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """The whole chain at `--quick` budgets, once per module; its trainings' curve plots are counted
    (each held 50 ms longer, so that two drawn at once would overlap) for the thread-safety test."""
    import threading

    import multihyrl.learning.train as T

    real, guard = T.plot_curve, threading.Lock()

    def counted_plot(rows, out, title):
        with guard:
            CURVE_PLOTS["calls"] += 1
            CURVE_PLOTS["inside"] += 1
            CURVE_PLOTS["most"] = max(CURVE_PLOTS["most"], CURVE_PLOTS["inside"])
        time.sleep(0.05)
        real(rows, out, title)
        with guard:
            CURVE_PLOTS["inside"] -= 1

    out = tmp_path_factory.mktemp("reproduce")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(T, "plot_curve", counted_plot)
        assert main(["reproduce", "--quick", "--out", str(out), "--no-progress"]) == 0
    return out


def _ran(result):
    return [name for name, r in result["stages"].items() if r["ran"]]


def test_quick_run_writes_every_stage_with_its_key_and_hashes(quick):
    prov = json.loads((quick / "provenance.json").read_text())
    enabled = [s.name for s in R.STAGES if R._enabled(s, R.QUICK)]
    assert set(prov["stages"]) == set(enabled) == set(R.STAGE_NAMES) - {"select"}  # one PPO seed: no selection
    assert prov["config"] == R.QUICK.to_json()
    assert prov["format"] == R.FORMAT and prov["machine"]["cpus"] >= 1 and "cpu_model" in prov["machine"]
    for name, stage in prov["stages"].items():
        record = json.loads((quick / name / "stage.json").read_text())
        assert record["key"] == stage["key"]
        assert record["outputs"] == R.output_hashes(quick / name) and record["outputs"]
        assert not (quick / name / "running.json").exists()
    # a stage's recorded inputs are its upstream stages' output digests
    partition = json.loads((quick / "partition" / "stage.json").read_text())
    assert prov["stages"]["pi0"]["inputs"] == {"partition": R.outputs_digest(partition)}
    report = (quick / "report.md").read_text()
    for name in enabled:
        assert f"## {name}" in report


def test_quick_run_artefacts_load_and_record_what_made_them(quick):
    from multihyrl.agents import make_controller
    from multihyrl.artifacts import load_policy
    from multihyrl.hybrid.critical import load_critical_points
    from multihyrl.hybrid.sets import load, read_sets_sidecar
    from multihyrl.learning.checkpoint import read_sidecar

    ctx = R.Context(R.QUICK, quick)
    for name, seed in (("normal", 0), ("pi0", 0), ("pi1", 1)):
        load_policy(quick / name / "agent.npz")
        meta = read_sidecar(quick / name / "agent.npz")
        assert meta["seed"] == seed and meta["command"] == "multihyrl reproduce"
        assert meta["ppo_config"]["env"] == dataclasses.asdict(R.QUICK.env)
    sets_sha256 = read_sets_sidecar(quick / "partition" / "sets.npz")["sha256"]
    assert [read_sidecar(quick / q / "agent.npz")["sets_sha256"] for q in ("pi0", "pi1")] == [sets_sha256] * 2
    # the pi stages train among partner obstacles by default (docs/METHOD.md §12.3), and say so
    assert R.QUICK.pi0.clutter.max_partners == R.ReproduceConfig().pi1.clutter.max_partners == 3
    assert [read_sidecar(quick / q / "agent.npz")["clutter"] for q in ("pi0", "pi1")] == [
        R.QUICK.pi0.clutter.to_dict()] * 2
    for q in ("pi0", "pi1"):  # snapshot_every = 1 in --quick: one snapshot per update, each loads
        snapshots = sorted((quick / q / "snapshots").glob("*.npz"))
        assert [p.name for p in snapshots] == ["agent-u00001.npz", "agent-u00002.npz"]
        load_policy(snapshots[0])
    assert len(load_critical_points(quick / "critical" / "critical_points.npz")["critical_points"]) > 0
    load(quick / "partition" / "sets.npz")
    assert make_controller(ctx.agent("hybrid")).name.startswith("hybrid:pi0=")
    for stem in ("fig3/fig3", "fig6/fig6-seed0", "fig9/fig9", "random_layouts/random_layouts"):
        assert json.loads((quick / f"{stem}.json").read_text())["episodes"] > 0
    # pi_curve: the pair after update 1 (snapshots) and the final pair (update 2), 2 starts x 4 settings each
    rows = json.loads((quick / "pi_curve" / "pi_curve.json").read_text())["rows"]
    assert [(r["pi0_update"], r["pi1_update"]) for r in rows] == [(1, 1), (2, 2)]
    assert all(r["episodes"] == 8 for r in rows) and (quick / "pi_curve" / "pi_curve.png").exists()
    assert json.loads((quick / "pi_curve" / "pi_curve.json").read_text())["references"] == []


def test_pi_curve_draws_the_compare_agents_on_the_same_episodes(quick, tmp_path):
    import shutil

    copy = tmp_path / "compare"
    shutil.copytree(quick, copy)
    x = dataclasses.replace(R.QUICK.experiments, compare=("hybrid",), fig6_seeds=(), ctf_games=0,
                            random_layouts=dataclasses.replace(R.QUICK.experiments.random_layouts, n_layouts=0),
                            random_layouts_away=dataclasses.replace(R.QUICK.experiments.random_layouts, n_layouts=0))
    result = R.reproduce(copy, dataclasses.replace(R.QUICK, experiments=x), until="pi_curve", progress=False,
                         log=_quiet)
    assert _ran(result) == ["fig8", "pi_curve"]  # the shipped agent joins App. C.1 and the curve's grid, nothing else
    doc = json.loads((copy / "pi_curve" / "pi_curve.json").read_text())
    assert [r["agent"] for r in doc["references"]] == ["hybrid"] and doc["references"][0]["episodes"] == 8
    assert doc["rows"] == json.loads((quick / "pi_curve" / "pi_curve.json").read_text())["rows"]
    assert "The `compare` agents" in (copy / "pi_curve" / "pi_curve.md").read_text()


def test_fine_tunes_train_pi_q_further_from_the_base_runs_weights_and_make_the_pipelines_hybrid(quick, tmp_path):
    """`HybridTraining.fine_tunes` (the fixture's: two per pi_q, as by default): each a `train hybrid` run
    from the previous run's final weights in `piQ/tune-K/`, with its episode distribution and seed offset
    in the sidecar; MultiHyRL then uses the last one's weights. Other fine-tunes continue the base run
    (not trained again): a changed one and those after it train again, the others resume at their end;
    none drops the tune folders; a rerun is cached."""
    import shutil

    from multihyrl.learning.checkpoint import read_sidecar
    from multihyrl.learning.train import read_curve

    for q in (0, 1):
        base = read_sidecar(quick / f"pi{q}" / "agent.npz")
        first, second = (read_sidecar(quick / f"pi{q}" / f"tune-{k}" / "agent.npz") for k in (1, 2))
        assert first["init_sha256"] == base["params_sha256"] and second["init_sha256"] == first["params_sha256"]
        assert (first["seed"], second["seed"]) == (q + 40, q + 50) and second["pursuit"]["fraction"] == 0.5
        assert (second["far_start_fraction"], second["far_start_heading"]) == (0.25, "away") and second["steps"] == 512
    assert R.Context(R.QUICK, quick).agent("hybrid").startswith(
        f"hybrid:pi0={quick / 'pi0' / 'tune-2' / 'agent.npz'},pi1={quick / 'pi1' / 'tune-2' / 'agent.npz'},")
    copy = tmp_path / "tuned"
    shutil.copytree(quick, copy)
    sha = {(q, k): read_sidecar(copy / f"pi{q}" / k / "agent.npz")["params_sha256"]
           for q in (0, 1) for k in ("", "tune-1", "tune-2")}
    tunes = R.QUICK.pi0.fine_tunes
    other = dataclasses.replace(R.QUICK, pi0=dataclasses.replace(
        R.QUICK.pi0, fine_tunes=(tunes[0], dataclasses.replace(tunes[1], seed_offset=60))))
    result = R.reproduce(copy, other, until="pi1", progress=False, log=_quiet)
    assert _ran(result) == ["pi0"] and result["stages"]["pi0"]["continued_from_update"] == R.QUICK.pi0.ppo.n_updates
    now = {k: read_sidecar(copy / "pi0" / k / "agent.npz") for k in ("", "tune-1", "tune-2")}
    assert [now[k]["params_sha256"] == sha[0, k] for k in ("", "tune-1", "tune-2")] == [True, True, False]
    assert now["tune-2"]["seed"] == 60
    curve = lambda d: read_curve(d / "pi0" / "tune-1" / "curve.csv")  # noqa: E731
    assert curve(copy) == curve(quick)  # tune-1 resumed at its end (trained again, its wall times would differ)
    assert _ran(R.reproduce(copy, other, until="pi1", progress=False, log=_quiet)) == []
    none = dataclasses.replace(R.QUICK, pi0=dataclasses.replace(R.QUICK.pi0, fine_tunes=()),
                               pi1=dataclasses.replace(R.QUICK.pi1, fine_tunes=()))
    assert _ran(R.reproduce(copy, none, until="pi1", progress=False, log=_quiet)) == ["pi0", "pi1"]
    assert not list(copy.glob("pi*/tune-*")) and all(
        read_sidecar(copy / f"pi{q}" / "agent.npz")["params_sha256"] == sha[q, ""] for q in (0, 1))
    assert R.Context(none, copy).agent("hybrid").startswith(
        f"hybrid:pi0={copy / 'pi0' / 'agent.npz'},pi1={copy / 'pi1' / 'agent.npz'},")
    # a config file spells them as arrays of tables, or none as an empty array
    path = tmp_path / "tunes.toml"
    path.write_text('[[pi0.fine_tunes]]\nsteps = 512\nseed_offset = 40\npursuit = {fraction = 0.5}\n'
                    'far_start_fraction = 0.25\nfar_start_heading = "away"\n[pi1]\nfine_tunes = []\n')
    loaded = R.load_config(path, quick=True)
    assert (loaded.pi0.fine_tunes, loaded.pi1.fine_tunes) == (tunes[:1], ())
    assert R.ReproduceConfig().pi0.fine_tunes == R.SHIPPED_FINE_TUNES == R.ReproduceConfig().pi1.fine_tunes


def test_a_fine_tunes_sway_is_read_from_a_config_file_and_keyed_only_when_it_sways(tmp_path):
    """`FineTune.sway` (docs/METHOD.md §12.8) loads from TOML, is checked, and a still one leaves the key
    as it was before the field existed."""
    from multihyrl.hybrid.policies import Sway

    path = tmp_path / "sway.toml"
    path.write_text('[[pi0.fine_tunes]]\nsteps = 512\nseed_offset = 40\nsway = {fraction = 0.5, max_amplitude = 0.8}\n')
    training = R.load_config(path, quick=True).pi0
    assert training.fine_tunes[0].sway == Sway(fraction=0.5, max_amplitude=0.8)
    assert R._training_key(training)["fine_tunes"][0]["sway"]["fraction"] == 0.5
    still = dataclasses.replace(training, fine_tunes=(dataclasses.replace(training.fine_tunes[0], sway=Sway()),))
    record = R._training_key(still)["fine_tunes"][0]
    assert "sway" not in record and record["steps"] == 512 and record["seed_offset"] == 40
    path.write_text('[[pi0.fine_tunes]]\nsteps = 512\nseed_offset = 40\nsway = {fraction = 1.5}\n')
    with pytest.raises((ValueError, R.MultiHyRLError), match="sway fraction"):
        R.load_config(path, quick=True)


def test_rerun_is_cached_and_a_changed_setting_reruns_only_what_depends_on_it(quick):
    t0 = time.perf_counter()
    result = R.reproduce(quick, R.QUICK, progress=False, log=_quiet)
    assert _ran(result) == [] and time.perf_counter() - t0 < 60
    result = R.reproduce(quick, dataclasses.replace(R.QUICK, check_episodes=8), progress=False, log=_quiet)
    assert _ran(result) == ["check"]
    # an edited output is not trusted: that stage runs again (here back to the fixture's settings)
    (quick / "check" / "check.json").write_text("{}")
    result = R.reproduce(quick, R.QUICK, progress=False, log=_quiet)
    assert _ran(result) == ["check"] and json.loads((quick / "check" / "check.json").read_text())["episodes"] == 16
    result = R.reproduce(quick, R.QUICK, start_from="check", until="check", progress=False, log=_quiet)
    assert _ran(result) == ["check"] and list(result["stages"]) == ["normal", "check"]


def test_stage_keys_follow_settings_and_inputs():
    stage = {s.name: s for s in R.STAGES}
    base = R.stage_key(stage["pi0"], R.QUICK, {"partition": "a"})
    assert base == R.stage_key(stage["pi0"], R.QUICK, {"partition": "a"})
    assert base != R.stage_key(stage["pi0"], R.QUICK, {"partition": "b"})
    other = dataclasses.replace(R.QUICK, pi0=dataclasses.replace(R.QUICK.pi0, set_barrier="outside"))
    assert base != R.stage_key(stage["pi0"], other, {"partition": "a"})
    assert R.stage_key(stage["pi1"], R.QUICK, {"partition": "a"}) == R.stage_key(stage["pi1"], other,
                                                                                  {"partition": "a"})
    env = dataclasses.replace(R.QUICK, env=R.QUICK.env.replace(obstacle_radius=0.6))
    assert R.stage_key(stage["partition"], R.QUICK, {}) != R.stage_key(stage["partition"], env, {})
    # checkpointing does not change a result, so it is not part of any key
    assert base == R.stage_key(stage["pi0"], dataclasses.replace(R.QUICK, checkpoint_every=7), {"partition": "a"})
    # the key a raised budget continues: the same for every total_steps, not for other settings
    longer = dataclasses.replace(R.QUICK, pi0=dataclasses.replace(R.QUICK.pi0, ppo=R.QUICK.pi0.ppo.replace(
        total_steps=10 * R.QUICK.pi0.ppo.total_steps)))
    assert base != R.stage_key(stage["pi0"], longer, {"partition": "a"})
    assert (R.stage_key(stage["pi0"], longer, {"partition": "a"}, budget=False)
            == R.stage_key(stage["pi0"], R.QUICK, {"partition": "a"}, budget=False)
            != R.stage_key(stage["pi0"], other, {"partition": "a"}, budget=False))


def test_the_turn_band_reaches_every_multihyrl_agent_and_the_evaluation_keys_only():
    """`experiments.turn_band` (docs/METHOD.md §10.1) is in the specs of the pipeline's MultiHyRL and
    of the compare agents, and in the keys of the stages that evaluate them, not of the trainings."""
    from multihyrl.agents import make_controller

    assert R.QUICK.experiments.e_p_cap == R.ReproduceConfig().experiments.e_p_cap == 6.0  # the default `hybrid`'s
    banded = dataclasses.replace(R.QUICK, experiments=dataclasses.replace(R.QUICK.experiments, turn_band=0.25,
                                                                          e_p_cap=0.0))
    ctx = R.Context(banded, Path("run"))
    # the pipeline's own MultiHyRL spells out its cap (0) where the `hybrid` family's default (6 m) differs
    assert ctx.agent("hybrid").endswith(",turn_band=0.25,e_p_cap=0")
    assert ctx.agent("hybrid:hysteresis=off").endswith("hysteresis=off,turn_band=0.25,e_p_cap=0")
    compared = dataclasses.replace(banded, experiments=dataclasses.replace(
        banded.experiments, compare=("hybrid", "authors-hybrid", "normal")))
    # so do the compared agents, each against its own family's defaults
    assert R.compare_of(compared) == ("hybrid:turn_band=0.25,e_p_cap=0", "authors-hybrid:turn_band=0.25", "normal")
    assert make_controller("authors-hybrid:turn_band=0.25").turn_band == 0.25
    capped = dataclasses.replace(banded, experiments=dataclasses.replace(banded.experiments, e_p_cap=6.0))
    assert R.Context(capped, Path("run")).agent("hybrid").endswith(",turn_band=0.25")  # the family's cap
    capped_compared = dataclasses.replace(compared, experiments=dataclasses.replace(compared.experiments, e_p_cap=6.0))
    assert R.compare_of(capped_compared)[:2] == ("hybrid:turn_band=0.25", "authors-hybrid:turn_band=0.25,e_p_cap=6")
    stage = {s.name: s for s in R.STAGES}
    for name in ("pi0", "critical"):
        assert R.stage_key(stage[name], R.QUICK, {}) == R.stage_key(stage[name], banded, {}) \
            == R.stage_key(stage[name], capped, {})
    for name in ("fig6", "fig9", "fig8", "random_layouts", "pi_curve", "robustness"):
        keys = {R.stage_key(stage[name], c, {}) for c in (R.QUICK, banded, capped)}
        assert len(keys) == 3, name

def test_paper_ics_reach_the_paper_figures_keys_only_when_not_the_papers():
    """`experiments.paper_ics`: the starts of fig3 / fig6 / fig9 (`--quick` uses a few circle starts); in
    those stages' keys only when not "paper", so that the default run's keys stay what they were."""
    stage = {s.name: s for s in R.STAGES}
    papers = dataclasses.replace(R.QUICK, experiments=dataclasses.replace(R.QUICK.experiments, paper_ics="paper"))
    assert R._starts_key(papers) == () and R._starts_key(R.QUICK) == ("circle:7:4",)
    assert R.ReproduceConfig().experiments.paper_ics == "paper"
    for name in ("fig3", "fig6", "fig9"):
        assert R.stage_key(stage[name], R.QUICK, {}) != R.stage_key(stage[name], papers, {}), name
    for name in ("fig8", "random_layouts", "robustness", "pi0"):
        assert R.stage_key(stage[name], R.QUICK, {}) == R.stage_key(stage[name], papers, {}), name


def test_pi_seeds_and_the_selection_rule(tmp_path):
    cfg = dataclasses.replace(R.QUICK, seed=5, pi_seeds=3)
    assert R.pi_seeds(cfg, 0) == (5, 7, 9) and R.pi_seeds(cfg, 1) == (6, 8, 10)
    ctx = R.Context(cfg, Path("run"))
    assert R.pi_dir(ctx, 0, 5) == Path("run/pi0") and R.pi_dir(ctx, 1, 8) == Path("run/pi1/seed-8")
    rows = [{"pi0_seed": 0, "pi1_seed": 1, "facing_failures": 3, "collision": 1},
            {"pi0_seed": 2, "pi1_seed": 1, "facing_failures": 9, "collision": 0},
            {"pi0_seed": 0, "pi1_seed": 3, "facing_failures": 9, "collision": 0},
            {"pi0_seed": 0, "pi1_seed": 5, "facing_failures": 12, "collision": 0}]
    assert R.selection_rule(rows) == rows[2]  # no collision first, then failures facing p*, then the lowest seeds
    stage = {s.name: s for s in R.STAGES}
    # one seed keeps the pi stages' keys of before; more seeds change them and enable `select`
    assert R._seeds_key(R.QUICK) == () and R._seeds_key(cfg) == (3,)
    assert R.stage_key(stage["pi0"], R.QUICK, {}) != R.stage_key(stage["pi0"], cfg, {})
    assert not R._enabled(stage["select"], R.QUICK) and R._enabled(stage["select"], cfg)
    with pytest.raises(MultiHyRLError, match="pi_seeds must be at least 1"):
        R.reproduce(tmp_path / "run", dataclasses.replace(R.QUICK, pi_seeds=0), log=_quiet)
    assert not (tmp_path / "run").exists()  # refused before anything is written


def test_select_scores_every_pair_and_hands_the_chosen_one_downstream(quick, tmp_path):
    """`select` on a copy of the quick run whose second seeds are copies of the first (their
    trainings are the pi stages' and tested there): every pair on both harnesses, the rule's pick
    copied to select/, and `Context.agent` pointing at it."""
    import shutil

    sha = R.file_sha256
    copy = tmp_path / "select"
    shutil.copytree(quick, copy)
    cfg = dataclasses.replace(R.QUICK, pi_seeds=2, selection=R.SelectionConfig(
        layouts=R.RandomLayoutsConfig(n_layouts=1, first_seed=6001, ics="circle:7:2"),
        away_ics="circle:7:2:0:3.141592653589793"))
    ctx = R.Context(cfg, copy, progress=False)
    for q, seed in ((0, 2), (1, 3)):  # the final weights (the last fine-tune's) of the first seed
        R.final_pi(ctx, q, seed).mkdir(parents=True)
        for name in ("agent.npz", "agent.json"):
            shutil.copy2(R.final_pi(ctx, q, q) / name, R.final_pi(ctx, q, seed) / name)
    ctx.dir("select").mkdir()
    R.run_select(ctx)
    doc = json.loads((copy / "select" / "selection.json").read_text())
    assert [(r["pi0_seed"], r["pi1_seed"]) for r in doc["rows"]] == [(0, 1), (0, 3), (2, 1), (2, 3)]
    assert all(r["facing_failures"] + r["away_failures"] == r["failures"] for r in doc["rows"])
    assert doc["chosen"] == R.selection_rule(doc["rows"])
    for q, key in ((0, "pi0_seed"), (1, "pi1_seed")):
        chosen = R.final_pi(ctx, q, doc["chosen"][key]) / "agent.npz"
        assert sha(copy / "select" / f"pi{q}" / "agent.npz") == sha(chosen)
    assert ctx.agent("hybrid").startswith(f"hybrid:pi0={copy / 'select' / 'pi0' / 'agent.npz'},")
    names = lambda cfg, until=None: [[s.name for s in b] for b in R._batches(cfg, until)]  # noqa: E731
    groups = names(R.QUICK)
    assert ["pi0", "pi1"] in groups and ["normal"] in groups  # normal's successors read its output
    assert all(len(b) == 1 for b in groups if b != ["pi0", "pi1"])
    assert ["pi0"] in names(R.QUICK, until="pi0") and ["pi1"] not in names(R.QUICK, until="pi0")
    in_turn = names(dataclasses.replace(R.QUICK, side_by_side=1))
    assert all(len(b) == 1 for b in in_turn) and sum(in_turn, []) == sum(groups, [])
    with pytest.raises(MultiHyRLError, match="side_by_side"):
        R.reproduce("unused", dataclasses.replace(R.QUICK, side_by_side=0), log=_quiet)


def test_trainings_side_by_side_give_what_they_give_in_turn(quick, tmp_path):
    """The fixture trained pi0 and pi1 in two threads; one after the other gives the same bits (the base
    runs; their fine-tunes are trained the same way)."""
    import shutil

    from multihyrl.learning.checkpoint import read_sidecar

    copy = tmp_path / "in_turn"
    shutil.copytree(quick, copy)
    for q in ("pi0", "pi1"):
        assert json.loads((quick / q / "stage.json").read_text())["side_by_side"] == [{"pi0": "pi1", "pi1": "pi0"}[q]]
    in_turn = dataclasses.replace(R.QUICK, side_by_side=1, pi0=dataclasses.replace(R.QUICK.pi0, fine_tunes=()),
                                  pi1=dataclasses.replace(R.QUICK.pi1, fine_tunes=()))
    for q in ("pi0", "pi1"):
        result = R.reproduce(copy, in_turn, start_from=q, until=q, progress=False, log=_quiet)
        assert _ran(result) == [q] and "side_by_side" not in result["stages"][q]
        sha = [read_sidecar(d / q / "agent.npz")["params_sha256"] for d in (copy, quick)]
        assert sha[0] == sha[1]


def test_config_file_toml_and_json(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text('seed = 3\n[env]\nn_res = 32\n[pi1]\nset_barrier = "outside"\n[pi1.ppo]\nn_epochs = 4\n'
                    '[pi0.clutter]\nmax_partners = 0\n')
    cfg = R.load_config(toml, quick=True)
    assert (cfg.seed, cfg.env.n_res, cfg.pi1.set_barrier, cfg.pi1.ppo.n_epochs) == (3, 32, "outside", 4)
    assert (cfg.pi0.clutter.max_partners, cfg.pi1.clutter.max_partners) == (0, 3)  # the paper's task for pi_0
    assert cfg.pi1.ppo.n_steps == R.QUICK.pi1.ppo.n_steps  # untouched fields keep the base's
    assert R.load_config(toml, seed=5).seed == 5
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"env": {"n_pixels": 3}}))
    with pytest.raises(MultiHyRLError, match="n_pixels"):
        R.load_config(bad)
    bad.write_text(json.dumps({"pi0": {"clutter": {"max_partners": -1}}}))
    with pytest.raises(MultiHyRLError, match="max_partners"):
        R.load_config(bad)
    bad.write_text("[1, 2]")
    with pytest.raises(MultiHyRLError, match="table of fields"):
        R.load_config(bad)
    with pytest.raises(MultiHyRLError, match="cannot read"):
        R.load_config(tmp_path / "missing.toml")
    with pytest.raises(MultiHyRLError, match="no stage"):
        R.reproduce(tmp_path / "x", R.QUICK, until="nope", log=_quiet)


def test_training_stage_killed_with_sigkill_resumes_to_the_same_agent(quick, tmp_path):
    from multihyrl.learning.checkpoint import read_sidecar

    killed = tmp_path / "killed"
    cmd = [sys.executable, "-m", "multihyrl.cli", "reproduce", "--quick", "--until", "normal", "--out", str(killed),
           "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    run_json = killed / "normal" / "checkpoint" / "run.json"  # written after the first of 6 updates
    deadline = time.time() + 300
    while not run_json.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert (killed / "normal" / "running.json").exists() and not (killed / "normal" / "stage.json").exists()
    resumed = R.reproduce(killed, R.QUICK, until="normal", progress=False, log=_quiet)["stages"]["normal"]
    assert resumed["ran"] and resumed["resumed"]
    # its seconds count the killed part too: from its start to the checkpoint it had written
    assert 0 < resumed["earlier_parts_seconds"] < resumed["seconds"]
    # the same agent as the uninterrupted run of the fixture
    sha = [read_sidecar(d / "normal" / "agent.npz")["params_sha256"] for d in (killed, quick)]
    assert sha[0] == sha[1]
    assert resumed["key"] == json.loads((quick / "normal" / "stage.json").read_text())["key"]


def test_the_report_counts_continued_trainings_with_the_runs_they_carried_on():
    """Side by side counts by the longest; `with_continued` adds each continued run's earlier seconds."""
    from multihyrl.reproduce_report import _continued, stages_wall_time

    tune = {"continued_from_update": 3}
    records = {"normal": {"seconds": 10.0},
               "pi0": {"seconds": 5.0, "side_by_side": ["pi1"], **tune, "continued_run_seconds": 20.0},
               "pi1": {"seconds": 6.0, "side_by_side": ["pi0"], **tune, "continued_run_seconds": 18.0}}
    assert stages_wall_time(records) == 16.0 and stages_wall_time(records, with_continued=True) == 35.0
    assert _continued(records["pi0"]) == "update 3 (+20.0 s before)" and _continued(records["normal"]) == ""
    assert _continued({"continued_from_update": 7}) == "update 7"


def test_a_resumed_stage_counts_its_earlier_parts(tmp_path):
    """`earlier_parts_seconds`: the parts before the last as counted, plus the last from its start to
    the newest file it wrote; running.json itself does not count, and an unreadable start adds nothing."""
    started = time.time() - 100
    running = {"started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)), "earlier_parts_seconds": 5.0}
    (tmp_path / "checkpoint").mkdir()
    for name, age in (("checkpoint/run.json", 60), ("curve.csv", 70), ("running.json", 0)):
        (tmp_path / name).write_text("{}")
        os.utime(tmp_path / name, (time.time() - age,) * 2)
    assert R.earlier_parts_seconds(tmp_path, running) == pytest.approx(5 + 40, abs=1.5)
    assert R.earlier_parts_seconds(tmp_path, {"started": "yesterday", "earlier_parts_seconds": 5.0}) == 5.0
    assert R.earlier_parts_seconds(tmp_path / "checkpoint", {**running, "earlier_parts_seconds": 0}) == \
        pytest.approx(40, abs=1.5)


def test_failure_rows_pool_settings_per_group():
    from multihyrl import report
    from multihyrl.types import COUNTED

    zero = {o.label: 0 for o in COUNTED}
    rows = [{**zero, "agent": "a", "layout": "x", "eps_p": 0.0, "eps_xi": 0.0, "reached": 9, "stuck": 1},
            {**zero, "agent": "a", "layout": "x", "eps_p": 0.2, "eps_xi": 0.0, "reached": 7, "collision": 3},
            {**zero, "agent": "a", "layout": "y", "eps_p": 0.2, "eps_xi": 0.0, "settled": 10}]
    by_layout = report.failure_rows(rows)
    assert by_layout[0] == {"agent": "a", "layout": "x", "episodes": 20, "failures": 4, "collision": 3,
                            "failures_without_noise": 1}
    assert report.failure_rows(rows, ("agent",)) == [{"agent": "a", "episodes": 30, "failures": 4, "collision": 3,
                                                      "failures_without_noise": 1}]


def test_export_copies_the_report_with_everything_it_links_to(quick, tmp_path):
    from multihyrl.reproduce_report import EXPORTED_ARTEFACTS, export_report, linked_files

    dest = tmp_path / "docs_reproduce"
    assert main(["reproduce", "--quick", "--out", str(quick), "--no-progress", "--export", str(dest)]) == 0
    linked = linked_files(quick, quick / "report.md")
    assert any(p.suffix == ".png" for p in linked) and any(p.suffix == ".md" for p in linked)
    for path in linked:  # every link of the copy resolves inside the copy
        assert (dest / path.relative_to(quick.resolve())).is_file()
    chosen = [name for name in EXPORTED_ARTEFACTS if name.startswith("select/")]  # only with pi_seeds > 1
    tunes = [f"pi{q}/tune-{k}/agent.{x}" for q in (0, 1) for k in (1, 2) for x in ("npz", "json")]  # MultiHyRL's
    for name in ("report.md", "config.json", "provenance.json", *set(EXPORTED_ARTEFACTS) - set(chosen), *tunes):
        assert (dest / name).read_bytes() == (quick / name).read_bytes()
    assert "pi0/tune-2/curve.png" in (quick / "report.md").read_text()
    assert chosen and not any((dest / name).exists() for name in chosen)
    assert not list(dest.rglob("checkpoint"))
    with pytest.raises(FileNotFoundError, match="no report"):
        export_report(tmp_path / "nothing", dest)


def test_a_raised_budget_continues_the_training_and_a_lowered_one_starts_over(quick, tmp_path):
    """The normal agent to 3 updates, then to the fixture's 6: the run continues from update 3 and
    ends with the fixture's bits; back to 3, the folder is wiped and the 3-update agent comes back."""
    from multihyrl.errors import CheckpointError
    from multihyrl.learning.checkpoint import read_sidecar
    from multihyrl.learning.train import run_training

    out = tmp_path / "budget"
    short = dataclasses.replace(R.QUICK, normal=R.QUICK.normal.replace(total_steps=3 * 4 * 128))
    sha = lambda d: read_sidecar(d / "normal" / "agent.npz")["params_sha256"]  # noqa: E731
    first = R.reproduce(out, short, until="normal", progress=False, log=_quiet)["stages"]["normal"]
    assert first["ran"] and "continued_from_update" not in first
    sha3 = sha(out)
    longer = R.reproduce(out, R.QUICK, until="normal", progress=False, log=_quiet)["stages"]["normal"]
    assert longer["ran"] and longer["continued_from_update"] == 3 and not longer["resumed"]
    assert longer["continued_run_seconds"] == first["seconds"]  # the report's chain counts the run it carried on
    assert sha(out) == sha(quick) and longer["key"] == json.loads((quick / "normal" / "stage.json").read_text())["key"]
    rows = (out / "normal" / "curve.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == [1, 2, 3, 4, 5, 6]
    # a training may not be resumed with fewer updates than its checkpoint holds
    with pytest.raises(CheckpointError, match="past this command's 3 updates"):
        run_training(R.Context(short, out).ppo(short.normal), 0, out / "normal", resume=True, progress=False)
    again = R.reproduce(out, short, until="normal", progress=False, log=_quiet)["stages"]["normal"]
    assert again["ran"] and "continued_from_update" not in again and sha(out) == sha3


def test_trainings_side_by_side_never_draw_their_curves_at_once(quick):
    """matplotlib is not thread-safe: the fixture's two trainings, run side by side, drew their curves
    in turn (figures.FIGURE_LOCK)."""
    assert json.loads((quick / "pi0" / "stage.json").read_text())["side_by_side"] == ["pi1"]
    assert CURVE_PLOTS["calls"] >= 3 and CURVE_PLOTS["inside"] == 0  # normal's, then pi0's and pi1's
    assert CURVE_PLOTS["most"] == 1


def test_a_failed_training_side_by_side_is_logged_at_once_and_raised_after_the_others(tmp_path):
    finished = []

    def fails(ctx):
        raise RuntimeError("boom")

    def slow(ctx):
        time.sleep(0.5)
        finished.append(time.perf_counter())

    stages = [R.Stage("a", (), lambda c: (), fails, "a", trains=True),
              R.Stage("b", (), lambda c: (), slow, "b", trains=True)]
    logged = []
    with pytest.raises(RuntimeError, match="boom"):
        R.run_side_by_side([R.StageJob(s, "k") for s in stages], R.Context(R.QUICK, tmp_path),
                           lambda m: logged.append((time.perf_counter(), m)))
    assert len(logged) == 1 and "a: failed (RuntimeError: boom); b still running" in logged[0][1]
    assert finished and logged[0][0] < finished[0]  # reported before the other training ended
    assert (tmp_path / "b" / "stage.json").exists() and not (tmp_path / "a" / "stage.json").exists()


def test_pi_stage_is_train_hybrid_from_a_fresh_init_among_partners(quick, tmp_path):
    """docs/RESULTS.md relies on it: on the same sets, a pi stage (partners by default) computes
    exactly `multihyrl train hybrid --init none --seed Q --clutter 3` with the same PPO settings."""
    import numpy as np

    ppo = tmp_path / "ppo.json"
    ppo.write_text(json.dumps(R.QUICK.pi1.ppo.to_dict()))
    assert main(["train", "hybrid", "--mode", "1", "--init", "none", "--seed", "1", "--clutter", "3",
                 "--sets", str(quick / "partition" / "sets.npz"), "--config", str(ppo),
                 "--steps", str(R.QUICK.pi1.ppo.total_steps), "--out", str(tmp_path / "alone"), "--no-progress"]) == 0
    a, b = np.load(quick / "pi1" / "agent.npz"), np.load(tmp_path / "alone" / "agent.npz")
    assert sorted(a.files) == sorted(b.files)
    assert all(np.array_equal(a[k], b[k]) for k in a.files)



def test_a_seed_study_trains_each_seed_from_one_upstream_and_reports_over_the_seeds(quick, tmp_path):
    """`reproduce --seeds` end to end at tiny budgets, its upstream the quick chain's folder (copied into each
    seed's folder; the shipped one in tests/test_study_run.py): pi_0 / pi_1 at PPO seeds 2K / 2K + 1, the report
    over both seeds, the seeds shipped as FAMILY@K, `--status` all done, and a second run trains nothing."""
    from multihyrl import study as S
    from multihyrl.learning.checkpoint import read_sidecar
    from multihyrl.study_report import Headline

    tiny = dataclasses.replace(R.QUICK.pi0, fine_tunes=())
    x = dataclasses.replace(R.QUICK.experiments, fig9=False, fig8_runs=0, compare=(), ctf_games=0,
                            robustness_attacks=(),
                            random_layouts_away=dataclasses.replace(R.QUICK.experiments.random_layouts, n_layouts=0))
    cfg = dataclasses.replace(R.QUICK, seeds=(1, 0), check_episodes=8, pi0=tiny, pi1=tiny, experiments=x,
                              bootstrap_reps=200, upstream=str(quick))
    out = tmp_path / "study"
    result = S.run_study(out, cfg, progress=False, log=_quiet)
    for seed, (s0, s1) in ((0, (0, 1)), (1, (2, 3))):
        here = out / f"seed-{seed}"
        assert (here / "partition" / "sets.npz").read_bytes() == (quick / "partition" / "sets.npz").read_bytes()
        assert (here / "normal" / "agent.npz").read_bytes() == (quick / "normal" / "agent.npz").read_bytes()
        assert read_sidecar(here / "pi0" / "agent.npz")["seed"] == s0
        assert read_sidecar(here / "pi1" / "agent.npz")["seed"] == s1
    assert (read_sidecar(out / "seed-1" / "pi0" / "agent.npz")["params_sha256"]
            != read_sidecar(out / "seed-0" / "pi0" / "agent.npz")["params_sha256"])
    doc = json.loads((out / "study.json").read_text())
    for seed in ("0", "1"):
        h = Headline(**{k: tuple(v) if isinstance(v, list) else v for k, v in doc["seeds"][seed].items()})
        assert len(h.fig6_failures) == 1 and 0 <= h.fig6_failures[0] <= h.fig6_episodes
        assert 0 <= h.random_failures <= h.random_episodes
        assert h.ctf_lead_noise is None and h.away_failures is None  # not run: not measured, not zero
    assert doc["aggregates"]["random_failures"]["n"] == 2
    assert result["report"] == str(out / "study.md") and "| seed 1 | seed 0 |" in (out / "study.md").read_text()
    assert all(r.state == "done" for r in S.study_status(out, cfg))
    shipped = S.ship_seeds(out, cfg, "tiny", dest=tmp_path / "seeds")
    assert sorted(str(p.relative_to(tmp_path / "seeds")) for p in shipped) == [
        "tiny/seed-0/pi0", "tiny/seed-0/pi1", "tiny/seed-1/pi0", "tiny/seed-1/pi1"]
    assert read_sidecar(tmp_path / "seeds" / "tiny" / "seed-1" / "pi0" / "agent.npz")["seed"] == 2
    assert (tmp_path / "seeds" / "tiny" / "seed-1" / "pi0" / "curve-base.csv").exists()
    with pytest.raises(MultiHyRLError, match="is not the shipped 'clutter-pi0'"):  # seed 0 of `hybrid` is checked
        S.ship_seeds(out, cfg, "hybrid", dest=tmp_path / "seeds")
    again = S.run_study(out, cfg, progress=False, log=_quiet)
    assert all(not r["ran"] for res in again["seeds"].values() for r in res["stages"].values())
