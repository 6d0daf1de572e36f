#!/usr/bin/env bash
# One device call's work, in the order of what it unblocks (docs/GPU.md):
#
#   DEST=$OUT END_S=540 bash experiments/gpu_session_call.sh
#
# 1. `egokin bench sweep --members 8 --envs 256`: the vmapped sweep against 8
#    sequential runs (docs/BENCHMARKS.md, "Sweeps");
# 2. `egokin sweep` of experiments/sweep_grid_uhc.json (8 UHC members, 3
#    iterations, 256 envs each): the sweep command itself on the GPU;
# 3. experiments/uhc_bench_call.sh with SKIP_GROUPED: the `egokin bench uhc`
#    rows of the humanoid alone with Brax's PPO beside it, and of all four
#    objects in one model (170 s per row; the grouped row is skipped, its
#    compile takes minutes);
# 4. what is left of END_S seconds: the grouped UHC training run
#    (experiments/uhc_gpu_call.sh, RUN=/tmp/runs/uhc, packed to DEST/pack).
# Every step is time-capped and writes its JSON as soon as it has one, so a
# slow step cannot take the call.
#
# XLA's compiled programs persist across calls: with JAX_COMPILATION_CACHE_DIR
# set, a cache carried in as ${CACHE_IN}aa, ab, ... (e.g.
# CACHE_IN=/path/jaxcache.tgz.part-) is unpacked first and
# the cache is packed back as DEST/jaxcache.tgz.part-* (15 MB pieces, when
# under 45 MB in all), so the next call on the same kind of card skips the
# grouped env's minutes of compile. END_S leaves ~50 s of a 600 s call for
# the export and the packing.
set -uo pipefail
DEST=${DEST:?set DEST}
END_S=${END_S:-540}
mkdir -p "$DEST/bench"
cache=${JAX_COMPILATION_CACHE_DIR:-}
if [ -n "$cache" ] && [ -n "${CACHE_IN:-}" ] && compgen -G "${CACHE_IN}*" >/dev/null; then
  mkdir -p "$cache" && cat "${CACHE_IN}"* | tar xzf - -C "$cache" || true
fi
noise='warn|slow_operation|^\*+$|Very slow|^$'
run() {
  local cap=$1; shift
  echo "== egokin $*" | tee -a "$DEST/bench/bench.log"
  timeout -k 10 "$cap" python3 -m egokin.cli "$@" 2>&1 \
    | grep -v -i -E "$noise" | tee -a "$DEST/bench/bench.log"
}
run 120 bench sweep --members 8 --envs 256 --iterations 2 \
  --json "$DEST/bench/sweep.json"
run 80 sweep experiments/uhc_cpu_smoke.json --env uhc \
  --grid experiments/sweep_grid_uhc.json --out "$DEST/sweep_run" \
  --iterations 3 --set num_envs=256 --set unroll_length=16
# The bench uhc rows (step 3), from the script that owns their settings.
echo "== experiments/uhc_bench_call.sh (SKIP_GROUPED)" | tee -a "$DEST/bench/bench.log"
DEST="$DEST/bench" ROW_S=170 SKIP_GROUPED=1 bash experiments/uhc_bench_call.sh 2>&1 \
  | grep -v -i -E "$noise" | tee -a "$DEST/bench/bench.log"
left=$((END_S - SECONDS))
echo "== training budget ${left}s" | tee -a "$DEST/bench/bench.log"
if [ "$left" -gt 90 ]; then
  RUN=${RUN:-/tmp/runs/uhc} BUDGET=$left CONFIG=experiments/uhc_h100_grouped.json \
    PACK="$DEST/pack" EVAL_S=0 bash experiments/uhc_gpu_call.sh > "$DEST/train.log" 2>&1
  tail -20 "$DEST/train.log"
fi
if [ -n "$cache" ] && [ -d "$cache" ]; then
  tar czf /tmp/jaxcache.tgz -C "$cache" . \
    && [ "$(stat -c %s /tmp/jaxcache.tgz)" -lt 47185920 ] \
    && split -b 15m /tmp/jaxcache.tgz "$DEST/jaxcache.tgz.part-"
fi
