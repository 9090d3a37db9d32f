"""Tests of the object library: regeneration, symmetries, collision parts, poses, graspability."""

from __future__ import annotations

import importlib
import math
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull, cKDTree

from ambigrasp.assets import build_objects
from ambigrasp.envs.objects import OBJECT_NAMES, ObjectModel, assets_dir, load_object

_SURFACE_TOL_M = 5e-4  # polygonal circles deviate <= 0.03 mm; a wrong turn moves points by cm
_POINT_SET_TOL_M = 1e-3
_MAX_GRASP_WIDTH_M = 0.065
_PAD_HALF_WIDTH_M = 0.01  # Franka-like finger pads are ~2 cm wide
_FINGER_DEPTH_M = 0.03  # how far below the object's top the pads reach


def _mesh(path) -> trimesh.Trimesh:
    return trimesh.load(path, force="mesh", process=False)


def _point_triangle_distance(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Distance (P,) from each point to the nearest of the triangles (F,3,3)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    p = points[:, None, :]
    n = np.cross(b - a, c - a)
    n_len = np.linalg.norm(n, axis=1)
    n = n / np.where(n_len > 0, n_len, 1.0)[:, None]
    plane = np.einsum("pfk,fk->pf", p - a, n)
    proj = p - plane[..., None] * n
    inside = np.ones(plane.shape, bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("pfk,fk->pf", np.cross(v - u, proj - u), n) >= 0
    best = np.where(inside, np.abs(plane), np.inf)
    for u, v in ((a, b), (b, c), (c, a)):
        e = v - u
        t = np.clip(np.einsum("pfk,fk->pf", p - u, e) / np.einsum("fk,fk->f", e, e), 0, 1)
        best = np.minimum(best, np.linalg.norm(p - (u + t[..., None] * e), axis=-1))
    return best.min(axis=1)


def _apply(s: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ s[:3, :3].T + s[:3, 3]


def _maps_parts_onto_themselves(model: ObjectModel, s: np.ndarray, parts=None) -> bool:
    """Whether ``s`` maps surface samples of every part onto the same part's surface.

    Checking part by part makes colour count: the marked cylinder's flip moves the red mark onto
    the grey cap, which is geometrically only 0.3 mm away.
    """
    for part in parts or model.visual_meshes:
        mesh = _mesh(model.visual_meshes[part])
        samples, _ = trimesh.sample.sample_surface(mesh, 150, seed=7)
        d = _point_triangle_distance(_apply(s, np.asarray(samples)), mesh.triangles)
        if d.max() > _SURFACE_TOL_M:
            return False
    return True


def _rz(angle: float, model: ObjectModel | None = None) -> np.ndarray:
    """Rotation about z through the origin (or through the model's shape axis)."""
    c, s = math.cos(angle), math.sin(angle)
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    if model is not None and model.shape_continuous_offsets:
        o = model.shape_continuous_offsets[0]
        m[:3, 3] = o - m[:3, :3] @ o
    return m


_RX_PI = np.diag([1.0, -1.0, -1.0, 1.0])
_RX_HALF_PI = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])


# ---------------------------------------------------------------------------------------------


def test_regeneration_matches_committed_files(tmp_path):
    build_objects.generate(tmp_path)
    for name in OBJECT_NAMES:
        fresh = {p.name: p.read_bytes() for p in (tmp_path / name).iterdir()}
        committed = {p.name: p.read_bytes() for p in (assets_dir() / name).iterdir()}
        assert sorted(fresh) == sorted(committed), name
        for fname, data in fresh.items():
            assert committed[fname] == data, f"{name}/{fname} differs from its regeneration"
    assert build_objects.main(["--check", "--out", str(tmp_path)]) == 0
    (tmp_path / "cube" / "points.npy").write_bytes(b"tampered")
    assert build_objects.main(["--check", "--out", str(tmp_path)]) == 1


def test_old_module_path_still_works_and_warns():
    old = importlib.import_module("ambigrasp.envs.object_library")
    for name in ("generate", "compare", "main", "build_all", "ObjectSpec", "box_mesh"):
        with pytest.warns(
            DeprecationWarning, match=rf"use ambigrasp\.assets\.build_objects\.{name}"
        ):
            assert getattr(old, name) is getattr(build_objects, name)
    with pytest.warns(DeprecationWarning, match="build_objects.generate"):
        from ambigrasp.envs.object_library import generate
    assert generate is build_objects.generate
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = old.nope
    assert "generate" in dir(old)


def test_old_module_path_still_runs_as_a_script():
    r = subprocess.run(
        [sys.executable, "-m", "ambigrasp.envs.object_library", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "usage: python -m ambigrasp.assets.build_objects" in r.stdout
    assert (
        "DeprecationWarning" in r.stderr and "python -m ambigrasp.assets.build_objects" in r.stderr
    )


def test_names_and_unknown_name():
    assert OBJECT_NAMES == (
        "cube",
        "box",
        "cylinder",
        "cup",
        "marked_cylinder",
        "part_two_sym",
        "part_multi_sym",
        "asym_bracket",
    )
    with pytest.raises(ValueError, match=r"'nope'.*cube, box, cylinder, cup"):
        load_object("nope")
    assert load_object("cube") is load_object("cube")


def test_total_asset_size_is_modest():
    total = sum(p.stat().st_size for p in assets_dir().rglob("*") if p.is_file())
    assert total < 3_000_000


@pytest.mark.parametrize(
    ("name", "n_discrete", "n_sym_5deg", "n_shape_5deg"),
    [
        ("cube", 23, 24, 24),
        ("box", 3, 4, 4),
        ("cylinder", 1, 144, 144),
        ("cup", 0, 1, 72),
        ("marked_cylinder", 0, 1, 144),
        ("part_two_sym", 1, 2, 2),
        ("part_multi_sym", 5, 6, 6),
        ("asym_bracket", 0, 1, 1),
    ],
)
def test_symmetry_counts(name, n_discrete, n_sym_5deg, n_shape_5deg):
    model = load_object(name)
    assert len(model.model_info["symmetries_discrete"]) == n_discrete
    assert len(model.symmetries) == n_sym_5deg
    assert len(model.shape_symmetries) == n_shape_5deg
    np.testing.assert_array_equal(model.symmetries[0], np.eye(4))
    assert len(model.symmetry_transforms(0.01)) == (n_discrete + 1) * (
        629 if model.continuous_axes else 1
    )
    with pytest.raises(ValueError, match="max_step_rad"):
        model.symmetry_transforms(0.0)


def test_continuous_axes_and_feature_parts():
    for name in ("cylinder", "marked_cylinder", "cup"):
        np.testing.assert_allclose(load_object(name).shape_continuous_axes[0], [0, 0, 1])
    np.testing.assert_allclose(load_object("cylinder").continuous_axes[0], [0, 0, 1])
    assert load_object("cylinder").model_info["symmetries_continuous"][0]["axis"] == [0, 0, 1]
    for name, feature in (("cup", "handle"), ("marked_cylinder", "mark")):
        model = load_object(name)
        assert model.model_info["symmetries_discrete"] == []
        assert model.model_info["symmetries_continuous"] == []
        assert model.feature_parts == (feature,)
        assert model.visual_meshes[feature].is_file()
        assert len(model.shape_symmetries) > 1
    assert (
        load_object("marked_cylinder").rgba["mark"] != load_object("marked_cylinder").rgba["body"]
    )
    assert load_object("cup").rgba["handle"] == load_object("cup").rgba["body"]
    for name in ("cube", "box", "cylinder", "part_two_sym", "part_multi_sym", "asym_bracket"):
        model = load_object(name)
        assert model.feature_parts == ()
        assert list(model.visual_meshes) == ["body"]


def test_arrays_are_read_only():
    model = load_object("box")
    for arr in (model.points_m, model.com_m, model.inertia_kgm2, model.symmetries[1]):
        with pytest.raises(ValueError):
            arr[0] = 1.0


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_listed_symmetries_map_the_object_onto_itself(name):
    model = load_object(name)
    tree = cKDTree(model.points_m)
    for s in model.symmetries_discrete:
        d, _ = tree.query(_apply(s, model.points_m))
        assert d.max() < _POINT_SET_TOL_M
        assert _maps_parts_onto_themselves(model, s)
    rng = np.random.default_rng(0)
    for s in model.symmetry_transforms(math.radians(1.0))[1 :: 97 if model.continuous_axes else 1]:
        assert _maps_parts_onto_themselves(model, s)
    body_syms = model.symmetry_transforms(math.radians(1.0), shape=True)
    for idx in rng.choice(len(body_syms), size=min(6, len(body_syms)), replace=False):
        assert _maps_parts_onto_themselves(model, body_syms[idx], parts=["body"])


@pytest.mark.parametrize(
    ("name", "transform"),
    [
        ("cube", _rz(math.radians(45))),
        ("box", _rz(math.pi / 2)),
        ("box", _RX_HALF_PI),
        ("cylinder", np.eye(4)[[1, 2, 0, 3]]),
        ("part_two_sym", _RX_PI),
        ("part_two_sym", _rz(math.pi / 2)),
        ("part_multi_sym", _RX_PI),
        ("part_multi_sym", _rz(math.radians(30))),
        ("asym_bracket", _rz(math.pi)),
        ("asym_bracket", _RX_PI),
    ],
)
def test_non_symmetries_are_rejected(name, transform):
    model = load_object(name)
    assert not _maps_parts_onto_themselves(model, transform)
    d, _ = cKDTree(model.points_m).query(_apply(transform, model.points_m))
    assert d.max() > 2 * _POINT_SET_TOL_M


def test_feature_parts_break_the_shape_symmetry():
    cup = load_object("cup")
    turn = _rz(math.pi / 2, cup)
    assert _maps_parts_onto_themselves(cup, turn, parts=["body"])
    assert not _maps_parts_onto_themselves(cup, turn)
    marked = load_object("marked_cylinder")
    flip = marked.shape_symmetries_discrete[0]
    assert _maps_parts_onto_themselves(marked, flip, parts=["body"])
    assert not _maps_parts_onto_themselves(marked, flip)
    assert not _maps_parts_onto_themselves(marked, _rz(math.pi / 2))


def test_all_cube_rotations_are_distinct():
    syms = np.stack(load_object("cube").symmetries)
    assert len({tuple(np.round(s, 6).ravel()) for s in syms}) == 24
    for s in syms:
        np.testing.assert_allclose(s[:3, :3] @ s[:3, :3].T, np.eye(3), atol=1e-9)
        assert np.linalg.det(s[:3, :3]) == pytest.approx(1.0)


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_collision_parts_are_convex_and_inside_the_visual_bounds(name):
    model = load_object(name)
    lo = np.array([model.model_info[f"min_{a}"] for a in "xyz"])
    hi = lo + np.array([model.model_info[f"size_{a}"] for a in "xyz"])
    for path in model.collision_meshes:
        mesh = _mesh(path)
        assert mesh.is_watertight
        assert mesh.volume > 0
        assert mesh.convex_hull.volume == pytest.approx(mesh.volume, rel=0.01)
        assert np.all(mesh.vertices >= lo - 1e-3) and np.all(mesh.vertices <= hi + 1e-3)


def _inside_convex(mesh: trimesh.Trimesh, point: np.ndarray) -> bool:
    return bool(np.all(np.einsum("fk,fk->f", point - mesh.triangles[:, 0], mesh.face_normals) < 0))


def test_cup_collision_leaves_its_inside_empty():
    cup = load_object("cup")
    parts = [_mesh(p) for p in cup.collision_meshes]
    axis_xy = cup.shape_continuous_offsets[0][:2]
    z_lo = cup.model_info["min_z"]
    z_hi = z_lo + cup.model_info["size_z"]
    for z in np.linspace(z_lo + 0.01, z_hi - 0.005, 6):
        point = np.array([axis_xy[0], axis_xy[1], z])
        assert not any(_inside_convex(m, point) for m in parts), z
    # The bottom and the wall are solid: the test could fail.
    assert any(_inside_convex(m, np.array([*axis_xy, z_lo + 0.003])) for m in parts)
    angle = math.radians(-80.0)  # off the joints between wall blocks
    wall = np.array([*(axis_xy + 0.029 * np.array([math.cos(angle), math.sin(angle)])), 0.0])
    assert any(_inside_convex(m, wall) for m in parts)


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_model_info_geometry(name):
    model = load_object(name)
    verts = np.concatenate([_mesh(p).vertices for p in model.visual_meshes.values()])
    hull = verts[ConvexHull(verts).vertices]
    diameter = np.max(np.linalg.norm(hull[:, None] - hull[None], axis=-1))
    assert model.diameter_m == pytest.approx(diameter, abs=1e-6)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-6)  # origin at the bbox centre
    for k, axis in enumerate("xyz"):
        assert model.model_info[f"min_{axis}"] == pytest.approx(lo[k], abs=1e-6)
        assert model.model_info[f"size_{axis}"] == pytest.approx(hi[k] - lo[k], abs=1e-6)
    assert model.points_m.shape[1] == 3 and 2000 <= len(model.points_m) <= 2100
    d = _point_triangle_distance(
        model.points_m[::10],
        np.concatenate([_mesh(p).triangles for p in model.visual_meshes.values()]),
    )
    assert d.max() < 1e-5


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_mass_and_inertia_are_plausible(name):
    model = load_object(name)
    assert 0.05 <= model.mass_kg <= 0.3
    np.testing.assert_allclose(model.inertia_kgm2, model.inertia_kgm2.T, atol=1e-12)
    eig = np.linalg.eigvalsh(model.inertia_kgm2)
    assert eig.min() > 0
    assert eig[0] + eig[1] >= eig[2] * (1 - 1e-6)  # triangle inequality of a real body
    body = _mesh(model.visual_meshes["body"])
    assert np.linalg.norm(model.com_m - body.center_mass) < 0.002
    assert all(0 < f for f in model.friction)


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_stable_poses_rest_on_the_table(name):
    model = load_object(name)
    assert len(model.stable_poses) >= 1
    assert model.stable_pose_probs.sum() == pytest.approx(1.0, abs=1e-5)
    assert np.all(model.stable_pose_probs >= 0.03 - 1e-9)
    col = np.concatenate([_mesh(p).vertices for p in model.collision_meshes])
    for T in model.stable_poses:
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-5)
        np.testing.assert_allclose(T[:2, 3], 0.0)
        table = _apply(T, col)
        assert table[:, 2].min() == pytest.approx(0.0, abs=1e-5)
        assert _apply(T, model.points_m)[:, 2].min() > -5e-4  # only the 0.3 mm decal dips in
        # The centre of mass projects inside the support polygon, so the pose is at rest.
        support = table[table[:, 2] < 1e-5, :2]
        com = _apply(T, model.com_m[None])[0, :2]
        hull = ConvexHull(support)
        assert np.all(hull.equations[:, :2] @ com + hull.equations[:, 2] < -1e-4)


def test_roll_axes_keep_a_lying_cylinder_at_rest():
    model = load_object("cylinder")
    lying = [i for i, roll in enumerate(model.stable_pose_roll_axes) if roll is not None]
    assert len(lying) == 1 and model.stable_pose_probs[lying[0]] > 0.5
    T = model.stable_poses[lying[0]]
    axis, offset = model.stable_pose_roll_axes[lying[0]]
    from ambigrasp.envs.objects import axis_rotation

    for phi in np.linspace(0, 2 * math.pi, 7):
        z = _apply(T @ axis_rotation(axis, offset, phi), model.points_m)[:, 2]
        assert abs(z.min()) < 5e-4


def _min_topdown_width(points_table: np.ndarray, com_xy: np.ndarray) -> float:
    """Smallest closing width of a top-down parallel grasp near the centre of mass (metres).

    For each yaw and each pad centre within 1.5 cm of the centre of mass, the pads (a strip
    2 cm wide) descend to ``_FINGER_DEPTH_M`` below the highest point inside the strip and must
    span every point of the strip above that depth. Strips that only graze the object (the
    points the pads would squeeze cover less than 3/4 of the pad, or less than the object's
    own extent across the pad) do not count.
    """
    best = math.inf
    for yaw in np.radians(np.arange(0, 180, 5)):
        u = np.array([math.cos(yaw), math.sin(yaw)])
        v = np.array([-u[1], u[0]])
        along_v = points_table[:, :2] @ v
        for off in np.arange(-0.015, 0.0151, 0.005):
            centre_v = float(com_xy @ v) + off
            strip = points_table[np.abs(along_v - centre_v) <= _PAD_HALF_WIDTH_M]
            if len(strip) < 20:
                continue
            band = strip[strip[:, 2] >= strip[:, 2].max() - _FINGER_DEPTH_M, :2]
            needed = min(1.5 * _PAD_HALF_WIDTH_M, 0.9 * float(np.ptp(along_v)))
            if np.ptp(band @ v) < needed:
                continue
            best = min(best, float(np.ptp(band @ u)))
    return best


@pytest.mark.parametrize("name", OBJECT_NAMES)
def test_every_stable_pose_is_graspable_top_down(name):
    model = load_object(name)
    for T, p in zip(model.stable_poses, model.stable_pose_probs, strict=True):
        pts = _apply(T, model.points_m)
        com = _apply(T, model.com_m[None])[0, :2]
        width = _min_topdown_width(pts, com)
        assert width <= _MAX_GRASP_WIDTH_M, (name, p, width)


def test_box_is_too_long_for_the_gripper_along_its_length():
    box = load_object("box")
    sizes = sorted(box.model_info[f"size_{a}"] for a in "xyz")
    assert sizes[0] < sizes[1] < sizes[2]
    assert sizes[2] > 0.08 and sizes[1] <= _MAX_GRASP_WIDTH_M
