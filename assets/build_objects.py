"""Asset build tool: the deterministic generator of the object library (``assets/objects/``).

Every object is composed from primitives built here with numpy (boxes, surfaces of revolution,
convex hulls, a torus segment), so the output depends on no random state and no mesh
processing heuristics. All coordinates are rounded to 1 micrometre before anything is derived
from them and every float is written with a fixed format, so regeneration is byte-identical.

Frames and units: metres; the object frame has its origin at the centre of the axis-aligned
bounding box of all visual parts (as in BOP). Symmetries are given as 4x4 object-frame
transforms (``x' = R x + t``); the BOP ``models_info.json`` lists the *visual* ones, the
``object.json`` ``shape_symmetries_*`` fields list those of the shape ignoring feature parts
(the cup's handle, the marked cylinder's mark).

Run ``python -m ambigrasp.assets.build_objects [--out DIR] [--check]``. It lives beside the
files it builds (``assets/objects/<name>/``): the envs only read them
(:func:`ambigrasp.envs.objects.load_object`), so the specifications here are needed to build
the assets, never to run an environment.

The module is longer than most because it is the library's single source: primitives, the
eight specifications, mass properties, resting poses and the fixed-format writers live together
so that one file determines every committed byte.
"""

from __future__ import annotations

import argparse
import io
import itertools
import math
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from ambigrasp.envs.objects import OBJECT_NAMES, assets_dir
from ambigrasp.fileio import write_bytes_atomic

Mesh = tuple[np.ndarray, np.ndarray]
"""(vertices (V,3) float64 metres, faces (F,3) int64, counter-clockwise seen from outside)."""

_DECIMALS = 6  # 1 micrometre: far below any physical tolerance, hides float noise
_N_POINTS = 2000  # surface points per object (before rounding up to a multiple of |G|)
_POINTS_SEED = 20190101  # fixed seed for the surface sampler
_MIN_POSE_PROB = 0.03  # resting poses rarer than this are dropped, the rest renormalised
_FRICTION = (1.0, 0.005, 0.0001)  # MuJoCo [slide, torsional, rolling]


# ----------------------------------------------------------------------------------------------
# Primitive construction


def box_mesh(lo: Sequence[float] | np.ndarray, hi: Sequence[float] | np.ndarray) -> Mesh:
    """Axis-aligned box between corners ``lo`` and ``hi`` (metres)."""
    lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[(i >> 0) & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], float)
    vertices = lo_a + corners * (hi_a - lo_a)
    faces = np.array(
        [
            [0, 2, 1], [1, 2, 3],  # z = lo
            [4, 5, 6], [5, 7, 6],  # z = hi
            [0, 1, 4], [1, 5, 4],  # y = lo
            [2, 6, 3], [3, 6, 7],  # y = hi
            [0, 4, 2], [2, 4, 6],  # x = lo
            [1, 3, 5], [3, 7, 5],  # x = hi
        ],
        np.int64,
    )  # fmt: skip
    return vertices, faces


def revolve(profile: Sequence[tuple[float, float]], segments: int, phase: float = 0.0) -> Mesh:
    """Surface of revolution about the z axis.

    ``profile`` is an open polyline of (radius, z) points, counter-clockwise in the (r, z)
    half-plane, whose first and last points lie on the axis (r = 0) so the solid is closed.
    Ring k sits at angle ``2 pi (k + phase) / segments``.
    """
    prof = np.asarray(profile, float)
    angles = 2.0 * np.pi * (np.arange(segments) + phase) / segments
    vertices: list[np.ndarray] = []
    index: list[list[int]] = []  # index[j][k]: vertex id of profile point j on ring k
    for r, z in prof:
        if r == 0.0:
            index.append([len(vertices)] * segments)
            vertices.append(np.array([0.0, 0.0, z]))
        else:
            ids = list(range(len(vertices), len(vertices) + segments))
            index.append(ids)
            vertices.extend(np.array([r * math.cos(a), r * math.sin(a), z]) for a in angles)
    faces: list[list[int]] = []
    for j in range(len(prof) - 1):
        for k in range(segments):
            k1 = (k + 1) % segments
            a, b, c, d = index[j][k], index[j + 1][k], index[j + 1][k1], index[j][k1]
            for tri in ((a, b, c), (a, c, d)):
                if len(set(tri)) == 3:
                    faces.append(list(tri))
    return _orient_outward((np.array(vertices), np.array(faces, np.int64)))


