"""Loader of the object library in ``assets/objects/<name>/``.

The files are built by the asset build tool :mod:`ambigrasp.assets.build_objects`; this module
only reads them.

Units and frames: metres, kilograms; every array is in the object frame, whose origin is the
centre of the axis-aligned bounding box of the visual mesh (BOP convention). A symmetry is a
4x4 object-frame transform ``S`` with ``x' = S x`` (rows = BOP's flattened row-major 4x4):
poses ``T`` and ``T @ S`` look identical. ``symmetries`` are the *visual* ones (what a camera
cannot tell apart); ``shape_symmetries`` ignore the feature parts (the cup's handle, the mark
on ``marked_cylinder``), i.e. they are what remains ambiguous while no feature part is seen.

A stable pose ``T`` maps object to table coordinates with the table plane at z = 0: its
translation is (0, 0, resting height of the object origin); compose a yaw (and x, y shift) on
the left, ``Rz(yaw) @ T``, for any placement. Where ``stable_pose_roll_axes[i]`` is given,
``T @ S_roll(phi)`` (rotation about that object-frame axis) is an equally valid resting pose
for any phi, e.g. a lying cylinder's roll.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path

import numpy as np

OBJECT_NAMES: tuple[str, ...] = (
    "cube",
    "box",
    "cylinder",
    "cup",
    "marked_cylinder",
    "part_two_sym",
    "part_multi_sym",
    "asym_bracket",
)

DEFAULT_SYMMETRY_STEP_RAD = math.radians(5.0)
"""Step used to discretise continuous symmetries in ``ObjectModel.symmetries``.

5 deg keeps the sets small (72 per continuous axis) for ground-truth labels; the BOP metrics
want <= 0.01 rad, which ``ObjectModel.symmetry_transforms`` provides on request."""


def assets_dir() -> Path:
    """Folder holding one sub-folder per object (``ambigrasp/assets/objects``)."""
    return Path(str(files("ambigrasp.assets"))) / "objects"


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


def _float3(v: list[float], what: str) -> tuple[float, float, float]:
    """The three numbers of an ``object.json`` list (ValueError on another length)."""
    if len(v) != 3:
        raise ValueError(f"{what} must hold 3 numbers, got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


def _float4(v: list[float], what: str) -> tuple[float, float, float, float]:
    """The four numbers of an ``object.json`` list (ValueError on another length)."""
    if len(v) != 4:
        raise ValueError(f"{what} must hold 4 numbers, got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]), float(v[3]))


def axis_rotation(axis: np.ndarray, offset: np.ndarray, angle_rad: float) -> np.ndarray:
    """4x4 rotation by ``angle_rad`` about the line through ``offset`` along unit ``axis``."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    r = np.eye(3) + math.sin(angle_rad) * k + (1.0 - math.cos(angle_rad)) * (k @ k)
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = np.asarray(offset, float) - r @ np.asarray(offset, float)
    return m


def discretise_symmetries(
    discrete: tuple[np.ndarray, ...] | list[np.ndarray],
    axes: tuple[np.ndarray, ...],
    offsets: tuple[np.ndarray, ...],
    max_step_rad: float,
) -> list[np.ndarray]:
    """BOP-style symmetry set: every continuous step composed with every discrete symmetry.

    ``discrete`` excludes the identity; the result starts with the identity. At most one
    continuous axis is supported (no object here has more; a sphere would need SO(3)).
    """
    if max_step_rad <= 0:
        raise ValueError(f"max_step_rad must be > 0, got {max_step_rad}")
    if len(axes) > 1:
        raise ValueError(f"at most one continuous symmetry axis is supported, got {len(axes)}")
    group = [np.eye(4), *discrete]
    if not axes:
        return [g.copy() for g in group]
    n = math.ceil(2.0 * math.pi / max_step_rad)
    steps = [axis_rotation(axes[0], offsets[0], 2.0 * math.pi * i / n) for i in range(n)]
    return [c @ g for g in group for c in steps]


