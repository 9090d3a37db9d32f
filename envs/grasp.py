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

Success: the object's origin rose >= 10 cm above its resting height and stayed between both
finger pads through a 1 s hold (``info["is_success"]``).

Reward: ``sparse`` (default) = 1 on success; ``dense`` = 1 on success + 0.5 * lift fraction
(height risen / 10 cm, clipped to [0, 1]) + 0.25 if both pads touch the object after closing.
Each term is reported in ``info`` as ``reward_<name>``; the terms sum to the reward.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, ClassVar, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ambigrasp.envs.ground_truth import ViewGroundTruth, view_ground_truth
from ambigrasp.envs.objects import OBJECT_NAMES, load_object
from ambigrasp.envs.observation import observation_space, pose_set_observation
from ambigrasp.envs.perception_modes import oracle_pose_set, validate_mode
from ambigrasp.envs.planner import Grasp, wrap_half_turn
from ambigrasp.envs.rendering import SceneRenderer
from ambigrasp.envs.scene import AppearanceRandomization, Scene, sample_resting_pose
from ambigrasp.perception.poseset import PoseSet
from ambigrasp.perception.rotations import geodesic_distance, matrix_to_quat, quat_to_matrix

WORKSPACE_HALF_EXTENT_M = 0.06  # objects rest within +-6 cm of the table centre
OFFSET_RANGE_M = 0.03
MIN_TCP_HEIGHT_M = 0.014
MAX_TCP_HEIGHT_M = 0.10
LIFT_SUCCESS_M = 0.10  # the object must rise this far ...
HOLD_S = 1.0  # ... and stay held this long
_LIFT_TRAVEL_M = 0.15
_APPROACH_CLEARANCE_M = 0.15
_HAND_ABOVE_TCP_M = 0.105  # hand frame origin above the tool centre point (scene.xml)
_SETTLE_S = 0.4
_MAX_PLACEMENT_TRIES = 20
_CONTROL_DT_S = 0.02

ActionFrame = Literal["world"]
RewardType = Literal["sparse", "dense"]


def _validate_choice(name: str, value: Any, allowed: Sequence[Any]) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {list(allowed)}, got {value!r}")


def resolve_objects(obj: str | Sequence[str]) -> tuple[str, ...]:
    """Turn the ``object`` kwarg ("random", a name, or a list of names) into names."""
    if isinstance(obj, str):
        names = list(OBJECT_NAMES) if obj in ("random", "all") else [obj]
    else:
        names = list(obj)
    if not names:
        raise ValueError(f"object must name at least one of {list(OBJECT_NAMES)}")
    for n in names:
        if n not in OBJECT_NAMES:
            raise ValueError(f"unknown object {n!r}; allowed: {list(OBJECT_NAMES)} or 'random'")
    return tuple(names)


def grasp_from_action(a: np.ndarray, anchor_m: np.ndarray) -> Grasp:
    """Map a world-frame action in [-1, 1]^4 to a grasp relative to ``anchor_m`` (3,).

    ``anchor_m`` is the perceived object position (``obs["pose"][:3]``).
    """
    a = np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0)
    xy = np.asarray(anchor_m, dtype=np.float64)[:2] + OFFSET_RANGE_M * a[:2]
    yaw = float(a[2]) * np.pi / 2.0
    h = MIN_TCP_HEIGHT_M + (float(a[3]) + 1.0) / 2.0 * (MAX_TCP_HEIGHT_M - MIN_TCP_HEIGHT_M)
    return Grasp(np.array([xy[0], xy[1], h]), yaw, float("nan"))


def action_from_grasp(grasp: Grasp, anchor_m: np.ndarray) -> np.ndarray:
    """Inverse of :func:`grasp_from_action`, clipped to the action box."""
    off = (np.asarray(grasp.position_m[:2]) - np.asarray(anchor_m)[:2]) / OFFSET_RANGE_M
    yaw = float(wrap_half_turn(grasp.yaw_rad)) / (np.pi / 2.0)
    h = (float(grasp.position_m[2]) - MIN_TCP_HEIGHT_M) / (MAX_TCP_HEIGHT_M - MIN_TCP_HEIGHT_M)
    return np.clip(np.array([off[0], off[1], yaw, 2.0 * h - 1.0]), -1.0, 1.0).astype(np.float32)


