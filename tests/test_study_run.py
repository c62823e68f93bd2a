"""The seed study's shipped upstream (`reproduce --seeds`, docs/METHOD.md §17, "Seed study"): the package's
normal agent, critical points and sets copied into a seed's folder and keyed by their hashes. The study end to
end (trainings, report, `--status`, `--ship`) runs in tests/test_reproduce.py on the quick chain's upstream."""

import dataclasses
import json

from multihyrl import reproduce as R
from multihyrl import study as S


def test_a_seed_study_copies_the_shipped_upstream_into_each_seed_and_trains_nothing_for_it(tmp_path):
    from multihyrl.artifacts import ROOT

    cfg = dataclasses.replace(R.ReproduceConfig(), seeds=(0,), check_episodes=8)
    assert R.upstream_of(cfg) == "shipped"
    here = S.seed_dir(tmp_path, 0)
    result = R.reproduce(here, S.seed_config(cfg, 0), until="partition", progress=False, log=lambda m: None)
    assert list(result["stages"]) == ["normal", "check", "critical", "partition"]
    assert (here / "partition" / "sets.npz").read_bytes() == (ROOT / "sets" / "sets.npz").read_bytes()
    assert (here / "normal" / "agent.npz").read_bytes() == (ROOT / "normal" / "agent.npz").read_bytes()
    record = json.loads((here / "normal" / "stage.json").read_text())
    assert record["outputs"] == R.output_hashes(here / "normal")
