"""Bad input: every class of docs/ROBUSTNESS_OF_INPUTS.md gets one clear error (exit 2), never a
traceback or a result that looks real. Parsers and the layout validator are property-tested."""

import json
import math
import shutil
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from multihyrl import layouts
from multihyrl.artifacts import ROOT
from multihyrl.cli import build_parser, join_negative_values, main
from multihyrl.errors import CheckpointError, LayoutError, MultiHyRLError
from multihyrl.parsing import number, numbers
from multihyrl.sim.ics import for_layout, free


def run(capsys, *argv) -> tuple[int, str]:
    code = main(list(argv))
    return code, capsys.readouterr().err


def one_error(capsys, *argv) -> str:
    """The command exits 2 with exactly one line, `multihyrl: error: ...`; returns that line."""
    code, err = run(capsys, *argv)
    lines = [line for line in err.splitlines() if not line.startswith("multihyrl: warning:")]
    assert code == 2 and len(lines) == 1 and lines[0].startswith("multihyrl: error: "), (code, err)
    return lines[0]


# ----------------------------------------------------------------------------------- parsers
@given(st.floats(allow_nan=False, allow_infinity=False, width=32))
def test_a_finite_number_parses_back_exactly(x):
    assert number(repr(x), "x") == x


@given(st.sampled_from(["nan", "inf", "-inf", "NaN", "Infinity", "1e999"]))
def test_non_finite_numbers_are_refused(text):
    with pytest.raises(MultiHyRLError, match="finite"):
        number(text, "x")


@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=32), min_size=1, max_size=4),
       st.integers(1, 4))
def test_numbers_needs_the_right_count(values, n):
    text = ",".join(repr(v) for v in values)
    if len(values) == n:
        assert numbers(text, n, "v") == tuple(values)
    else:
        with pytest.raises(MultiHyRLError, match=f"{n} comma-separated"):
            numbers(text, n, "v")


@given(st.floats(-1e6, 1e6, allow_nan=False), st.floats(-1e6, 1e6, allow_nan=False))
def test_limits(x, low):
    text = repr(x)
    if x >= low:
        assert number(text, "x", minimum=low) == x
    else:
        with pytest.raises(MultiHyRLError, match=">="):
            number(text, "x", minimum=low)
    if x <= low:
        with pytest.raises(MultiHyRLError, match=">"):
            number(text, "x", minimum=low, exclusive=True)


def test_integers_refuse_fractions():
    assert number("12", "n", integer=True) == 12
    for bad in ("1.5", "1e3", "x"):
        with pytest.raises(MultiHyRLError, match="integer"):
            number(bad, "n", integer=True)


@given(st.lists(st.floats(-20, 20, allow_nan=False), min_size=2, max_size=3))
def test_negative_values_need_no_equals_sign(values):
    text = ",".join(f"{v:.3f}" for v in values)
    argv = ["arc", "--layout", "paper-4", "--start", text, "--out", "x.png"]
    joined = join_negative_values(argv, build_parser())
    assert (f"--start={text}" in joined) == text.startswith("-")
    assert build_parser().parse_args(joined).start == text


# --------------------------------------------------------------------------------- layouts
@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 8))
def test_random_layouts_satisfy_the_properties(seed, n):
    layout = layouts.random_layout(seed, n)
    assert layouts.validate(layout) == []


@settings(max_examples=30, deadline=None)
@given(st.floats(-50, 50, allow_nan=False), st.floats(-50, 50, allow_nan=False))
def test_setpoints_outside_the_world_or_in_an_obstacle_are_refused(x, y):
    layout = layouts.load("paper-8")
    inside_obstacle = np.any(np.linalg.norm(np.asarray(layout.centres) - [x, y], axis=1) <= layout.radii)
    if max(abs(x), abs(y)) >= 10 or inside_obstacle:
        with pytest.raises(LayoutError):
            layouts.check_setpoint(layout, (x, y))
    else:
        np.testing.assert_allclose(layouts.check_setpoint(layout, (x, y)), [x, y])


