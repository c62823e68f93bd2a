"""The seed study's parts that need no training: seeds, keys, locks, status, the rliable aggregate."""

import dataclasses
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from multihyrl import reproduce as R
from multihyrl import study as S
from multihyrl.errors import MultiHyRLError
from multihyrl.files import LOCK_NAME, _boot_id, _process_start, folder_lock, lock_holder
from multihyrl.parsing import seed_list
from multihyrl.study_report import Headline, aggregate, metric_value, own_agent, target_lines


# ----------------------------------------------------------------------------- seeds
def test_seed_lists_keep_their_order_and_refuse_repeats_and_nonsense():
    assert seed_list("0-4") == (0, 1, 2, 3, 4)
    assert seed_list("1-4,0") == (1, 2, 3, 4, 0)
    assert seed_list("7") == (7,)
    for bad in ("3-1", "1,1", "0-2,2", "a", "-1", "1.5", "", "nan"):
        with pytest.raises(MultiHyRLError):
            seed_list(bad)


@given(st.lists(st.integers(0, 10_000), min_size=1, max_size=12, unique=True))
def test_any_list_of_distinct_seeds_reads_back(seeds):
    assert seed_list(",".join(map(str, seeds))) == tuple(seeds)


def test_training_seed_k_is_the_kth_pair_of_ppo_seeds_and_keys_only_the_pi_stages():
    cfg = dataclasses.replace(R.QUICK, training_seed=2)
    assert R.pi_seeds(cfg, 0) == (4,) and R.pi_seeds(cfg, 1) == (5,)
    assert R.pi_seeds(R.QUICK, 0) == (0,) and R.pi_seeds(R.QUICK, 1) == (1,)
    assert R.pi_seeds(dataclasses.replace(cfg, pi_seeds=2), 0) == (4, 6)
    stage = {s.name: s for s in R.STAGES}
    for name in ("pi0", "pi1"):
        assert R.stage_key(stage[name], cfg, {}) != R.stage_key(stage[name], R.QUICK, {})
        # training seed 0 keeps the keys a chain had before the field existed
        assert R._seeds_key(R.QUICK) == ()
    for name in ("normal", "critical", "partition", "fig6", "random_layouts"):
        assert R.stage_key(stage[name], cfg, {}) == R.stage_key(stage[name], R.QUICK, {})


def test_a_study_holds_the_shipped_upstream_and_keys_it_by_the_files_it_copies(tmp_path):
    study = dataclasses.replace(R.ReproduceConfig(), seeds=(0, 1))
    assert R.upstream_of(R.ReproduceConfig()) == "train" and R.upstream_of(study) == "shipped"
    assert R.upstream_of(dataclasses.replace(R.QUICK, seeds=(0, 1))) == "train"  # other settings: trained once
    one = S.seed_config(study, 1)
    assert one.upstream == "shipped" and one.training_seed == 1 and one.seeds == ()
    assert not one.experiments.fig3 and one.experiments.pi_curve.n_layouts == 0
    assert S.seed_config(study, 0).experiments.compare == study.experiments.compare  # the first seed's run only
    assert S.seed_config(study, 1).experiments.compare == ()
    key = R._upstream_key(one, "partition")
    assert key[0] == "shipped" and set(key[1]) == {"sets.npz", "sets.json"}
    stage = {s.name: s for s in R.STAGES}
    assert R.stage_key(stage["partition"], one, {}) != R.stage_key(stage["partition"], R.QUICK, {})
    paper = dataclasses.replace(one, partition=one.partition.replace(s3_outside_obstacle=True))
    assert R.copies_upstream(paper, "critical") and not R.copies_upstream(paper, "partition")
    assert R._upstream_key(paper, "partition") == ()  # built from the copied critical points, keyed as usual
    with pytest.raises(MultiHyRLError, match="upstream 'shipped'"):
        R.copies_upstream(dataclasses.replace(one, normal=one.normal.replace(learning_rate=1e-3)), "normal")
    assert not R.copies_upstream(R.QUICK, "normal")
    assert S.seed_config(study, 1, "runs/x").upstream == "runs/x"
    with pytest.raises(MultiHyRLError, match="no finished stage 'normal'"):
        R.upstream_files(dataclasses.replace(one, upstream=str(tmp_path)), "normal")
    with pytest.raises(MultiHyRLError, match="seed study"):
        R.reproduce(tmp_path / "x", study, progress=False, log=lambda m: None)
    assert R.stage_key(stage["normal"], one, {}) != R.stage_key(stage["normal"], R.ReproduceConfig(), {})
    with pytest.raises(MultiHyRLError, match="pi_seeds"):
        S.run_study(tmp_path / "y", dataclasses.replace(study, pi_seeds=2), progress=False)


