"""The MuJoCo tabletop scene: model assembly from the object library and named readouts.

``assets/scene/scene.xml`` holds the table, lights, cameras and the gripper; this module adds
the object library's meshes and bodies and wraps ``MjModel``/``MjData`` with named accessors
(dm_control style: ``scene.object_pose("cup")``, never magic slices).

World frame: origin at the centre of the table top, z up, metres. Quaternions w-x-y-z.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from ambigrasp.envs.objects import ObjectModel, axis_rotation

SCENE_XML = Path(__file__).resolve().parent.parent / "assets" / "scene" / "scene.xml"

TABLE_HALF_EXTENT_M = 0.35  # the table top is 0.70 x 0.70 m
FINGER_MAX_OPENING_M = 0.04  # per finger; the jaw opens to 0.08 m
_PARK_X_M = 6.0  # inactive objects wait on the parking platform, outside every camera
_PARK_SPACING_M = 0.3


def _fmt(values: Sequence[float] | np.ndarray) -> str:
    return " ".join(f"{float(v):.9g}" for v in np.ravel(values))


def _mesh_name(obj: str, kind: str, part: str) -> str:
    return f"{obj}_{kind}_{part}"


def _object_assets(obj: ObjectModel) -> str:
    lines = []
    for part, path in obj.visual_meshes.items():
        lines.append(f'<mesh name="{_mesh_name(obj.name, "visual", part)}" file="{path}"/>')
    for k, path in enumerate(obj.collision_meshes):
        lines.append(f'<mesh name="{_mesh_name(obj.name, "collision", str(k))}" file="{path}"/>')
    return "\n    ".join(lines)


def _object_body(obj: ObjectModel, index: int) -> str:
    inertia = np.asarray(obj.inertia_kgm2, dtype=np.float64)
    full = [
        inertia[0, 0],
        inertia[1, 1],
        inertia[2, 2],
        inertia[0, 1],
        inertia[0, 2],
        inertia[1, 2],
    ]
    park = (_PARK_X_M + _PARK_SPACING_M * index, 0.0, 0.2)
    lines = [
        f'<body name="obj_{obj.name}" pos="{_fmt(park)}">',
        f'  <freejoint name="obj_{obj.name}_free"/>',
        f'  <inertial pos="{_fmt(obj.com_m)}" mass="{obj.mass_kg:.9g}" fullinertia="{_fmt(full)}"/>',
    ]
    for part in obj.visual_meshes:
        rgba = obj.rgba.get(part, (0.7, 0.7, 0.7, 1.0))
        lines.append(
            f'  <geom name="obj_{obj.name}_visual_{part}" class="visual" type="mesh" '
            f'mesh="{_mesh_name(obj.name, "visual", part)}" rgba="{_fmt(rgba)}"/>'
        )
    friction = _fmt(obj.friction)
    for k in range(len(obj.collision_meshes)):
        lines.append(
            f'  <geom name="obj_{obj.name}_collision_{k}" class="collision" type="mesh" '
            f'mesh="{_mesh_name(obj.name, "collision", str(k))}" friction="{friction}" '
            f'rgba="0.5 0.5 0.5 0"/>'
        )
    lines.append("</body>")
    return "\n    ".join(lines)


def build_scene_xml(objects: Sequence[ObjectModel]) -> str:
    """Return the MJCF text of the tabletop scene holding ``objects`` (all parked)."""
    template = SCENE_XML.read_text()
    names = [o.name for o in objects]
    if len(set(names)) != len(names):
        raise ValueError(f"objects must be distinct, got {names}")
    assets = "\n    ".join(_object_assets(o) for o in objects)
    bodies = "\n    ".join(_object_body(o, i) for i, o in enumerate(objects))
    xml = template.replace("<!-- OBJECT ASSETS -->", assets, 1)
    return xml.replace("<!-- OBJECT BODIES -->", bodies, 1)


@dataclass(frozen=True)
class ObjectHandles:
    """Indices of one object's elements in the compiled model."""

    body_id: int
    qpos_adr: int
    qvel_adr: int
    visual_geom_ids: dict[str, int]
    collision_geom_ids: tuple[int, ...]