def test_free_starts():
    layout = layouts.load("paper-4")
    starts = np.array([[-2.0, -2.0, 0.0], [-2.6, -2.0, 0.0], [0.0, 0.0, 0.0], [10.5, 0.0, 0.0], [9.9, 9.9, 0.0]])
    assert free(layout, starts).tolist() == [False, True, True, False, True]


def test_a_generated_grid_skips_starts_in_obstacles_and_says_how_many():
    layout = layouts.load("paper-10")
    with pytest.warns(UserWarning, match="skipped 2 of 16"):
        starts = for_layout("grid:-6:6:-6:6:4", layout)
    assert len(starts) == 14 and free(layout, starts).all()
    assert len(for_layout("paper", layout)) == 100  # the paper's starts are all free


# ----------------------------------------------------------------------------- the commands
@pytest.mark.parametrize("argv, expected", [
    (["evaluate", "--layout", "paper-4", "--noise", "nan,0"], "--noise must be finite"),
    (["evaluate", "--layout", "paper-4", "--noise", "inf,0"], "--noise must be finite"),
    (["evaluate", "--layout", "paper-4", "--noise", "-0.2,0"], "--noise must be >= 0"),
    (["evaluate", "--layout", "paper-4", "--ics", "circle:nan:3"], "R must be finite"),
    (["evaluate", "--layout", "paper-4", "--ics", "grid:-6:6:-6:6:0"], "N must be >= 1"),
    (["evaluate", "--layout", "paper-4", "--ics", "circle:100:3"], "every one of the 3 starts"),
    (["evaluate", "--layout", "paper-4", "--setpoint", "50,0"], "outside the world"),
    (["evaluate", "--layout", "paper-4", "--setpoint", "-2,-2"], "inside obstacle"),
    (["layout", "validate", "paper-8", "--setpoint", "1e9,0"], "outside the world"),
    (["arc", "--layout", "paper-4", "--start", "-2,-2", "--out", "x.png"], "inside an obstacle"),
    (["train", "normal", "--set", "n_envs=two", "--out", "x"], "--set n_envs must be an integer"),
    (["train", "normal", "--set", "nope=1", "--out", "x"], "expected FIELD=VALUE"),
    (["evaluate", "--layout", "paper-4", "--attack", "learned:"], "expected learned:NAME_OR_DIR"),
    (["evaluate", "--layout", "paper-4", "--attack", "learned:nope"], "no adversary 'nope'"),
    (["evaluate", "--layout", "paper-4", "--agent", "hybrid:band=-1"], "band must be >= 0"),
    (["evaluate", "--layout", "paper-4", "--agent", "hybrid:turn_band=4"], "turn_band must be <= 3.14159"),
    (["evaluate", "--layout", "paper-4", "--agent", "hybrid:e_p_cap=-1"], "e_p_cap must be >= 0"),
    (["train", "adversary", "--out", "x", "--set", "n_minibatches=7"], "does not divide the rollout"),
    (["train", "adversary", "--out", "x", "--eps-p", "0"], "one > 0"),
    (["animate", "--layout", "paper-4", "--start", "-6,1", "--noise", "0.1,0", "--attack", "square",
      "--out", "x.gif"], "not both"),
    (["select", "--pi0", "pi0", "--pi1", "pi1", "--layout", "paper-4", "--noise", "0,0", "--attack", "square"],
     "not both"),
])
def test_bad_numbers_and_places_get_one_line(capsys, argv, expected):
    assert expected in one_error(capsys, *argv)


