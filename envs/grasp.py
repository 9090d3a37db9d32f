"""``ambigrasp/Grasp-v0``: one top-down grasp attempt on an ambiguous object, from perception.

Version history:
    v0: initial release.

Episode: ``reset`` samples an object, a stable resting pose, a table position and yaw and the
appearance (all from ``env.np_random``), lets the object settle, renders the perception camera
and runs the chosen perception mode on the image. ``step`` takes one grasp, executed by a
scripted approach, close and lift with real physics; the episode terminates after
``max_attempts`` attempts or the first success (the object is re-perceived after a miss).

Action (``world`` frame), ``Box(-1, 1, (4,))``, out-of-range values are clipped:
    a[0], a[1]: grasp-centre offset from the perceived object position, x/y, +-3 cm;
    a[2]: hand yaw = a[2] * pi / 2 (the jaw closes along (-sin yaw, cos yaw, 0));
    a[3]: tool-centre-point height above the table at closure,
          0.014 + (a[3] + 1) / 2 * 0.086 m, i.e. 1.4 cm to 10 cm.

Action (``object`` frame), ``Box(-1, 1, (5,))``: the policy picks which perceived pose to trust
and a grasp relative to it; the env maps it to the world with that *estimated* pose
(:func:`grasp_from_object_action`). The candidate frames are the K modes present in the
observation (``mode_weights > 0``), heaviest first as in ``obs["modes"]``; with nothing
detected, one frame at the perceived position with the identity rotation.
    a[0]: trusted mode slot = min(floor((a[0] + 1) / 2 * K), K - 1) (K equal bins);
    a[1]: jaw closing direction at angle a[1] * pi / 2 about world z from the mode's reference
          axis u: the first of the object's x, y, z axes (columns of R_world_obj) whose horizontal
          projection has norm >= 0.5 (one always exists), projected and normalised; the hand
          yaw is wrap(atan2(u_y, u_x) + a[1] * pi / 2 - pi / 2) into [-pi/2, pi/2);
    a[2], a[3]: grasp-centre offset from the mode's position along u and v = z x u, +-3 cm;
    a[4]: tool-centre-point height above the table, as a[3] of the world frame.

Success: the object's origin rose >= 10 cm above its resting height and stayed between both
finger pads through a 1 s hold (``info["is_success"]``).

Faults: if the physics diverges (MuJoCo's NaN/inf/huge position, velocity or acceleration
warnings) the episode ends *truncated* with ``info["physics_diverged"] = True`` and the
last finite observation; MuJoCo has reset the state itself.

Reward: ``sparse`` (default) = 1 on success; ``dense`` = 1 on success + 0.5 * lift fraction
(height risen / 10 cm, clipped to [0, 1]) + 0.25 if both pads touch the object after closing.
Each term is reported in ``info`` as ``reward_<name>``; the terms sum to the reward.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Collection
from typing import Any, Literal, NamedTuple

import numpy as np
from gymnasium import spaces

from ambigrasp.envs.base import SETTLE_S, PerceivedObjectEnv, validate_choice

# Public names of this module before the shared base existed, re-exported unchanged.
from ambigrasp.envs.base import WORKSPACE_HALF_EXTENT_M as WORKSPACE_HALF_EXTENT_M
from ambigrasp.envs.base import resolve_objects as resolve_objects
from ambigrasp.envs.observation import observation_space, pose_set_observation
from ambigrasp.envs.outcome import TaskOutcome
from ambigrasp.envs.planner import Grasp, wrap_half_turn
from ambigrasp.perception.rotations import quat_to_matrix

OFFSET_RANGE_M = 0.03
MIN_TCP_HEIGHT_M = 0.014
MAX_TCP_HEIGHT_M = 0.10
LIFT_SUCCESS_M = 0.10  # the object must rise this far ...
HOLD_S = 1.0  # ... and stay held this long
_LIFT_TRAVEL_M = 0.15
_APPROACH_CLEARANCE_M = 0.15
_HAND_ABOVE_TCP_M = 0.105  # hand frame origin above the tool centre point (scene.xml)
_CONTROL_DT_S = 0.02

ActionFrame = Literal["world", "object"]
RewardType = Literal["sparse", "dense"]


class _Closed(NamedTuple):
    """Where :meth:`GraspEnv._approach_and_close` leaves the hand, closed on the object."""

    name: str
    """The episode's object."""
    start_z: float
    """Its height before the approach (m)."""
    hand_at: np.ndarray
    """The hand frame's position at the grasp (world, m)."""
    yaw: float
    """The hand's yaw (rad)."""
    n: int
    """Physics steps per control step."""
    grasped: bool
    """Both pads touch the object once the fingers have closed."""


