#!/usr/bin/env bash
# One device call of the shipped UHC's training run (experiments/uhc_h100.json).
#
#   RUN=/tmp/runs/uhc BUDGET=480 PACK=$OUT bash experiments/uhc_gpu_call.sh
#
# Trains for at most BUDGET seconds of wall time, continuing the newest
# checkpoint in RUN if there is one (SIGINT at the deadline: the loop writes a
# checkpoint and exits), then, with PACK set, writes RUN (newest checkpoint,
# logs, configs) as PACK/uhc_run.tgz.part-aa, -ab, ... (15 MB pieces, the
# device tool's file limit), PACK/uhc_asset/ (`egokin export uhc`) and
# PACK/eval_mjx.json (`egokin eval uhc --backend mjx` on the test split).
# With INIT=DIR and no checkpoint in RUN, the run starts from DIR's newest
# checkpoint (`egokin train uhc --init`), from scratch if that fails. With
# FROM=DIR (a run carried into the call, e.g. under .gpu/) and no checkpoint
# in RUN, DIR is copied to RUN first and resumed. Unpack with
#   cat uhc_run.tgz.part-* | tar xzf - -C DIR
# Keep RUN outside the repository (e.g. /tmp/runs/NAME): on 2026-12-21 a run
# under .gpu/runs was gone at the next call on the same warm machine, and the
# call trained again from INIT. The device calls that trained the shipped
# controller are listed in docs/UHC.md.
set -euo pipefail
export EGOKIN_CACHE=${EGOKIN_CACHE:-/tmp/egokin_cache}  # motions synthesized once
# MuJoCo Warp builds its CUDA graph outside JAX's pool: at 0.9 that ran out
# of memory on an H200 (4,096 envs, four objects; docs/GPU.md).
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.6}
RUN=${RUN:-/tmp/runs/uhc}
BUDGET=${BUDGET:-480}
CONFIG=${CONFIG:-experiments/uhc_h100.json}
if [ -n "${FROM:-}" ] && ! compgen -G "$RUN/ckpt_*" >/dev/null; then
  mkdir -p "$(dirname "$RUN")" && rm -rf "$RUN" && cp -r "$FROM" "$RUN"
fi
args=(train uhc --config "$CONFIG" --out "$RUN")
if compgen -G "$RUN/ckpt_*" >/dev/null; then args+=(--resume "$RUN")
elif [ -n "${INIT:-}" ]; then args+=(--init "$INIT"); fi
status=0
timeout -s INT -k 90 "$BUDGET" python3 -m egokin.cli "${args[@]}" || status=$?
if [ "$status" -ne 0 ] && [ "$status" -ne 124 ] && [ -n "${INIT:-}" ] \
    && ! compgen -G "$RUN/ckpt_*" >/dev/null; then
  # A warm start that could not start (e.g. shapes that do not fit) must not
  # cost the call: train from scratch for what is left of the budget.
  echo "--init $INIT failed ($status); training from scratch"
  rm -rf "$RUN"; status=0
  timeout -s INT -k 90 "$((BUDGET - SECONDS))" python3 -m egokin.cli \
    train uhc --config "$CONFIG" --out "$RUN" || status=$?
fi
if [ "$status" -ne 0 ] && [ "$status" -ne 124 ]; then exit "$status"; fi
if [ -n "${PACK:-}" ]; then
  # The controller alone (a few MB: what assets/uhc ships) and a quick MJX
  # evaluation on the test split (EVAL_S seconds at most).
  python3 -m egokin.cli export uhc --run "$RUN" --out "$PACK/uhc_asset"
  if [ "${EVAL_S:-120}" -gt 0 ]; then  # EVAL_S=0: no evaluation
    timeout "${EVAL_S:-120}" python3 -m egokin.cli eval uhc --checkpoint "$RUN" \
      --split test --backend mjx --json "$PACK/eval_mjx.json" || true
  fi
  tar czf - -C "$(dirname "$RUN")" "$(basename "$RUN")" \
    | split -b 15m - "$PACK/uhc_run.tgz.part-"
  ls -la "$PACK"
fi
