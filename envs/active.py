"""``ambigrasp/ActiveGrasp-v0``: tasks that depend on what a view may hide, and looking again.

Version history:
    v0: initial release.

On ``Grasp-v0`` an object with a symmetry can be grasped in any of its equivalent poses, so
the pose *set* is enough. Here the task depends on the state a view may hide (where the
cup's handle is, which end of the cylinder bears the mark), so a robot must know when its view
cannot tell, and look again.

Tasks (``task``; :mod:`ambigrasp.envs.features`):
    ``"handle"``: grasp the cup by its handle. Success: the cup rose >= 10 cm and both finger
        pads touched the handle's collision parts through the whole 1 s hold. The cup rests
        standing on its base or on its rim (the handle's loop is then vertical).
    ``"orient"``: pick the object and put it back down with its feature (the cup's handle,
        the marked cylinder's marked cap, the bracket's long arm) facing the target azimuth
        ``obs["target_direction"]`` (cos, sin; world frame, drawn uniformly per episode).
        Success: after release and 1 s of settling, the object rests on the table (speed
        < 5 cm/s, touching the table) with its feature's azimuth within 20 deg of the
        target. The object rests in a stable pose whose feature lies horizontal.
    ``"lift"``: as ``Grasp-v0`` (the control where looking should not pay); every object.
    The cube, box, cylinder and the two T-LESS-like parts have no feature: ``lift`` only
    (another task raises a ValueError naming them).

Each step either **looks** or **acts**:
    Look: the perception camera moves to one of ``num_viewpoints`` (default 8) viewpoints on
    a ring around the workspace: viewpoint k is the episode's (jittered) perception camera
    turned by 2 pi k / N about the vertical axis through the table centre, so every view sees
    the object from the same distance (~0.45 m) and elevation (~55 deg down) as the
    estimator's training views; viewpoint 0 is the first view, taken at reset. With
    ``lights_follow_camera`` (default) the scene's lights turn with the camera, as a lamp
    mounted beside it would: every view is then lit as the estimator's training views are
    (from the far side of the fixed lights the object is backlit, out of the training
    distribution: with the lights fixed, 27% of the far half's views put the cup more than
    2 cm off, most of them detecting another object, against 3% of the near half's; with the
    lights following, 3% and 2%, 30 handle-task scenes). The new image
    is perceived and its pose set fused with those of the earlier views
    (:func:`ambigrasp.perception.fusion.fuse_pose_sets`: the modes consistent with every
    view). A look costs ``look_cost`` (reward ``-look_cost``, ``info["reward_look"]``);
    after ``max_looks`` looks (default 3) a look request acts instead. The gripper is parked
    out of every view while perceiving.
    Act: executes the grasp (``lift``, ``handle``) or the pick-and-place (``orient``) and
    ends the episode (``terminated``), so an episode has at most ``max_looks + 1`` steps.

Action ``Box(-1, 1, (3 + G,))``, clipped; G = 4 (``action_frame="world"``) or 5
(``"object"``), with ``Grasp-v0``'s mapping of the grasp part, except that the grasp-centre
offsets reach +-5 cm instead of 3 (the handle pinch lies ~4 cm from the cup's origin):
    a[0]: > 0 looks, <= 0 acts;
    a[1]: the viewpoint of a look: min(floor((a[1] + 1) / 2 * N), N - 1);
    a[2 : 2 + G]: the grasp, as ``Grasp-v0``'s action in the same ``action_frame`` (world:
        offset from the perceived position, yaw, height; object: the trusted mode slot of the
        *fused* set, then the grasp in that mode's frame);
    a[2 + G]: ``orient``: the hand's turn about world z between pick and place (the feature
        turns with the object); ignored by the other tasks. World frame: a * pi. Object
        frame: relative to the trusted mode, as the grasp is: the turn that would bring that
        mode's feature to the target azimuth, plus a * pi (a mode of an object without a
        feature: a * pi).

Observation: ``Grasp-v0``'s keys (the fused pose set; the same keys and shapes in every
perception mode) plus
    ``views`` (N,): 1 for each viewpoint perceived so far;
    ``view`` (N,): one-hot, the viewpoint of the latest image;
    ``looks_left`` (1,): looks still allowed / ``max_looks``;
    ``target_direction`` (2,): cos and sin of the target azimuth (``orient``; else zeros);
    ``task`` (3,): one-hot over ``("lift", "handle", "orient")``.

Oracle perception gives the true pose; its ambiguity flag is the views' ground truth (True
while every view taken hides the feature). ``info`` adds ``views_taken``, ``looks``,
``first_view_ambiguous`` (the ground truth of the first view: the feature was hidden, or the
object is symmetric), ``feature_seen`` (some view so far shows the feature),
``first_view_hides_task`` (the first view leaves what the task needs open: poses it cannot
tell apart put the feature > 20 deg apart; ``lift``: any ambiguity), ``task_state_seen``
(some view so far settles it), the task's
outcome (``held_on_handle``, ``feature_error_deg``, ``at_rest``) and the reward terms
``reward_success`` and ``reward_look``, which sum to the reward.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces

from ambigrasp.envs.features import (
    FEATURE_DIRECTIONS_OBJ,
    TASK_OBJECTS,
    TASKS,
    angle_difference,
    feature_azimuth,
    feature_collision_parts,
    task_stable_poses,
    validate_task,
)
from ambigrasp.envs.grasp import (
    _CONTROL_DT_S,
    GraspEnv,
    mode_slot_from_action,
    periodic_action_dims,
)
from ambigrasp.envs.ground_truth import ViewGroundTruth
from ambigrasp.envs.objects import OBJECT_NAMES, load_object
from ambigrasp.envs.observation import observation_space, pose_set_observation
from ambigrasp.envs.outcome import TaskOutcome
from ambigrasp.envs.planner import Grasp
from ambigrasp.envs.scene_poser import ScenePoser
from ambigrasp.perception.poseset import PoseSet
from ambigrasp.perception.rotations import matrix_to_quat, quat_to_matrix

DEFAULT_VIEWPOINTS = 8
DEFAULT_MAX_LOOKS = 3
DEFAULT_LOOK_COST = 0.05
ORIENT_TOLERANCE_RAD = np.radians(20.0)
REST_SPEED_M_S = 0.05
PLACE_LIFT_M = 0.06  # the pick rises this far before turning
PLACE_TURN_S = 1.0
SETTLE_AFTER_PLACE_S = 1.0
_LOOK_PARK_M = np.array([0.0, 0.0, 1.0])  # the gripper waits here, above every camera


def _turn_about_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def viewpoint_pose(
    pos: np.ndarray, quat: np.ndarray, k: int, num_viewpoints: int
) -> tuple[np.ndarray, np.ndarray]:
    """The MuJoCo camera ``(pos, quat)`` of viewpoint ``k``: the first view's turned by
    2 pi k / N about the world's vertical axis through the table centre."""
    Rz = _turn_about_z(2.0 * np.pi * k / num_viewpoints)
    q = np.zeros(4)
    mujoco.mju_mulQuat(q, matrix_to_quat(Rz), np.asarray(quat, dtype=np.float64))
    return Rz @ np.asarray(pos, dtype=np.float64), q / np.linalg.norm(q)