def grasp_from_action(
    a: np.ndarray, anchor_m: np.ndarray, offset_range_m: float = OFFSET_RANGE_M
) -> Grasp:
    """Map a world-frame action in [-1, 1]^4 to a grasp relative to ``anchor_m`` (3,).

    ``anchor_m`` is the perceived object position (``obs["pose"][:3]``); the offsets span
    +-``offset_range_m``.
    """
    a = np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0)
    xy = np.asarray(anchor_m, dtype=np.float64)[:2] + offset_range_m * a[:2]
    yaw = float(a[2]) * np.pi / 2.0
    h = MIN_TCP_HEIGHT_M + (float(a[3]) + 1.0) / 2.0 * (MAX_TCP_HEIGHT_M - MIN_TCP_HEIGHT_M)
    return Grasp(np.array([xy[0], xy[1], h]), yaw, float("nan"))


def action_from_grasp(
    grasp: Grasp, anchor_m: np.ndarray, offset_range_m: float = OFFSET_RANGE_M
) -> np.ndarray:
    """Inverse of :func:`grasp_from_action`, clipped to the action box."""
    off = (np.asarray(grasp.position_m[:2]) - np.asarray(anchor_m)[:2]) / offset_range_m
    yaw = float(wrap_half_turn(grasp.yaw_rad)) / (np.pi / 2.0)
    h = (float(grasp.position_m[2]) - MIN_TCP_HEIGHT_M) / (MAX_TCP_HEIGHT_M - MIN_TCP_HEIGHT_M)
    return np.clip(np.array([off[0], off[1], yaw, 2.0 * h - 1.0]), -1.0, 1.0).astype(np.float32)


def _height_from_unit(x: float) -> float:
    return MIN_TCP_HEIGHT_M + (x + 1.0) / 2.0 * (MAX_TCP_HEIGHT_M - MIN_TCP_HEIGHT_M)


def _unit_from_height(h: float) -> float:
    return 2.0 * (h - MIN_TCP_HEIGHT_M) / (MAX_TCP_HEIGHT_M - MIN_TCP_HEIGHT_M) - 1.0


def object_frames(
    modes: np.ndarray, mode_weights: np.ndarray, fallback_position_m: np.ndarray
) -> np.ndarray:
    """Candidate frames (K, 7) of the object-frame action: position + wxyz quaternion.

    The modes present in the observation (``mode_weights > 0``, already heaviest first); with
    none, one frame at ``fallback_position_m`` with the identity rotation.
    """
    modes = np.asarray(modes, dtype=np.float64)
    present = np.asarray(mode_weights) > 0.0
    if present.any():
        return modes[present].copy()
    return np.concatenate([np.asarray(fallback_position_m, np.float64)[:3], [1.0, 0, 0, 0]])[None]


def mode_slot_from_action(a0: float, num_frames: int) -> int:
    """Slot picked by a[0] in [-1, 1] among ``num_frames`` equal bins."""
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    return int(min(np.floor((float(np.clip(a0, -1, 1)) + 1.0) / 2.0 * num_frames), num_frames - 1))


def action_from_mode_slot(slot: int, num_frames: int) -> float:
    """The centre of ``slot``'s bin: the a[0] that :func:`mode_slot_from_action` maps to it."""
    if not 0 <= slot < num_frames:
        raise ValueError(f"slot must be in [0, {num_frames}), got {slot}")
    return (2.0 * slot + 1.0) / num_frames - 1.0


