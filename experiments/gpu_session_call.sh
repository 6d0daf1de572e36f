#!/usr/bin/env bash
# One device call's work, in the order of what it unblocks (docs/GPU.md):
#
#   DEST=$OUT END_S=540 bash experiments/gpu_session_call.sh
#
# 1. UHC training (experiments/uhc_gpu_call.sh) for TRAIN_S seconds (default
#    400) of CONFIG (default experiments/uhc_gpu_demo.json: walk + sit with
#    the chair, the demo's scope), RUN=/tmp/runs/uhc unless set; a run
#    carried in as ${RUN_IN}aa, ab, ... (the last call's DEST/pack/
#    uhc_run.tgz.part-*) is unpacked and resumed. Packed to DEST/pack with
#    the exported controller. Everything later needs a trained controller,
#    and the first run (2026-12-19) showed the training must be watched at
#    scale (docs/UHC.md), so it goes first.
# 2. What is left of END_S, each step time-capped, its JSON written as soon
#    as it has one: Brax's PPO on the humanoid-alone `bench uhc` row
#    (--skip-egokin: egokin's row was measured, docs/BENCHMARKS.md), then
#    `egokin bench sweep --members 8 --envs 256` (the vmapped sweep against
#    8 sequential runs).
#
# XLA's compiled programs persist across calls: with JAX_COMPILATION_CACHE_DIR
# set, a cache carried in as ${CACHE_IN}aa, ab, ... is unpacked first and
# the cache is packed back as DEST/jaxcache.tgz.part-* (15 MB pieces, when
# under 45 MB in all), so the next call on the same kind of card skips the
# compiles. END_S leaves ~50 s of a 600 s call for the packing.
set -uo pipefail
DEST=${DEST:?set DEST}
END_S=${END_S:-540}
TRAIN_S=${TRAIN_S:-400}
RUN=${RUN:-/tmp/runs/uhc}
CONFIG=${CONFIG:-experiments/uhc_gpu_demo.json}
mkdir -p "$DEST/bench" "$(dirname "$RUN")"
cache=${JAX_COMPILATION_CACHE_DIR:-}
if [ -n "$cache" ] && [ -n "${CACHE_IN:-}" ] && compgen -G "${CACHE_IN}*" >/dev/null; then
  mkdir -p "$cache" && cat "${CACHE_IN}"* | tar xzf - -C "$cache" || true
fi
if [ -n "${RUN_IN:-}" ] && compgen -G "${RUN_IN}*" >/dev/null; then
  # The pack holds the run directory under its own name: unpack beside RUN.
  tmp=$(mktemp -d) && cat "${RUN_IN}"* | tar xzf - -C "$tmp" \
    && rm -rf "$RUN" && mv "$tmp"/* "$RUN"
fi
noise='warn|slow_operation|^\*+$|Very slow|^$'
run() {
  local cap=$1; shift
  echo "== egokin $*" | tee -a "$DEST/bench/bench.log"
  timeout -k 10 "$cap" python3 -m egokin.cli "$@" 2>&1 \
    | grep -v -i -E "$noise" | tee -a "$DEST/bench/bench.log"
}
echo "== training ${TRAIN_S}s: $CONFIG -> $RUN" | tee -a "$DEST/bench/bench.log"
RUN=$RUN BUDGET=$TRAIN_S CONFIG=$CONFIG PACK="$DEST/pack" EVAL_S=0 \
  bash experiments/uhc_gpu_call.sh > "$DEST/train.log" 2>&1
tail -5 "$DEST/train.log"
left=$((END_S - SECONDS))
if [ "$left" -gt 60 ]; then
  cap=$(( left > 200 ? 200 : left ))
  run "$cap" bench uhc --envs 4096 --iterations 2 --unroll 16 \
    --set num_epochs=5 --set num_minibatches=16 --brax --skip-egokin \
    --json "$DEST/bench/uhc_bench_brax.json"
fi
left=$((END_S - SECONDS))
if [ "$left" -gt 60 ]; then
  run "$left" bench sweep --members 8 --envs 256 --iterations 2 \
    --json "$DEST/bench/sweep.json"
fi
if [ -n "$cache" ] && [ -d "$cache" ]; then
  tar czf /tmp/jaxcache.tgz -C "$cache" . \
    && [ "$(stat -c %s /tmp/jaxcache.tgz)" -lt 47185920 ] \
    && split -b 15m /tmp/jaxcache.tgz "$DEST/jaxcache.tgz.part-"
fi