@pytest.mark.parametrize("argv, refused", [
    (["experiment", "fig8", "--attack", "square"], "--attack square"),
    (["experiment", "fig6", "--ics", "circle:7:4"], "--ics circle:7:4"),
    (["experiment", "fig3", "--first-seed", "6001"], "--first-seed 6001"),
    (["experiment", "ctf", "--horizon", "20"], "--horizon 20"),
    (["experiment", "ctf", "--agent", "hybrid"], "--agent hybrid"),
    (["experiment", "ctf", "--runs", "3", "--attack", "square"], "--runs 3 --attack square"),
    (["experiment", "random_layouts", "--quick", "--layout", "paper-8"], "--quick --layout paper-8"),
])
def test_an_experiment_takes_its_own_options_only(capsys, argv, refused):
    """Each `experiment NAME` has its own parser: another experiment's option is a usage error naming the
    command, whose usage lists what it does take."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and f"multihyrl {' '.join(argv[:2])}: error: unrecognized arguments: {refused}" in err
    assert err.startswith(f"usage: multihyrl {' '.join(argv[:2])} ")


def test_each_experiments_help_shows_its_own_options(capsys):
    with pytest.raises(SystemExit):
        main(["experiment", "fig8", "--help"])
    text = capsys.readouterr().out
    assert "--runs" in text and "--agent" in text and "--games" not in text and "--eps-p" not in text
    with pytest.raises(SystemExit):
        main(["experiment", "ctf", "--help"])
    text = capsys.readouterr().out
    assert "--red" in text and "--games" in text and "--agent" not in text and "--runs" not in text


@pytest.mark.parametrize("argv", [
    ["evaluate", "--layout", "paper-4", "--substeps", "0"],
    ["evaluate", "--layout", "paper-4", "--substeps", "-2"],
    ["check", "normal", "--episodes", "0"],
    ["check", "normal", "--episodes", "-1"],
    ["bench", "env", "--batch-size", "0"],
    ["train", "normal", "--steps", "0"],
])
def test_non_positive_counts_are_usage_errors(capsys, argv):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2 and "a positive integer" in capsys.readouterr().err


def test_a_start_file_with_a_start_inside_an_obstacle_is_an_error(capsys, tmp_path):
    path = tmp_path / "starts.csv"
    path.write_text("x,y\n-7,0\n2,2\n")
    assert "1 start(s) outside the world or inside an obstacle" in one_error(
        capsys, "evaluate", "--layout", "paper-4", "--ics", str(path))


def _copy(tmp_path, stem):
    for suffix in (".npz", ".json"):
        shutil.copy(ROOT / "sets" / f"{stem}{suffix}", tmp_path / f"{stem}{suffix}")
    return tmp_path / f"{stem}.npz"


@pytest.mark.parametrize("damage", ["flip", "truncate"])
def test_corrupt_sets_and_critical_points(capsys, tmp_path, damage):
    sets = _copy(tmp_path, "sets")
    critical = _copy(tmp_path, "critical_points")
    for path in (sets, critical):
        data = bytearray(path.read_bytes())
        if damage == "flip":
            data[len(data) // 2] ^= 0xFF
        else:
            del data[len(data) // 3:]
        path.write_bytes(bytes(data))
    assert "sets" in one_error(capsys, "sets", "show", "--layout", "paper-4", "--sets", str(sets), "--out",
                               str(tmp_path / "s.png"))
    assert "sets" in one_error(capsys, "evaluate", "--layout", "paper-4", "--agent", f"hybrid:sets={sets}",
                               "--ics", "circle:7:2")
    assert "critical" in one_error(capsys, "partition", "--critical", str(critical), "--out", str(tmp_path / "x"))


def _edited_agent(tmp_path, edit):
    for suffix in (".npz", ".json"):
        shutil.copy(ROOT / "normal" / f"agent{suffix}", tmp_path / f"agent{suffix}")
    info = json.loads((tmp_path / "agent.json").read_text())
    edit(info)
    (tmp_path / "agent.json").write_text(json.dumps(info))
    return tmp_path / "agent.npz"


@pytest.mark.parametrize("edit", [
    lambda i: i.update(seed=7),
    lambda i: i.update(steps=12),
    lambda i: i["network"].update(n_res=65),
    lambda i: i["architecture"].update({"action_net.bias": [3]}),
])
def test_an_edited_agent_sidecar_is_refused(tmp_path, edit):
    from multihyrl.artifacts import load_policy

    path = _edited_agent(tmp_path, edit)
    with pytest.raises(CheckpointError, match="edited"):
        load_policy(path)


def test_an_agent_whose_declared_architecture_disagrees_is_refused(tmp_path):
    """Even with a valid seal, declared shapes are checked against the arrays."""
    from multihyrl.files import seal
    from multihyrl.learning.checkpoint import load_agent

    def edit(info):
        info["architecture"]["action_net.bias"] = [3]
        info.update(seal(info))

    with pytest.raises(CheckpointError, match="architecture does not match"):
        load_agent(_edited_agent(tmp_path, edit))


def test_training_says_what_will_run(capsys, tmp_path, monkeypatch):
    """The line printed before a training starts (the training itself is tests/test_ppo.py's)."""
    import multihyrl.learning.train as T

    ran = []
    monkeypatch.setattr(T, "run_training", lambda cfg, seed, out, **kw: ran.append(cfg) or f"{out}/agent.npz")
    code, err = run(capsys, "train", "normal", "--set", "n_envs=2", "--set", "n_steps=64", "--set", "n_epochs=1",
                    "--steps", "100", "--out", str(tmp_path / "run"), "--no-progress")
    assert code == 0 and [c.n_updates for c in ran] == [1]
    assert "training 1 PPO update(s) of 2 x 64 = 128 env steps (total_steps = 100 rounded up" in err


def test_wilson_interval():
    from multihyrl.report import wilson_interval

    low, high = wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(0.2775, abs=1e-4)  # the textbook value
    low, high = wilson_interval(95, 100)
    assert (low, high) == pytest.approx((0.8883, 0.9785), abs=1e-4)
    assert wilson_interval(100, 100)[1] == 1.0 and math.isclose(sum(wilson_interval(50, 100)), 1.0)
    with pytest.raises(MultiHyRLError):
        wilson_interval(1, 0)


def test_random_layouts_from_the_command_line_take_their_draw_and_starts(capsys, tmp_path):
    out = tmp_path / "rl"
    assert main(["experiment", "random_layouts", "--agent", "hybrid", "--n-layouts", "1", "--first-seed", "6001",
                 "--ics", "circle:7:2", "--out", str(out), "--no-progress"]) == 0
    totals = json.loads((out / "random_layouts_totals.json").read_text())
    assert totals["hybrid"]["episodes"] == 8  # 1 layout x 2 starts x the four settings
    assert [p.name for p in (out / "layouts").glob("*.json")] == ["random-6001.json"]
    assert json.loads((out / "random_layouts.json").read_text())["horizon_s"] == 10.0  # the paper's
    # --horizon: longer episodes, and the JSON records the length
    longer = tmp_path / "rl20"
    assert main(["experiment", "random_layouts", "--agent", "hybrid", "--n-layouts", "1", "--first-seed", "6001",
                 "--ics", "circle:7:2:0:3.141592653589793", "--horizon", "20", "--out", str(longer),
                 "--no-progress"]) == 0
    doc = json.loads((longer / "random_layouts.json").read_text())
    assert doc["horizon_s"] == 20.0
    times = [e["time"] for r in doc["results"] for s in r["settings"] for e in s["episodes"]]
    assert len(times) == 8 and max(times) > 10.0  # starts facing away: some run past the paper's 10 s


@pytest.mark.parametrize("option", ["--pursuit-speed", "--sway-amplitude"])
@pytest.mark.parametrize("value", ["nan", "inf", "-0.1"])
def test_a_speed_or_amplitude_that_is_not_a_finite_non_negative_number_is_a_usage_error(capsys, option, value):
    with pytest.raises(SystemExit) as exc:
        main(["train", "hybrid", "--mode", "0", option, value, "--out", "x"])
    assert exc.value.code == 2 and "a number >= 0" in capsys.readouterr().err


def test_a_swaying_obstacle_with_the_authors_set_barrier_is_refused(tmp_path, capsys):
    assert main(["train", "hybrid", "--mode", "0", "--sway-fraction", "0.5", "--set-barrier", "outside",
                 "--out", str(tmp_path / "x")]) != 0
    assert "--sway-fraction needs --set-barrier inside" in capsys.readouterr().err


# ----------------------------------------------------------------------------- configs, start files, outputs
@pytest.mark.parametrize("toml, expected", [
    ("[env]\ndt = -0.05\n", "env.dt must be > 0, got -0.05"),
    ("[pi0.ppo]\ntotal_steps = \"many\"\n", "pi0.ppo.total_steps must be an integer, got 'many'"),
    ("[pi0.ppo]\ngamma = 1.5\n", "pi0.ppo.gamma must be <= 1, got 1.5"),
    ("[experiments]\nctf_games = -3\n", "experiments.ctf_games must be >= 0, got -3"),
    ("checkpoint_every = 0\n", "checkpoint_every must be >= 1, got 0"),
    ("[env]\nterminate_on_collision = 1\n", "env.terminate_on_collision must be true or false, got 1"),
    ("[experiments.random_layouts]\nwithin = \"far\"\n", "experiments.random_layouts.within must be a finite number"),
    ("seeds = [1, 1]\n", "seeds must be distinct integers >= 0, got [1, 1]"),
    ("[experiments]\ncompare = [\"nope\"]\n", "experiments.compare: no agent 'nope'"),
    ("[experiments]\nrobustness_ics = \"circle:x\"\n", "experiments.robustness_ics:"),
    ("[experiments]\nrobustness_budgets = [[0.1, 9.0]]\n", "experiments.robustness_budgets:"),
    ("[experiments]\nrobustness_attacks = [\"sq\"]\n", "experiments.robustness_attacks:"),
    ("upstream = \"/no/such/run\"\n", "upstream must be"),
    ("[critical]\nbeta = 2.0\n", "critical.beta must be <= 1"),
    ("[partition]\nrho = -1\n", "partition.rho must be > 0"),
])
def test_a_reproduce_config_of_the_wrong_type_or_range_is_refused_before_any_work(capsys, tmp_path, toml, expected):
    path = tmp_path / "bad.toml"
    path.write_text(toml)
    assert main(["reproduce", "--config", str(path), "--out", str(tmp_path / "run"), "--show-config"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0], err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("assignment, expected", [("gamma=2", "gamma must be <= 1, got 2"),
                                                  ("learning_rate=-1", "learning_rate must be > 0, got -1"),
                                                  ("n_envs=0", "n_envs must be >= 1, got 0")])
def test_a_training_hyper_parameter_out_of_range_is_refused(capsys, tmp_path, assignment, expected):
    assert main(["train", "normal", "--set", assignment, "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    assert expected in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("text, where", [("1,2\nnan\n", "line 2:"), ("1,2\n3,4x\n", "line 2:"),
                                         ("x,y\n1,2\nabc,3\n", "line 3:"),
                                         ("1,2\n\n# note\ninf,1\n", r"start 2 of 2 \(inf, 1\) is not finite"),
                                         ("1,2\nnan,0\n", r"start 2 of 2 \(nan, 0\) is not finite")])
def test_a_start_file_is_read_whole_or_refused_naming_the_line(tmp_path, text, where):
    from multihyrl.sim.ics import from_file

    path = tmp_path / "starts.csv"
    path.write_text(text)
    with pytest.raises(MultiHyRLError, match=where):
        from_file((0.0, 0.0), path)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.lists(st.floats(-9, 9, allow_nan=False), min_size=3, max_size=3), min_size=1, max_size=8),
       st.booleans())