def reference_axis(R_world_obj: np.ndarray) -> np.ndarray:
    """Unit horizontal reference axis u (3,) of an object pose (module docstring, a[1]).

    The first of the object's x, y, z axes whose horizontal projection has norm >= 0.5; the
    squared horizontal norms of an orthonormal triad sum to 2, so one always qualifies.
    """
    R = np.asarray(R_world_obj, dtype=np.float64)
    for col in range(3):
        h = np.array([R[0, col], R[1, col], 0.0])
        n = float(np.linalg.norm(h))
        if n >= 0.5:
            return h / n
    raise ValueError(f"R_world_obj is not a rotation matrix: {R.tolist()}")


def grasp_from_object_action(
    a: np.ndarray, frames: np.ndarray, offset_range_m: float = OFFSET_RANGE_M
) -> Grasp:
    """Map an object-frame action in [-1, 1]^5 to a world grasp using the chosen frame.

    ``frames`` (K, 7) are the candidate poses from :func:`object_frames`; the offsets span
    +-``offset_range_m``.
    """
    a = np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0)
    frames = np.asarray(frames, dtype=np.float64)
    frame = frames[mode_slot_from_action(a[0], len(frames))]
    u = reference_axis(quat_to_matrix(frame[3:]))
    v = np.array([-u[1], u[0], 0.0])
    xy = frame[:2] + offset_range_m * (a[2] * u[:2] + a[3] * v[:2])
    yaw = float(wrap_half_turn(np.arctan2(u[1], u[0]) + a[1] * np.pi / 2.0 - np.pi / 2.0))
    return Grasp(np.array([xy[0], xy[1], _height_from_unit(float(a[4]))]), yaw, float("nan"))


def object_action_from_grasp(
    grasp: Grasp, frames: np.ndarray, slot: int, offset_range_m: float = OFFSET_RANGE_M
) -> np.ndarray:
    """Inverse of :func:`grasp_from_object_action` for frame ``slot`` (clipped to the box)."""
    frames = np.asarray(frames, dtype=np.float64)
    frame = frames[slot]
    u = reference_axis(quat_to_matrix(frame[3:]))
    v = np.array([-u[1], u[0], 0.0])
    d = np.asarray(grasp.position_m, dtype=np.float64)[:2] - frame[:2]
    rel = float(wrap_half_turn(grasp.yaw_rad - np.arctan2(u[1], u[0]) + np.pi / 2.0))
    a = np.array(
        [
            action_from_mode_slot(slot, len(frames)),
            rel / (np.pi / 2.0),
            float(d @ u[:2]) / offset_range_m,
            float(d @ v[:2]) / offset_range_m,
            _unit_from_height(float(grasp.position_m[2])),
        ]
    )
    return np.clip(a, -1.0, 1.0).astype(np.float32)


def periodic_action_dims(action_frame: str) -> tuple[int, ...]:
    """Indices of the grasp action's entries that wrap: the hand's yaw, a half turn (a
    parallel jaw is the same after it) over the box's width of 2, so ``a`` and ``a +- 2`` give
    the same grasp up to the clip. ``world``: a[2]; ``object``: a[1] (module docstring).

    A demonstrator's yaw near the box's edge flips between about -1 and +1 for grasps a few
    degrees apart; a regression onto it must measure the error around the circle
    (:func:`ambigrasp.policies.train.behaviour_clone`), or it learns their mean, the
    perpendicular grasp.
    """
    validate_choice("action_frame", action_frame, ["world", "object"])
    return (1,) if action_frame == "object" else (2,)


