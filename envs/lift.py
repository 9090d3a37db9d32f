"""``ambigrasp/Lift-v0``: lift an ambiguous object with low-level end-effector control.

Version history:
    v0: initial release.

Episode: ``reset`` samples the object, its resting pose and the appearance exactly as
``ambigrasp/Grasp-v0`` does (:class:`~ambigrasp.envs.base.PerceivedObjectEnv`), perceives it
with the hand at its home pose, then puts the open hand above the workspace: tool centre point
(TCP) at x, y uniform in +-3 cm, 16 cm above the table, yaw uniform in +-pi/4. Each step
holds one action for 0.04 s of physics (20 substeps of 2 ms, 25 Hz); the registered id stops
after 50 steps (2 s) by *truncation* (Gymnasium's ``TimeLimit``). The env never terminates:
like Gymnasium-Robotics, success is reported, not ended on. Perception runs at reset and, with
``perception_interval`` = k > 0, again after every k-th step (with the hand wherever it is).

Action ``Box(-1, 1, (5,))``, out-of-range values are clipped, NaN/inf raise ``ValueError``.
Targets are set relative to the *measured* hand state (as Gymnasium-Robotics' Fetch does), so
the action alone, not a hidden integrated target, decides where the hand goes:
    a[0:3]: TCP displacement in the world frame, a * 2 cm per step; the target TCP is kept
            within x, y in +-25 cm, z in [1.4 cm, 35 cm] above the table;
    a[3]:   yaw change about world z, a * 0.2 rad per step; the hand yaw stays in
            [-pi/2, pi/2] (a parallel jaw repeats after a half turn; the jaw closes along
            (-sin yaw, cos yaw, 0)). The yaw is needed: the 4 x 6 x 12 cm box only fits the
            8 cm jaw across its 4 or 6 cm side;
    a[4]:   gripper, -1 fully open (8 cm) .. +1 closed: jaw opening target 0.08 * (1 - a) / 2 m
            (position-controlled fingers, squeeze capped at 35 N per finger).

Observation (a flat ``Dict``, the same keys and shapes in every perception mode):
    ``observation`` (72,) float32, the slices of :data:`OBSERVATION_LAYOUT` in order:
        tcp_position_m (3): measured TCP, world frame;
        tcp_velocity_m_s (3): hand linear velocity, world frame;
        finger_opening_m (1), finger_velocity_m_s (1): jaw opening and its rate;
        yaw_sin_cos (2): sin and cos of the measured hand yaw;
        object_rel_tcp_m (3): perceived object position minus TCP;
        pose (7): perceived robust pose (position + w-x-y-z quaternion, upper hemisphere);
        ambiguity (10): as ``Grasp-v0``'s ``ambiguity`` key;
        modes (28): the 4 heaviest mean-shift modes (4 x 7, zero-padded);
        mode_weights (4): their weights;
        object_class (8): one-hot detected class; detection (2): detected flag, score.
      The perceived entries come from the last perception; the true pose enters them only in
      ``oracle`` mode.
    ``object_axes_hand`` (6,), with ``hand_frame_axes=True`` (the default): the perceived robust pose's
      three axes seen from the hand's yaw, each as ``h^2 (cos 2d, sin 2d)``, where ``h`` is the
      length of the axis' horizontal part and ``d`` its yaw minus the hand's. A jaw repeats
      after a half turn, hence the doubled angle; the entries are continuous, the same for q
      and -q, and 0 for a vertical axis (or when nothing was detected). They state, without
      a quaternion to decode, how far the hand must turn to close across each side of the
      object. On by default (``hand_frame_axes=False`` leaves it out): with it SAC + HER
      learned the box's grasp yaw, which the quaternion alone left unlearned (README, *SAC +
      HER on Lift-v0*, for the seeds measured).
    ``achieved_goal`` (3,): the TRUE object position (how the task is scored, in every mode),
      clipped to +-2 m (only an object fallen off the table gets there);
    ``desired_goal`` (3,): the perceived object x, y at reset and z = 0.18 m above the table
      (zeros x, y when nothing was detected). Every object's origin rests at most 6 cm high,
      so reaching the goal within the 2 cm threshold means a lift of >= 10 cm. This is the
      registered task, the one every figure is measured on. For training curricula (as
      Gymnasium-Robotics' Fetch samples goals on the table and in the air, and panda-gym a
      height range), ``goal_height_m=(low, high)`` draws the goal height uniformly per episode
      and ``goal_xy_range_m=r`` offsets the goal's x, y uniformly in +-r from the perceived
      object; with the defaults (0.18, 0) nothing is drawn and episodes are exactly those of
      the registered task.

Start-state curriculum (training only, like the goal kwargs): with ``in_hand_start_prob=p``
an episode starts, with probability p, with the object already held: the open hand descends
onto the top-down grasp that :func:`~ambigrasp.envs.planner.plan_top_down_grasp` plans on the
TRUE pose and closes (0.72 s of physics, before the first observation); with
``pregrasp_start_prob=q``, with probability q, the open hand starts aligned over that grasp, its
TCP 0-5 cm (uniform) above it: a rung between the held start and the hover start, as a reverse
curriculum has; with ``pregrasp_yaw_offset_rad=r`` its yaw is the grasp's plus an offset drawn
uniformly in +-r, so that the rung asks for the turn to the grasp yaw that the hover start
needs (the aligned rung never does, and policies trained with it close at whatever yaw they
start with: README, *Where the grasps fail*). ``info["start"]`` says which start an episode
got ("hover", "pregrasp", "in_hand"). Sparse goal rewards with HER need such starts: from the
hover start, random exploration rarely lifts the object, HER's relabelled goals are then where
the object lay still, and the agent learns to keep away from it.

Success (``info["is_success"]``, :meth:`LiftEnv.evaluate`): ``||achieved_goal - desired_goal||
< 0.02`` m.
Reward (:meth:`LiftEnv.compute_reward`, vectorised over leading batch dims, for HER):
``sparse`` (default) = -1 until success, 0 at success (``info["reward_success"]``);
``dense`` = -distance in metres (``info["reward_distance"]``). Both terms are always in
``info``; the inactive one is 0, and they sum to the reward.

A scripted controller that reads only the observation is a policy:
:func:`ambigrasp.policies.scripted.scripted_lift_action`.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces

from ambigrasp.envs.base import PerceivedObjectEnv
from ambigrasp.envs.objects import OBJECT_NAMES, load_object
from ambigrasp.envs.observation import observation_space, pose_set_observation
from ambigrasp.envs.outcome import TaskOutcome
from ambigrasp.envs.planner import MIN_TCP_HEIGHT_M, plan_top_down_grasp, wrap_half_turn
from ambigrasp.envs.scene import FINGER_MAX_OPENING_M
from ambigrasp.perception.rotations import quat_to_matrix

CONTROL_DT_S = 0.04  # physics time per env step (25 Hz)
EPISODE_STEPS = 50  # the registered time limit (2 s)
MAX_STEP_M = 0.02  # TCP displacement per step at |a| = 1
MAX_YAW_STEP_RAD = 0.2  # yaw change per step at |a| = 1
MAX_OPENING_M = 2 * FINGER_MAX_OPENING_M  # the jaw opens to 8 cm
GOAL_HEIGHT_M = 0.18  # goal height of the object origin above the table
DISTANCE_THRESHOLD_M = 0.02  # success radius around the goal
START_TCP_HEIGHT_M = 0.16  # the open hand starts above the tallest resting object (12 cm)
START_XY_M = 0.03  # start TCP x, y uniform in +-3 cm
START_YAW_RAD = np.pi / 4  # start yaw uniform in +-pi/4
TCP_XY_LIMIT_M = 0.25
TCP_Z_MAX_M = 0.35
MAX_GOAL_XY_RANGE_M = 0.2  # the largest goal x, y offset a curriculum may ask for
_IN_HAND_APPROACH_M = 0.05  # in-hand start: the open hand appears this far above the grasp,
_IN_HAND_DESCENT_STEPS = 8  # descends onto it in this many control steps (0.32 s)
_IN_HAND_CLOSE_STEPS = 10  # and closes for this many (0.4 s)
_PREGRASP_MAX_ABOVE_M = 0.05  # pregrasp start: the open hand's TCP 0-5 cm above the grasp
NUM_OBS_MODES = 4  # mean-shift modes carried in the observation vector
_POS_BOUND_M = 2.0
_VEL_BOUND = 5.0  # m/s, clip of the velocity readouts

# (name, size) of each slice of the ``observation`` vector, in order.
OBSERVATION_LAYOUT: tuple[tuple[str, int], ...] = (
    ("tcp_position_m", 3),
    ("tcp_velocity_m_s", 3),
    ("finger_opening_m", 1),
    ("finger_velocity_m_s", 1),
    ("yaw_sin_cos", 2),
    ("object_rel_tcp_m", 3),
    ("pose", 7),
    ("ambiguity", 10),
    ("modes", 7 * NUM_OBS_MODES),
    ("mode_weights", NUM_OBS_MODES),
    ("object_class", len(OBJECT_NAMES)),
    ("detection", 2),
)
OBSERVATION_DIM = sum(n for _, n in OBSERVATION_LAYOUT)
AXES_KEY = "object_axes_hand"
"""The observation key ``hand_frame_axes=True`` adds."""
_PERCEIVED_KEYS = ("pose", "ambiguity", "modes", "mode_weights", "object_class", "detection")


def split_observation(vector: np.ndarray) -> dict[str, np.ndarray]:
    """Name the slices of an ``observation`` vector (..., 72) per :data:`OBSERVATION_LAYOUT`."""
    v = np.asarray(vector)
    if v.shape[-1] != OBSERVATION_DIM:
        raise ValueError(f"observation must end in {OBSERVATION_DIM} entries, got {v.shape}")
    out, start = {}, 0
    for name, size in OBSERVATION_LAYOUT:
        out[name] = v[..., start : start + size]
        start += size
    return out


def hand_frame_axes_features(axes_xy: np.ndarray, hand_yaw_rad: float) -> np.ndarray:
    """``object_axes_hand`` (6,) float32 from the horizontal parts ``(2, 3)`` of the object's
    axes (rows x, y of its rotation matrix) and the hand's yaw: per axis ``(a^2 - b^2, 2ab)``
    with ``(a, b)`` the axis' horizontal part in the hand's yaw frame, i.e. ``h^2 (cos 2d,
    sin 2d)`` (module docstring)."""
    c, s = np.cos(hand_yaw_rad), np.sin(hand_yaw_rad)
    a = c * axes_xy[0] + s * axes_xy[1]
    b = -s * axes_xy[0] + c * axes_xy[1]
    out = np.stack([a * a - b * b, 2.0 * a * b], axis=1).reshape(6)
    return np.clip(out, -1.0, 1.0).astype(np.float32)


def _vector_bounds(class_names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Low and high bounds of the ``observation`` vector, slice by slice."""
    perceived: dict[str, spaces.Box] = {}
    for key, space in observation_space(class_names).items():
        assert isinstance(space, spaces.Box)  # the perceived observation holds Boxes only
        perceived[key] = space
    p, v = _POS_BOUND_M, _VEL_BOUND
    ranges: dict[str, tuple[Any, Any]] = {
        "tcp_position_m": (-p, p),
        "tcp_velocity_m_s": (-v, v),
        "finger_opening_m": (0.0, MAX_OPENING_M),
        "finger_velocity_m_s": (-v, v),
        "yaw_sin_cos": (-1.0, 1.0),
        "object_rel_tcp_m": (-2 * p, 2 * p),
        "modes": (perceived["modes"].low[:NUM_OBS_MODES], perceived["modes"].high[:NUM_OBS_MODES]),
        "mode_weights": (0.0, 1.0),
    }
    for key in ("pose", "ambiguity", "object_class", "detection"):
        ranges[key] = (perceived[key].low, perceived[key].high)
    low, high = [], []
    for name, size in OBSERVATION_LAYOUT:
        lo, hi = ranges[name]
        low.append(np.broadcast_to(np.ravel(lo), (size,)))
        high.append(np.broadcast_to(np.ravel(hi), (size,)))
    return np.concatenate(low).astype(np.float32), np.concatenate(high).astype(np.float32)


