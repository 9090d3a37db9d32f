#!/usr/bin/env bash
# M ablation (the paper supplement's Tab. "number of hypotheses"), on a smaller budget than the
# shipped checkpoints: the same data, preset and seed, STEPS steps per model.
#   [OUT=runs/m_ablation] [HYPOTHESES="1 2 5 10 30"] bash benchmarks/m_ablation.sh [STEPS]
# (HYPOTHESES picks a subset, e.g. to run two shells side by side on two cores)
# then: python benchmarks/estimator_tables.py --tables ablation \
#         --checkpoints $OUT/M1,$OUT/M2,$OUT/M5,$OUT/M10,$OUT/M30
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${1:-600}
OUT=${OUT:-runs/m_ablation}
DATA=${AMBIGRASP_CACHE:-$HOME/.cache/ambigrasp}/dataset-seed0
for M in ${HYPOTHESES:-1 2 5 10 30}; do
  .venv/bin/ambigrasp train-estimator --preset default --steps "$STEPS" --hypotheses "$M" \
    --threads 1 --data "$DATA/train" --val "$DATA/val" --out "$OUT/run_M$M" \
    --export "$OUT/M$M" --resume --quiet
done