class Scene:
    """A compiled tabletop scene with named accessors.

    Args:
        objects: object models to include; each gets a free body named ``obj_<name>``.
    """

    def __init__(self, objects: Sequence[ObjectModel]):
        if not objects:
            raise ValueError("Scene needs at least one object model")
        self.objects: dict[str, ObjectModel] = {o.name: o for o in objects}
        self.xml = build_scene_xml(objects)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.handles: dict[str, ObjectHandles] = {}
        self._park_positions: dict[str, np.ndarray] = {}
        for i, o in enumerate(objects):
            body = m.body(f"obj_{o.name}")
            joint = m.joint(f"obj_{o.name}_free")
            self.handles[o.name] = ObjectHandles(
                body_id=body.id,
                qpos_adr=int(joint.qposadr[0]),
                qvel_adr=int(joint.dofadr[0]),
                visual_geom_ids={p: m.geom(f"obj_{o.name}_visual_{p}").id for p in o.visual_meshes},
                collision_geom_ids=tuple(
                    m.geom(f"obj_{o.name}_collision_{k}").id for k in range(len(o.collision_meshes))
                ),
            )
            self._park_positions[o.name] = np.array(
                [_PARK_X_M + _PARK_SPACING_M * i, 0.0, 0.2], dtype=np.float64
            )
        self.hand_body_id = m.body("hand").id
        self.mocap_id = int(m.body_mocapid[m.body("gripper_target").id])
        hand_joint = m.joint("hand_free")
        self.hand_qpos_adr = int(hand_joint.qposadr[0])
        self.hand_qvel_adr = int(hand_joint.dofadr[0])
        self.finger_qpos_adr = (
            int(m.joint("finger_left_slide").qposadr[0]),
            int(m.joint("finger_right_slide").qposadr[0]),
        )
        self.finger_actuator_ids = (
            m.actuator("finger_left_act").id,
            m.actuator("finger_right_act").id,
        )
        self.pad_geom_ids = (m.geom("finger_left_pad").id, m.geom("finger_right_pad").id)
        self.gripper_geom_ids = frozenset(
            g
            for g in range(m.ngeom)
            if m.geom_bodyid[g]
            in {self.hand_body_id, m.body("finger_left").id, m.body("finger_right").id}
        )
        self.tcp_site_id = m.site("tcp").id
        self.camera_id = m.camera("perception").id
        self.table_geom_id = m.geom("table_top").id
        # The table top is a world-body box: its upper face is the support plane.
        self.table_top_z = float(
            m.geom_pos[self.table_geom_id][2] + m.geom_size[self.table_geom_id][2]
        )
        self.home_gripper_pos = np.array(m.body("gripper_target").pos, dtype=np.float64)
        self._nominal_cam_pos = m.cam_pos[self.camera_id].copy()
        self._nominal_cam_quat = m.cam_quat[self.camera_id].copy()
        self._nominal_light_pos = m.light_pos.copy()
        self._nominal_light_diffuse = m.light_diffuse.copy()
        self._table_materials = [
            m.material(n).id
            for n in (
                "mat_table_checker",
                "mat_table_grain",
                "mat_table_gradient",
                "mat_table_plain",
            )
        ]
        self._nominal_mat_rgba = m.mat_rgba.copy()
        self.reset()

    # ----------------------------------------------------------------- state
    def reset(self) -> None:
        """Park every object, home the gripper, open the fingers and zero all velocities."""
        mujoco.mj_resetData(self.model, self.data)
        for name in self.objects:
            self.park_object(name)
        self.teleport_gripper(self.home_gripper_pos, yaw=0.0, opening_m=2 * FINGER_MAX_OPENING_M)
        mujoco.mj_forward(self.model, self.data)

    def park_object(self, name: str) -> None:
        h = self.handles[name]
        self.data.qpos[h.qpos_adr : h.qpos_adr + 3] = self._park_positions[name]
        self.data.qpos[h.qpos_adr + 3 : h.qpos_adr + 7] = (1.0, 0.0, 0.0, 0.0)
        self.data.qvel[h.qvel_adr : h.qvel_adr + 6] = 0.0

    def set_object_pose(self, name: str, pos: np.ndarray, quat: np.ndarray) -> None:
        """Place ``name``'s frame at ``pos`` (3,) with orientation ``quat`` (w-x-y-z), at rest."""
        h = self.handles[name]
        q = np.asarray(quat, dtype=np.float64)
        self.data.qpos[h.qpos_adr : h.qpos_adr + 3] = pos
        self.data.qpos[h.qpos_adr + 3 : h.qpos_adr + 7] = q / np.linalg.norm(q)
        self.data.qvel[h.qvel_adr : h.qvel_adr + 6] = 0.0

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Return (position (3,), quaternion w-x-y-z (4,)) of ``name``'s frame in the world."""
        h = self.handles[name]
        qp = self.data.qpos[h.qpos_adr : h.qpos_adr + 7]
        quat = qp[3:] / np.linalg.norm(qp[3:])
        return qp[:3].copy(), quat.copy()

    def object_velocity(self, name: str) -> np.ndarray:
        h = self.handles[name]
        return self.data.qvel[h.qvel_adr : h.qvel_adr + 6].copy()

    def teleport_gripper(self, pos: np.ndarray, yaw: float, opening_m: float) -> None:
        """Move hand and mocap target to a top-down pose at ``pos`` (hand frame) with ``yaw``."""
        quat = top_down_quat(yaw)
        self.data.mocap_pos[self.mocap_id] = pos
        self.data.mocap_quat[self.mocap_id] = quat
        a = self.hand_qpos_adr
        self.data.qpos[a : a + 3] = pos
        self.data.qpos[a + 3 : a + 7] = quat
        self.data.qvel[self.hand_qvel_adr : self.hand_qvel_adr + 6] = 0.0
        half = float(np.clip(opening_m / 2.0, 0.0, FINGER_MAX_OPENING_M))
        for adr in self.finger_qpos_adr:
            self.data.qpos[adr] = half
        self.set_finger_target(opening_m)

    def set_gripper_target(self, pos: np.ndarray, yaw: float) -> None:
        self.data.mocap_pos[self.mocap_id] = pos
        self.data.mocap_quat[self.mocap_id] = top_down_quat(yaw)

    def set_finger_target(self, opening_m: float) -> None:
        """Command the jaw opening in metres (0 closes, 0.08 fully open)."""
        half = float(np.clip(opening_m / 2.0, 0.0, FINGER_MAX_OPENING_M))
        for act in self.finger_actuator_ids:
            self.data.ctrl[act] = half

    def finger_opening(self) -> float:
        return float(sum(self.data.qpos[a] for a in self.finger_qpos_adr))

    def tcp_position(self) -> np.ndarray:
        return self.data.site_xpos[self.tcp_site_id].copy()

    def step(self, n: int = 1) -> None:
        mujoco.mj_step(self.model, self.data, nstep=n)

    def diverged(self) -> bool:
        """Whether MuJoCo flagged NaN/inf/huge positions, velocities or accelerations since the
        last :meth:`reset` (it then resets the state itself, so readouts stay finite)."""
        return any(int(self.data.warning[w].number) > 0 for w in _DIVERGENCE_WARNINGS)

    def forward(self) -> None:
        mujoco.mj_forward(self.model, self.data)

    # -------------------------------------------------------------- contacts
    def contact_geom_pairs(self) -> list[tuple[int, int, float]]:
        """Active contacts as (geom1, geom2, signed distance in m; negative = penetration)."""
        c = self.data.contact[: self.data.ncon]
        return [
            (int(g1), int(g2), float(d)) for g1, g2, d in zip(c.geom1, c.geom2, c.dist, strict=True)
        ]

    def pads_touching(self, name: str) -> tuple[bool, bool]:
        """Whether the left and right finger pads touch object ``name``."""
        return self.pads_touching_geoms(self.handles[name].collision_geom_ids)

    def pads_touching_geoms(self, geom_ids: Iterable[int]) -> tuple[bool, bool]:
        """Whether the left and right finger pads touch one of the geoms ``geom_ids`` (e.g. the
        collision parts of an object's handle)."""
        obj = {int(g) for g in geom_ids}
        left = right = False
        for g1, g2, _ in self.contact_geom_pairs():
            for pad, other in ((g1, g2), (g2, g1)):
                if other in obj:
                    left |= pad == self.pad_geom_ids[0]
                    right |= pad == self.pad_geom_ids[1]
        return left, right

    def max_penetration(self, names: Sequence[str]) -> float:
        """Deepest penetration (m, >= 0) involving any of the objects ``names``."""
        geoms = {g for n in names for g in self.handles[n].collision_geom_ids}
        worst = 0.0
        for g1, g2, d in self.contact_geom_pairs():
            if g1 in geoms or g2 in geoms:
                worst = max(worst, -d)
        return worst

    # ---------------------------------------------------- domain randomisation
    def randomize_appearance(self, rng: np.random.Generator, cfg: AppearanceRandomization) -> None:
        """Randomise lights, table material, camera pose and object colours from ``rng``."""
        m = self.model
        m.light_pos[:] = self._nominal_light_pos
        m.light_diffuse[:] = self._nominal_light_diffuse
        m.cam_pos[self.camera_id] = self._nominal_cam_pos
        m.cam_quat[self.camera_id] = self._nominal_cam_quat
        m.mat_rgba[:] = self._nominal_mat_rgba
        if cfg.lights:
            m.light_pos[:] += rng.uniform(-0.25, 0.25, size=m.light_pos.shape)
            scale = rng.uniform(0.6, 1.3, size=(m.nlight, 1))
            m.light_diffuse[:] = np.clip(self._nominal_light_diffuse * scale, 0.0, 1.0)
        if cfg.table:
            mat = int(rng.integers(len(self._table_materials)))
            m.geom_matid[self.table_geom_id] = self._table_materials[mat]
            tint = rng.uniform(0.55, 1.0, size=3)
            m.mat_rgba[self._table_materials[mat], :3] = tint
        if cfg.camera_jitter_m > 0 or cfg.camera_jitter_rad > 0:
            m.cam_pos[self.camera_id] += rng.uniform(-1, 1, size=3) * cfg.camera_jitter_m
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            angle = rng.uniform(-1, 1) * cfg.camera_jitter_rad
            dq = np.zeros(4)
            mujoco.mju_axisAngle2Quat(dq, axis, angle)
            out = np.zeros(4)
            mujoco.mju_mulQuat(out, dq, self._nominal_cam_quat)
            m.cam_quat[self.camera_id] = out
        if cfg.object_colors:
            for name, obj in self.objects.items():
                # One colour for the whole body (and the cup's handle) keeps symmetries real;
                # only a feature "mark" keeps a contrasting colour.
                base = rng.uniform(0.15, 0.95, size=3)
                for part, gid in self.handles[name].visual_geom_ids.items():
                    if part in obj.feature_parts and part != "handle":
                        m.geom_rgba[gid, :3] = 1.0 - base
                    else:
                        m.geom_rgba[gid, :3] = base
                    m.geom_rgba[gid, 3] = 1.0


