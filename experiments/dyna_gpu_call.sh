#!/usr/bin/env bash
# One device call of a dynamics-regulated (Alg. 2) kinematic-policy run.
#
#   DATA=walksit.pkl RUN=/tmp/runs/dyna BUDGET=480 PACK=$OUT \
#     bash experiments/dyna_gpu_call.sh
#
# DATA: what `egokin train kinpoly --data` reads (a dataset directory or a
# pickle; experiments/dyna_data.py writes a compact one a call can carry).
# Trains `egokin train kinpoly --stage dyna` from INIT (the supervised policy,
# default assets/kinpoly/sl) against UHC (default assets/uhc) for at most
# BUDGET seconds (SIGINT at the deadline: the loop writes a checkpoint and
# exits), continuing the newest checkpoint in RUN if there is one; a run
# carried in as ${RUN_IN}aa, ab, ... (a last call's PACK/dyna_run.tgz.part-*)
# is unpacked to RUN first. SETS: extra `--set KEY=VALUE` words (default
# objects=["chair"], the walk + sit scope of the shipped controller). With
# PACK set, writes PACK/kinpoly_dyna/ (`egokin export kinpoly`) and RUN
# with its newest checkpoint as PACK/dyna_run.tgz.part-* (15 MB pieces).
# DATA may be PKL,meta=FILE (the pickle's train split trains). Unpack with
#   cat dyna_run.tgz.part-* | tar xzf - -C DIR
set -euo pipefail
DATA=${DATA:?set DATA}
RUN=${RUN:-/tmp/runs/dyna}
BUDGET=${BUDGET:-480}
INIT=${INIT:-assets/kinpoly/sl}
SETS=${SETS:-objects=[\"chair\"]}
mkdir -p "$(dirname "$RUN")"
if [ -n "${RUN_IN:-}" ] && compgen -G "${RUN_IN}*" >/dev/null; then
  tmp=$(mktemp -d) && cat "${RUN_IN}"* | tar xzf - -C "$tmp" \
    && rm -rf "$RUN" && mv "$tmp"/* "$RUN"
fi
args=(train kinpoly --stage dyna --data "$DATA" --init "$INIT" --out "$RUN")
[ -n "${UHC:-}" ] && args+=(--uhc "$UHC")
for s in $SETS; do args+=(--set "$s"); done
if compgen -G "$RUN/ckpt_*" >/dev/null; then args+=(--resume "$RUN"); fi
status=0
timeout -s INT -k 90 "$BUDGET" python3 -m egokin.cli "${args[@]}" || status=$?
if [ "$status" -ne 0 ] && [ "$status" -ne 124 ]; then exit "$status"; fi
if [ -n "${PACK:-}" ]; then
  mkdir -p "$PACK"
  python3 -m egokin.cli export kinpoly --run "$RUN" --out "$PACK/kinpoly_dyna" \
    || true
  # The newest checkpoint only: the device tool returns at most 8 files of
  # 16 MiB (the export's 3 and the run's pieces).
  newest=$(ls -d "$RUN"/ckpt_* | sed 's/.*ckpt_//' | sort -n | tail -1)
  excl=()
  for c in "$RUN"/ckpt_*; do
    [ "${c##*ckpt_}" = "$newest" ] || excl+=(--exclude "$(basename "$RUN")/$(basename "$c")")
  done
  tar czf - -C "$(dirname "$RUN")" "${excl[@]}" "$(basename "$RUN")" \
    | split -b 15m - "$PACK/dyna_run.tgz.part-"
  ls -la "$PACK"
fi
