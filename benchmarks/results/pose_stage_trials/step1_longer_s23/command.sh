#!/bin/bash
# Issue 15: continue step 1 (M = 1 window pose stage) from the shipped single, marked cylinder 3x.
cd /work/main; export MUJOCO_GL=egl
D=~/.cache/ambigrasp/dataset-seed0
O=runs/s23/pose_m1_roi96_cw3_more
exec .venv/bin/ambigrasp train-pose-stage --data $D/train-roi96 --val $D/val-roi96 --out $O \
  --num-hypotheses 1 --class-weights marked_cylinder=3 --roi-size 96 --roi-margin 0.15 \
  --init-from assets/checkpoints/single --steps 8000 --lr 0.0003 --eval-interval 2000 \
  --threads 1 --seed 2 --export $O/export --json $O/result.json