def hull_mesh(points: np.ndarray) -> Mesh:
    """Convex hull of ``points`` (rounded first), outward-wound."""
    hull = trimesh.convex.convex_hull(_round(points))
    return np.asarray(hull.vertices, float), np.asarray(hull.faces, np.int64)


def regular_polygon(n: int, radius: float, phase: float = 0.5) -> np.ndarray:
    """(n, 2) polygon vertices at ``radius``; ``phase=0.5`` puts a flat facing +x."""
    a = 2.0 * np.pi * (np.arange(n) + phase) / n
    return np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)


def prism(polygon: np.ndarray, z0: float, z1: float) -> np.ndarray:
    """Vertices of the prism over a convex 2D polygon between heights z0 < z1."""
    n = len(polygon)
    return np.concatenate(
        [np.column_stack([polygon, np.full(n, z0)]), np.column_stack([polygon, np.full(n, z1)])]
    )


def _arc_point(centre: np.ndarray, major: float, phi: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre line point and radial unit vector of an arc in the x-z plane at angle phi."""
    radial = np.array([math.cos(phi), 0.0, math.sin(phi)])
    return centre + major * radial, radial


def tube_ring(
    centre: np.ndarray, major: float, minor: float, phi: float, n_minor: int
) -> np.ndarray:
    """Circle of the torus tube (radius ``minor``) at arc angle ``phi``."""
    p, radial = _arc_point(centre, major, phi)
    side = np.array([0.0, 1.0, 0.0])
    psi = 2.0 * np.pi * np.arange(n_minor) / n_minor
    return p + minor * (np.cos(psi)[:, None] * radial + np.sin(psi)[:, None] * side)


def torus_segment(
    centre: np.ndarray,
    major: float,
    minor: float,
    phi0: float,
    phi1: float,
    n_major: int,
    n_minor: int,
) -> Mesh:
    """Closed tube along an arc in the x-z plane from angle phi0 to phi1, with flat end caps."""
    phis = np.linspace(phi0, phi1, n_major + 1)
    rings = [tube_ring(centre, major, minor, phi, n_minor) for phi in phis]
    vertices = np.concatenate(rings)
    faces: list[list[int]] = []
    for i in range(n_major):
        for k in range(n_minor):
            k1 = (k + 1) % n_minor
            a, b = i * n_minor + k, i * n_minor + k1
            c, d = (i + 1) * n_minor + k1, (i + 1) * n_minor + k
            faces += [[a, b, c], [a, c, d]]
    start_centre, _ = _arc_point(centre, major, phi0)
    end_centre, _ = _arc_point(centre, major, phi1)
    s, e = len(vertices), len(vertices) + 1
    vertices = np.concatenate([vertices, [start_centre, end_centre]])
    last = n_major * n_minor
    for k in range(n_minor):
        k1 = (k + 1) % n_minor
        faces += [[s, k1, k], [e, last + k, last + k1]]
    return _orient_outward((vertices, np.array(faces, np.int64)))


def _orient_outward(mesh: Mesh) -> Mesh:
    """Flip a consistently wound closed mesh whose signed volume is negative."""
    v, f = mesh
    tri = v[f]
    signed = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()
    return (v, f[:, ::-1].copy()) if signed < 0 else (v, f)


def concat(meshes: Sequence[Mesh]) -> Mesh:
    """Disjoint union of meshes (touching, non-overlapping solids keep additive volume)."""
    vs, fs, offset = [], [], 0
    for v, f in meshes:
        vs.append(v)
        fs.append(f + offset)
        offset += len(v)
    return np.concatenate(vs), np.concatenate(fs)


# ----------------------------------------------------------------------------------------------
# Rotations and symmetry transforms


def rot(axis: Sequence[float], angle: float) -> np.ndarray:
    """3x3 rotation by ``angle`` (radians) about unit ``axis`` (Rodrigues)."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def transform(r: np.ndarray, t: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 homogeneous transform from rotation ``r`` and translation ``t``."""
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = t
    return m


def cube_rotations() -> list[np.ndarray]:
    """The 24 proper rotations of a cube: signed permutation matrices with determinant +1."""
    out = []
    for perm in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
        for signs in np.ndindex(2, 2, 2):
            m = np.zeros((3, 3))
            for row, col in enumerate(perm):
                m[row, col] = -1.0 if signs[row] else 1.0
            if np.linalg.det(m) > 0:
                out.append(m)
    return out


def _is_identity(r: np.ndarray) -> bool:
    return bool(np.allclose(r, np.eye(3)))


# ----------------------------------------------------------------------------------------------
# Object specifications (design frame; shifted to the bounding-box centre afterwards)


@dataclass
class ObjectSpec:
    """One object in its design frame.

    Symmetry rotations act about the design-frame origin; continuous axes pass through the
    given design-frame point. ``pose_axis`` is the continuous symmetry of the *collision*
    geometry used to merge equivalent resting poses (e.g. a lying cylinder's roll).
    """

    name: str
    description: str
    mass_kg: float
    visual: dict[str, Mesh]
    rgba: dict[str, tuple[float, float, float, float]]
    collision: list[Mesh]
    feature_parts: tuple[str, ...] = ()
    sym_discrete: list[np.ndarray] = field(default_factory=list)
    sym_continuous: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    shape_discrete: list[np.ndarray] | None = None  # None: same as the visual symmetries
    shape_continuous: list[tuple[np.ndarray, np.ndarray]] | None = None
    pose_axis: tuple[np.ndarray, np.ndarray] | None = None


_Z = np.array([0.0, 0.0, 1.0])
_O = np.zeros(3)
_FLIP_X = rot([1, 0, 0], math.pi)  # turns a z-axis body upside down


def _cube() -> ObjectSpec:
    s = 0.05
    body = box_mesh([-s / 2] * 3, [s / 2] * 3)
    return ObjectSpec(
        name="cube",
        description="A 5 cm uniformly coloured cube: every view is ambiguous (24 rotations).",
        mass_kg=0.10,
        visual={"body": body},
        rgba={"body": (0.20, 0.45, 0.80, 1.0)},
        collision=[body],
        sym_discrete=[r for r in cube_rotations() if not _is_identity(r)],
    )


def _box() -> ObjectSpec:
    size = np.array([0.04, 0.06, 0.12])
    body = box_mesh(-size / 2, size / 2)
    return ObjectSpec(
        name="box",
        description=(
            "A 4 x 6 x 12 cm box: graspable only across its 4 or 6 cm faces, never along its "
            "12 cm length (wider than the 8 cm gripper opening)."
        ),
        mass_kg=0.18,
        visual={"body": body},
        rgba={"body": (0.85, 0.55, 0.15, 1.0)},
        collision=[body],
        sym_discrete=[rot([1, 0, 0], math.pi), rot([0, 1, 0], math.pi), rot([0, 0, 1], math.pi)],
    )


def _cylinder() -> ObjectSpec:
    r, h = 0.025, 0.10
    body = revolve([(0, -h / 2), (r, -h / 2), (r, h / 2), (0, h / 2)], 64)
    collision = hull_mesh(prism(regular_polygon(32, r / math.cos(math.pi / 32)), -h / 2, h / 2))
    return ObjectSpec(
        name="cylinder",
        description="A plain cylinder (r 2.5 cm, h 10 cm): continuous symmetry about z plus the flip.",
        mass_kg=0.15,
        visual={"body": body},
        rgba={"body": (0.20, 0.65, 0.30, 1.0)},
        collision=[collision],
        sym_discrete=[_FLIP_X],
        sym_continuous=[(_Z, _O)],
        pose_axis=(_Z, _O),
    )


def _cup() -> ObjectSpec:
    r_out, wall, h, bottom = 0.031, 0.004, 0.085, 0.006
    r_in = r_out - wall
    z0, z1 = -h / 2, h / 2
    body = revolve(
        [(0, z0), (r_out, z0), (r_out, z1), (r_in, z1), (r_in, z0 + bottom), (0, z0 + bottom)], 48
    )
    # Handle: a half torus in the x-z plane on the +x side; its end discs sit 1.5 mm inside the
    # 4 mm wall so the parts join without a gap (the overlap is ~0.2 % of the volume).
    major, minor, cz = 0.016, 0.0045, 0.008
    h_centre = np.array([r_out - 0.0015, 0.0, cz])
    handle = torus_segment(h_centre, major, minor, -math.pi / 2, math.pi / 2, 16, 12)
    # Collision: 16 wedge blocks (outer flats at r_out, so the 6.2 cm width is exact), a bottom
    # disc and 6 handle segments; the convex hull of the whole cup would fill its inside.
    n_wall = 16
    outer = regular_polygon(n_wall, r_out / math.cos(math.pi / n_wall), phase=0.0)
    inner = regular_polygon(n_wall, r_in, phase=0.0)
    collision = [hull_mesh(prism(outer, z0, z0 + bottom))]
    for k in range(n_wall):
        k1 = (k + 1) % n_wall
        quad = np.stack([inner[k], outer[k], outer[k1], inner[k1]])
        collision.append(hull_mesh(prism(quad, z0 + bottom, z1)))
    n_handle = 6
    phis = np.linspace(-math.pi / 2, math.pi / 2, n_handle + 1)
    for a, b in itertools.pairwise(phis):
        ring = np.concatenate(
            [tube_ring(h_centre, major, minor, a, 12), tube_ring(h_centre, major, minor, b, 12)]
        )
        collision.append(hull_mesh(ring))
    colour = (0.90, 0.90, 0.85, 1.0)
    return ObjectSpec(
        name="cup",
        description=(
            "An open cup (outer r 3.1 cm, h 8.5 cm) with a same-coloured handle: unique pose "
            "when the handle is seen, an arc of equal poses when it is hidden."
        ),
        mass_kg=0.12,
        visual={"body": body, "handle": handle},
        rgba={"body": colour, "handle": colour},
        collision=collision,
        feature_parts=("handle",),
        shape_discrete=[],
        shape_continuous=[(_Z, _O)],
    )


def _marked_cylinder() -> ObjectSpec:
    r, h = 0.020, 0.090
    body = revolve([(0, -h / 2), (r, -h / 2), (r, h / 2), (0, h / 2)], 64)
    # A 0.3 mm thick decal on the +z cap, off-centre so it also fixes the roll about the axis;
    # it stands proud of the cap to avoid z-fighting and is left out of the collision geometry.
    mark_r, mark_t, mark_x = 0.006, 0.0003, 0.009
    disc_v, disc_f = revolve([(0, 0), (mark_r, 0), (mark_r, mark_t), (0, mark_t)], 32)
    mark = (disc_v + np.array([mark_x, 0.0, h / 2]), disc_f)
    collision = hull_mesh(prism(regular_polygon(32, r / math.cos(math.pi / 32)), -h / 2, h / 2))
    return ObjectSpec(
        name="marked_cylinder",
        description=(
            "A T-LESS obj_04-like cylinder (r 2 cm, h 9 cm) with a red mark on one end cap: "
            "unambiguous only in views that show that cap."
        ),
        mass_kg=0.10,
        visual={"body": body, "mark": mark},
        rgba={"body": (0.60, 0.60, 0.62, 1.0), "mark": (0.85, 0.10, 0.10, 1.0)},
        collision=[collision],
        feature_parts=("mark",),
        shape_discrete=[_FLIP_X],
        shape_continuous=[(_Z, _O)],
        pose_axis=(_Z, _O),
    )


def _part_two_sym() -> ObjectSpec:
    length, width, thick = 0.10, 0.04, 0.012
    boss_r, boss_h, boss_x = 0.012, 0.014, 0.03
    plate = box_mesh([-length / 2, -width / 2, 0.0], [length / 2, width / 2, thick])
    bosses = []
    collision = [plate]
    for x in (-boss_x, boss_x):
        v, f = revolve([(0, 0), (boss_r, 0), (boss_r, boss_h), (0, boss_h)], 32)
        bosses.append((v + np.array([x, 0.0, thick]), f))
        poly = regular_polygon(24, boss_r) + np.array([x, 0.0])
        collision.append(hull_mesh(prism(poly, thick, thick + boss_h)))
    return ObjectSpec(
        name="part_two_sym",
        description=(
            "A T-LESS obj_09/10-like plate (10 x 4 x 1.2 cm) with two equal bosses on one side: "
            "exactly one 180 deg turn about its normal maps it onto itself."
        ),
        mass_kg=0.15,
        visual={"body": concat([plate, *bosses])},
        rgba={"body": (0.55, 0.55, 0.60, 1.0)},
        collision=collision,
        sym_discrete=[rot([0, 0, 1], math.pi)],
    )


def _part_multi_sym() -> ObjectSpec:
    flats, h, chamfer = 0.044, 0.028, 0.004
    r_corner = flats / math.sqrt(3.0)
    full = regular_polygon(6, r_corner, phase=0.0)
    small = regular_polygon(6, r_corner - 2.0 * chamfer / math.sqrt(3.0), phase=0.0)
    pts = np.concatenate(
        [prism(full, -h / 2, h / 2 - chamfer), np.column_stack([small, np.full(6, h / 2)])]
    )
    body = hull_mesh(pts)
    return ObjectSpec(
        name="part_multi_sym",
        description=(
            "A T-LESS obj_05-like hexagonal prism (4.4 cm across flats, 2.8 cm high) chamfered on "
            "one side only: six rotations about its axis, no flip."
        ),
        mass_kg=0.10,
        visual={"body": body},
        rgba={"body": (0.70, 0.60, 0.30, 1.0)},
        collision=[body],
        sym_discrete=[rot([0, 0, 1], k * math.pi / 3) for k in range(1, 6)],
    )


def _asym_bracket() -> ObjectSpec:
    base = box_mesh([0.0, 0.0, 0.0], [0.08, 0.04, 0.01])
    flange = box_mesh([0.0, 0.0, 0.01], [0.01, 0.04, 0.055])
    boss = box_mesh([0.05, 0.022, 0.01], [0.065, 0.036, 0.022])
    return ObjectSpec(
        name="asym_bracket",
        description=(
            "A LineMOD-like control: an L bracket with unequal legs and an off-centre boss, "
            "no symmetry at all, 4 cm wide for the gripper."
        ),
        mass_kg=0.12,
        visual={"body": concat([base, flange, boss])},
        rgba={"body": (0.50, 0.30, 0.60, 1.0)},
        collision=[base, flange, boss],
    )


_SPECS = {
    "cube": _cube,
    "box": _box,
    "cylinder": _cylinder,
    "cup": _cup,
    "marked_cylinder": _marked_cylinder,
    "part_two_sym": _part_two_sym,
    "part_multi_sym": _part_multi_sym,
    "asym_bracket": _asym_bracket,
}


# ----------------------------------------------------------------------------------------------
# Derived quantities


def _round(a: np.ndarray) -> np.ndarray:
    """Round to the written precision; ``+ 0.0`` turns -0.0 into 0.0 so text is stable."""
    return np.round(np.asarray(a, float), _DECIMALS) + 0.0


def _conjugate(r: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Design-frame rotation about the design origin as an object-frame 4x4 transform.

    Object coordinates are ``x = x_design - shift``, so ``x' = R x + (R shift - shift)``.
    """
    return transform(r, r @ shift - shift)


def sample_surface(mesh: Mesh, count: int, rng: np.random.Generator) -> np.ndarray:
    """Area-weighted uniform surface samples (metres), using only ``rng.random`` draws."""
    v, f = mesh
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    cdf = np.cumsum(area)
    idx = np.minimum(np.searchsorted(cdf, rng.random(count) * cdf[-1]), len(f) - 1)
    u, w = rng.random(count), rng.random(count)
    flip = u + w > 1.0  # reflect into the triangle so samples stay uniform
    u[flip], w[flip] = 1.0 - u[flip], 1.0 - w[flip]
    t = tri[idx]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + w[:, None] * (t[:, 2] - t[:, 0])


def symmetric_points(mesh: Mesh, group: list[np.ndarray], count: int, seed: int) -> np.ndarray:
    """Surface points closed under the discrete symmetry ``group`` (4x4, identity first).

    Sampling the orbit of a base sample makes every listed symmetry map the point set exactly
    onto itself, so ADI/MSSD of a symmetric pose is zero up to float32 rounding.
    """
    n_base = math.ceil(count / len(group))
    base = sample_surface(mesh, n_base, np.random.default_rng(seed))
    return np.concatenate([base @ g[:3, :3].T + g[:3, 3] for g in group])


def mass_properties(mesh: Mesh, mass_kg: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass (3,) and inertia about it (3,3), object axes, uniform density."""
    tm = trimesh.Trimesh(vertices=mesh[0], faces=mesh[1], process=False)
    if not tm.is_volume:
        raise ValueError("visual mesh must be a closed, outward-wound volume for mass properties")
    tm.density = mass_kg / tm.volume
    return np.asarray(tm.center_mass, float), np.asarray(tm.moment_inertia, float)


def _solid_angle(apex: np.ndarray, tri: np.ndarray) -> float:
    """Solid angle of triangle ``tri`` (3,3) seen from ``apex`` (Van Oosterom & Strackee)."""
    a, b, c = tri - apex
    la, lb, lc = np.linalg.norm(a), np.linalg.norm(b), np.linalg.norm(c)
    num = abs(float(np.dot(a, np.cross(b, c))))
    den = la * lb * lc + np.dot(a, b) * lc + np.dot(a, c) * lb + np.dot(b, c) * la
    return 2.0 * math.atan2(num, float(den))


def _rotation_to_down(n: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit vector ``n`` to -z (x turn for n = +z)."""
    down = np.array([0.0, 0.0, -1.0])
    axis = np.cross(n, down)
    s, c = np.linalg.norm(axis), float(np.dot(n, down))
    if s < 1e-9:
        return np.eye(3) if c > 0 else rot([1, 0, 0], math.pi)
    return rot(axis / s, math.atan2(s, c))


@dataclass(frozen=True)
class _Facet:
    normal: np.ndarray  # outward unit normal, object frame
    offset: float  # plane: normal . x + offset = 0
    simplices: tuple[int, ...]  # hull triangles forming the facet
    vertices: frozenset[int]


def stable_poses(
    points: np.ndarray,
    com: np.ndarray,
    axis: tuple[np.ndarray, np.ndarray] | None,
) -> list[dict]:
    """Quasi-static resting poses on the plane z = 0 from the convex hull of ``points``.

    Each hull facet gets the probability of the solid angle it subtends from the centre of
    mass; a facet whose support polygon does not contain the projected centre of mass tips over
    its nearest edge onto the neighbouring facet and hands on its probability (deterministic;
    trimesh's sampler draws random drops). With ``axis`` (a continuous symmetry of the collision
    geometry, (direction, point)) facets that differ by a rotation about it are merged, e.g.
    the 32 flats a lying cylinder can rest on; such a pose gets a ``roll_axis``.
    """
    hull = ConvexHull(points)
    facets: list[_Facet] = []
    owner = np.empty(len(hull.simplices), int)
    for i, eq in enumerate(hull.equations):
        for j, fac in enumerate(facets):
            if np.allclose(fac.normal, eq[:3], atol=1e-6) and abs(fac.offset - eq[3]) < 1e-7:
                facets[j] = _Facet(
                    fac.normal,
                    fac.offset,
                    (*fac.simplices, i),
                    fac.vertices | frozenset(hull.simplices[i]),
                )
                owner[i] = j
                break
        else:
            owner[i] = len(facets)
            facets.append(_Facet(eq[:3], float(eq[3]), (i,), frozenset(hull.simplices[i])))
    prob = np.array(
        [sum(_solid_angle(com, points[hull.simplices[s]]) for s in f.simplices) for f in facets]
    )
    prob /= 4.0 * math.pi
    # Boundary edges of each facet: edges used by exactly one of its triangles.
    edges: list[list[tuple[int, int]]] = []
    for f in facets:
        count: dict[tuple[int, int], int] = {}
        for s in f.simplices:
            tri = hull.simplices[s]
            for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
                key = (min(a, b), max(a, b))
                count[key] = count.get(key, 0) + 1
        edges.append(sorted(k for k, c in count.items() if c == 1))

    def next_facet(j: int) -> int | None:
        """Facet the body tips onto from facet j, or None when j is stable."""
        f = facets[j]
        p = com - (np.dot(f.normal, com) + f.offset) * f.normal
        best, best_d, inside = None, math.inf, True
        centroid = points[list(f.vertices)].mean(axis=0)
        for a, b in edges[j]:
            pa, pb = points[a], points[b]
            e = pb - pa
            out = np.cross(e, f.normal)  # in-plane, away from the polygon for CCW edges
            if np.dot(out, centroid - pa) > 0:
                out = -out
            if np.dot(out, p - pa) > 1e-9 * np.linalg.norm(out):
                inside = False
            t = np.clip(np.dot(p - pa, e) / np.dot(e, e), 0.0, 1.0)
            d = float(np.linalg.norm(p - (pa + t * e)))
            if d < best_d - 1e-12:
                best, best_d = (a, b), d
        if inside:
            return None
        assert best is not None
        for k, g in enumerate(facets):
            if k != j and best[0] in g.vertices and best[1] in g.vertices:
                return k
        raise RuntimeError("hull edge without a neighbouring facet")

    final = np.zeros(len(facets))
    for j in range(len(facets)):
        k, steps = j, 0
        while (nxt := next_facet(k)) is not None:
            k, steps = nxt, steps + 1
            if steps > len(facets):
                raise RuntimeError("tipping did not converge")
        final[k] += prob[j]

    groups: list[list[int]] = []
    for j in np.flatnonzero(final > 0).tolist():
        f = facets[j]
        for grp in groups if axis is not None else []:
            g = facets[grp[0]]
            assert axis is not None
            a_dir, a_pt = axis
            same_tilt = abs(np.dot(f.normal, a_dir) - np.dot(g.normal, a_dir)) < 1e-6
            same_dist = abs(
                (np.dot(f.normal, a_pt) + f.offset) - (np.dot(g.normal, a_pt) + g.offset)
            )
            if same_tilt and same_dist < 1e-6:
                grp.append(int(j))
                break
        else:
            groups.append([int(j)])

    poses: list[dict[str, Any]] = []
    total = sum(final[grp].sum() for grp in groups if final[grp].sum() >= _MIN_POSE_PROB)
    for grp in groups:
        p = float(final[grp].sum())
        if p < _MIN_POSE_PROB:
            continue
        # Representative: the facet whose normal points most along +x, then +y, then +z.
        rep = max(grp, key=lambda j: tuple(np.round(facets[j].normal, 6)))
        r = _rotation_to_down(facets[rep].normal)
        height = -float(np.min(points @ r.T, axis=0)[2])
        pose = {"T": transform(r, [0.0, 0.0, height]), "probability": p / total}
        if len(grp) > 1 and axis is not None:
            pose["roll_axis"] = {"axis": axis[0], "offset": axis[1]}
        poses.append(pose)
    poses.sort(key=lambda q: -float(q["probability"]))
    return poses


# ----------------------------------------------------------------------------------------------
# Text output


def _fmt(x: float) -> str:
    """Fixed float format: 9 significant digits, no -0."""
    x = float(x)
    if abs(x) < 1e-12:
        return "0.0"
    text = format(x, ".9g")
    return text if any(ch in text for ch in ".en") else text + ".0"


def _to_json(obj: object, indent: int = 0) -> str:
    """Deterministic JSON with fixed float formatting (floats via ``_fmt``)."""
    pad, inner = "  " * indent, "  " * (indent + 1)
    if isinstance(obj, dict):
        if not obj:
            return "{}"
        items = [f'{inner}"{k}": {_to_json(v, indent + 1)}' for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(obj, np.ndarray):
        return _to_json(obj.tolist(), indent)
    if isinstance(obj, list | tuple):
        if not obj:
            return "[]"
        if all(isinstance(v, int | float | np.floating | np.integer) for v in obj):
            return "[" + ", ".join(_to_json(v) for v in obj) + "]"
        return "[\n" + ",\n".join(inner + _to_json(v, indent + 1) for v in obj) + "\n" + pad + "]"
    if isinstance(obj, bool) or obj is None:
        return {True: "true", False: "false", None: "null"}[obj]
    if isinstance(obj, int | np.integer):
        return str(int(obj))
    if isinstance(obj, float | np.floating):
        return _fmt(float(obj))
    if isinstance(obj, str):
        return '"' + obj.replace("\\", "\\\\").replace('"', '\\"') + '"'
    raise TypeError(f"cannot serialise {type(obj).__name__}")


def _obj_text(mesh: Mesh, title: str) -> str:
    v, f = mesh
    lines = [f"# ambigrasp object library: {title}; metres, object frame"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in _round(v)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------
# Build


def _flat(m: np.ndarray) -> list[float]:
    return [float(x) for x in _round(m).reshape(-1)]


def build_object(spec: ObjectSpec) -> dict[str, bytes]:
    """All files of one object (file name -> bytes)."""
    all_v = np.concatenate([v for v, _ in spec.visual.values()])
    shift = 0.5 * (all_v.min(axis=0) + all_v.max(axis=0))  # bbox centre, design frame
    visual = {k: (_round(v - shift), f) for k, (v, f) in spec.visual.items()}
    collision = [hull_mesh(v - shift) for v, _ in spec.collision]

    def discrete(rs: list[np.ndarray]) -> list[np.ndarray]:
        return [_round(_conjugate(r, shift)) for r in rs]

    def continuous(axes: list[tuple[np.ndarray, np.ndarray]]) -> list[dict]:
        return [{"axis": _round(a), "offset": _round(p - shift)} for a, p in axes]

    sym_d = discrete(spec.sym_discrete)
    sym_c = continuous(spec.sym_continuous)
    shape_d = sym_d if spec.shape_discrete is None else discrete(spec.shape_discrete)
    shape_c = sym_c if spec.shape_continuous is None else continuous(spec.shape_continuous)

    whole = concat(list(visual.values()))
    com, inertia = mass_properties(whole, spec.mass_kg)
    hull_pts = np.unique(np.concatenate([v for v, _ in collision]), axis=0)
    pose_axis = None
    if spec.pose_axis is not None:
        pose_axis = (spec.pose_axis[0], _round(spec.pose_axis[1] - shift))
    poses = stable_poses(hull_pts, com, pose_axis)

    points = symmetric_points(whole, [np.eye(4), *sym_d], _N_POINTS, _POINTS_SEED)
    v_hull = whole[0][ConvexHull(whole[0]).vertices]
    diameter = float(np.max(np.linalg.norm(v_hull[:, None] - v_hull[None], axis=-1)))
    lo, hi = whole[0].min(axis=0), whole[0].max(axis=0)

    files: dict[str, bytes] = {}
    for part, mesh in visual.items():
        files[f"visual_{part}.obj"] = _obj_text(mesh, f"{spec.name} visual {part}").encode()
    collision_names = []
    for k, mesh in enumerate(collision):
        name = f"collision_{k:02d}.obj"
        collision_names.append(name)
        files[name] = _obj_text(mesh, f"{spec.name} convex collision part {k}").encode()
    buf = io.BytesIO()
    np.save(buf, points.astype(np.float32), allow_pickle=False)
    files["points.npy"] = buf.getvalue()
    info = {
        "diameter": diameter,
        "min_x": lo[0],
        "min_y": lo[1],
        "min_z": lo[2],
        "size_x": hi[0] - lo[0],
        "size_y": hi[1] - lo[1],
        "size_z": hi[2] - lo[2],
        "symmetries_discrete": [_flat(m) for m in sym_d],
        "symmetries_continuous": sym_c,
        "units": "m",
    }
    files["models_info.json"] = (_to_json(info) + "\n").encode()
    pose_list = []
    for pose in poses:
        entry: dict[str, object] = {
            "T": _flat(pose["T"]),
            "probability": round(pose["probability"], 6),
            "roll_axis": None,
        }
        if "roll_axis" in pose:
            entry["roll_axis"] = {
                "axis": _round(pose["roll_axis"]["axis"]),
                "offset": _round(pose["roll_axis"]["offset"]),
            }
        pose_list.append(entry)
    obj = {
        "name": spec.name,
        "description": spec.description,
        "mass_kg": spec.mass_kg,
        "com_m": _round(com),
        "inertia_kgm2": [[float(f"{x:.6e}") for x in row] for row in inertia],
        "friction": list(_FRICTION),
        "rgba": {k: list(v) for k, v in spec.rgba.items()},
        "visual_parts": list(visual),
        "feature_parts": list(spec.feature_parts),
        "collision_parts": collision_names,
        "shape_symmetries_discrete": [_flat(m) for m in shape_d],
        "shape_symmetries_continuous": shape_c,
        "stable_poses": pose_list,
        "units": "m, kg, kg m^2; object frame origin at the bounding-box centre",
    }
    files["object.json"] = (_to_json(obj) + "\n").encode()
    return files


def build_all() -> dict[str, dict[str, bytes]]:
    """Files of every object, keyed by object name then file name."""
    if tuple(_SPECS) != OBJECT_NAMES:
        raise RuntimeError(f"generator objects {tuple(_SPECS)} differ from {OBJECT_NAMES}")
    return {name: build_object(make()) for name, make in _SPECS.items()}


def generate(out_dir: Path) -> None:
    """Write the whole object library into ``out_dir/<name>/`` (atomically per file).

    Files of an object folder that the generator no longer produces are removed, so the
    folder always equals the generator's output.
    """
    out_dir = Path(out_dir)
    for name, files in build_all().items():
        folder = out_dir / name
        for fname, data in files.items():
            write_bytes_atomic(folder / fname, data)
        for stale in folder.iterdir():
            if stale.is_file() and stale.name not in files:
                stale.unlink()


def compare(out_dir: Path) -> list[str]:
    """Differences between a fresh regeneration (in a temporary folder) and ``out_dir``."""
    problems = []
    with tempfile.TemporaryDirectory(prefix="ambigrasp_objects_") as tmp:
        generate(Path(tmp))
        for name in OBJECT_NAMES:
            fresh, folder = Path(tmp) / name, Path(out_dir) / name
            expected = sorted(p.name for p in fresh.iterdir())
            present = (
                {p.name for p in folder.iterdir() if p.is_file()} if folder.is_dir() else set()
            )
            for fname in expected:
                path = folder / fname
                if not path.is_file():
                    problems.append(f"missing {path}")
                elif path.read_bytes() != (fresh / fname).read_bytes():
                    problems.append(f"differs {path}")
            problems += [
                f"unexpected {folder / extra}" for extra in sorted(present - set(expected))
            ]
    return problems


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: regenerate the library, or ``--check`` it against the committed files."""
    parser = argparse.ArgumentParser(
        prog="python -m ambigrasp.assets.build_objects", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", type=Path, default=assets_dir(), help="output folder")
    parser.add_argument(
        "--check",
        action="store_true",
        help="compare with --out instead of writing; exit 1 on a difference",
    )
    args = parser.parse_args(argv)
    if args.check:
        problems = compare(args.out)
        for line in problems:
            print(line)
        print("object library up to date" if not problems else f"{len(problems)} difference(s)")
        return 1 if problems else 0
    generate(args.out)
    print(f"wrote {len(OBJECT_NAMES)} objects to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