@dataclass(frozen=True)
class ObjectModel:
    """One library object as loaded from ``assets/objects/<name>/`` (metres, object frame).

    ``visual_meshes`` maps part -> OBJ path (``body`` always; ``handle``/``mark`` are feature
    parts where present); ``collision_meshes`` are convex OBJ parts; ``points_m`` are surface
    points of all visual parts, closed under the discrete visual symmetries.
    """

    name: str
    directory: Path
    mass_kg: float
    com_m: np.ndarray
    inertia_kgm2: np.ndarray
    friction: tuple[float, float, float]
    rgba: dict[str, tuple[float, float, float, float]]
    visual_meshes: dict[str, Path]
    feature_parts: tuple[str, ...]
    collision_meshes: tuple[Path, ...]
    points_m: np.ndarray
    model_info: dict
    diameter_m: float
    symmetries: tuple[np.ndarray, ...]
    shape_symmetries: tuple[np.ndarray, ...]
    stable_poses: tuple[np.ndarray, ...]
    stable_pose_probs: np.ndarray
    continuous_axes: tuple[np.ndarray, ...]
    shape_continuous_axes: tuple[np.ndarray, ...]
    continuous_offsets: tuple[np.ndarray, ...]
    """Points (object frame, m) the ``continuous_axes`` pass through (BOP ``offset``)."""
    shape_continuous_offsets: tuple[np.ndarray, ...]
    symmetries_discrete: tuple[np.ndarray, ...]
    """Visual discrete symmetries without the identity (as in ``models_info.json``)."""
    shape_symmetries_discrete: tuple[np.ndarray, ...]
    stable_pose_roll_axes: tuple[tuple[np.ndarray, np.ndarray] | None, ...]
    """Per stable pose: (unit axis, point) of a free roll, or None (see the module docstring)."""
    description: str

    def symmetry_transforms(
        self, max_step_rad: float = 0.01, shape: bool = False
    ) -> list[np.ndarray]:
        """Symmetry set (4x4, identity first) with continuous ones sampled at <= max_step_rad.

        ``shape=True`` gives the symmetries of the shape ignoring feature parts.
        """
        if shape:
            return discretise_symmetries(
                self.shape_symmetries_discrete,
                self.shape_continuous_axes,
                self.shape_continuous_offsets,
                max_step_rad,
            )
        return discretise_symmetries(
            self.symmetries_discrete, self.continuous_axes, self.continuous_offsets, max_step_rad
        )


def _matrices(flat: list[list[float]]) -> tuple[np.ndarray, ...]:
    return tuple(_readonly(np.reshape(m, (4, 4))) for m in flat)


def _axes(entries: list[dict]) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    axes = tuple(_readonly(np.asarray(e["axis"]) / np.linalg.norm(e["axis"])) for e in entries)
    return axes, tuple(_readonly(e["offset"]) for e in entries)


def _frozen_set(ms: list[np.ndarray]) -> tuple[np.ndarray, ...]:
    return tuple(_readonly(m) for m in ms)


@functools.cache
def load_object(name: str) -> ObjectModel:
    """Load (once, then cached) the object ``name``, one of ``OBJECT_NAMES``."""
    if name not in OBJECT_NAMES:
        raise ValueError(f"unknown object {name!r}; allowed: {', '.join(OBJECT_NAMES)}")
    directory = assets_dir() / name
    meta = json.loads((directory / "object.json").read_text())
    info = json.loads((directory / "models_info.json").read_text())
    points = np.load(directory / "points.npy", allow_pickle=False)

    sym_d = _matrices(info["symmetries_discrete"])
    axes, offsets = _axes(info["symmetries_continuous"])
    shape_d = _matrices(meta["shape_symmetries_discrete"])
    shape_axes, shape_offsets = _axes(meta["shape_symmetries_continuous"])
    step = DEFAULT_SYMMETRY_STEP_RAD
    roll_axes: list[tuple[np.ndarray, np.ndarray] | None] = []
    for pose in meta["stable_poses"]:
        roll = pose.get("roll_axis")
        roll_axes.append(
            None if roll is None else (_readonly(roll["axis"]), _readonly(roll["offset"]))
        )
    return ObjectModel(
        name=name,
        directory=directory,
        mass_kg=float(meta["mass_kg"]),
        com_m=_readonly(meta["com_m"]),
        inertia_kgm2=_readonly(meta["inertia_kgm2"]),
        friction=_float3(meta["friction"], f"{name}'s friction"),
        rgba={k: _float4(v, f"{name}'s rgba[{k!r}]") for k, v in meta["rgba"].items()},
        visual_meshes={p: directory / f"visual_{p}.obj" for p in meta["visual_parts"]},
        feature_parts=tuple(meta["feature_parts"]),
        collision_meshes=tuple(directory / f for f in meta["collision_parts"]),
        points_m=_readonly(points),
        model_info=info,
        diameter_m=float(info["diameter"]),
        symmetries=_frozen_set(discretise_symmetries(sym_d, axes, offsets, step)),
        shape_symmetries=_frozen_set(
            discretise_symmetries(shape_d, shape_axes, shape_offsets, step)
        ),
        stable_poses=_matrices([p["T"] for p in meta["stable_poses"]]),
        stable_pose_probs=_readonly(np.array([p["probability"] for p in meta["stable_poses"]])),
        continuous_axes=axes,
        shape_continuous_axes=shape_axes,
        continuous_offsets=offsets,
        shape_continuous_offsets=shape_offsets,
        symmetries_discrete=sym_d,
        shape_symmetries_discrete=shape_d,
        stable_pose_roll_axes=tuple(roll_axes),
        description=str(meta["description"]),
    )