class GraspEnv(PerceivedObjectEnv):
    """One grasp attempt per episode on an object seen through a perception mode.

    Args:
        action_frame: "world" or "object" (see the module docstring).
        max_attempts: grasp attempts per episode (re-perceiving after each miss).
        **kwargs: the kwargs of :class:`~ambigrasp.envs.base.PerceivedObjectEnv` (``object``,
            ``perception``, ``image_size``, ``reward_type``, ...; the reward types are in the
            module docstring; the object is at rest whenever this env perceives, so
            ``support_plane`` always applies).
    """

    offset_range_m: float = OFFSET_RANGE_M
    """Reach of the action's grasp-centre offsets (m)."""

    def __init__(self, *, action_frame: str = "world", max_attempts: int = 1, **kwargs: Any):
        validate_choice("action_frame", action_frame, ["world", "object"])
        if not isinstance(max_attempts, int) or max_attempts < 1:
            raise ValueError(f"max_attempts must be an int >= 1, got {max_attempts!r}")
        super().__init__(**kwargs)
        self.action_frame = action_frame
        self.max_attempts = max_attempts
        self.observation_space = observation_space(self.class_names)
        dim = 5 if action_frame == "object" else 4
        self.action_space = spaces.Box(-1.0, 1.0, (dim,), dtype=np.float32)
        self.periodic_action_dims = periodic_action_dims(action_frame)
        """Action entries that wrap (:func:`periodic_action_dims`)."""
        self._attempt = 0
        self._frame_callback: Callable[[], None] | None = None

    # ------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._attempt = 0
        self._begin_episode(seed, options)
        return self._observation(), self._info()

    def step(self, action: np.ndarray):
        a = self._validated_action(action)
        grasp = self.grasp_from_action(a)
        outcome = self.execute_grasp(grasp)
        self._attempt += 1
        terms = self._reward_terms(outcome)
        reward = float(sum(terms.values()))
        # MuJoCo reset the state after a divergence: end the episode as truncated, not as a
        # task outcome, and keep the (finite) observation of the last perception.
        truncated = bool(outcome.diverged)
        terminated = not truncated and (outcome.success or self._attempt >= self.max_attempts)
        if not terminated and not truncated:
            self._resettle()
            self._perceive()
        info = self._info()
        info.update({f"reward_{k}": v for k, v in terms.items()})
        info.update(outcome.info())
        info.update(
            grasp_position_m=grasp.position_m.copy(),
            grasp_yaw_rad=grasp.yaw_rad,
            attempt=self._attempt,
        )
        return self._observation(), reward, terminated, truncated, info

    # ------------------------------------------------------------ actions
    def grasp_from_action(self, a: np.ndarray) -> Grasp:
        """Map a clipped action in ``action_frame`` to the grasp it commands (module docstring)."""
        if self.action_frame == "object":
            return grasp_from_object_action(a, self.object_frames(), self.offset_range_m)
        return grasp_from_action(a, self.perceived_position(), self.offset_range_m)

    def action_from_grasp(self, grasp: Grasp, slot: int = 0) -> np.ndarray:
        """Inverse of :meth:`grasp_from_action` (clipped to the action box).

        ``slot`` is the trusted frame of the object-frame action (ignored in the world frame).
        """
        if self.action_frame == "object":
            return object_action_from_grasp(grasp, self.object_frames(), slot, self.offset_range_m)
        return action_from_grasp(grasp, self.perceived_position(), self.offset_range_m)

    def object_frames(self) -> np.ndarray:
        """Candidate frames (K, 7) of the object-frame action, as the observation shows them."""
        obs = self._observation()
        return object_frames(obs["modes"], obs["mode_weights"], self.perceived_position())

    def execute_grasp(
        self,
        grasp: Grasp,
        frame_callback: Callable[[], None] | None = None,
        hold_geoms: Collection[int] | None = None,
    ) -> TaskOutcome:
        """Run approach, close, lift and hold with physics; return the task's predicates.

        Success: the object rose >= ``LIFT_SUCCESS_M`` and both pads held it through the
        ``HOLD_S`` hold. ``frame_callback`` (e.g. a video recorder) is called every 0.1 s of
        simulated time. ``hold_geoms`` (e.g. a handle's collision geoms): also report, as
        ``held_on``, whether both pads touched one of them through the whole hold and at its
        end (and the lift succeeded).
        """
        self._frame_callback = frame_callback
        sc = self.scene
        name, start_z, hand_at, yaw, n, grasped = self._approach_and_close(grasp)
        failed = TaskOutcome(
            success=False, lift_height_m=0.0, both_pads_contact=False, diverged=True
        )
        lifted_to = hand_at + np.array([0.0, 0.0, _LIFT_TRAVEL_M])
        self._move(hand_at, lifted_to, yaw, 0.75, n)
        if sc.diverged():
            self._frame_callback = None
            return failed
        held = True
        held_on = hold_geoms is not None
        steps = round(HOLD_S / _CONTROL_DT_S)
        for k in range(steps):
            sc.step(n)
            held &= any(sc.pads_touching(name))
            if hold_geoms is not None:
                held_on &= all(sc.pads_touching_geoms(hold_geoms))
            self._tick(k)
        self._frame_callback = None
        if sc.diverged():
            return dataclasses.replace(failed, held_on=False)
        lift = float(sc.object_pose(name)[0][2] - start_z)
        success = bool(held and all(sc.pads_touching(name)) and lift >= LIFT_SUCCESS_M)
        return TaskOutcome(
            success=success,
            lift_height_m=lift,
            both_pads_contact=bool(grasped),
            diverged=False,
            held_on=bool(held_on and success) if hold_geoms is not None else None,
        )

    def _approach_and_close(self, grasp: Grasp) -> _Closed:
        """The start of every task's act: teleport the open hand above ``grasp``, descend to
        it, close the fingers and hold them closed."""
        sc = self.scene
        name = self._object
        assert name is not None  # grasps are executed in steps, after reset()
        start_z = float(sc.object_pose(name)[0][2])
        tcp = np.asarray(grasp.position_m, dtype=np.float64)
        yaw = float(grasp.yaw_rad)
        hand_at = tcp + np.array([0.0, 0.0, _HAND_ABOVE_TCP_M])
        above = hand_at + np.array([0.0, 0.0, _APPROACH_CLEARANCE_M])
        sc.teleport_gripper(above, yaw, opening_m=0.08)
        n = max(1, round(_CONTROL_DT_S / sc.model.opt.timestep))
        self._move(above, above, yaw, 0.1, n)
        self._move(above, hand_at, yaw, 0.5, n)
        sc.set_finger_target(0.0)
        self._move(hand_at, hand_at, yaw, 0.4, n)
        return _Closed(name, start_z, hand_at, yaw, n, all(sc.pads_touching(name)))

    def _move(
        self, start: np.ndarray, end: np.ndarray, yaw: float, duration_s: float, n: int
    ) -> None:
        steps = max(1, round(duration_s / _CONTROL_DT_S))
        for k in range(1, steps + 1):
            self.scene.set_gripper_target(start + (end - start) * (k / steps), yaw)
            self.scene.step(n)
            self._tick(k)

    def _tick(self, k: int) -> None:
        if self._frame_callback is not None and k % 5 == 0:
            self._frame_callback()

    # ------------------------------------------------------------- reward
    def _reward_terms(self, outcome: TaskOutcome) -> dict[str, float]:
        success = float(outcome.success)
        if self.reward_type == "sparse":
            return {"success": success, "lift": 0.0, "grasp": 0.0}
        lift_frac = float(np.clip(outcome.lift_height_m / LIFT_SUCCESS_M, 0.0, 1.0))
        return {
            "success": success,
            "lift": 0.5 * lift_frac,
            "grasp": 0.25 * float(outcome.both_pads_contact),
        }

    # --------------------------------------------------------- scene setup
    def _resettle(self) -> None:
        """After a miss: open, lift the hand away and let the object come to rest again."""
        sc = self.scene
        sc.set_finger_target(0.08)
        sc.teleport_gripper(sc.home_gripper_pos, 0.0, opening_m=0.08)
        sc.step(round(SETTLE_S / sc.model.opt.timestep))

    # -------------------------------------------------------- observation
    def _observation(self) -> dict[str, np.ndarray]:
        return pose_set_observation(self._pose_set, len(self.class_names))
