"""How well the head features of an estimator encode each object's rotation (a linear probe).

The pose predictor of an estimator without ``pose_hidden`` is a linear map of one cell's head
features. This script freezes a checkpoint's network, collects its head features at the
positive anchors of rendered shards (the anchors that training regresses poses from), and fits
fresh rotation heads on them for each object: linear and a two-layer MLP, each with a unit
quaternion output (the estimator's) and with the continuous 6-D output of Zhou et al. (CVPR
2019) for comparison. The loss is the geodesic angle; the median angle on the validation
shards' features says how much of the rotation a head of that kind can read out. For an
unambiguous object a low median means one hypothesis slot could be right on every view, which
is what Algorithm 1's PCA test needs (the slots then collapse); a high one means a slot can be
right only on part of the views.

Usage::

    python benchmarks/pose_probe.py --checkpoint assets/checkpoints/multi \\
        --train ~/.cache/ambigrasp/dataset-seed0/train --val ~/.cache/ambigrasp/dataset-seed0/val \\
        --train-images 8000 --objects asym_bracket,cup --json benchmarks/results/pose_probe.json
"""

from __future__ import annotations

import argparse
import itertools
import shlex
import sys
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ambigrasp.fileio import write_json_atomic
from ambigrasp.perception import load_estimator
from ambigrasp.perception.data import ShardDataset, collate
from ambigrasp.perception.loss import encode_targets
from ambigrasp.perception.model import MultiHypothesisSSD, preprocess
from ambigrasp.perception.rotations import quat_to_matrix


def positive_features(
    model: MultiHypothesisSSD, data: ShardDataset, num_images: int, batch: int = 64
) -> dict[str, np.ndarray]:
    """Head features ``F (P, h)``, a one-hot of the anchor shape and level ``S (P, L)``, the
    ground-truth quaternions ``Q (P, 4)`` and classes ``C (P,)`` of every positive anchor."""
    cfg = model.config
    depth_anchor = model.depth_anchor_m()
    shapes = [(lv, s) for lv, a in enumerate(cfg.anchors_per_cell) for s in range(a)]
    feats, onehots, quats, classes = [], [], [], []
    n = min(num_images, len(data))
    with torch.no_grad():
        for start in range(0, n, batch):
            b = collate([data[i] for i in range(start, min(start + batch, n))])
            head = model.head_features(preprocess(b.images))
            enc = encode_targets(b.targets, model.anchors, depth_anchor, cfg)
            img, anc = torch.nonzero(enc.pos, as_tuple=True)
            vec = torch.zeros(len(anc), cfg.head_width)
            shape_id = torch.zeros(len(anc), dtype=torch.int64)
            first = 0
            for lv, (f, a) in enumerate(zip(head, cfg.anchors_per_cell, strict=True)):
                stop = first + f.shape[-2] * f.shape[-1] * a
                sel = torch.nonzero((anc >= first) & (anc < stop)).squeeze(1)
                local = anc[sel] - first
                vec[sel] = f.flatten(2)[img[sel], :, local // a]
                shape_id[sel] = torch.tensor(
                    [shapes.index((lv, int(s))) for s in (local % a).tolist()], dtype=torch.int64
                )
                first = stop
            feats.append(vec.numpy())
            onehots.append(F.one_hot(shape_id, len(shapes)).float().numpy())
            quats.append(enc.quat.numpy())
            classes.append((enc.labels[img, anc] - 1).numpy())
    return {
        "F": np.concatenate(feats),
        "S": np.concatenate(onehots),
        "Q": np.concatenate(quats),
        "C": np.concatenate(classes),
    }


def _six_d(out: torch.Tensor) -> torch.Tensor:
    """Gram-Schmidt of two 3-vectors -> rotation matrix (Zhou et al. 2019)."""
    e1 = F.normalize(out[..., :3], dim=-1)
    b = out[..., 3:]
    e2 = F.normalize(b - (e1 * b).sum(-1, keepdim=True) * e1, dim=-1)
    return torch.stack([e1, e2, torch.cross(e1, e2, dim=-1)], dim=-1)


def _quat_matrix(q: torch.Tensor) -> torch.Tensor:
    w, x, y, z = F.normalize(q, dim=-1).unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).view(*q.shape[:-1], 3, 3)


