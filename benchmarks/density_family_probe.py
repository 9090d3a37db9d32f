"""Is the density family what holds the log-likelihood back? (issue 15; not a test.)

On the validation views (a pose stage with window renders needs the scenes drawn again, so the
shards must be unpaired `render-dataset` output), per class: the mean log-likelihood of the
view's equivalent true rotations under (a) the checkpoint's own density (the Bingham mixture
over the mean-shift modes with the class's calibrated concentration cap and uniform weight,
:func:`~ambigrasp.perception.evaluation.mixture_log_likelihood`) and (b) a kernel density over
the M hypotheses themselves (an isotropic Bingham of concentration ``c`` at each, mixed with
the uniform density by ``w``), its ``(c, w)`` chosen per class on the even-numbered views and
both scored on the odd-numbered ones (held out). Log-densities on SO(3) of volume pi^2
(uniform = -2.29).

Usage::

    MUJOCO_GL=egl python benchmarks/density_family_probe.py --val $D/val-roi96 \\
        [--checkpoint assets/checkpoints/multi] [--images 400] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from typing import Any

CONCENTRATIONS = (25.0, 50.0, 100.0, 200.0, 400.0, 900.0)
UNIFORM_WEIGHTS = (0.0, 1e-3, 0.01, 0.03, 0.1)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--val", required=True, help="unpaired validation shards with ground truth")
    p.add_argument("--checkpoint", default="assets/checkpoints/multi", help="estimator stem")
    p.add_argument("--images", type=int, default=400, help="validation images used")
    p.add_argument("--json", default=None, help="write the figures here")
    args = p.parse_args(argv)
    if args.images < 1:
        p.error(f"--images must be >= 1, got {args.images}")
    os.environ.setdefault("MUJOCO_GL", "egl")

    import numpy as np
    import torch

    from ambigrasp.bench import machine_description
    from ambigrasp.cli_common import check_output_paths
    from ambigrasp.envs.dataset import ReRenderedShards
    from ambigrasp.fileio import write_json_atomic
    from ambigrasp.perception.bingham import normalization_constant
    from ambigrasp.perception.calibration import _matched_detections
    from ambigrasp.perception.checkpoint import load_estimator
    from ambigrasp.perception.data import ShardDataset
    from ambigrasp.perception.evaluation import mixture_log_likelihood

    check_output_paths(args)
    torch.set_num_threads(1)
    est = load_estimator(args.checkpoint)
    data: Any = ShardDataset(args.val)
    if est.roi_size:
        data = ReRenderedShards(data, est.roi_size)
    cfg = est.config.analysis
    log_f = np.array([math.log(float(normalization_constant([-c] * 3))) for c in CONCENTRATIONS])
    log_so3_from_s3, log_uniform = math.log(2.0), -math.log(math.pi**2)
    classes, own, kde = [], [], []
    for s, j, det in _matched_detections(est, data, args.images):
        a, b = (int(x) for x in s["equivalent_offsets"][j : j + 2])
        eq = np.asarray(s["equivalent_quaternions"][a:b], dtype=np.float64)
        eq /= np.linalg.norm(eq, axis=1, keepdims=True)
        ps = est.analyze(det, s["K"])
        c = det.class_id
        classes.append(c)
        own.append(
            mixture_log_likelihood(
                ps, eq, cfg.density_concentration[c], cfg.density_uniform_weight[c]
            )
        )
        one_minus = 1.0 - (eq @ ps.hypotheses.T) ** 2  # (G, M)
        grid = np.empty((len(CONCENTRATIONS), len(UNIFORM_WEIGHTS)))
        for i, conc in enumerate(CONCENTRATIONS):
            logk = -conc * one_minus - log_f[i]
            top = logk.max(axis=1, keepdims=True)
            log_modes = top[:, 0] + np.log(np.exp(logk - top).mean(axis=1)) + log_so3_from_s3
            for k, w in enumerate(UNIFORM_WEIGHTS):
                mix = (
                    log_modes
                    if w == 0
                    else np.logaddexp(math.log1p(-w) + log_modes, math.log(w) + log_uniform)
                )
                grid[i, k] = float(mix.mean())
        kde.append(grid)
    ids, own_ll, kde_ll = np.array(classes), np.array(own), np.stack(kde)
    per_class: dict[str, Any] = {}
    for c, name in enumerate(est.class_names):
        idx = np.flatnonzero(ids == c)
        if len(idx) < 4:
            continue
        fit, held = idx[::2], idx[1::2]
        i, k = np.unravel_index(int(np.argmax(kde_ll[fit].mean(axis=0))), kde_ll.shape[1:])
        per_class[name] = {
            "views": int(len(idx)),
            "held_out_views": int(len(held)),
            "checkpoint_density": float(own_ll[held].mean()),
            "kde_density": float(kde_ll[held][:, i, k].mean()),
            "kde_concentration": CONCENTRATIONS[i],
            "kde_uniform_weight": UNIFORM_WEIGHTS[k],
        }
    result: dict[str, Any] = {
        "command": "python benchmarks/density_family_probe.py " + " ".join(argv),
        "checkpoint": args.checkpoint,
        "per_class": per_class,
        "mean_over_classes": {
            key: float(np.mean([v[key] for v in per_class.values()]))
            for key in ("checkpoint_density", "kde_density")
        },
        "machine": machine_description(),
    }
    for name, v in per_class.items():
        print(
            f"{name:16s} {v['held_out_views']:3d} held-out views: checkpoint density "
            f"{v['checkpoint_density']:6.2f}, KDE (c={v['kde_concentration']:g}, "
            f"w={v['kde_uniform_weight']:g}) {v['kde_density']:6.2f}"
        )
    print(json.dumps(result["mean_over_classes"]))
    if args.json:
        write_json_atomic(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
