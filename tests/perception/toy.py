"""Toy data for the estimator tests, drawn with numpy (no MuJoCo).

Objects are flat squares lying in a plane parallel to the image, rotated in-plane by an angle
theta about the camera z axis: the rotation object -> camera is the w-x-y-z quaternion
``(cos(theta/2), 0, 0, sin(theta/2))``. Class 0 (``"square"``) is a plain square, so theta and
theta + k 90 deg look the same (a 4-fold ambiguity; the sample stores one of them, as the
paper); class 1 (``"marked"``) carries a coloured corner and is unambiguous. The object's side is
``SIDE_M`` metres, so its depth follows from its pixel size and the focal length.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ambigrasp.perception.model import EstimatorConfig

TOY_CLASSES = ("square", "marked")
SIDE_M = 0.05


def toy_config(num_hypotheses: int, image_size: int = 64, **overrides: Any) -> EstimatorConfig:
    """A small estimator for 64-px toy images (cheap enough for unit tests)."""
    kwargs: dict[str, Any] = {
        "num_classes": len(TOY_CLASSES),
        "class_names": TOY_CLASSES,
        "image_size": image_size,
        "num_hypotheses": num_hypotheses,
        "widths": (16, 24, 32, 48),
        "head_width": 32,
        "anchor_sizes": ((12.0, 18.0), (24.0, 36.0)),
        "depth_reference_m": 0.15,
        "depth_reference_px": 20.0,
    }
    kwargs.update(overrides)
    return EstimatorConfig(**kwargs)


def _quat_z(theta: float) -> np.ndarray:
    return np.array([math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2)], dtype=np.float32)


def toy_sample(
    rng: np.random.Generator,
    image_size: int = 64,
    num_objects: int = 1,
    classes: tuple[int, ...] = (0, 1),
    side_px: tuple[float, float] = (16.0, 26.0),
) -> dict[str, Any]:
    """One toy image with ``num_objects`` non-overlapping squares (see the module docstring)."""
    s = image_size
    f = float(s)
    k = np.array([[f, 0, s / 2], [0, f, s / 2], [0, 0, 1]], dtype=np.float64)
    image = rng.normal(90, 25, size=(s, s, 3)).clip(0, 255)
    image += rng.uniform(-40, 40, size=3)
    ys, xs = np.mgrid[0:s, 0:s].astype(np.float64) + 0.5
    objs: list[dict[str, Any]] = []
    owner = np.full((s, s), -1)
    for _ in range(200):
        if len(objs) == num_objects:
            break
        side = rng.uniform(*side_px)
        half_diag = side / math.sqrt(2)
        c = rng.uniform(half_diag, s - half_diag, size=2)
        if any(np.linalg.norm(c - o["c"]) < half_diag + o["hd"] + 1 for o in objs):
            continue
        theta = rng.uniform(0, 2 * math.pi)
        cls = int(rng.choice(classes))
        dx, dy = xs - c[0], ys - c[1]
        ux = math.cos(theta) * dx + math.sin(theta) * dy
        uy = -math.sin(theta) * dx + math.cos(theta) * dy
        inside = (np.abs(ux) <= side / 2) & (np.abs(uy) <= side / 2)
        colour = rng.uniform(150, 255, size=3) * rng.choice([0.35, 1.0], size=3)
        image[inside] = colour + rng.normal(0, 8, size=(int(inside.sum()), 3))
        if cls == 1:
            corner = inside & (ux > side / 6) & (uy > side / 6)
            image[corner] = 255.0 - colour
        owner[inside] = len(objs)
        ext = side / 2 * (abs(math.cos(theta)) + abs(math.sin(theta)))
        objs.append({"c": c, "hd": half_diag, "side": side, "theta": theta, "cls": cls, "e": ext})
    n = len(objs)
    equivalents = []
    for o in objs:
        ks = range(4) if o["cls"] == 0 else range(1)
        equivalents.append(np.stack([_quat_z(o["theta"] + j * math.pi / 2) for j in ks]))
    return {
        "image": image.clip(0, 255).astype(np.uint8),
        "K": k,
        "boxes": np.array(
            [
                [o["c"][0] - o["e"], o["c"][1] - o["e"], o["c"][0] + o["e"], o["c"][1] + o["e"]]
                for o in objs
            ],
            dtype=np.float32,
        ).reshape(n, 4),
        "classes": np.array([o["cls"] for o in objs], dtype=np.int64),
        "quaternions": np.array([_quat_z(o["theta"]) for o in objs], np.float32).reshape(n, 4),
        "depths_m": np.array([f * SIDE_M / o["side"] for o in objs], dtype=np.float32),
        "centers_px": np.array([o["c"] for o in objs], dtype=np.float32).reshape(n, 2),
        "ambiguous": np.array([o["cls"] == 0 for o in objs], dtype=bool),
        "axes": np.tile(np.array([0, 0, 1], np.float32), (n, 1)),
        "equivalent_quaternions": np.concatenate([np.zeros((0, 4)), *equivalents]).astype(
            np.float32
        ),
        "equivalent_offsets": np.concatenate(
            [[0], np.cumsum([len(e) for e in equivalents])]
        ).astype(np.int64),
        "masks": (owner[None] == np.arange(n)[:, None, None]).reshape(n, s, s),
    }