class GraspEnv(gym.Env):
    """One grasp attempt per episode on an object seen through a perception mode.

    Args:
        object: object name, list of names, or "random" (every object in the library).
        perception: "oracle" (true pose), "single" (M = 1 estimator) or "multi" (M = 30).
        checkpoint: estimator checkpoint path for single/multi (default: the shipped one).
        image_size: side of the square perception image in pixels (64..256).
        action_frame: "world" (see the module docstring).
        max_attempts: grasp attempts per episode (re-perceiving after each miss).
        reward_type: "sparse" or "dense".
        randomize: domain randomisation of lights, table, camera pose and colours.
        ground_truth: compute the per-view ambiguity ground truth for ``info`` (costs a few
            segmentation renders for the cup and marked cylinder).
        render_mode: None or "rgb_array" (a 256 px view from the overview camera).
        render_overlay: draw the perceived hypotheses (thin axes), the robust pose (thick) and
            the true pose (white) on the rendered frames.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        object: str | Sequence[str] = "random",
        perception: str = "oracle",
        checkpoint: str | None = None,
        image_size: int = 128,
        action_frame: str = "world",
        max_attempts: int = 1,
        reward_type: str = "sparse",
        randomize: bool = True,
        ground_truth: bool = True,
        render_mode: str | None = None,
        render_overlay: bool = False,
    ):
        self._init_kwargs = dict(
            render_overlay=render_overlay,
            object=object,
            perception=perception,
            checkpoint=checkpoint,
            image_size=image_size,
            action_frame=action_frame,
            max_attempts=max_attempts,
            reward_type=reward_type,
            randomize=randomize,
            ground_truth=ground_truth,
            render_mode=render_mode,
        )
        self.object_names = resolve_objects(object)
        self.perception = validate_mode(perception)
        _validate_choice("action_frame", action_frame, ["world"])
        _validate_choice("reward_type", reward_type, ["sparse", "dense"])
        _validate_choice("render_mode", render_mode, [None, *self.metadata["render_modes"]])
        if not isinstance(image_size, int) or not 64 <= image_size <= 256:
            raise ValueError(f"image_size must be an int in [64, 256] px, got {image_size!r}")
        if not isinstance(max_attempts, int) or max_attempts < 1:
            raise ValueError(f"max_attempts must be an int >= 1, got {max_attempts!r}")
        self.image_size = image_size
        self.action_frame = action_frame
        self.max_attempts = max_attempts
        self.reward_type = reward_type
        self.randomization = (
            AppearanceRandomization() if randomize else AppearanceRandomization.none()
        )
        self.compute_ground_truth = ground_truth
        self.render_mode = render_mode
        # The detector's classes are the whole library, whichever objects this env samples,
        # so one policy can serve envs with different object sets.
        self.class_names = OBJECT_NAMES
        self.scene = Scene([load_object(n) for n in self.object_names])
        self.renderer = SceneRenderer(self.scene.model, "perception", image_size, image_size)
        self._viewer: SceneRenderer | None = None
        self._perceiver = None
        if self.perception != "oracle":
            from ambigrasp.envs.estimator_perception import EstimatorPerceiver

            self._perceiver = EstimatorPerceiver.from_mode(self.perception, checkpoint, self)
        self.observation_space = observation_space(self.class_names)
        self.action_space = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        self._object: str | None = None
        self._rest_height = 0.0
        self._attempt = 0
        self._pose_set: PoseSet | None = None
        self._truth: ViewGroundTruth | None = None
        self._last_image: np.ndarray | None = None
        self._frame_callback: Callable[[], None] | None = None
        self.render_overlay = bool(render_overlay)

    # ------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        rng = self.np_random
        name = options.get("object")
        if name is None:
            name = self.object_names[int(rng.integers(len(self.object_names)))]
        elif name not in self.object_names:
            raise ValueError(
                f"options['object'] must be one of {list(self.object_names)}, got {name!r}"
            )
        self._object = name
        self.scene.reset()
        self.scene.randomize_appearance(rng, self.randomization)
        self._place_object(name, rng)
        self._attempt = 0
        self._perceive()
        return self._observation(), self._info()

    def step(self, action: np.ndarray):
        if self._object is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        a = np.clip(a, -1.0, 1.0)
        grasp = self.grasp_from_action(a)
        outcome = self.execute_grasp(grasp)
        self._attempt += 1
        success = outcome["success"]
        terms = self._reward_terms(outcome)
        reward = float(sum(terms.values()))
        terminated = success or self._attempt >= self.max_attempts
        if not terminated:
            self._resettle()
            self._perceive()
        info = self._info()
        info.update({f"reward_{k}": v for k, v in terms.items()})
        info.update(
            is_success=success,
            lift_height_m=outcome["lift_m"],
            both_pads_contact=outcome["grasped"],
            grasp_position_m=grasp.position_m.copy(),
            grasp_yaw_rad=grasp.yaw_rad,
            attempt=self._attempt,
        )
        return self._observation(), reward, terminated, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        if self._viewer is None:
            self._viewer = SceneRenderer(self.scene.model, "overview", 256, 256)
        frame = self._viewer.rgb(self.scene.data)
        if not self.render_overlay:
            return frame
        from ambigrasp.envs.overlay import draw_pose_set

        truth = self.scene.object_pose(self._object) if self._object is not None else None
        cam = self._viewer.camera_pose(self.scene.data)
        return draw_pose_set(frame, self._pose_set, self._viewer.K, cam, scale=1, truth=truth)

    def close(self) -> None:
        for r in (self.renderer, self._viewer):
            if r is not None:
                r.close()
        self._viewer = None
        if self._perceiver is not None:
            self._perceiver.close()

    # ----------------------------------------------------------- pickling
    def __getstate__(self) -> dict[str, Any]:
        return {"kwargs": self._init_kwargs, "rng_state": self.np_random.bit_generator.state}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(**state["kwargs"])
        self.np_random.bit_generator.state = state["rng_state"]

    # ------------------------------------------------------------ actions
    def grasp_from_action(self, a: np.ndarray) -> Grasp:
        """Map a clipped world-frame action to the grasp it commands (module docstring)."""
        return grasp_from_action(a, self.perceived_position())

    def action_from_grasp(self, grasp: Grasp) -> np.ndarray:
        """Inverse of :meth:`grasp_from_action` (clipped to the action box)."""
        return action_from_grasp(grasp, self.perceived_position())

    def perceived_position(self) -> np.ndarray:
        """World position of the perceived object (the true one if nothing was detected)."""
        if self._pose_set is not None:
            return np.asarray(self._pose_set.translation_m, dtype=np.float64)
        return self.scene.object_pose(self._object)[0]

    def execute_grasp(
        self, grasp: Grasp, frame_callback: Callable[[], None] | None = None
    ) -> dict[str, Any]:
        """Run approach, close, lift and hold with physics; report what happened.

        ``frame_callback`` (e.g. a video recorder) is called every 0.1 s of simulated time.
        """
        self._frame_callback = frame_callback
        sc = self.scene
        name = self._object
        start_z = sc.object_pose(name)[0][2]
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
        grasped = all(sc.pads_touching(name))
        lifted_to = hand_at + np.array([0.0, 0.0, _LIFT_TRAVEL_M])
        self._move(hand_at, lifted_to, yaw, 0.75, n)
        held = True
        steps = round(HOLD_S / _CONTROL_DT_S)
        for k in range(steps):
            sc.step(n)
            held &= any(sc.pads_touching(name))
            self._tick(k)
        self._frame_callback = None
        lift = float(sc.object_pose(name)[0][2] - start_z)
        success = bool(held and all(sc.pads_touching(name)) and lift >= LIFT_SUCCESS_M)
        return {"success": success, "lift_m": lift, "grasped": bool(grasped)}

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
    def _reward_terms(self, outcome: dict[str, Any]) -> dict[str, float]:
        success = float(outcome["success"])
        if self.reward_type == "sparse":
            return {"success": success, "lift": 0.0, "grasp": 0.0}
        lift_frac = float(np.clip(outcome["lift_m"] / LIFT_SUCCESS_M, 0.0, 1.0))
        return {
            "success": success,
            "lift": 0.5 * lift_frac,
            "grasp": 0.25 * float(outcome["grasped"]),
        }

    # --------------------------------------------------------- scene setup
    def _place_object(self, name: str, rng: np.random.Generator) -> None:
        """Rejection-sample a resting pose until the object settles without interpenetration."""
        obj = self.scene.objects[name]
        sc = self.scene
        for _ in range(_MAX_PLACEMENT_TRIES):
            pos, R = sample_resting_pose(obj, rng, WORKSPACE_HALF_EXTENT_M)
            pos = pos + np.array([0.0, 0.0, 0.002])  # drop from 2 mm: no initial contact
            sc.park_object(name)
            sc.set_object_pose(name, pos, matrix_to_quat(R))
            sc.forward()
            if sc.max_penetration([name]) > 0.003:
                continue
            sc.step(round(_SETTLE_S / sc.model.opt.timestep))
            p, q = sc.object_pose(name)
            moved = np.linalg.norm(p[:2] - pos[:2])
            turned = float(geodesic_distance(q, matrix_to_quat(R)))
            if (
                moved < 0.02
                and turned < np.deg2rad(10)
                and np.linalg.norm(sc.object_velocity(name)) < 0.05
            ):
                self._rest_height = float(p[2])
                return
        raise RuntimeError(f"could not place {name!r} at rest after {_MAX_PLACEMENT_TRIES} tries")

    def _resettle(self) -> None:
        """After a miss: open, lift the hand away and let the object come to rest again."""
        sc = self.scene
        sc.set_finger_target(0.08)
        sc.teleport_gripper(sc.home_gripper_pos, 0.0, opening_m=0.08)
        sc.step(round(_SETTLE_S / sc.model.opt.timestep))

    # ---------------------------------------------------------- perception
    def _perceive(self) -> None:
        sc = self.scene
        sc.forward()
        image = self.renderer.rgb(sc.data)
        self._last_image = image
        cam = self.renderer.camera_pose(sc.data)
        K = self.renderer.K
        self._truth = (
            view_ground_truth(sc, self.renderer, self._object)
            if self.compute_ground_truth
            else None
        )
        if self._perceiver is None:
            t, q = sc.object_pose(self._object)
            cls = self.class_names.index(self._object)
            self._pose_set = oracle_pose_set(cls, t, q, cam, K, self._truth)
        else:
            self._pose_set = self._perceiver.perceive(image, K, cam, self._object)

    def _observation(self) -> dict[str, np.ndarray]:
        return pose_set_observation(self._pose_set, len(self.class_names))

    def _info(self) -> dict[str, Any]:
        t, q = self.scene.object_pose(self._object)
        info: dict[str, Any] = {
            "object": self._object,
            "object_position_m": t,
            "object_quat_wxyz": q,
            "perception": self.perception,
            "is_success": False,
        }
        if self._truth is not None:
            info.update(
                gt_ambiguous=self._truth.ambiguous,
                gt_equivalent_quats=self._truth.equivalent_quats,
                # NaN would break equality checks of infos: undefined axes are zeros + a flag.
                gt_axis=np.nan_to_num(self._truth.axis),
                gt_axis_defined=bool(np.all(np.isfinite(self._truth.axis))),
            )
        ps = self._pose_set
        if ps is not None:
            info["pred_ambiguous"] = bool(ps.ambiguous)
            info.update(self._pose_errors(ps, t, q))
        # Users keep what we return: never hand out an array that a later call also returns.
        return {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in info.items()}

    def _pose_errors(self, ps: PoseSet, t: np.ndarray, q: np.ndarray) -> dict[str, float]:
        """Errors of the robust pose and of the best hypothesis, modulo the visual symmetries."""
        eq = self._truth.equivalent_quats if self._truth is not None else q[None]
        rot_err = float(np.min(geodesic_distance(np.asarray(ps.rotation)[None], eq)))
        hyp = np.asarray(ps.hypotheses)
        best_hyp = float(np.min(geodesic_distance(hyp[:, None, :], eq[None, :, :])))
        return {
            "rot_err_deg": float(np.degrees(rot_err)),
            "best_hypothesis_rot_err_deg": float(np.degrees(best_hyp)),
            "trans_err_m": float(np.linalg.norm(np.asarray(ps.translation_m) - t)),
        }

    # --------------------------------------------------------------- misc
    @property
    def last_image(self) -> np.ndarray | None:
        """The most recent perception-camera image, uint8 (H, W, 3)."""
        return self._last_image

    @property
    def pose_set(self) -> PoseSet | None:
        return self._pose_set

    @property
    def object_name(self) -> str | None:
        return self._object

    def true_rotation(self) -> np.ndarray:
        return quat_to_matrix(self.scene.object_pose(self._object)[1])
