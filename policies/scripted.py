"""Non-learned policies: the scripted grasp planner fed by a perception mode, and the scripted
closed-loop controller of ``ambigrasp/Lift-v0`` (:func:`scripted_lift_action`).

``ScriptedGraspPolicy`` reads the observation only (never the simulator), so fed oracle
perception it proves the objects, gripper and physics are graspable, and fed estimated
perception it is the naive pipeline that trusts the single robust pose.

``AmbiguityAwareGraspPolicy`` plans one grasp per perceived mode and executes the grasp that
would hold the object under the largest (weighted) share of the modes or hypotheses, the use of
a multi-hypothesis pose distribution that Manhardt et al. (ICCV 2019, Sec. 1 and 5) argue for:
an ambiguous estimate is still enough for an action that is right under every explanation.

Both policies speak either action frame of ``ambigrasp/Grasp-v0`` (``action_frame``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, cast, get_args

import numpy as np

from ambigrasp.envs.grasp import (
    ActionFrame,
    action_from_grasp,
    object_action_from_grasp,
    object_frames,
)
from ambigrasp.envs.lift import MAX_OPENING_M, MAX_STEP_M, MAX_YAW_STEP_RAD, split_observation
from ambigrasp.envs.objects import OBJECT_NAMES, ObjectModel, load_object
from ambigrasp.envs.planner import (
    REST_TILT_TOLERANCE_RAD,
    Grasp,
    grasp_validity_over_yaws,
    plan_top_down_grasp,
    rest_tilt_rad,
    wrap_half_turn,
)
from ambigrasp.perception.rotations import geodesic_distance, quat_to_matrix

SupportSet = Literal["modes", "hypotheses"]
ACTION_FRAMES: tuple[str, ...] = get_args(ActionFrame)
_SWEEP_STEP_RAD = np.deg2rad(5.0)


def _check_frame(action_frame: str) -> None:
    if action_frame not in ACTION_FRAMES:
        raise ValueError(f"action_frame must be one of {list(ACTION_FRAMES)}, got {action_frame!r}")


def _null_action(action_frame: str) -> np.ndarray:
    # Nothing detected: a vertical grasp at the anchor is the least harmful guess.
    return np.zeros(5 if action_frame == "object" else 4, dtype=np.float32)


def robust_slot(obs: dict[str, np.ndarray], frames: np.ndarray) -> int:
    """Index of the frame (a mode slot) that holds the observation's robust pose."""
    pose = np.asarray(obs["pose"], dtype=np.float64)
    rot = geodesic_distance(frames[:, 3:], pose[3:][None])
    dist = np.linalg.norm(frames[:, :3] - pose[:3], axis=1)
    return int(np.argmin(rot + 10.0 * dist))


def _object_of(obs: dict[str, np.ndarray], class_names: tuple[str, ...]) -> ObjectModel:
    return load_object(class_names[int(np.argmax(obs["object_class"]))])


def _to_action(
    grasp: Grasp, slot: int, frames: np.ndarray, obs: dict[str, np.ndarray], action_frame: str
) -> np.ndarray:
    if action_frame == "object":
        return object_action_from_grasp(grasp, frames, slot)
    return action_from_grasp(grasp, np.asarray(obs["pose"], dtype=np.float64)[:3])


