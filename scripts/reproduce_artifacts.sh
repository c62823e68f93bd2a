#!/usr/bin/env bash
# Rebuild every shipped artefact from scratch, in order, exactly as they were made
# (docs/ARTIFACTS.md). About 2.5 hours on a 2-core CPU; run it in the background:
#   nohup scripts/reproduce_artifacts.sh runs/repro > runs/repro.log 2>&1 &
# Each training step is resumable: re-running the script continues where it stopped.
set -euo pipefail
OUT=${1:-runs/repro}
HYBRID_STEPS=${HYBRID_STEPS:-1000000}  # pi_0 runs 3x, pi_1 5x as long
mkdir -p "$OUT"
resume() { [ -f "$1/checkpoint/run.json" ] && echo --resume || true; }

# 1. the normal agent (Sec. 3.2): PPO, paper config, 5M steps, seed 0
[ -f "$OUT/normal/agent.npz" ] || multihyrl train normal --seed 0 --out "$OUT/normal" --no-progress $(resume "$OUT/normal")
multihyrl check normal --agent "$OUT/normal/agent.npz" --episodes 300 --json "$OUT/normal/check.json"
# 2. its critical points (Algorithm 1, seed 0) and the extended sets (Sec. 4.3)
multihyrl critical-points --agent "$OUT/normal/agent.npz" --seed 0 --out "$OUT/sets/critical_points.npz" --no-progress
multihyrl partition --critical "$OUT/sets/critical_points.npz" --out "$OUT/sets/sets.npz"
# 3. pi_0 (Sec. 4.4): a fresh init, 3M steps (shipped: run to 1M, then extended to 2M and 3M
#    with --resume: the same computation)
[ -f "$OUT/pi0/agent.npz" ] || multihyrl train hybrid --mode 0 --init none --steps $((3 * HYBRID_STEPS)) --seed 0 \
    --sets "$OUT/sets/sets.npz" --out "$OUT/pi0" --no-progress $(resume "$OUT/pi0")
# 4. pi_1 (Sec. 4.4): a fresh init, PPO seed 1, 5M steps with a snapshot every 32 updates; the
#    shipped pi_1 is the snapshot after update 256 (4,194,304 steps), chosen with `multihyrl select`
#    on starts off Fig. 6's (src/multihyrl/artifacts/pi1/selection.md)
[ -f "$OUT/pi1/agent.npz" ] || multihyrl train hybrid --mode 1 --init none --steps $((5 * HYBRID_STEPS)) --seed 1 \
    --sets "$OUT/sets/sets.npz" --out "$OUT/pi1" --snapshot-every 32 --no-progress $(resume "$OUT/pi1")
echo "done: ship $OUT/normal, $OUT/pi0, $OUT/pi1/snapshots/agent-u00256.* (agent.*; curve.* up to update 256) and $OUT/sets/* under src/multihyrl/artifacts/"