class ActiveGraspEnv(GraspEnv):
    """Look from up to ``max_looks`` more viewpoints, then act on a task that needs the
    hidden state (module docstring).

    Args:
        task: ``"handle"``, ``"orient"`` or ``"lift"``.
        object: object name, list of names, or None (every object the task is defined on);
            ``"random"`` is every object (``lift`` only).
        max_looks: looks allowed per episode (>= 0).
        look_cost: reward cost of one look (>= 0).
        num_viewpoints: viewpoints on the ring (>= 2).
        fusion_bandwidth_deg: kernel width of the multi-view fusion, degrees.
        lights_follow_camera: turn the lights with the camera on a look (module docstring).
        **kwargs: ``Grasp-v0``'s other kwargs (:class:`~ambigrasp.envs.grasp.GraspEnv`):
            ``action_frame`` (``"world"`` or ``"object"``, for the grasp part of the action),
            ``perception`` (a mode name, a dict of
            :class:`~ambigrasp.envs.perception_modes.PerceptionConfig` fields, or one) and the
            base's others; not ``max_attempts``: one act per episode.
    """

    offset_range_m = 0.05
    """The grasp offsets reach +-5 cm (``Grasp-v0``: 3 cm): the cup's handle pinch lies
    ~4 cm from the cup's origin, out of a 3 cm reach along the object frame's axes."""
    _fixed_kwargs = frozenset({"max_attempts"})

    def __init__(
        self,
        *,
        task: str = "handle",
        object: str | Sequence[str] | None = None,
        max_looks: int = DEFAULT_MAX_LOOKS,
        look_cost: float = DEFAULT_LOOK_COST,
        num_viewpoints: int = DEFAULT_VIEWPOINTS,
        fusion_bandwidth_deg: float = 12.0,
        lights_follow_camera: bool = True,
        **kwargs: Any,
    ):
        if task not in TASKS:
            raise ValueError(f"task must be one of {list(TASKS)}, got {task!r}")
        if object is None:
            object = list(OBJECT_NAMES) if task == "lift" else list(TASK_OBJECTS[task])
        if not isinstance(max_looks, int) or isinstance(max_looks, bool) or max_looks < 0:
            raise ValueError(f"max_looks must be an int >= 0, got {max_looks!r}")
        if not isinstance(num_viewpoints, int) or not 2 <= num_viewpoints <= 64:
            raise ValueError(f"num_viewpoints must be an int in [2, 64], got {num_viewpoints!r}")
        if not (isinstance(look_cost, (int, float)) and np.isfinite(look_cost) and look_cost >= 0):
            raise ValueError(f"look_cost must be a finite number >= 0, got {look_cost!r}")
        if not isinstance(lights_follow_camera, bool):
            raise ValueError(
                f"lights_follow_camera must be True or False, got {lights_follow_camera!r}"
            )
        if not (isinstance(fusion_bandwidth_deg, (int, float)) and 0 < fusion_bandwidth_deg <= 90):
            raise ValueError(
                f"fusion_bandwidth_deg must be in (0, 90] degrees, got {fusion_bandwidth_deg!r}"
            )
        super().__init__(object=object, max_attempts=1, **kwargs)
        self.task = validate_task(task, self.object_names)
        self.max_looks = max_looks
        self.look_cost = float(look_cost)
        self.num_viewpoints = num_viewpoints
        self.fusion_bandwidth_rad = float(np.radians(fusion_bandwidth_deg))
        self.lights_follow_camera = lights_follow_camera
        m = self.scene.model
        self._nominal_light_dir = m.light_dir.copy()
        self._first_lights = (m.light_pos.copy(), m.light_dir.copy())
        self._grasp_dim = 5 if self.action_frame == "object" else 4
        self._poser: ScenePoser | None = None  # predicted_view's scratch scene, made on first use
        self.action_space = spaces.Box(-1.0, 1.0, (3 + self._grasp_dim,), dtype=np.float32)
        # The grasp's yaw wraps as in Grasp-v0; so does the orient turn, a full turn (a * pi).
        self.periodic_action_dims = tuple(
            2 + i for i in periodic_action_dims(self.action_frame)
        ) + (2 + self._grasp_dim,)
        base = dict(observation_space(self.class_names).spaces)
        n = num_viewpoints
        base.update(
            views=spaces.Box(0.0, 1.0, (n,), dtype=np.float32),
            view=spaces.Box(0.0, 1.0, (n,), dtype=np.float32),
            looks_left=spaces.Box(0.0, 1.0, (1,), dtype=np.float32),
            target_direction=spaces.Box(-1.0, 1.0, (2,), dtype=np.float32),
            task=spaces.Box(0.0, 1.0, (len(TASKS),), dtype=np.float32),
        )
        self.observation_space = spaces.Dict(base)
        self._handle_geoms = (
            tuple(
                self.scene.handles["cup"].collision_geom_ids[k]
                for k in feature_collision_parts("cup")
            )
            if "cup" in self.scene.objects
            else ()
        )
        self._table_geom = self.scene.table_geom_id
        self._first_cam: tuple[np.ndarray, np.ndarray] = (
            self.scene.model.cam_pos[self.scene.camera_id].copy(),
            self.scene.model.cam_quat[self.scene.camera_id].copy(),
        )
        self._views: list[int] = []
        self._view_sets: list[PoseSet | None] = []
        self._view_truths: list[Any] = []
        self._looks = 0
        self._target_az = 0.0
        self._fused: PoseSet | None = None
        if self._perceiver is not None:
            cfg = self._perceiver.estimator.config
            self._fusion_threshold = float(cfg.ambiguity_threshold)
            self._num_hypotheses = int(self._perceiver.estimator.num_hypotheses)
        else:
            self._fusion_threshold = 0.2
            self._num_hypotheses = 1

    # ------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._attempt = 0
        self._looks = 0
        self._views, self._view_sets, self._view_truths = [], [], []
        # randomize_appearance resets the camera and the light positions; the light
        # directions a look turned are reset here.
        self.scene.model.light_dir[:] = self._nominal_light_dir
        self._begin_episode(seed, options)  # perceives viewpoint 0 (see _perceive)
        sc = self.scene
        self._first_cam = (
            sc.model.cam_pos[sc.camera_id].copy(),
            sc.model.cam_quat[sc.camera_id].copy(),
        )
        self._first_lights = (sc.model.light_pos.copy(), sc.model.light_dir.copy())
        self._record_view(0)
        self._target_az = (
            float(self.np_random.uniform(-np.pi, np.pi)) if self.task == "orient" else 0.0
        )
        return self._observation(), self._info()

    def step(self, action: np.ndarray):
        a = self._validated_action(action)
        if a[0] > 0.0 and self._looks < self.max_looks:
            view = int(
                min(np.floor((a[1] + 1.0) / 2.0 * self.num_viewpoints), self.num_viewpoints - 1)
            )
            self.look(view)
            info = self._info()
            info.update(reward_success=0.0, reward_look=-self.look_cost, is_success=False)
            info.update(acted=False, physics_diverged=False)
            return self._observation(), -self.look_cost, False, False, info
        grasp = self.grasp_from_action(a[2 : 2 + self._grasp_dim])
        outcome = self.execute_task(grasp, self.turn_from_action(a))
        self._attempt += 1
        truncated = bool(outcome.diverged)
        reward = float(outcome.success)
        info = self._info()
        info.update(reward_success=reward, reward_look=0.0, acted=True)
        info.update(outcome.info())
        if self.task == "handle":
            info["held_on_handle"] = bool(outcome.held_on)
        info.update(grasp_position_m=grasp.position_m.copy(), grasp_yaw_rad=grasp.yaw_rad)
        return self._observation(), reward, not truncated, truncated, info

    # ------------------------------------------------------------ looking
    def look(self, view: int) -> None:
        """Move the perception camera to viewpoint ``view``, perceive and fuse."""
        if not 0 <= view < self.num_viewpoints:
            raise ValueError(f"view must be in [0, {self.num_viewpoints}), got {view!r}")
        self._set_camera(view)
        self._perceive()
        self._looks += 1
        self._record_view(view)

    def _set_camera(self, view: int) -> None:
        sc = self.scene
        pos, quat = viewpoint_pose(*self._first_cam, view, self.num_viewpoints)
        sc.model.cam_pos[sc.camera_id] = pos
        sc.model.cam_quat[sc.camera_id] = quat
        if self.lights_follow_camera:
            Rz = _turn_about_z(2.0 * np.pi * view / self.num_viewpoints)
            sc.model.light_pos[:] = self._first_lights[0] @ Rz.T
            sc.model.light_dir[:] = self._first_lights[1] @ Rz.T
        sc.forward()

    def camera_pose_of_view(self, view: int) -> tuple[np.ndarray, np.ndarray]:
        """The MuJoCo ``(pos, quat)`` of viewpoint ``view`` in this episode."""
        return viewpoint_pose(*self._first_cam, view, self.num_viewpoints)

    def _perceive(self, at_rest: bool = True) -> None:
        sc = self.scene
        sc.teleport_gripper(_LOOK_PARK_M, 0.0, opening_m=0.08)
        super()._perceive(at_rest)

    def _record_view(self, view: int) -> None:
        self._views.append(view)
        self._view_sets.append(self._pose_set)
        self._view_truths.append(self._truth)
        self._fused = self._fuse()

    def _fuse(self) -> PoseSet | None:
        if self._perceiver is None:
            ps = self._view_sets[-1]
            if ps is None or not all(t is not None for t in self._view_truths):
                return ps
            ambiguous = all(bool(t.ambiguous) for t in self._view_truths)
            axis = next(
                (np.nan_to_num(t.axis) for t in self._view_truths if t.ambiguous), np.zeros(3)
            )
            return dataclasses.replace(ps, ambiguous=ambiguous, axis=axis)
        from ambigrasp.perception.fusion import fuse_pose_sets

        return fuse_pose_sets(
            self._view_sets,
            num_hypotheses=self._num_hypotheses,
            bandwidth_rad=self.fusion_bandwidth_rad,
            threshold=self._fusion_threshold,
        )

    @property
    def pose_set(self) -> PoseSet | None:
        """The fused pose set of every view taken so far."""
        return self._fused

    @property
    def view_pose_sets(self) -> tuple[PoseSet | None, ...]:
        """The per-view (unfused) world-frame pose sets, in the order taken."""
        return tuple(self._view_sets)

    @property
    def views_taken(self) -> tuple[int, ...]:
        return tuple(self._views)

    @property
    def looks_left(self) -> int:
        return self.max_looks - self._looks

    @property
    def target_azimuth_rad(self) -> float:
        return self._target_az

    def perceived_position(self) -> np.ndarray:
        if self._fused is not None:
            return np.asarray(self._fused.translation_m, dtype=np.float64)
        return np.zeros(3)

    def predicted_view(
        self, view: int, name: str, poses: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """What viewpoint ``view`` would show of ``name`` at each world pose ``(K, 7)``
        (position + w-x-y-z): per pose, the object's silhouette and the silhouette of its
        feature parts (empty for objects without one), both ``(K, H, W)`` bool, rendered in a
        scratch copy of the scene (the env's state is untouched). A next-best-view planner
        compares the candidate modes' renders with these."""
        sc = self.scene
        if name not in sc.objects:
            raise ValueError(f"{name!r} is not in this env's scene; allowed: {list(sc.objects)}")
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 7:
            raise ValueError(f"poses must be (K, 7) position + quaternion, got {poses.shape}")
        if self._poser is None:
            self._poser = ScenePoser(sc, self.renderer)
        poser = self._poser
        h = sc.handles[name]
        all_geoms = poser.geom_ids(name)
        feat = [h.visual_geom_ids[p] for p in sc.objects[name].feature_parts]
        pos, quat = viewpoint_pose(*self._first_cam, view, self.num_viewpoints)
        sils, feats = [], []
        with poser.camera_at(pos, quat):
            for p in poses:
                # One segmentation render gives both masks.
                seg = poser.segmentation(poser.place(name, p[3:] / np.linalg.norm(p[3:]), p[:3]))
                sils.append(np.isin(seg, all_geoms))
                feats.append(np.isin(seg, feat) if feat else np.zeros(seg.shape, dtype=bool))
        return np.stack(sils), np.stack(feats)

    # ------------------------------------------------------------- acting
    def _mode_turn(self, slot_action: float) -> float:
        """Object frame: the turn bringing the trusted mode's feature to the target (0: none)."""
        if self._fused is None:
            return 0.0
        name = self.class_names[int(self._fused.class_id)]
        if name not in FEATURE_DIRECTIONS_OBJ:
            return 0.0
        frames = self.object_frames()
        frame = frames[mode_slot_from_action(slot_action, len(frames))]
        az = float(feature_azimuth(name, quat_to_matrix(frame[3:])))
        return float(angle_difference(self._target_az, az)) if np.isfinite(az) else 0.0

    def turn_from_action(self, action: np.ndarray) -> float:
        """The hand's turn (radians) that a full action commands (module docstring)."""
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        turn = float(a[2 + self._grasp_dim]) * np.pi
        if self.action_frame == "object" and self.task == "orient":
            turn += self._mode_turn(float(a[2]))
        return turn

    def action_from_turn(self, turn_rad: float, slot: int = 0) -> float:
        """Inverse of :meth:`turn_from_action`'s last entry for frame ``slot`` (clipped)."""
        rel = float(turn_rad)
        if self.action_frame == "object" and self.task == "orient":
            from ambigrasp.envs.grasp import action_from_mode_slot

            n = len(self.object_frames())
            rel -= self._mode_turn(action_from_mode_slot(slot, n))
        return float(np.clip(angle_difference(rel, 0.0) / np.pi, -1.0, 1.0))

    def execute_task(
        self, grasp: Grasp, turn_rad: float, frame_callback: Callable[[], None] | None = None
    ) -> TaskOutcome:
        """Execute the task's act with ``grasp`` (and, for ``orient``, the hand's turn) and
        return its predicates: ``handle`` succeeds when the cup was held on its handle
        (``held_on``), ``orient`` as :meth:`execute_pick_and_place`, ``lift`` as
        ``Grasp-v0``."""
        if self.task == "handle":
            out = self.execute_grasp(grasp, frame_callback, hold_geoms=self._handle_geoms)
            held = bool(out.held_on)
            return dataclasses.replace(out, success=held, held_on=held)
        if self.task == "orient":
            return self.execute_pick_and_place(grasp, turn_rad, frame_callback)
        return self.execute_grasp(grasp, frame_callback)

    def execute_pick_and_place(
        self, grasp: Grasp, turn_rad: float, frame_callback: Callable[[], None] | None = None
    ) -> TaskOutcome:
        """Pick with ``grasp``, rise, turn the hand by ``turn_rad`` about world z, put the
        object back down where it was picked, release, retract and let it settle; score the
        feature's azimuth against the target (module docstring)."""
        self._frame_callback = frame_callback
        sc = self.scene
        name, start_z, hand_at, yaw, n, grasped = self._approach_and_close(grasp)
        raised = hand_at + np.array([0.0, 0.0, PLACE_LIFT_M])
        self._move(hand_at, raised, yaw, 0.5, n)
        lift = float(sc.object_pose(name)[0][2] - start_z)
        steps = max(1, round(PLACE_TURN_S / _CONTROL_DT_S))
        for k in range(1, steps + 1):
            sc.set_gripper_target(raised, yaw + turn_rad * k / steps)
            sc.step(n)
            self._tick(k)
        end_yaw = yaw + turn_rad
        lowered = hand_at + np.array([0.0, 0.0, 0.005])
        self._move(raised, lowered, end_yaw, 0.5, n)
        sc.set_finger_target(0.08)
        self._move(lowered, lowered, end_yaw, 0.3, n)
        self._move(lowered, lowered + np.array([0.0, 0.0, 0.15]), end_yaw, 0.4, n)
        sc.teleport_gripper(_LOOK_PARK_M, 0.0, opening_m=0.08)
        sc.step(round(SETTLE_AFTER_PLACE_S / sc.model.opt.timestep))
        self._frame_callback = None
        diverged = sc.diverged()
        _, q = sc.object_pose(name)
        az = float(feature_azimuth(name, quat_to_matrix(q)))
        err = (
            float(np.degrees(abs(angle_difference(az, self._target_az))))
            if np.isfinite(az)
            else 180.0
        )
        touching = any(
            self._table_geom in (g1, g2)
            and (
                g1 in sc.handles[name].collision_geom_ids
                or g2 in sc.handles[name].collision_geom_ids
            )
            for g1, g2, _ in sc.contact_geom_pairs()
        )
        at_rest = bool(touching and np.linalg.norm(sc.object_velocity(name)[:3]) < REST_SPEED_M_S)
        success = bool(
            not diverged
            and lift >= 0.5 * PLACE_LIFT_M
            and at_rest
            and err <= np.degrees(ORIENT_TOLERANCE_RAD)
        )
        return TaskOutcome(
            success=success,
            lift_height_m=lift,
            both_pads_contact=bool(grasped),
            diverged=bool(diverged),
            feature_error_deg=err,
            at_rest=at_rest,
        )

    # --------------------------------------------------------- scene setup
    def _stable_poses(self, name: str) -> Sequence[int] | None:
        return task_stable_poses(load_object(name), self.task)

    # -------------------------------------------------------- observation
    def _observation(self) -> dict[str, np.ndarray]:
        obs = pose_set_observation(self._fused, len(self.class_names))
        n = self.num_viewpoints
        views = np.zeros(n, np.float32)
        views[list(set(self._views))] = 1.0
        view = np.zeros(n, np.float32)
        if self._views:
            view[self._views[-1]] = 1.0
        obs["views"] = views
        obs["view"] = view
        left = self.max_looks - self._looks
        obs["looks_left"] = np.array([left / self.max_looks if self.max_looks else 0.0], np.float32)
        if self.task == "orient":
            obs["target_direction"] = np.array(
                [np.cos(self._target_az), np.sin(self._target_az)], np.float32
            )
        else:
            obs["target_direction"] = np.zeros(2, np.float32)
        task = np.zeros(len(TASKS), np.float32)
        task[TASKS.index(self.task)] = 1.0
        obs["task"] = task
        return obs

    def object_frames(self) -> np.ndarray:
        from ambigrasp.envs.grasp import object_frames

        obs = pose_set_observation(self._fused, len(self.class_names))
        return object_frames(obs["modes"], obs["mode_weights"], self.perceived_position())

    def _info(self) -> dict[str, Any]:
        truths = [t for t in self._view_truths if t is not None]
        saved_set: PoseSet | None = getattr(self, "_pose_set")  # noqa: B009 (mypy's cycle)
        saved_truth: ViewGroundTruth | None = getattr(self, "_truth")  # noqa: B009
        # The errors are the fused set's, modulo what the most telling view leaves equivalent.
        self._pose_set = self._fused
        if truths:
            self._truth = min(truths, key=lambda t: len(t.equivalent_quats))
        try:
            info = super()._info()
        finally:
            self._pose_set, self._truth = saved_set, saved_truth
        info.update(
            task=self.task,
            views_taken=np.array(
                self._views + [-1] * (self.max_looks + 1 - len(self._views)), dtype=np.int64
            ),
            looks=self._looks,
            target_azimuth_rad=self._target_az,
        )
        if truths:
            info["first_view_ambiguous"] = bool(truths[0].ambiguous)
            info["feature_seen"] = bool(not all(t.ambiguous for t in truths))
            hides = [self._hides_task_state(t) for t in truths]
            info["first_view_hides_task"] = hides[0]
            info["task_state_seen"] = not all(hides)
        return info

    def _hides_task_state(self, truth: Any) -> bool:
        """Whether a view's ground truth leaves what the task needs open: for ``handle`` and
        ``orient``, the poses it cannot tell apart put the feature more than the orient
        tolerance apart in azimuth (a lying cylinder's roll hides nothing the task needs; its
        flip does); for ``lift``, any ambiguity."""
        if self.task == "lift":
            return bool(truth.ambiguous)
        if not truth.ambiguous or self._object not in FEATURE_DIRECTIONS_OBJ:
            return False
        az = feature_azimuth(self._object, quat_to_matrix(truth.equivalent_quats))
        if not np.all(np.isfinite(az)):
            return True
        spread = np.abs(angle_difference(az[:, None], az[None, :]))
        return bool(spread.max() > ORIENT_TOLERANCE_RAD)
