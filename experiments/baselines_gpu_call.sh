#!/usr/bin/env bash
# One device call of a baseline's training run (docs/BASELINES.md).
#
#   STAGE=posereg RUN=runs/posereg_gpu DATA=runs/splits/mocap BUDGET=480 \
#     bash experiments/baselines_gpu_call.sh
#   STAGE=egopose RUN=runs/egopose DATA=runs/splits/mocap \
#     POSEREG=runs/posereg_gpu BUDGET=480 bash experiments/baselines_gpu_call.sh
#
# Trains for at most BUDGET seconds of wall time, continuing the newest
# checkpoint in RUN if there is one (SIGINT at the deadline: both trainers
# write a checkpoint and exit), then, with PACK set, writes RUN as
# PACK/<stage>_run.tgz.part-aa, -ab, ... (15 MB pieces). Unpack with
#   cat <stage>_run.tgz.part-* | tar xzf - -C DIR
set -euo pipefail
STAGE=${STAGE:?set STAGE=posereg or STAGE=egopose}
RUN=${RUN:-runs/$STAGE}
BUDGET=${BUDGET:-480}
DATA=${DATA:-runs/splits/mocap}
case "$STAGE" in
  posereg)
    CONFIG=${CONFIG:-experiments/posereg_gpu.json}
    args=(train posereg --data "$DATA" --config "$CONFIG" --out "$RUN")
    if compgen -G "$RUN/checkpoints/*" >/dev/null; then args+=(--resume "$RUN"); fi
    ;;
  egopose)
    CONFIG=${CONFIG:-experiments/egopose_h100.json}
    args=(train egopose --config "$CONFIG" --out "$RUN"
          --set "data.dataset=$DATA" --set "data.posereg=${POSEREG:-runs/posereg_gpu}")
    if compgen -G "$RUN/ckpt_*" >/dev/null; then args+=(--resume "$RUN"); fi
    ;;
  *) echo "STAGE must be posereg or egopose, got $STAGE" >&2; exit 2 ;;
esac
status=0
timeout -s INT -k 90 "$BUDGET" python3 -m egokin.cli "${args[@]}" || status=$?
if [ "$status" -ne 0 ] && [ "$status" -ne 124 ]; then exit "$status"; fi
if [ -n "${PACK:-}" ]; then
  tar czf - -C "$(dirname "$RUN")" "$(basename "$RUN")" \
    | split -b 15m - "$PACK/${STAGE}_run.tgz.part-"
  ls -la "$PACK"
fi