def test_every_row_of_a_start_file_is_read(rows, header):
    from multihyrl.sim.ics import csv_rows

    text = ("x,y,theta\n" if header else "") + "\n".join(",".join(repr(v) for v in r) for r in rows) + "\n"
    assert csv_rows(text, "f.csv") == rows


def test_an_output_that_cannot_be_written_is_refused_before_the_work_and_a_late_failure_keeps_the_result(
        capsys, tmp_path):
    from multihyrl.report import write_json

    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["evaluate", "--layout", "paper-4", "--json", str(blocker / "out.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--json" in err[0] and "cannot create its folder" in err[0]
    (tmp_path / "dir.json").mkdir()
    with pytest.raises(MultiHyRLError, match="the result is in '") as exc:
        write_json({"a": 1}, tmp_path / "dir.json")
    kept = str(exc.value).rpartition("the result is in '")[2].rstrip("'")
    assert json.loads(open(kept).read()) == {"a": 1}


# ----------------------------------------------------------------------------- layout files, field by field
@pytest.mark.parametrize("fields, expected", [
    ({"radii": "big"}, "'radii' must be a number or a list of numbers"),
    ({"radii": True}, "'radii' must be a number or a list of numbers"),
    ({"radii": [[0.5], [0.5]]}, "'radii' must be a number or a list of numbers"),
    ({"setpoint": "origin"}, "'setpoint' must be an [x, y] pair of numbers"),
    ({"centres": [["a", 0], [-3, 3]]}, "'centres' must be a non-empty list of [x, y] number pairs"),
    ({"centres": []}, "'centres' must be a non-empty list"),
    ({"relaxes": "O2"}, "'relaxes' must be a list of property names"),
    ({"name": 5}, "'name' must be a non-empty string"),
    ({"setpoint_cycle": [[0, 0], [1, 1]], "setpoint_period": "x"}, "'setpoint_period' must be a number > 0"),
    ({"motion": {"type": "oscillation", "amplitude": "x", "period": 4}}, "motion 'amplitude' must be"),
    ({"motion": {"type": "oscillation", "amplitude": [[0, 1], [0, 1]], "period": -4}}, "motion 'period' must be"),
    ({"centres": [[30, 0], [-3, 3]]}, "obstacle 1 (centre (30, 0), radius 0.5) is not inside the world"),
    ({"centres": [[3, 0], [-3, 9.8]]}, "obstacle 2 (centre (-3, 9.8), radius 0.5) is not inside the world"),
])
def test_a_layout_field_of_the_wrong_kind_or_out_of_the_world_is_one_line(capsys, tmp_path, fields, expected):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"centres": [[3, 0], [-3, 3]], **fields}))
    assert expected in one_error(capsys, "layout", "validate", str(path))


