#!/usr/bin/env bash
# M ablation (the paper supplement's Tab. "number of hypotheses"), on a smaller budget than the
# shipped checkpoints: the same data, preset and seed, STEPS steps per model.
#   bash benchmarks/m_ablation.sh [STEPS]
# then: python benchmarks/estimator_tables.py --tables ablation \
#         --checkpoints runs/m_ablation/M1,runs/m_ablation/M2,runs/m_ablation/M5,runs/m_ablation/M10,runs/m_ablation/M30
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${1:-600}
DATA=${AMBIGRASP_CACHE:-$HOME/.cache/ambigrasp}/dataset-seed0
for M in 1 2 5 10 30; do
  .venv/bin/ambigrasp train-estimator --preset default --steps "$STEPS" --hypotheses "$M" \
    --threads 1 --data "$DATA/train" --val "$DATA/val" --out "runs/m_ablation/run_M$M" \
    --export "runs/m_ablation/M$M" --resume --quiet
done
