"""Falsification (`sim.falsify`, `multihyrl falsify`): the search space holds the shipped fixed
signals, the search finds at least what they find, and its counterexamples replay as reported."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from multihyrl import layouts
from multihyrl.agents import make_controller
from multihyrl.cli import main
from multihyrl.sim import ConstantBias, SquareWave, evaluate
from multihyrl.sim.falsify import FAILED, FalsifyConfig, falsify, pieces, read_counterexamples
from multihyrl.sim.ics import for_layout


def _perturbations(attack, n, heading=0.0):
    out = []
    for k in range(n):
        dp, dth = attack.perturbation(jnp.asarray(k), None, jnp.zeros(2), jnp.asarray(heading), None, None)
        out.append([*np.asarray(dp), float(dth)])
    return np.array(out, np.float32)


def test_the_square_wave_and_every_bias_are_points_of_the_search_space():
    n, scale = 12, np.array([0.2, 0.2, 0.1], np.float32)
    square = pieces(jnp.array([[1.0, -1.0, 1.0]] * 3), jnp.ones(3, bool), jnp.zeros(3, bool), n, scale)
    assert np.array_equal(_perturbations(square, n), _perturbations(SquareWave(0.2, 0.1), n))
    bias = pieces(jnp.array([[1.0, 0.0, -1.0]] * 3), jnp.zeros(3, bool), jnp.zeros(3, bool), n, scale)
    assert np.array_equal(_perturbations(bias, n), _perturbations(ConstantBias(0.2, 0.0, -0.1), n))


def test_a_body_frame_piece_turns_with_the_vehicle():
    piece = pieces(jnp.array([[1.0, 0.0, 0.0]]), jnp.zeros(1, bool), jnp.ones(1, bool), 3, np.array([0.2, 0.2, 0.0]))
    np.testing.assert_allclose(_perturbations(piece, 3, heading=np.pi / 2)[1], [0.0, 0.2, 0.0], atol=1e-7)


@pytest.fixture(scope="module")
def found(tmp_path_factory):
    """A small falsification of the normal agent on paper-8 at eps_p 0.2, through the command line."""
    out = tmp_path_factory.mktemp("falsify")
    assert main(["falsify", "--layout", "paper-8", "--ics", "circle:7:6", "--agent", "normal", "--budget", "14",
                 "--restarts", "1", "--population", "4", "--segments", "4", "--out", str(out),
                 "--json", str(out / "s.json"), "--no-progress"]) == 0
    return out, json.loads((out / "s.json").read_text())


def test_the_search_finds_every_failure_of_the_square_wave_it_starts_from(found):
    _, summary = found
    layout = layouts.load("paper-8")
    starts = for_layout("circle:7:6", layout)
    square = evaluate(make_controller("normal"), layout, [SquareWave(0.2, 0.0)], starts).raw.outcome
    falsified = np.array([s["falsified"] for s in summary["per_start"]])
    assert falsified[np.isin(square, FAILED)].all()
    assert summary["falsified"] == falsified.sum() and summary["rollouts_per_start"] <= 14


def test_a_counterexample_replays_as_reported(found, tmp_path):
    out, summary = found
    assert main(["evaluate", "--layout", "paper-8", "--agent", "normal", "--attack",
                 f"replay:{out / 'counterexamples.npz'}", "--json", str(tmp_path / "e.json"), "--no-progress"]) == 0
    episodes = json.loads((tmp_path / "e.json").read_text())["settings"][0]["episodes"]
    assert [e["outcome"] for e in episodes] == [s["outcome"] for s in summary["per_start"]]
    assert [e["final_distance"] for e in episodes] == [s["final_distance"] for s in summary["per_start"]]
    assert read_counterexamples(out / "counterexamples.npz").falsified == tuple(s["falsified"]
                                                                               for s in summary["per_start"])


def test_one_start_of_a_replay_is_the_batch_s_bit_for_bit(found, tmp_path):
    """`replay:FILE:INDEX` (what `animate` shows) takes start INDEX out of the whole file's replay."""
    out, summary = found
    assert main(["evaluate", "--layout", "paper-8", "--agent", "normal", "--attack",
                 f"replay:{out / 'counterexamples.npz'}:4", "--json", str(tmp_path / "e.json"), "--no-progress"]) == 0
    (episode,) = json.loads((tmp_path / "e.json").read_text())["settings"][0]["episodes"]
    assert episode["start"] == summary["per_start"][4]["start"]
    assert episode["final_distance"] == summary["per_start"][4]["final_distance"]