@pytest.mark.parametrize("kwargs", [{"centres": "abc"}, {"centres": [[3, 0]], "radii": "x"},
                                    {"centres": [[3, 0]], "setpoint": "o"}, {"centres": [[3, 0]], "radii": True},
                                    {"centres": [[3, 0]], "setpoint_cycle": ((0, 0), (1, "a")), "setpoint_period": 3}])
def test_the_layout_api_refuses_what_is_not_numbers(kwargs):
    with pytest.raises(LayoutError, match="must be numbers"):
        layouts.Layout(**kwargs)


JSON_VALUES = st.recursive(st.none() | st.booleans() | st.floats() | st.integers(-20, 20) | st.text(max_size=4),
                           lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner,
                                                                                       max_size=3), max_leaves=8)


@settings(max_examples=150, deadline=None)
@given(st.dictionaries(st.sampled_from(["name", "centres", "radii", "setpoint", "relaxes", "motion",
                                        "setpoint_cycle", "setpoint_period", "other"]), JSON_VALUES, max_size=5))
def test_any_layout_table_gives_a_layout_or_a_layout_error(data):
    try:
        layout = layouts.from_dict(data)
    except LayoutError:
        return
    assert np.all(np.isfinite(layout.centres)) and np.all(layout.radii > 0)


