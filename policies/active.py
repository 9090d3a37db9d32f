"""Scripted policies of ``ambigrasp/ActiveGrasp-v0``: when to look, where, and how to act.

* ``commit``: acts on the first view.
* ``random-look``: looks ``looks`` times (default 1) at viewpoints not yet taken, drawn from
  its own seeded generator, then acts.
* ``nbv`` (next best view): looks only while the perceived hypotheses disagree on what the
  task needs, and then where their renders would differ most:

  - *what the task needs*: ``handle`` and ``orient``, the feature's azimuth (where the handle
    or the mark faces): it looks while more than 20% of the hypotheses put the feature farther
    than the task's tolerance from where the robust pose puts it (the hypotheses, not only the
    mean-shift modes: a cup whose handle hides behind its body spreads them along an arc of
    ~60-90 deg that mean shift may keep as one mode); ``lift``, the grasp: it looks while the
    set has several mean-shift modes and the grasp
    :class:`~ambigrasp.policies.scripted.AmbiguityAwareGraspPolicy` picks is valid under less
    than 80% of them (weighted), as on ``Grasp-v0``;
  - *where*: the candidate poses are up to four hypotheses spread over the disagreement (the
    robust pose and those farthest from it); for every viewpoint not yet taken, the env renders
    them (:meth:`~ambigrasp.envs.active.ActiveGraspEnv.predicted_view`: what a robot's own
    model of the object predicts, never the true state), and the viewpoint whose renders differ
    most (mean pairwise share of the object's pixels that differ between two candidates'
    feature masks, or whole silhouettes when the object has no feature part) is taken.

All three act alike: ``handle`` pinches the handle of the robust pose
(:func:`~ambigrasp.envs.features.plan_handle_grasp`); ``orient`` picks face to face
(:func:`~ambigrasp.envs.features.plan_pick_grasp`) and turns the hand by the target azimuth
minus the robust pose's feature azimuth; ``lift`` takes the ambiguity-aware grasp. The
policies read the observation and, for ``nbv``'s renders, the env's scene model; never the
simulator's true pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol, get_args

import numpy as np

from ambigrasp.envs.active import ActiveGraspEnv
from ambigrasp.envs.features import (
    FEATURE_DIRECTIONS_OBJ,
    angle_difference,
    feature_azimuth,
    plan_handle_grasp,
    plan_pick_grasp,
)
from ambigrasp.envs.objects import load_object
from ambigrasp.perception.rotations import geodesic_distance, quat_to_matrix
from ambigrasp.policies.scripted import AmbiguityAwareGraspPolicy, robust_slot

ActivePolicyName = Literal["commit", "random-look", "nbv"]
ACTIVE_POLICIES: tuple[str, ...] = get_args(ActivePolicyName)

FEATURE_TOLERANCE_DEG = {"handle": 12.0, "orient": 15.0}
"""nbv: a hypothesis disagrees when its feature azimuth is this far from the robust pose's."""
DISAGREEING_SHARE = 0.2
"""nbv looks while more than this share of the hypotheses disagree (feature tasks)."""
MIN_GRASP_SUPPORT = 0.8
"""nbv looks on ``lift`` while the chosen grasp holds under less than this share."""
MAX_CANDIDATES = 4


def _observed_hypotheses(obs: dict[str, np.ndarray]) -> np.ndarray:
    """The filled hypothesis slots (H, 7) of an observation; the robust pose if none."""
    mask = np.asarray(obs["hypothesis_mask"]) > 0.5
    if not mask.any():
        return np.asarray(obs["pose"], dtype=np.float64)[None]
    return np.asarray(obs["pose_hypotheses"], dtype=np.float64)[mask]


def _detected_name(env: ActiveGraspEnv, obs: dict[str, np.ndarray]) -> str | None:
    if obs["detection"][0] < 0.5:
        return None
    return env.class_names[int(np.argmax(obs["object_class"]))]