# ----------------------------------------------------------------------------- locks
@pytest.fixture
def other_process():
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    for _ in range(50):
        if _process_start(proc.pid):
            break
        time.sleep(0.05)
    yield proc
    proc.kill()
    proc.wait()


def _lock_of(pid: int, folder) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / LOCK_NAME).write_text(json.dumps({"pid": pid, "process_start": _process_start(pid), "boot_id": _boot_id(),
                                                "command": "multihyrl train normal", "started": "then"}))


def test_a_live_lock_refuses_a_second_writer_and_a_dead_ones_is_taken_over(tmp_path, other_process):
    _lock_of(other_process.pid, tmp_path)
    assert lock_holder(tmp_path)["pid"] == other_process.pid
    with pytest.raises(MultiHyRLError, match=f"pid {other_process.pid}"):
        with folder_lock(tmp_path, "test"):
            pass
    other_process.kill()
    other_process.wait()
    assert lock_holder(tmp_path) is None  # stale: its process is gone
    with folder_lock(tmp_path, "test"):
        assert lock_holder(tmp_path)["pid"] == os.getpid()
        with folder_lock(tmp_path, "nested"):  # re-entrant in the holder
            pass
        assert (tmp_path / LOCK_NAME).exists()
    assert not (tmp_path / LOCK_NAME).exists()


def test_a_lock_from_another_boot_or_a_reused_pid_is_stale(tmp_path):
    tmp_path.mkdir(exist_ok=True)
    me = {"pid": os.getpid(), "process_start": _process_start(os.getpid()), "boot_id": _boot_id()}
    (tmp_path / LOCK_NAME).write_text(json.dumps({**me, "boot_id": "another-boot"}))
    assert lock_holder(tmp_path) is None
    (tmp_path / LOCK_NAME).write_text(json.dumps({**me, "process_start": "1"}))
    assert lock_holder(tmp_path) is None
    (tmp_path / LOCK_NAME).write_text("not json")
    assert lock_holder(tmp_path) is None