@settings(max_examples=200, deadline=None)
@given(st.text(alphabet="0123456789.,-einfa ", max_size=12))
def test_a_noise_budget_is_two_numbers_in_range_or_one_error(text):
    from multihyrl.parsing import noise_budget

    try:
        eps_p, eps_xi = noise_budget(text, "--noise")
    except MultiHyRLError:
        return
    assert 0 <= eps_p < math.inf and 0 <= eps_xi <= math.pi


@settings(max_examples=150, deadline=None)
@given(st.text(alphabet="circlegridpaper:0123456789.-,x", max_size=20))
def test_a_start_spec_gives_starts_or_one_error(text):
    from multihyrl.sim.ics import parse

    try:
        starts = parse(text, (0.0, 0.0))
    except MultiHyRLError:
        return
    assert starts.ndim == 2 and starts.shape[1] == 3 and np.all(np.isfinite(starts))


# ----------------------------------------------------------------------------- agent and attack specs
@pytest.mark.parametrize("spec, expected", [("hybrid:,,", "got ''"), ("hybrid:band=1,band=2", "'band' is given twice"),
                                            ("hybrid:jump=eq99", "got 'jump=eq99'"), ("hybrid:band=-1", ">= 0")])
def test_a_malformed_hybrid_spec_is_one_line(capsys, spec, expected):
    assert expected in one_error(capsys, "evaluate", "--layout", "paper-8", "--agent", spec, "--noise", "0,0")