@pytest.mark.parametrize("argv, expected", [
    (["--layout", "paper-10"], "found on layout 'paper-8', not on 'paper-10'"),
    (["--layout", "paper-8", "--seed", "3"], "found at --seed 0"),
    (["--layout", "paper-8", "--ics", "circle:7:3"], "carries its own starts"),
    (["--layout", "paper-8", "--attack", "square"], "give it as the only --attack"),
])
def test_a_replay_on_other_terms_is_refused(found, capsys, argv, expected):
    out, _ = found
    assert main(["evaluate", "--attack", f"replay:{out / 'counterexamples.npz'}", *argv, "--no-progress"]) == 2
    assert expected in capsys.readouterr().err


def test_falsify_refuses_a_budget_below_one_round(capsys):
    assert main(["falsify", "--layout", "paper-8", "--budget", "9", "--population", "4"]) == 2
    assert "at least 13 rollouts per start" in capsys.readouterr().err  # 3 attacks x (1 + 2 restarts) + 4
    assert main(["falsify", "--layout", "paper-8", "--budget", "5", "--population", "4", "--restarts", "0"]) == 2
    assert "at least 7 rollouts per start" in capsys.readouterr().err


def test_falsification_keeps_its_rollout_count():
    layout = layouts.load("paper-8")
    starts = for_layout("circle:7:2", layout)
    result = falsify(make_controller("normal"), layout, starts, FalsifyConfig(eps_p=0.0, population=2, iterations=1))
    assert result.rollouts.tolist() == [2, 2]  # no budget: no adaptive attack, one round of the population
    assert not result.falsified.any()  # without noise the normal agent reaches p* from these starts
    assert FalsifyConfig.for_budget(195).budget <= 195 and FalsifyConfig.for_budget(195).iterations == 5


def test_the_minimal_budget_is_the_first_grid_budget_that_broke_each_start(found, tmp_path):
    """`--min-budget`: a start broken at a budget is not searched again at a larger one, and its
    minimal budget is the one whose falsification broke it."""
    _, at_02 = found
    out = tmp_path / "min"
    assert main(["falsify", "--layout", "paper-8", "--ics", "circle:7:6", "--agent", "normal", "--budget", "14",
                 "--restarts", "1", "--population", "4", "--segments", "4", "--min-budget", "0.2,0.4",
                 "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "minimal_budget.json").read_text())
    minimal = np.array([s["minimal_eps_p"] for s in summary["per_start"]])
    first = json.loads((out / "eps-0.2" / "falsify.json").read_text())
    assert [s["falsified"] for s in first["per_start"]] == [s["falsified"] for s in at_02["per_start"]]
    assert np.array_equal(minimal == 0.2, np.array([s["falsified"] for s in first["per_start"]]))
    left = int(np.sum(minimal != 0.2))
    if left:
        second = json.loads((out / "eps-0.4" / "falsify.json").read_text())
        assert second["starts"] == left and second["falsified"] == int(np.sum(minimal == 0.4))
    assert summary["broken_at"] == {"0.2": int(np.sum(minimal <= 0.2)), "0.4": int(np.sum(minimal <= 0.4))}
    assert set(np.unique(minimal)) <= {0.2, 0.4, np.inf}


def test_a_minimal_budget_run_writes_null_for_unbroken_starts_and_resumes_the_budgets_it_finished(tmp_path,
                                                                                                 monkeypatch):
    """A start no budget of the grid broke is `null` in minimal_budget.json (JSON has no inf), and a second call on
    the same --out takes each budget's search (and its seconds) from its record instead of searching again."""
    import multihyrl.sim.falsify as F

    out = tmp_path / "min"
    argv = ["falsify", "--layout", "paper-8", "--ics", "circle:7:6", "--agent", "normal", "--budget", "14",
            "--restarts", "1", "--population", "4", "--segments", "4", "--min-budget", "0.01", "--out", str(out),
            "--no-progress"]  # the shapes of the test above: its compiled programs
    assert main(argv) == 0
    first = json.loads((out / "minimal_budget.json").read_text())
    assert first["broken"] == 0 and first["median_minimal_eps_p"] is None
    assert [s["minimal_eps_p"] for s in first["per_start"]] == [None] * 6

    def no_search(*args, **kwargs):
        raise AssertionError("searched again a budget that was finished")

    monkeypatch.setattr(F, "falsify", no_search)
    (out / "minimal_budget.json").unlink()
    assert main(argv) == 0
    again = json.loads((out / "minimal_budget.json").read_text())
    assert {k: v for k, v in again.items() if k != "seconds"} == {k: v for k, v in first.items() if k != "seconds"}
    searched = json.loads((out / "eps-0.01" / "falsify.json").read_text())["seconds"]
    assert searched <= again["seconds"] < searched + 5  # the record's search counts, not only this call's
    # a changed search is not taken from the record
    with pytest.raises(AssertionError, match="searched again"):
        main(argv[:-3] + ["--seed", "1", "--out", str(out), "--no-progress"])