@dataclass(frozen=True)
class AppearanceRandomization:
    """Domain-randomisation knobs (all randomness comes from the caller's generator).

    Attributes:
        lights: jitter light positions (+-0.25 m) and intensities (x0.6-1.3).
        table: pick one of four table materials and tint it.
        camera_jitter_m: uniform jitter of the camera position per axis (m).
        camera_jitter_rad: random-axis rotation jitter of the camera (rad).
        object_colors: draw a uniform colour per object (marks get the complement).
    """

    lights: bool = True
    table: bool = True
    camera_jitter_m: float = 0.01
    camera_jitter_rad: float = 0.03
    object_colors: bool = True

    def __post_init__(self) -> None:
        if not 0.0 <= self.camera_jitter_m <= 0.05:
            raise ValueError(
                f"camera_jitter_m must be in [0, 0.05] m, got {self.camera_jitter_m!r}"
            )
        if not 0.0 <= self.camera_jitter_rad <= 0.2:
            raise ValueError(
                f"camera_jitter_rad must be in [0, 0.2] rad, got {self.camera_jitter_rad!r}"
            )

    @classmethod
    def none(cls) -> AppearanceRandomization:
        return cls(
            lights=False,
            table=False,
            camera_jitter_m=0.0,
            camera_jitter_rad=0.0,
            object_colors=False,
        )