def _angle(r: torch.Tensor, r_gt: torch.Tensor) -> torch.Tensor:
    cos = (((r * r_gt).sum((-1, -2)) - 1.0) / 2.0).clamp(-1 + 1e-6, 1 - 1e-6)
    return torch.acos(cos)


def fit_probe(
    x_tr: torch.Tensor,
    r_tr: torch.Tensor,
    x_va: torch.Tensor,
    r_va: torch.Tensor,
    output: str,
    hidden: int,
    iterations: int,
    seed: int,
) -> dict[str, float]:
    """Fit one head (``output`` "quaternion" or "6d"; ``hidden`` 0 = linear) and report the
    median train/validation angles in degrees and the validation share under 15 deg."""
    torch.manual_seed(seed)
    dim = 4 if output == "quaternion" else 6
    d_in = x_tr.shape[1]
    widths = [d_in] + ([hidden, hidden] if hidden else [])
    layers: list[nn.Module] = []
    for w_in, w_out in itertools.pairwise(widths):
        layers += [nn.Linear(w_in, w_out), nn.ReLU()]
    net = nn.Sequential(*layers, nn.Linear(widths[-1], dim))
    to_matrix = _quat_matrix if output == "quaternion" else _six_d
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(iterations):
        idx = torch.randint(len(x_tr), (min(512, len(x_tr)),), generator=gen)
        loss = _angle(to_matrix(net(x_tr[idx])), r_tr[idx]).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        e_tr = torch.rad2deg(_angle(to_matrix(net(x_tr)), r_tr)).numpy()
        e_va = torch.rad2deg(_angle(to_matrix(net(x_va)), r_va)).numpy()
    return {
        "train_median_deg": float(np.median(e_tr)),
        "val_median_deg": float(np.median(e_va)),
        "val_below_15deg": float(np.mean(e_va < 15.0)),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--train", required=True, help="training shards (features to fit on)")
    p.add_argument("--val", required=True, help="validation shards (features to test on)")
    p.add_argument("--train-images", type=int, default=8000)
    p.add_argument("--val-images", type=int, default=1000)
    p.add_argument("--objects", default="asym_bracket,cup")
    p.add_argument("--iterations", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    est = load_estimator(args.checkpoint)
    model = est.model.eval()
    names = [n.strip() for n in args.objects.split(",") if n.strip()]
    unknown = [n for n in names if n not in est.class_names]
    if unknown:
        raise SystemExit(f"--objects {unknown} unknown; the checkpoint knows {est.class_names}")
    tr = positive_features(model, ShardDataset(args.train), args.train_images)
    va = positive_features(model, ShardDataset(args.val), args.val_images)
    results: dict[str, Any] = {}
    for name in names:
        c = est.class_names.index(name)
        mtr, mva = tr["C"] == c, va["C"] == c
        x_tr = np.concatenate([tr["F"][mtr], tr["S"][mtr]], 1)
        x_va = np.concatenate([va["F"][mva], va["S"][mva]], 1)
        mu, sd = x_tr.mean(0), x_tr.std(0) + 1e-3
        xt, xv = (torch.tensor((x - mu) / sd, dtype=torch.float32) for x in (x_tr, x_va))
        rt, rv = (
            torch.tensor(np.stack([quat_to_matrix(q) for q in z]), dtype=torch.float32)
            for z in (tr["Q"][mtr], va["Q"][mva])
        )
        rows = {}
        for output in ("quaternion", "6d"):
            for hidden in (0, 256):
                key = f"{output}_{'linear' if hidden == 0 else 'mlp256'}"
                rows[key] = fit_probe(xt, rt, xv, rv, output, hidden, args.iterations, args.seed)
                print(
                    f"{name:16s} {key:16s} train {rows[key]['train_median_deg']:6.1f} deg  "
                    f"val {rows[key]['val_median_deg']:6.1f} deg  "
                    f"val < 15 deg {100 * rows[key]['val_below_15deg']:5.1f}%",
                    flush=True,
                )
        results[name] = {"train_anchors": int(mtr.sum()), "val_anchors": int(mva.sum()), **rows}
    if args.json:
        doc = {
            "command": "python benchmarks/pose_probe.py " + shlex.join(sys.argv[1:]),
            "checkpoint": args.checkpoint,
            "per_object": results,
        }
        write_json_atomic(args.json, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