def test_every_agent_is_checked_before_the_first_runs(capsys, tmp_path):
    """The second of two agents is bad: nothing is simulated or written (the first would take seconds)."""
    out = tmp_path / "fig6"
    assert "no agent 'nope'" in one_error(capsys, "experiment", "fig6", "--agent", "normal", "--agent", "nope",
                                          "--out", str(out))
    assert not out.exists()


@pytest.mark.parametrize("argv", [["evaluate", "--layout", "paper-8", "--noise", "0.1,4"],
                                  ["evaluate", "--layout", "paper-8", "--attack", "square:0.1,3.2"]])
def test_a_heading_budget_past_pi_is_refused(capsys, argv):
    assert "must be <= pi" in one_error(capsys, *argv)


def test_the_sb3_commands_without_the_extra_say_how_to_install_it(capsys, monkeypatch, tmp_path):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "torch" else real(name, *a))
    assert "pip install -e \".[sb3]\"" in one_error(capsys, "import", "sb3", str(tmp_path / "m.zip"),
                                                    "--out", str(tmp_path / "agent"))


@pytest.mark.parametrize("argv", [["experiment", "fig6", "--out", "{file}/sub"],
                                  ["train", "normal", "--out", "{file}/run"],
                                  ["layout", "show", "paper-8", "--out", "{file}/x.png"],
                                  ["evaluate", "--layout", "paper-8", "--plot", "{file}/p.png"]])
def test_an_out_folder_or_file_that_cannot_be_made_is_refused_first(capsys, tmp_path, argv):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    line = one_error(capsys, *[a.format(file=blocker) for a in argv])
    assert "--out" in line or "--plot" in line


def test_one_layout_of_a_shipped_group_is_named_group_slash_name_everywhere(capsys):
    """`holdout/r8-218` is a layout for every command that takes one, and in the lists of `robustness` /
    `select`; a group's name alone where one layout is wanted names its members."""
    from multihyrl.agents import expand_layouts
    from multihyrl.artifacts import ROOT

    assert main(["layout", "validate", "holdout/r8-218"]) == 0
    assert "OK (8 obstacles" in capsys.readouterr().out
    assert expand_layouts(["holdout/r8-218", "paper-8"]) == [str(ROOT / "layouts" / "holdout" / "r8-218.json"),
                                                             "paper-8"]
    assert "'holdout' is a group of layouts; name one (holdout/r8-218, " in one_error(
        capsys, "evaluate", "--layout", "holdout")
    assert "no layout 'r8-999' in the shipped group 'holdout' (r8-218, " in one_error(
        capsys, "falsify", "--layout", "holdout/r8-999")


def test_the_command_line_is_recorded_from_the_script_and_from_python_m(monkeypatch):
    from multihyrl import cli

    for argv0 in ("/venv/bin/multihyrl", "/src/multihyrl/cli.py", "/src/multihyrl/__main__.py"):
        monkeypatch.setattr(sys, "argv", [argv0, "falsify", "--layout", "paper-8"])
        assert cli._command_line() == "multihyrl falsify --layout paper-8"
    monkeypatch.setattr(sys, "argv", ["/venv/bin/pytest", "-q"])
    assert cli._command_line() == ""