class ScriptedGraspPolicy:
    """Plan a centred top-down grasp across the narrow side of the observed robust pose.

    Args:
        class_names: the env's detector classes (``env.unwrapped.class_names``).
        action_frame: the env's ``action_frame``; in ``"object"`` it trusts the mode slot
            holding the robust pose and expresses the planned grasp in that mode's frame.
    """

    def __init__(self, class_names: tuple[str, ...] = OBJECT_NAMES, action_frame: str = "world"):
        _check_frame(action_frame)
        self.class_names = tuple(class_names)
        self.action_frame = action_frame

    def predict(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Return the action for one (unbatched) observation."""
        if obs["detection"][0] < 0.5:
            return _null_action(self.action_frame)
        obj = _object_of(obs, self.class_names)
        pose = np.asarray(obs["pose"], dtype=np.float64)
        frames = object_frames(obs["modes"], obs["mode_weights"], pose[:3])
        slot = robust_slot(obs, frames)
        if self.action_frame == "object":
            pose = frames[slot]
        grasp = plan_top_down_grasp(obj, quat_to_matrix(pose[3:]), pose[:3])
        return _to_action(grasp, slot, frames, obs, self.action_frame)


@dataclass(frozen=True)
class GraspChoice:
    """What :class:`AmbiguityAwareGraspPolicy` decided for one observation.

    Attributes:
        grasp: the chosen world-frame grasp.
        slot: the mode slot whose frame expresses it (the mode it was planned under).
        support: weighted share (0..1) of the support poses under which it is valid.
        candidate_support: (C,) the share of every candidate; the first K are the per-mode
            plans in slot order, the rest the yaw sweeps of the plans that compete (all, or
            with the rest prior the resting modes' and the robust one).
    """

    grasp: Grasp
    slot: int
    support: float
    candidate_support: np.ndarray


class AmbiguityAwareGraspPolicy:
    """Execute the grasp that is valid under the most perceived modes or hypotheses.

    A grasp is planned under every mode (the scripted planner); if none of them is valid under
    every support pose, grasps at each plan's centre and height with the yaw swept in 5 deg
    steps join the candidates. Each candidate is scored by the weighted share of support poses
    under which it would hold (:func:`ambigrasp.envs.planner.grasp_is_valid`); ties go to the
    robust pose's plan, then to heavier modes, then to the sweep.

    Args:
        class_names: the env's detector classes (``env.unwrapped.class_names``).
        action_frame: the env's ``action_frame``.
        support: ``"modes"`` (weighted by ``mode_weights``) or ``"hypotheses"`` (every filled
            hypothesis slot, equally weighted).
        rest_prior: count only the support poses in which the object could lie on the table
            (within 15 deg of tilt of one of its stable poses, :func:`~ambigrasp.envs.planner.
            rest_tilt_rad`), whenever at least one does. Hypotheses that do not collapse on
            unambiguous views leave physically impossible modes (a bracket balanced on an
            edge) whose plans would otherwise pull the grasp; the symmetric modes of an
            ambiguous object all rest alike and all stay.
    """

    def __init__(
        self,
        class_names: tuple[str, ...] = OBJECT_NAMES,
        action_frame: str = "world",
        support: str = "modes",
        rest_prior: bool = True,
    ):
        _check_frame(action_frame)
        if not isinstance(rest_prior, bool):
            raise ValueError(f"rest_prior must be True or False, got {rest_prior!r}")
        self.rest_prior = rest_prior
        if support not in ("modes", "hypotheses"):
            raise ValueError(f"support must be one of ['modes', 'hypotheses'], got {support!r}")
        self.class_names = tuple(class_names)
        self.action_frame = action_frame
        self.support = cast(SupportSet, support)

    def _support_poses(
        self,
        obs: dict[str, np.ndarray],
        frames: np.ndarray,
        obj: ObjectModel,
        frames_resting: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        poses, w = frames, None
        if self.support == "hypotheses":
            mask = np.asarray(obs["hypothesis_mask"]) > 0.5
            if mask.any():
                poses = np.asarray(obs["pose_hypotheses"], dtype=np.float64)[mask]
                w = np.ones(len(poses))
        if w is None:
            w = np.asarray(obs["mode_weights"], dtype=np.float64)
            w = w[w > 0] if (w > 0).any() else np.ones(len(frames))
        if self.rest_prior:
            if poses is frames and frames_resting is not None:
                resting = frames_resting  # already computed by the caller
            else:
                resting = (
                    rest_tilt_rad(obj, quat_to_matrix(poses[:, 3:])) <= REST_TILT_TOLERANCE_RAD
                )
            if resting.any():
                w = np.where(resting, w, 0.0)
        return poses, w / w.sum()

    def choose(self, obs: dict[str, np.ndarray]) -> GraspChoice:
        """Plan, score and pick the grasp for one detected (unbatched) observation."""
        obj = _object_of(obs, self.class_names)
        pose = np.asarray(obs["pose"], dtype=np.float64)
        frames = object_frames(obs["modes"], obs["mode_weights"], pose[:3])
        robust = robust_slot(obs, frames)
        resting = (
            rest_tilt_rad(obj, quat_to_matrix(frames[:, 3:])) <= REST_TILT_TOLERANCE_RAD
            if self.rest_prior
            else None
        )
        support, weights = self._support_poses(obs, frames, obj, resting)
        rotations = quat_to_matrix(support[:, 3:])

        def score(position_m: np.ndarray, yaws: np.ndarray) -> np.ndarray:
            valid = np.stack(
                [
                    grasp_validity_over_yaws(obj, R, t, position_m, yaws)
                    for R, t in zip(rotations, support[:, :3], strict=True)
                ]
            )  # (S, Y)
            return weights @ valid

        plans = [plan_top_down_grasp(obj, quat_to_matrix(f[3:]), f[:3]) for f in frames]
        # With the rest prior, only the plans of resting modes (and the robust one) compete.
        planned = np.ones(len(frames), dtype=bool)
        if resting is not None and resting.any():
            planned = resting.copy()
        planned[robust] = True
        grasps: list[Grasp] = list(plans)
        slots = list(range(len(frames)))
        scores = [float(score(g.position_m, np.array([g.yaw_rad]))[0]) for g in plans]
        allowed = list(planned)
        if max(s for s, ok in zip(scores, allowed, strict=True) if ok) < 1.0 - 1e-9:
            sweep = np.arange(-np.pi / 2, np.pi / 2, _SWEEP_STEP_RAD)
            for slot, g in enumerate(plans):
                if not planned[slot]:
                    continue
                s = score(g.position_m, sweep)
                grasps += [Grasp(g.position_m.copy(), float(y), float("nan")) for y in sweep]
                slots += [slot] * len(sweep)
                scores += [float(v) for v in s]
                allowed += [True] * len(sweep)
        scores_arr = np.asarray(scores)
        # Preference order among equal scores: the robust plan, heavier modes' plans, the sweep.
        order = [robust, *[i for i in range(len(scores_arr)) if i != robust and allowed[i]]]
        top = float(scores_arr[order].max())
        best = next(i for i in order if scores_arr[i] >= top - 1e-9)
        g = grasps[best]
        chosen = Grasp(g.position_m, float(wrap_half_turn(g.yaw_rad)), g.width_m)
        return GraspChoice(chosen, slots[best], float(scores_arr[best]), scores_arr)

    def predict(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Return the action for one (unbatched) observation."""
        if obs["detection"][0] < 0.5:
            return _null_action(self.action_frame)
        choice = self.choose(obs)
        pose = np.asarray(obs["pose"], dtype=np.float64)
        frames = object_frames(obs["modes"], obs["mode_weights"], pose[:3])
        return _to_action(choice.grasp, choice.slot, frames, obs, self.action_frame)


def scripted_lift_action(
    obs: dict[str, np.ndarray], class_names: Sequence[str] = OBJECT_NAMES
) -> np.ndarray:
    """A closed-loop scripted controller for one (unbatched) Lift-v0 observation.

    Reads only the observation: plans a top-down grasp (:func:`plan_top_down_grasp`) from the
    perceived robust pose, funnels the open hand down onto it while turning to the grasp yaw,
    closes, and once the jaw has stopped on the object carries it to ``desired_goal``.
    Stateless, so it can be called from any step of an episode.
    """
    o = split_observation(obs["observation"])
    tcp = np.asarray(o["tcp_position_m"], dtype=np.float64)
    opening = float(o["finger_opening_m"][0])
    yaw = float(np.arctan2(o["yaw_sin_cos"][0], o["yaw_sin_cos"][1]))
    act = np.zeros(5, dtype=np.float32)
    if o["detection"][0] < 0.5:
        act[4] = -1.0
        return act
    pose = np.asarray(o["pose"], dtype=np.float64)
    name = class_names[int(np.argmax(o["object_class"]))]
    grasp = plan_top_down_grasp(load_object(name), quat_to_matrix(pose[3:]), pose[:3])
    width = grasp.width_m if np.isfinite(grasp.width_m) else MAX_OPENING_M - 0.005
    g = np.asarray(grasp.position_m, dtype=np.float64)
    yaw_err = float(wrap_half_turn(grasp.yaw_rad - yaw))
    if abs(yaw + yaw_err) > np.pi / 2:  # the hand yaw is limited to [-pi/2, pi/2]
        yaw_err = grasp.yaw_rad - yaw
    xy_err = float(np.linalg.norm(g[:2] - tcp[:2]))
    dz = float(tcp[2] - g[2])
    if opening < width + 0.005:
        # The jaw stopped on the object: carry it, keeping the grasp offset, at <= 1 cm/step.
        target = np.asarray(obs["desired_goal"], dtype=np.float64) + (g - pose[:3])
        act[:3] = np.clip((target - tcp) / MAX_STEP_M, -0.5, 0.5)
        act[4] = 1.0
        return act
    near = xy_err < 0.01 and abs(yaw_err) < 0.1 and dz < 0.01
    aligned = xy_err < 0.005 and abs(yaw_err) < 0.05 and dz < 0.006
    if aligned or (near and opening < MAX_OPENING_M - 0.005):
        act[:3] = np.clip((g - tcp) / MAX_STEP_M, -1.0, 1.0)
        act[4] = 1.0
        return act
    # Funnel: the further from the grasp in x, y and yaw, the higher the hand hovers.
    hover = g + np.array([0.0, 0.0, min(3.0 * xy_err + 0.3 * abs(yaw_err), 0.12)])
    act[:3] = np.clip((hover - tcp) / MAX_STEP_M, -1.0, 1.0)
    act[3] = float(np.clip(yaw_err / MAX_YAW_STEP_RAD, -1.0, 1.0))
    act[4] = -1.0
    return act
