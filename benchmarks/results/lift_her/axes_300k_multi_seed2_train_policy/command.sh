#!/bin/bash
# Lift-v0 multi seed 2, the zoo recipe + hand_frame_axes (object_axes_hand key); resumable.
cd "$(git rev-parse --show-toplevel)"
export MUJOCO_GL=egl
exec .venv/bin/python benchmarks/rl_curves.py --arms Lift-v0:sac:multi:world --seeds 2 \
  --total-timesteps 300000 --eval-freq 5000 --curve-episodes 50 --eval-episodes 20 \
  --out runs/rl_curves_lift_axes_multi_s2 --json runs/s27/multi.json --csv runs/s27/multi.csv --png runs/s27/multi.png --quiet \
  --set checkpoint_freq=25000 --set resume=true --set extractor=pose --set hand_frame_axes=true