def top_down_quat(yaw: float) -> np.ndarray:
    """Orientation (w-x-y-z) of the hand for a top-down grasp with ``yaw`` about world z.

    The hand's fingers extend along its local -z, so identity already points them down; the
    jaw closes along the hand's local y, i.e. along world (-sin yaw, cos yaw, 0).
    """
    return np.array([np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)])


def closing_direction(yaw: float) -> np.ndarray:
    """World-frame unit vector along which the jaw closes for a top-down grasp at ``yaw``."""
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, top_down_quat(yaw))
    return R.reshape(3, 3)[:, 1]


_DIVERGENCE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)

_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")


def unnamed_elements(model: mujoco.MjModel) -> list[str]:
    """List every body/geom/joint/site/camera/actuator/light of ``model`` that has no name."""
    missing = []
    kinds = {
        "body": (model.nbody, mujoco.mjtObj.mjOBJ_BODY),
        "geom": (model.ngeom, mujoco.mjtObj.mjOBJ_GEOM),
        "joint": (model.njnt, mujoco.mjtObj.mjOBJ_JOINT),
        "site": (model.nsite, mujoco.mjtObj.mjOBJ_SITE),
        "camera": (model.ncam, mujoco.mjtObj.mjOBJ_CAMERA),
        "actuator": (model.nu, mujoco.mjtObj.mjOBJ_ACTUATOR),
        "light": (model.nlight, mujoco.mjtObj.mjOBJ_LIGHT),
    }
    for kind, (count, objtype) in kinds.items():
        start = 1 if kind == "body" else 0  # body 0 is MuJoCo's implicit world body
        for i in range(start, count):
            name = mujoco.mj_id2name(model, objtype, i)
            if not name or not _NAME_RE.match(name):
                missing.append(f"{kind} {i}")
    return missing


