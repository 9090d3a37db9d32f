"""Per class, how the M = 30 pose stage's slots win and how valid they are (issue 15).

    MUJOCO_GL=egl python benchmarks/slot_wins.py val 600

For each class of the validation crops: how many slots are the winner (nearest the labelled
rotation, as in training) on at least 1% of the views, and the share of views on which those
slots lie within 15 deg of an equivalent pose. Measured on the shipped ``multi``: 26-30 of 30
slots win; their validity is 0.37-0.51 on the cube, box and parts -- slots specialise by view.
"""

import sys

import numpy as np

from ambigrasp.perception.checkpoint import load_estimator
from ambigrasp.perception.rotations import geodesic_distance
from ambigrasp.perception.train_pose_stage import CropSet, predict_crops

est = load_estimator("assets/checkpoints/multi")
net = est.pose_stage.float()
split = sys.argv[1]
crops = CropSet(f"/root/.cache/ambigrasp/dataset-seed0/{split}", max_objects=int(sys.argv[2]))
idx = np.arange(len(crops))
q, d = predict_crops(net, crops, idx)
M = q.shape[1]
for c, name in enumerate(crops.class_names):
    sel = np.where(crops.classes == c)[0]
    if len(sel) == 0:
        continue
    wins = np.zeros(M)
    valid = np.zeros(M)
    for i in sel:
        eq = crops.equivalents(int(i)) if crops.has_ground_truth else crops.quaternions[i][None]
        dist_label = geodesic_distance(q[i], crops.quaternions[i][None])  # training label
        wins[int(np.argmin(dist_label))] += 1
        dv = np.degrees(geodesic_distance(q[i][:, None], eq[None]).min(axis=1))
        valid += dv < 15
    wr = wins / len(sel)
    vr = valid / len(sel)
    order = np.argsort(-wr)
    print(
        name,
        len(sel),
        "slots with win rate > 1%:",
        int((wr > 0.01).sum()),
        "valid rate of winners>1%:",
        np.round(vr[wr > 0.01].mean(), 2),
        "of others:",
        np.round(vr[wr <= 0.01].mean(), 2) if (wr <= 0.01).any() else None,
    )