@pytest.mark.parametrize("argv", [["train", "normal", "--steps", "1024"], ["reproduce", "--quick"]])
def test_train_and_reproduce_refuse_a_folder_another_run_writes(tmp_path, other_process, argv):
    out = tmp_path / "run"
    _lock_of(other_process.pid, out)
    proc = subprocess.run([sys.executable, "-m", "multihyrl.cli", *argv, "--out", str(out), "--no-progress"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "is being written by another run" in lines[0] and str(other_process.pid) in lines[0]
    assert not (out / "checkpoint").exists()


# ----------------------------------------------------------------------------- status
def _curve(here, updates: int, seconds_per_update: float = 2.0) -> None:
    here.mkdir(parents=True, exist_ok=True)
    rows = ["update,steps,wall_s"] + [f"{u},{u * 512},{u * seconds_per_update}" for u in range(1, updates + 1)]
    (here / "curve.csv").write_text("\n".join(rows) + "\n")


def test_status_reads_done_stopped_and_left_trainings_and_the_time_left(tmp_path):
    cfg = dataclasses.replace(R.QUICK, seeds=(3, 1))
    n, tune = R.QUICK.pi0.ppo.n_updates, 1  # the fixture's: 2 updates, then two fine-tunes of 1
    for q in (0, 1):  # seed 3 finished
        for part in ("", "tune-1", "tune-2"):
            here = tmp_path / "seed-3" / f"pi{q}" / part
            _curve(here, n if not part else tune)
            (here / "agent.npz").write_bytes(b"")
    _curve(tmp_path / "seed-1" / "pi0", 1)  # seed 1's pi_0 stopped after 1 of 2
    rows = S.study_status(tmp_path, cfg)
    state = {(r.seed, r.part): r.state for r in rows}
    assert [r.seed for r in rows] == [3] * 6 + [1] * 6
    assert all(state[(3, p)] == "done" for p in ("pi0", "pi0/tune-1", "pi1/tune-2"))
    assert state[(1, "pi0")] == "stopped" and state[(1, "pi1")] == "left" and state[(1, "pi0/tune-1")] == "left"
    left = (n - 1) + 2 * tune + n + 2 * tune  # seed 1's updates to go
    assert S.time_left(rows, side_by_side=2) == pytest.approx(left * 2.0 / 2)
    _lock_of(os.getpid(), tmp_path)  # a study holding the lock: the first unfinished part of each pi_q runs
    state = {(r.seed, r.part): r.state for r in S.study_status(tmp_path, cfg)}
    assert state[(1, "pi0")] == "running" and state[(1, "pi1")] == "running" and state[(1, "pi0/tune-1")] == "left"
    text = S.format_status(tmp_path, cfg, S.study_status(tmp_path, cfg))
    assert "running (pid" in text and "6 of 12 trainings done" in text
    # seed 3's experiments running (an experiment stage's running.json): no training runs meanwhile
    (tmp_path / "seed-3" / "ctf").mkdir()
    (tmp_path / "seed-3" / "ctf" / "running.json").write_text("{}")
    assert S.evaluating(tmp_path, cfg) == (3, "ctf")
    assert not any(r.state == "running" for r in S.study_status(tmp_path, cfg))
    assert "seed 3   experiment 'ctf' running" in S.format_status(tmp_path, cfg, S.study_status(tmp_path, cfg))
    # once seed 3's chain is done, the experiments left are estimated from its stage records
    (tmp_path / "seed-3" / "ctf" / "running.json").unlink()
    (tmp_path / "seed-3" / "ctf" / "stage.json").write_text('{"seconds": 1800}')
    (tmp_path / "seed-3" / "provenance.json").write_text("{}")
    assert S.experiments_seconds(tmp_path, cfg) == (1800.0, 3)
    assert "experiments of 1 seed(s) left, one at a time: about 0.5 h" in S.format_status(
        tmp_path, cfg, S.study_status(tmp_path, cfg))


# ----------------------------------------------------------------------------- report
def test_the_aggregate_is_rliables_median_and_iqm_with_intervals_around_them():
    a = aggregate([1, 2, 3, 4, 100], reps=500)
    assert a.n == 5 and a.median == 3 and a.iqm == pytest.approx(3.0)  # IQM: the middle three of five
    for point, (lo, hi) in ((a.median, a.median_ci), (a.iqm, a.iqm_ci)):
        assert 1 <= lo <= point <= hi <= 100
    assert aggregate([1, 2, 3, 4, 100], reps=500) == a  # seeded: the same interval twice
    flat = aggregate([7, 7, 7], reps=500)
    assert flat.median_ci == (7.0, 7.0) and flat.iqm == 7.0


def test_headline_metrics_and_the_targets_read_what_was_measured():
    h = Headline(fig6_failures=(0, 2, 1), random_failures=10, random_failures_without_noise=0)
    assert metric_value(h, "fig6_worst") == 2 and metric_value(h, "fig6_mean") == 1
    assert metric_value(Headline(), "fig6_worst") is None and metric_value(Headline(), "random_failures") is None
    assert own_agent(["normal", "hybrid:pi0=a,pi1=b,sets=c,hysteresis=off", "hybrid:pi0=a,pi1=b,sets=c"]) \
        == "hybrid:pi0=a,pi1=b,sets=c"
    seeds = {0: h, 1: dataclasses.replace(h, random_failures=30, fig6_failures=(0, 0, 0))}
    lines = target_lines(seeds, {"authors-hybrid:e_p_cap=6": Headline(random_failures=20)})
    text = "\n".join(lines)
    assert "median random-layout failures 20 over 2 seeds vs the authors' 20: met" in text
    assert "worst seed 30 vs twice the authors' 40: met" in text
    assert "Fig. 6 at most 1 failure" in text and "(worst 2;" in text and "**missed**" in text
    assert "not measured yet" in "\n".join(target_lines(seeds, {}))
    assert np.isfinite(metric_value(h, "fig6_mean"))


def test_a_training_seeds_agents_are_named_family_at_k_and_seed_0_is_the_shipped_default():
    from multihyrl.agents import make_controller
    from multihyrl.artifacts import AGENTS, agent_path, split_seed
    from multihyrl.errors import CheckpointError

    assert split_seed("hybrid@3") == ("hybrid", 3) and split_seed("hybrid@3.pi1") == ("hybrid.pi1", 3)
    assert split_seed("hybrid") is None
    assert agent_path("hybrid@0.pi0") == AGENTS["clutter-pi0"] and agent_path("normal@0") == AGENTS["normal"]
    default, seeded = make_controller("hybrid"), make_controller("hybrid@0")
    assert seeded.e_p_cap == default.e_p_cap and seeded.turn_band == default.turn_band
    for bad in ("hybrid@x", "hybrid@1.pi2"):
        with pytest.raises(CheckpointError, match="NAME@K"):
            agent_path(bad)
    with pytest.raises(CheckpointError, match="no shipped 'hybrid@999.pi0'"):
        make_controller("hybrid@999")


def test_a_run_folders_stage_files_give_each_agents_headline_numbers(tmp_path):
    """`read_headline` on the files the experiment stages write (their formats, written here by hand)."""
    from multihyrl.reproduce import safe_name
    from multihyrl.study_report import read_headline

    own, ref = "hybrid:pi0=a/agent.npz,pi1=b/agent.npz,sets=c/sets.npz", "authors-hybrid:e_p_cap=6"

    def write(rel, doc):
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(doc))

    def row(agent, eps_p, reached, stuck, collision=0):
        return {"agent": agent, "eps_p": eps_p, "eps_xi": 0.0, "reached": reached, "settled": 0, "stuck": stuck,
                "collision": collision, "out_of_bounds": 0}

    for s, stuck in ((0, 0), (1, 2)):
        write(f"fig6/fig6-seed{s}.json", {"agents": ["normal", own, ref], "summary": [
            row("normal", 0.2, 50, 50), row(own, 0.0, 100, 0), row(own, 0.2, 100 - stuck, stuck),
            row(ref, 0.2, 99, 1)]})
    totals = {own: {"episodes": 160, "failures": 3, "collision": 1, "failures_without_noise": 0},
              ref: {"episodes": 160, "failures": 5, "collision": 0, "failures_without_noise": 1}}
    write("random_layouts/random_layouts_totals.json", totals)
    write("random_layouts_away/random_layouts_totals.json", {own: {**totals[own], "failures": 9}})
    write("fig8/fig8.json", {"agents": ["normal", own], "summary": [
        {"agent": own, "eps_p": 0.0, "eps_xi": 0.0, "runs": 200, "collision_runs": 1},
        {"agent": own, "eps_p": 0.2, "eps_xi": 0.0, "runs": 200, "collision_runs": 0}]})
    write("ctf/ctf.json", {"summary": [{"eps_p": 0.2, "eps_xi": 0.0, "diff": 5.5},
                                       {"eps_p": 0.0, "eps_xi": 0.0, "diff": -0.1}]})
    write(f"ctf/{safe_name(ref)}/ctf.json", {"summary": [{"eps_p": 0.2, "eps_xi": 0.0, "diff": 4.0}]})
    write("robustness/robustness.json", {"summary": [
        {"agent": own, "attack": "square", "eps_p": 0.2, "eps_xi": 0.0, "success_rate": 0.95},
        {"agent": own, "attack": "action", "eps_p": 0.2, "eps_xi": 0.0, "success_rate": 0.9},
        {"agent": own, "attack": "action", "eps_p": 0.1, "eps_xi": 0.0, "success_rate": 0.5},
        {"agent": own + ",hysteresis=off", "attack": "square", "eps_p": 0.2, "eps_xi": 0.0, "success_rate": 0.1}]})
    cfg = dataclasses.replace(R.ReproduceConfig(), experiments=dataclasses.replace(
        R.ReproduceConfig().experiments, fig6_seeds=(0, 1)))
    h = read_headline(tmp_path, None, cfg)
    assert h == Headline(fig6_failures=(0, 2), fig6_episodes=200, random_failures=3, random_failures_without_noise=0,
                         random_collisions=1, random_episodes=160, away_failures=9, away_collisions=1,
                         away_episodes=160, c1_collision_runs_without_noise=1, c1_collision_runs_noise=0, c1_runs=200,
                         ctf_lead_noise=5.5, ctf_lead_without_noise=-0.1, strongest_attack_success=0.9,
                         strongest_attack="action")
    r = read_headline(tmp_path, ref, cfg)
    assert r.fig6_failures == (1, 1) and r.random_failures == 5 and r.ctf_lead_noise == 4.0
    assert r.away_failures is None and r.c1_runs is None and r.strongest_attack_success is None