def feature_disagreement(name: str, obs: dict[str, np.ndarray]) -> np.ndarray:
    """Per hypothesis, the angle (deg) between its feature azimuth and the robust pose's
    (180 where a hypothesis puts the feature vertical: it disagrees on where it faces)."""
    hyp = _observed_hypotheses(obs)
    if name not in FEATURE_DIRECTIONS_OBJ:  # a detection of a class without the feature
        return np.full(len(hyp), 180.0)
    robust = float(feature_azimuth(name, quat_to_matrix(np.asarray(obs["pose"][3:], np.float64))))
    az = feature_azimuth(name, quat_to_matrix(hyp[:, 3:]))
    if not np.isfinite(robust):
        return np.full(len(hyp), 180.0)
    dev = np.degrees(np.abs(angle_difference(az, robust)))
    return np.where(np.isfinite(dev), dev, 180.0)


@dataclass
class ActivePolicy:
    """A scripted ``ActiveGrasp-v0`` policy (module docstring).

    Args:
        name: ``"commit"``, ``"random-look"`` or ``"nbv"``.
        looks: ``random-look``: how many looks before acting.
        seed: ``random-look``: seed of its viewpoint draws (re-seeded by :meth:`reset`).
    """

    name: str = "nbv"
    looks: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.name not in ACTIVE_POLICIES:
            raise ValueError(f"policy must be one of {list(ACTIVE_POLICIES)}, got {self.name!r}")
        if not isinstance(self.looks, int) or self.looks < 0:
            raise ValueError(f"looks must be an int >= 0, got {self.looks!r}")
        self._rng = np.random.default_rng(self.seed)
        self._lift = AmbiguityAwareGraspPolicy(support="modes")

    def reset(self, seed: int | None = None) -> None:
        """Start an episode (``seed``: re-seed the ``random-look`` draws)."""
        self._rng = np.random.default_rng(self.seed if seed is None else seed)

    # ------------------------------------------------------------- decide
    def predict(self, obs: dict[str, np.ndarray], env: ActiveGraspEnv) -> np.ndarray:
        """The action for one (unbatched) observation of ``env`` (its unwrapped env)."""
        view = self.next_view(obs, env)
        if view is not None:
            return self.look_action(env, view)
        return self.act_action(obs, env)

    def wants_to_look(self, obs: dict[str, np.ndarray], env: ActiveGraspEnv) -> bool:
        """Whether the policy would look now (given looks are left)."""
        if env.looks_left <= 0:
            return False
        if self.name == "commit":
            return False
        if self.name == "random-look":
            return len(env.views_taken) - 1 < self.looks
        name = _detected_name(env, obs)
        if name is None:
            return True  # nothing seen: another side may show it
        if env.task == "lift":
            # Looking can only change the decision when the modes disagree: with one mode the
            # chosen grasp is the best there is under it, whatever its support.
            if int((np.asarray(obs["mode_weights"]) > 0).sum()) < 2:
                return False
            self._lift.class_names = env.class_names
            self._lift.action_frame = "world"
            return self._lift.choose(obs).support < MIN_GRASP_SUPPORT
        dev = feature_disagreement(name, obs)
        return float(np.mean(dev > FEATURE_TOLERANCE_DEG[env.task])) > DISAGREEING_SHARE

    def next_view(self, obs: dict[str, np.ndarray], env: ActiveGraspEnv) -> int | None:
        """The viewpoint to look from next, or None to act."""
        if not self.wants_to_look(obs, env):
            return None
        free = [v for v in range(env.num_viewpoints) if v not in env.views_taken]
        if not free:
            return None
        if self.name == "random-look":
            return int(self._rng.choice(free))
        name = _detected_name(env, obs)
        last = env.views_taken[-1]
        opposite = (last + env.num_viewpoints // 2) % env.num_viewpoints
        if name is None or name not in env.scene.objects:
            # Nothing (or an object the scene cannot render) seen: the far side.
            return opposite if opposite in free else free[0]
        scores = self.view_scores(obs, env, name, free)
        best = int(np.argmax(scores))
        if scores[best] <= 0.0:  # no view tells the candidates apart: the far side
            return opposite if opposite in free else free[best]
        return free[best]

    def candidates(self, obs: dict[str, np.ndarray], env: ActiveGraspEnv, name: str) -> np.ndarray:
        """Up to :data:`MAX_CANDIDATES` poses (K, 7) spanning the hypotheses' disagreement:
        the robust pose, then greedily the hypothesis farthest from those already chosen."""
        hyp = _observed_hypotheses(obs)
        robust = np.asarray(obs["pose"], dtype=np.float64)
        if env.task == "lift":
            far = np.degrees(geodesic_distance(hyp[:, 3:], robust[None, 3:]))
        else:
            far = feature_disagreement(name, obs)
        chosen = [robust]
        dist = far.copy()
        for _ in range(MAX_CANDIDATES - 1):
            j = int(np.argmax(dist))
            if dist[j] <= 1.0:
                break
            chosen.append(hyp[j])
            d_new = np.degrees(geodesic_distance(hyp[:, 3:], hyp[j][None, 3:]))
            dist = np.minimum(dist, d_new)
        return np.stack(chosen)

    def view_scores(
        self, obs: dict[str, np.ndarray], env: ActiveGraspEnv, name: str, views: list[int]
    ) -> np.ndarray:
        """How differently the candidates would look from each of ``views`` (0..1)."""
        cands = self.candidates(obs, env, name)
        if len(cands) < 2:
            return np.zeros(len(views))
        has_feature = bool(load_object(name).feature_parts)
        out = []
        for v in views:
            sil, feat = env.predicted_view(v, name, cands)
            masks = feat if has_feature else sil
            area = max(1.0, float(sil.any(axis=0).sum()))
            pairs = [
                float((masks[i] ^ masks[j]).sum()) / area
                for i in range(len(cands))
                for j in range(i + 1, len(cands))
            ]
            out.append(float(np.mean(pairs)))
        return np.asarray(out)

    # ---------------------------------------------------------------- act
    @staticmethod
    def look_action(env: ActiveGraspEnv, view: int) -> np.ndarray:
        a = np.zeros(env.action_space.shape, np.float32)
        a[0] = 1.0
        a[1] = (2.0 * view + 1.0) / env.num_viewpoints - 1.0  # the centre of its bin
        return a

    def act_action(self, obs: dict[str, np.ndarray], env: ActiveGraspEnv) -> np.ndarray:
        a = np.zeros(env.action_space.shape, np.float32)
        a[0] = -1.0
        name = _detected_name(env, obs)
        if name is None:
            return a  # nothing detected: a vertical grasp at the workspace centre
        pose = np.asarray(obs["pose"], dtype=np.float64)
        R, t = quat_to_matrix(pose[3:]), pose[:3]
        turn = 0.0
        if env.task == "handle":
            grasp = plan_handle_grasp(R, t)
        elif env.task == "orient":
            grasp = plan_pick_grasp(load_object(name), R, t)
            az = float(feature_azimuth(name, R)) if name in FEATURE_DIRECTIONS_OBJ else np.nan
            target = float(np.arctan2(obs["target_direction"][1], obs["target_direction"][0]))
            turn = float(angle_difference(target, az)) if np.isfinite(az) else 0.0
        else:
            self._lift.class_names = env.class_names
            self._lift.action_frame = "world"
            grasp = self._lift.choose(obs).grasp
        # Object frame: expressed in the mode that holds the robust pose the plan used, so the
        # relative grasp and turn stay the same whatever the other modes are.
        slot = robust_slot(obs, env.object_frames()) if env.action_frame == "object" else 0
        g = env.action_from_grasp(grasp, slot)
        a[2 : 2 + len(g)] = g
        a[-1] = env.action_from_turn(turn, slot=slot)
        return a


class EpisodePolicy(Protocol):
    """What :func:`run_episode` drives: an :class:`ActivePolicy`, or a trained one
    (:class:`~ambigrasp.policies.active_train.LearnedActivePolicy`)."""

    def reset(self, seed: int | None = None) -> None: ...

    def predict(self, obs: dict[str, np.ndarray], env: ActiveGraspEnv) -> np.ndarray: ...


def run_episode(env: ActiveGraspEnv, policy: EpisodePolicy, seed: int) -> dict[str, object]:
    """One seeded episode of ``policy`` on ``env`` (unwrapped); what the ablation records."""
    obs, info = env.reset(seed=seed)
    policy.reset(seed)
    first_hides = bool(info.get("first_view_hides_task", False))
    done = False
    total = 0.0
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy.predict(obs, env))
        total += float(reward)
        done = bool(terminated or truncated)
    return {
        "success": bool(info["is_success"]),
        "looks": int(info["looks"]),
        "return": total,
        "first_view_hides_task": first_hides,
        "diverged": bool(info.get("physics_diverged", False)),
        "object": env.object_name,
    }