def _goal_height_range(value: Any) -> tuple[float, float]:
    """``goal_height_m`` (a height or a (low, high) pair) as a checked (low, high) pair."""
    pair = (
        (value, value) if isinstance(value, int | float) and not isinstance(value, bool) else value
    )
    try:
        low, high = (float(v) for v in pair)
        ok = all(not isinstance(v, bool) for v in pair)
    except (TypeError, ValueError):
        ok = False
    if not ok or not 0.0 <= low <= high <= TCP_Z_MAX_M:
        raise ValueError(
            f"goal_height_m must be a height or a (low, high) pair with 0 <= low <= high <= "
            f"{TCP_Z_MAX_M} m, got {value!r}"
        )
    return low, high


def goal_distance(achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
    """Euclidean distance (m) over the last axis; broadcasts over leading batch dims."""
    a = np.asarray(achieved_goal, dtype=np.float64)
    d = np.asarray(desired_goal, dtype=np.float64)
    return np.linalg.norm(a - d, axis=-1)


class LiftEnv(PerceivedObjectEnv):
    """Lift the perceived object to a goal 18 cm above the table by end-effector control.

    Args:
        perception_interval: re-perceive after every k-th step (0: at reset only).
        goal_height_m: the goal's height above the table (m), or a ``(low, high)`` range
            drawn uniformly per episode, within [0, 0.35].
        goal_xy_range_m: the goal's x, y offset from the perceived object is drawn uniformly
            in +-this (m), in [0, 0.2]; 0 puts the goal straight above it.
        in_hand_start_prob: probability in [0, 1] that an episode starts with the object held
            (module docstring).
        pregrasp_start_prob: probability that it starts with the open hand over the grasp;
            the two sum to <= 1, and with both 0 nothing is drawn.
        pregrasp_yaw_offset_rad: the pregrasp start's hand yaw is the grasp's plus an offset
            uniform in +-this, in [0, pi/2] (0: aligned, and nothing is drawn).
        hand_frame_axes: add the ``object_axes_hand`` key (module docstring) to the
            observation (default); a policy trained with it needs it wherever it acts, and
            ``False`` gives the observation of the policies trained before it existed.
        **kwargs: the kwargs of :class:`~ambigrasp.envs.base.PerceivedObjectEnv` (``object``,
            ``perception``, ``image_size``, ``reward_type``, ...; the reward types, "sparse"
            -1/0 and "dense" -distance, are in the module docstring). ``support_plane``
            applies to the perception at reset (the object is at rest then); the periodic
            perceptions of ``perception_interval`` keep the network's depth, as the object may
            be in the hand.
    """

    def __init__(
        self,
        *,
        perception_interval: int = 0,
        goal_height_m: float | Sequence[float] = GOAL_HEIGHT_M,
        goal_xy_range_m: float = 0.0,
        in_hand_start_prob: float = 0.0,
        pregrasp_start_prob: float = 0.0,
        pregrasp_yaw_offset_rad: float = 0.0,
        hand_frame_axes: bool = True,
        **kwargs: Any,
    ):
        if not isinstance(hand_frame_axes, bool):
            raise ValueError(f"hand_frame_axes must be True or False, got {hand_frame_axes!r}")
        self._hand_frame_axes = hand_frame_axes
        self._goal_height_range = _goal_height_range(goal_height_m)
        for name, value in (
            ("in_hand_start_prob", in_hand_start_prob),
            ("pregrasp_start_prob", pregrasp_start_prob),
        ):
            if not isinstance(value, int | float) or isinstance(value, bool) or not 0 <= value <= 1:
                raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
        if in_hand_start_prob + pregrasp_start_prob > 1.0:
            raise ValueError(
                f"in_hand_start_prob + pregrasp_start_prob must be <= 1, got "
                f"{in_hand_start_prob!r} + {pregrasp_start_prob!r}"
            )
        self._in_hand_prob = float(in_hand_start_prob)
        self._pregrasp_prob = float(pregrasp_start_prob)
        if (
            not isinstance(pregrasp_yaw_offset_rad, int | float)
            or isinstance(pregrasp_yaw_offset_rad, bool)
            or not 0.0 <= pregrasp_yaw_offset_rad <= np.pi / 2
        ):
            raise ValueError(
                "pregrasp_yaw_offset_rad must be a number in [0, pi/2] rad (a parallel jaw "
                f"repeats after a half turn), got {pregrasp_yaw_offset_rad!r}"
            )
        self._pregrasp_yaw_offset = float(pregrasp_yaw_offset_rad)
        if (
            not isinstance(goal_xy_range_m, int | float)
            or isinstance(goal_xy_range_m, bool)
            or not 0.0 <= goal_xy_range_m <= MAX_GOAL_XY_RANGE_M
        ):
            raise ValueError(
                f"goal_xy_range_m must be a number in [0, {MAX_GOAL_XY_RANGE_M}] m, "
                f"got {goal_xy_range_m!r}"
            )
        self._goal_xy_range = float(goal_xy_range_m)
        if (
            not isinstance(perception_interval, int)
            or isinstance(perception_interval, bool)
            or perception_interval < 0
        ):
            raise ValueError(
                f"perception_interval must be an int >= 0 (0: reset only), "
                f"got {perception_interval!r}"
            )
        super().__init__(**kwargs)
        self.perception_interval = perception_interval
        self.distance_threshold_m = DISTANCE_THRESHOLD_M
        low, high = _vector_bounds(self.class_names)
        goal = spaces.Box(-_POS_BOUND_M, _POS_BOUND_M, (3,), dtype=np.float32)
        obs_spaces: dict[str, spaces.Space] = {
            "observation": spaces.Box(low, high, dtype=np.float32),
            "achieved_goal": goal,
            "desired_goal": goal,
        }
        if hand_frame_axes:
            obs_spaces[AXES_KEY] = spaces.Box(-1.0, 1.0, (6,), dtype=np.float32)
        self.observation_space = spaces.Dict(obs_spaces)
        self.action_space = spaces.Box(-1.0, 1.0, (5,), dtype=np.float32)
        self._obs_low, self._obs_high = low, high
        sc, m = self.scene, self.scene.model
        self._substeps = max(1, round(CONTROL_DT_S / m.opt.timestep))
        # The TCP site sits straight below the hand origin (scene.xml), so for a top-down hand
        # TCP = hand origin + this offset rotated by the hand yaw.
        self._tcp_offset = np.array(m.site_pos[sc.tcp_site_id], dtype=np.float64)
        self._finger_dof_adr = [
            int(m.joint(n).dofadr[0]) for n in ("finger_left_slide", "finger_right_slide")
        ]
        self._hand_quat_adr = sc.hand_qpos_adr + 3
        self._obj_qpos_adr = 0
        self._goal = np.zeros(3, dtype=np.float32)
        self._perceived_vec = np.zeros(OBSERVATION_DIM - 13, dtype=np.float32)
        self._perceived_pos = np.zeros(3)
        self._perceived_axes_xy = np.zeros((2, 3))
        self._perception_info: dict[str, Any] = {}
        self._steps = 0
        self._start = "hover"
        self._tmp3 = np.zeros(3)
        self._contype = m.geom_contype.copy()
        self._conaffinity = m.geom_conaffinity.copy()

    # ------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._steps = 0
        self._begin_episode(seed, options)
        assert self._object is not None  # _begin_episode picked it
        self._obj_qpos_adr = self.scene.handles[self._object].qpos_adr
        self._cache_perception()
        xy = self._perceived_pos[:2] if self._pose_set is not None else np.zeros(2)
        rng = self.np_random
        low, high = self._goal_height_range
        # Draw only what is randomised, so the registered task's episodes stay as they were.
        z = float(rng.uniform(low, high)) if high > low else low
        if self._goal_xy_range > 0.0:
            xy = xy + rng.uniform(-self._goal_xy_range, self._goal_xy_range, size=2)
        self._goal = np.array([xy[0], xy[1], z], dtype=np.float32)
        tcp = np.array([*rng.uniform(-START_XY_M, START_XY_M, size=2), START_TCP_HEIGHT_M])
        yaw = float(rng.uniform(-START_YAW_RAD, START_YAW_RAD))
        self._start = "hover"
        if self._in_hand_prob + self._pregrasp_prob > 0.0:
            u = float(rng.random())
            if u < self._in_hand_prob and self._grasp_object(close=True):
                self._start = "in_hand"
            elif self._in_hand_prob <= u < self._in_hand_prob + self._pregrasp_prob:
                above = float(rng.uniform(0.0, _PREGRASP_MAX_ABOVE_M))
                # Drawn only when asked for, so the aligned rung's episodes stay as they were.
                off = self._pregrasp_yaw_offset
                turn = float(rng.uniform(-off, off)) if off > 0.0 else 0.0
                if self._grasp_object(close=False, above_m=above, yaw_offset_rad=turn):
                    self._start = "pregrasp"
        if self._start == "hover":
            self.scene.teleport_gripper(tcp - self._tcp_offset, yaw, opening_m=MAX_OPENING_M)
        self.scene.forward()
        obs = self._observation()
        info = self._step_info(self.evaluate(obs))
        return obs, info

    def step(self, action: np.ndarray):
        a = self._validated_action(action)
        sc = self.scene
        yaw = self._hand_yaw()
        target_yaw = float(np.clip(yaw + MAX_YAW_STEP_RAD * a[3], -np.pi / 2, np.pi / 2))
        target = self._tcp_position() + MAX_STEP_M * a[:3]
        np.clip(target[:2], -TCP_XY_LIMIT_M, TCP_XY_LIMIT_M, out=target[:2])
        target[2] = min(max(target[2], MIN_TCP_HEIGHT_M), TCP_Z_MAX_M)
        # Top-down hand: the hand origin is straight above the TCP whatever the yaw.
        sc.set_gripper_target(target - self._tcp_offset, target_yaw)
        sc.set_finger_target(MAX_OPENING_M * (1.0 - a[4]) / 2.0)
        sc.step(self._substeps)
        self._steps += 1
        diverged = sc.diverged()
        if self.perception_interval and self._steps % self.perception_interval == 0:
            self._perceive(at_rest=False)
            self._cache_perception()
        obs = self._observation()
        outcome = self.evaluate(obs, diverged)
        info = self._step_info(outcome)
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        if self.reward_type == "sparse":
            info.update(reward_success=reward, reward_distance=0.0)
        else:
            info.update(reward_success=0.0, reward_distance=reward)
        # After a divergence MuJoCo has reset the state (observations stay finite): truncate.
        return obs, reward, False, diverged, info

    def evaluate(
        self, obs: dict[str, np.ndarray] | None = None, diverged: bool | None = None
    ) -> TaskOutcome:
        """The task's predicates in the current state: success is the object's origin within
        ``distance_threshold_m`` of the goal, measured on ``obs`` (default: a fresh
        observation) as the reward is; ``diverged`` is the step's physics flag (None at
        reset)."""
        if obs is None:
            obs = self._observation()
        assert self._object is not None  # observations follow reset(), which picks the object
        dist = float(goal_distance(obs["achieved_goal"], obs["desired_goal"]))
        return TaskOutcome(
            success=dist < self.distance_threshold_m,
            lift_height_m=float(self._object_position()[2] - self._rest_height),
            both_pads_contact=all(self.scene.pads_touching(self._object)),
            diverged=diverged,
            distance_m=dist,
        )

    def compute_reward(
        self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any
    ) -> np.ndarray:
        """Reward of (batches of) goals: shape ``achieved_goal.shape[:-1]``; ``info`` unused.

        ``sparse``: -1 where the distance is >= the 2 cm threshold, else 0; ``dense``: minus
        the distance in metres. HER calls this with (B, 3) arrays and a list of infos.
        """
        d = goal_distance(achieved_goal, desired_goal)
        if self.reward_type == "sparse":
            return -(d >= self.distance_threshold_m).astype(np.float64)
        return -d

    # --------------------------------------------------------- scene setup
    def _grasp_object(self, close: bool, above_m: float = 0.0, yaw_offset_rad: float = 0.0) -> bool:
        """The curriculum starts, on the planned top-down grasp of the object's TRUE pose.

        ``close``: bring the open hand down onto the grasp and close it (the in-hand start);
        whether both pads hold it (the object may have moved a little; the hand is left
        closed either way). Else put the open hand over the grasp, its TCP ``above_m`` above
        it and its yaw turned ``yaw_offset_rad`` off the grasp's (the pregrasp start); False
        only when no grasp fits.
        """
        sc = self.scene
        assert self._object is not None
        pos, quat = sc.object_pose(self._object)
        grasp = plan_top_down_grasp(load_object(self._object), quat_to_matrix(quat), pos)
        if not np.isfinite(grasp.width_m):
            return False
        yaw = float(wrap_half_turn(grasp.yaw_rad))
        tcp = np.asarray(grasp.position_m, dtype=np.float64)
        if not close:
            at = tcp + np.array([0.0, 0.0, above_m])
            # The hand's yaw range is [-pi/2, pi/2]; the jaw is the same a half turn on.
            start_yaw = float(wrap_half_turn(yaw + yaw_offset_rad))
            sc.teleport_gripper(at - self._tcp_offset, start_yaw, opening_m=MAX_OPENING_M)
            return True
        above = tcp + np.array([0.0, 0.0, _IN_HAND_APPROACH_M])
        sc.teleport_gripper(above - self._tcp_offset, yaw, opening_m=MAX_OPENING_M)
        for k in range(1, _IN_HAND_DESCENT_STEPS + 1):
            at = above + (tcp - above) * (k / _IN_HAND_DESCENT_STEPS)
            sc.set_gripper_target(at - self._tcp_offset, yaw)
            sc.step(self._substeps)
        sc.set_finger_target(0.0)
        sc.step(self._substeps * _IN_HAND_CLOSE_STEPS)
        return not sc.diverged() and all(sc.pads_touching(self._object))

    def _place_object(self, name: str, rng: np.random.Generator) -> None:
        """Float the parked objects out of the physics, then place ``name`` as the base does.

        Parked objects resting on the parking platform cost contacts every substep (most of a
        step's time with the whole library loaded); weightless and collision-free they cost
        nothing and cannot touch the active object.
        """
        m = self.scene.model
        for other, h in self.scene.handles.items():
            active = other == name
            ids = list(h.collision_geom_ids)
            m.geom_contype[ids] = self._contype[ids] if active else 0
            m.geom_conaffinity[ids] = self._conaffinity[ids] if active else 0
            m.body_gravcomp[h.body_id] = 0.0 if active else 1.0
        super()._place_object(name, rng)

    # -------------------------------------------------------- readouts
    def _hand_yaw(self) -> float:
        q = self.scene.data.qpos[self._hand_quat_adr : self._hand_quat_adr + 4]
        return float(2.0 * np.arctan2(q[3], q[0]))

    def _tcp_position(self) -> np.ndarray:
        """Measured TCP (3,), world frame, from the hand's current position and orientation."""
        d = self.scene.data
        a = self.scene.hand_qpos_adr
        mujoco.mju_rotVecQuat(self._tmp3, self._tcp_offset, d.qpos[a + 3 : a + 7])
        return d.qpos[a : a + 3] + self._tmp3

    def _object_position(self) -> np.ndarray:
        return self.scene.data.qpos[self._obj_qpos_adr : self._obj_qpos_adr + 3].copy()

    # ------------------------------------------------------ observation
    def _cache_perception(self) -> None:
        """Flatten the fresh pose set into the observation's perceived slices and info."""
        full = pose_set_observation(self._pose_set, len(self.class_names))
        full["modes"] = full["modes"][:NUM_OBS_MODES]
        full["mode_weights"] = full["mode_weights"][:NUM_OBS_MODES]
        self._perceived_vec = np.concatenate([np.ravel(full[k]) for k in _PERCEIVED_KEYS])
        self._perceived_pos = full["pose"][:3].astype(np.float64)
        quat = full["pose"][3:].astype(np.float64)
        # Rows x, y of the rotation matrix: the horizontal parts of the object's three axes.
        self._perceived_axes_xy = (
            quat_to_matrix(quat / np.linalg.norm(quat))[:2]
            if np.linalg.norm(quat) > 1e-6
            else np.zeros((2, 3))
        )
        info = self._info()
        for k in ("object_position_m", "object_quat_wxyz", "is_success"):
            info.pop(k)
        self._perception_info = info

    def _observation(self) -> dict[str, np.ndarray]:
        d = self.scene.data
        tcp = self._tcp_position()
        v = self.scene.hand_qvel_adr
        yaw = self._hand_yaw()
        fl, fr = self._finger_dof_adr
        gripper = np.array(
            [
                *tcp,
                *d.qvel[v : v + 3],
                self.scene.finger_opening(),
                d.qvel[fl] + d.qvel[fr],
                np.sin(yaw),
                np.cos(yaw),
                *(self._perceived_pos - tcp),
            ]
        )
        vec = np.concatenate([gripper.astype(np.float32), self._perceived_vec])
        np.clip(vec, self._obs_low, self._obs_high, out=vec)
        obs = {
            "observation": vec,
            "achieved_goal": np.clip(self._object_position(), -_POS_BOUND_M, _POS_BOUND_M).astype(
                np.float32
            ),
            "desired_goal": self._goal.copy(),
        }
        if self._hand_frame_axes:
            obs[AXES_KEY] = hand_frame_axes_features(self._perceived_axes_xy, yaw)
        return obs

    def _step_info(self, outcome: TaskOutcome) -> dict[str, Any]:
        q = self.scene.data.qpos[self._obj_qpos_adr + 3 : self._obj_qpos_adr + 7]
        info = {
            k: v.copy() if isinstance(v, np.ndarray) else v
            for k, v in self._perception_info.items()
        }
        info.update(
            object_position_m=self._object_position(),
            object_quat_wxyz=q / np.linalg.norm(q),
            step=self._steps,
            start=self._start,
        )
        info.update(outcome.info())
        return info


def __getattr__(name: str) -> Any:
    # scripted_lift_action moved to the policies (deprecated here for one release). envs may
    # not import policies: the old spelling reaches up only when it is read, never at import.
    if name == "scripted_lift_action":
        warnings.warn(
            "ambigrasp.envs.lift.scripted_lift_action is deprecated: the scripted controller is "
            "a policy; use ambigrasp.policies.scripted.scripted_lift_action",
            DeprecationWarning,
            stacklevel=2,
        )
        return importlib.import_module("ambigrasp.policies.scripted").scripted_lift_action
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
