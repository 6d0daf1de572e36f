#!/usr/bin/env bash
# Remakes the shipped demo clip assets/demo/ (see assets/demo/README.md):
# a 4 s synthetic sit-on-chair take, 128 x 128, seed 0. CPU, ~15 s.
#
#   bash experiments/make_demo_clip.sh [OUT_DIR]
set -euo pipefail
OUT=${1:-assets/demo}
PYTHON=${PYTHON:-.venv/bin/python}
JAX_PLATFORMS=cpu "$PYTHON" -m egokin.demo --make-clip "$OUT" --seed 0 --size 128 --seconds 4