def sample_resting_pose(
    obj: ObjectModel,
    rng: np.random.Generator,
    half_extent_m: float,
    stable_poses: Sequence[int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw a resting pose on the table: a stable pose (by probability), its free roll if it
    has one (a lying cylinder), a uniform yaw and a uniform position within +-``half_extent_m``.

    ``stable_poses``: draw only among these stable pose indices (their probabilities
    renormalised); None: all of them.

    Returns (position (3,) of the object frame, rotation (3, 3) object -> world).
    """
    probs = np.asarray(obj.stable_pose_probs, dtype=np.float64)
    if stable_poses is not None:
        keep = np.zeros(len(probs), dtype=bool)
        idx = list(stable_poses)
        if not idx or any(not (0 <= int(i) < len(probs)) for i in idx):
            raise ValueError(
                f"stable_poses must be indices in [0, {len(probs)}) of {obj.name!r}'s stable "
                f"poses, got {idx}"
            )
        keep[idx] = True
        probs = np.where(keep, probs, 0.0)
    k = int(rng.choice(len(probs), p=probs / probs.sum()))  # stored rounded: renormalise
    T = np.asarray(obj.stable_poses[k], dtype=np.float64)
    roll = obj.stable_pose_roll_axes[k]
    if roll is not None:
        T = T @ axis_rotation(roll[0], roll[1], rng.uniform(-np.pi, np.pi))
    yaw = rng.uniform(-np.pi, np.pi)
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    xy = rng.uniform(-half_extent_m, half_extent_m, size=2)
    pos = Rz @ T[:3, 3] + np.array([xy[0], xy[1], 0.0])
    return pos, Rz @ T[:3, :3]
