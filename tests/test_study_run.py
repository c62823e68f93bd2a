"""The seed study end to end at tiny budgets (`reproduce --seeds`, docs/METHOD.md §17, "Seed study")."""

import dataclasses
import json

import pytest

from multihyrl import reproduce as R
from multihyrl import study as S
from multihyrl.errors import MultiHyRLError
from multihyrl.study_report import Headline


def test_a_seed_study_trains_each_seed_from_the_shipped_upstream_and_reports_over_the_seeds(tmp_path):
    """`reproduce --seeds` end to end at tiny budgets: the shipped normal agent, critical points and sets copied
    into each seed's folder, pi_0 / pi_1 at PPO seeds 2K / 2K + 1, the report over both seeds, the seeds shipped
    as FAMILY@K, `--status` all done, and a second run trains nothing."""
    from multihyrl.artifacts import ROOT
    from multihyrl.learning.checkpoint import read_sidecar

    tiny = dataclasses.replace(R.QUICK.pi0, fine_tunes=())
    x = dataclasses.replace(R.QUICK.experiments, fig9=False, fig8_runs=0, compare=(), ctf_games=0,
                            robustness_attacks=(),
                            random_layouts_away=dataclasses.replace(R.QUICK.experiments.random_layouts, n_layouts=0))
    cfg = dataclasses.replace(R.ReproduceConfig(), seeds=(1, 0), check_episodes=8, pi0=tiny, pi1=tiny, experiments=x,
                              bootstrap_reps=200)
    out = tmp_path / "study"
    result = S.run_study(out, cfg, progress=False, log=lambda m: None)
    for seed, (s0, s1) in ((0, (0, 1)), (1, (2, 3))):
        here = out / f"seed-{seed}"
        assert (here / "partition" / "sets.npz").read_bytes() == (ROOT / "sets" / "sets.npz").read_bytes()
        assert (here / "normal" / "agent.npz").read_bytes() == (ROOT / "normal" / "agent.npz").read_bytes()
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
    again = S.run_study(out, cfg, progress=False, log=lambda m: None)
    assert all(not r["ran"] for res in again["seeds"].values() for r in res["stages"].values())
