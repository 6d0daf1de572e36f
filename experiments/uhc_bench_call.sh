#!/usr/bin/env bash
# The UHC training-throughput rows of docs/BENCHMARKS.md in one device call:
#
#   DEST=$OUT ENVS=4096 bash experiments/uhc_bench_call.sh
#
# Each row is `egokin bench uhc` (one jitted PPO iteration, rollout + GAE +
# all epochs; the median of the timed iterations after a warm-up) at the
# settings of experiments/uhc_h100*.json: unroll 16, 5 epochs of 16
# minibatches. Rows: the humanoid alone, egokin and Brax's ppo.train on the
# same env; all four objects in one MJX model; the grouped env (one model per
# object group). Each row has ROW_S seconds at most, so one slow compile
# cannot take the call; its JSON is written after every result.
set -uo pipefail
DEST=${DEST:-docs/results}
ENVS=${ENVS:-4096}
ROW_S=${ROW_S:-240}
mkdir -p "$DEST"
common=(--envs "$ENVS" --iterations 2 --unroll 16 --set num_epochs=5
        --set num_minibatches=16)
objects=(--objects chair,box,obstacle,platform --kinds sit,push,step,avoid,walk
         --clips 10)
bench() { timeout -k 20 "$ROW_S" python3 -m egokin.cli bench uhc "$@" || true; }
bench "${common[@]}" --brax --json "$DEST/uhc_bench_humanoid.json"
bench "${common[@]}" "${objects[@]}" --json "$DEST/uhc_bench_objects.json"
if [ -z "${SKIP_GROUPED:-}" ]; then
  bench "${common[@]}" "${objects[@]}" --grouped \
    --json "$DEST/uhc_bench_grouped.json"
fi
