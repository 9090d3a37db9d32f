"""The shared base of the ambigrasp environments: one object at rest, seen through perception.

:class:`PerceivedObjectEnv` owns what every task repeats: kwarg validation, the scene, the
perception camera and perceiver, sampling an object and its resting pose, perception
(oracle or estimator) with the per-view ambiguity ground truth, the diagnostic ``info`` and
pickling. A task subclass adds its spaces, ``reset``/``step`` and reward. Hooks it uses:

* ``_begin_episode(seed, options)``: seed, sample the object, place it at rest, perceive;
* ``_perceive()``: render the perception camera and refresh ``pose_set`` (and the truth);
* ``_info()``: the true pose, the ground-truth ambiguity and the perceived pose's errors;
* ``_validated_action(action)``: shape/finiteness checks, then clipping to the action box;
* ``_fixed_kwargs``: a parent's constructor kwargs that a subclass sets itself.

A subclass's ``__init__`` declares only its own kwargs and forwards the rest (``**kwargs``) to
its parent; the accepted kwargs are the union along that chain (:meth:`init_kwarg_defaults`),
checked before any constructor runs, and recorded with their defaults for pickling, so a new
base kwarg is one edit (here).

A task's success predicates come from one typed result,
:class:`~ambigrasp.envs.outcome.TaskOutcome` (the act's ``execute_*`` method or ``evaluate``);
``step`` derives the reward terms, ``terminated`` and the outcome's ``info`` entries from it.

World frame: origin at the centre of the table top, z up, metres. Quaternions w-x-y-z.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Self

import gymnasium as gym
import numpy as np

from ambigrasp.envs.ground_truth import CANDIDATE_STEP_RAD, ViewGroundTruth, view_ground_truth
from ambigrasp.envs.objects import OBJECT_NAMES, load_object
from ambigrasp.envs.perception_modes import PerceptionConfig, PerceptionMode, oracle_pose_set
from ambigrasp.envs.rendering import SceneRenderer
from ambigrasp.envs.scene import AppearanceRandomization, Scene, sample_resting_pose
from ambigrasp.envs.scene_poser import ScenePoser
from ambigrasp.perception.poseset import PoseSet
from ambigrasp.perception.rotations import geodesic_distance, matrix_to_quat, quat_to_matrix

WORKSPACE_HALF_EXTENT_M = 0.06  # objects rest within +-6 cm of the table centre
SETTLE_S = 0.4  # simulated time an object is given to come to rest
_MAX_PLACEMENT_TRIES = 20


def validate_choice(name: str, value: Any, allowed: Sequence[Any]) -> None:
    """Raise a ValueError naming ``value`` and listing ``allowed`` unless it is one of them."""
    if value not in allowed:
        raise ValueError(f"{name} must be one of {list(allowed)}, got {value!r}")


def _pad_rows(a: np.ndarray, rows: int) -> np.ndarray:
    """``a`` (E, k) padded with zero rows to (rows, k); E <= rows."""
    out = np.zeros((rows, *a.shape[1:]), dtype=a.dtype)
    out[: len(a)] = a
    return out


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


class PerceivedObjectEnv(gym.Env):
    """Base class: a tabletop scene with one object per episode, perceived from a camera.

    Args:
        object: object name, list of names, or "random" (every object in the library).
        perception: every perception setting as one
            :class:`~ambigrasp.envs.perception_modes.PerceptionConfig`, a dict of its fields
            (``{"mode": "multi", "mode_check": "photometric"}``), or just the mode:
            "oracle" (true pose), "single" (M = 1 estimator) or "multi" (M = 30).
        checkpoint, support_plane, mode_check, refine_pose: shorthands for the fields of
            the same names (None = not given: the config's value).
        checkpoint: estimator checkpoint path for single/multi (default: the shipped one).
        image_size: side of the square perception image in pixels (64..256).
        reward_type: "sparse" or "dense" (the subclass defines both).
        randomize: domain randomisation of lights, table, camera pose and colours.
        ground_truth: compute the per-view ambiguity ground truth for ``info`` (costs a few
            segmentation renders for the cup and marked cylinder).
        render_mode: None or "rgb_array" (a 256 px view from the overview camera).
        render_overlay: draw the perceived hypotheses (thin axes), the robust pose (thick) and
            the true pose (white) on the rendered frames.
        support_plane: single/multi perception of an object at rest places the estimated
            poses on the table top (``estimator_perception.place_on_support``: the depth
            along the camera ray comes from the table and the estimated rotation, not from
            the network); False keeps the network's depth. Oracle perception ignores it.
        mode_check: how single/multi perception picks the best mode: None (default) takes
            the checkpoint's own calibrated mode check and ambiguity test (the shipped ones:
            the paper's contour check and PCA test); ``"contour"`` (the paper's silhouette
            check, one cheap segmentation render per mode, with the PCA test) or
            ``"photometric"`` (an RGB render per mode compared with the image and with each
            other, and the checkpoint's render-equivalence ambiguity test when it has one;
            ~2x the perception time) override it. Oracle perception ignores it.
        refine_pose: single/multi: refine the chosen pose by render-and-compare before it is
            placed on the table (~90 RGB renders, ~0.2 s per perception). Oracle ignores it.
    """

    # Gymnasium declares ``metadata`` as an instance variable; ours is the class's, as in
    # every Gymnasium env.
    metadata: ClassVar[dict[str, Any]] = {  # type: ignore[misc]  # gymnasium.Env annotates it an instance variable; ruff's RUF012 wants ClassVar
        "render_modes": ["rgb_array"],
        "render_fps": 10,
    }
    _fixed_kwargs: ClassVar[frozenset[str]] = frozenset()
    """Kwargs of a parent's constructor that this class sets itself (callers may not)."""
    action_space: gym.spaces.Box
    """Every env's actions are a Box (its ``__init__`` sets it): ``shape``, ``low``, ``high``."""
    _init_kwargs: dict[str, Any]
    _pose_set: PoseSet | None
    _truth: ViewGroundTruth | None

    __signature__: ClassVar[inspect.Signature]
    """Every accepted kwarg (keyword-only, with its default), so ``inspect.signature(cls)``
    (``policies.train.env_kwargs``, ``help``) shows the whole chain, not ``**kwargs``."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.__signature__ = inspect.Signature(
            [p.replace(kind=p.KEYWORD_ONLY) for p in cls._init_parameters()]
        )

    def __new__(cls, *args: Any, **kwargs: Any) -> Self:
        # Check the kwargs against the whole constructor chain and record them (defaults
        # filled in) before any __init__ runs: pickling re-runs the constructor with them.
        if args:
            raise TypeError(
                f"{cls.__name__}() takes keyword arguments only, got {len(args)} positional "
                f"argument(s) {args!r}"
            )
        defaults = cls.init_kwarg_defaults()
        for key in kwargs:
            if key not in defaults:
                raise TypeError(
                    f"{cls.__name__}() got an unexpected keyword argument {key!r}; allowed: "
                    f"{sorted(defaults)}"
                )
        env = super().__new__(cls)
        env._init_kwargs = {**defaults, **kwargs}
        return env

    @classmethod
    def init_kwarg_defaults(cls) -> dict[str, Any]:
        """Every kwarg the constructor accepts, with its default: each ``__init__``'s own
        parameters, from this class up through the parents it forwards ``**kwargs`` to (a
        subclass's default wins), less :attr:`_fixed_kwargs`."""
        return {p.name: p.default for p in cls._init_parameters()}

    @classmethod
    def _init_parameters(cls) -> list[inspect.Parameter]:
        seen: dict[str, inspect.Parameter] = {}
        for klass in cls.__mro__:
            init = klass.__dict__.get("__init__")
            if init is None:
                continue
            params = inspect.signature(init).parameters.values()
            for p in params:
                if p.name != "self" and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY):
                    seen.setdefault(p.name, p)
            if klass is PerceivedObjectEnv or not any(p.kind is p.VAR_KEYWORD for p in params):
                break
        return [p for name, p in seen.items() if name not in cls._fixed_kwargs]

    def __init__(
        self,
        object: str | Sequence[str] = "random",
        perception: str | Mapping[str, Any] | PerceptionConfig = "oracle",
        checkpoint: str | None = None,
        image_size: int = 128,
        reward_type: str = "sparse",
        randomize: bool = True,
        ground_truth: bool = True,
        render_mode: str | None = None,
        render_overlay: bool = False,
        support_plane: bool | None = None,
        mode_check: str | None = None,
        refine_pose: bool | None = None,
    ):
        self.object_names = resolve_objects(object)
        cfg = PerceptionConfig.from_value(perception).with_shorthands(
            checkpoint=checkpoint,
            support_plane=support_plane,
            mode_check=mode_check,
            refine_pose=refine_pose,
        )
        self.perception_config = cfg
        self.perception: PerceptionMode = cfg.mode
        self.mode_check = cfg.mode_check
        self.support_plane = cfg.support_plane
        validate_choice("reward_type", reward_type, ["sparse", "dense"])
        validate_choice("render_mode", render_mode, [None, *self.metadata["render_modes"]])
        if not isinstance(image_size, int) or not 64 <= image_size <= 256:
            raise ValueError(f"image_size must be an int in [64, 256] px, got {image_size!r}")
        self.image_size = image_size
        self.reward_type = reward_type
        self.randomization = (
            AppearanceRandomization() if randomize else AppearanceRandomization.none()
        )
        self.compute_ground_truth = ground_truth
        self.render_mode = render_mode
        self.render_overlay = bool(render_overlay)
        # The detector's classes are the whole library, whichever objects this env samples,
        # so one policy can serve envs with different object sets.
        self.class_names = OBJECT_NAMES
        self.scene = Scene([load_object(n) for n in self.object_names])
        self._max_equivalents = max(
            len(o.symmetry_transforms(max_step_rad=CANDIDATE_STEP_RAD, shape=shape))
            for o in self.scene.objects.values()
            for shape in (False, True)
        )
        self.renderer = SceneRenderer(self.scene.model, "perception", image_size, image_size)
        self._viewer: SceneRenderer | None = None
        # The ground truth's scratch states for its candidate poses (made on first use).
        self._gt_poser: ScenePoser | None = None
        self._perceiver = None
        if self.perception != "oracle":
            from ambigrasp.envs.estimator_perception import EstimatorPerceiver

            self._perceiver = EstimatorPerceiver.from_config(cfg, self)
        self._object: str | None = None
        self._rest_height = 0.0
        self._pose_set: PoseSet | None = None
        self._truth: ViewGroundTruth | None = None
        self._last_image: np.ndarray | None = None

    # ------------------------------------------------------------ episodes
    def _begin_episode(self, seed: int | None, options: dict[str, Any] | None) -> None:
        """Seed, pick the object (``options["object"]`` or at random), place it, perceive."""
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
        self._perceive()

    def _validated_action(self, action: np.ndarray) -> np.ndarray:
        """Check shape and finiteness (ValueError), then clip to the action box (float64)."""
        if self._object is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        space = self.action_space
        assert isinstance(space, gym.spaces.Box)
        return np.clip(a, space.low, space.high)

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
        # Pickling re-runs the constructor with the env's own kwargs (the subclass's).
        self._init_kwargs = dict(state["kwargs"])
        type(self).__init__(self, **state["kwargs"])
        self.np_random.bit_generator.state = state["rng_state"]

    # --------------------------------------------------------- scene setup
    def _place_object(self, name: str, rng: np.random.Generator) -> None:
        """Rejection-sample a resting pose until the object settles without interpenetration."""
        obj = self.scene.objects[name]
        sc = self.scene
        for _ in range(_MAX_PLACEMENT_TRIES):
            pos, R = sample_resting_pose(
                obj, rng, WORKSPACE_HALF_EXTENT_M, self._stable_poses(name)
            )
            pos = pos + np.array([0.0, 0.0, 0.002])  # drop from 2 mm: no initial contact
            sc.park_object(name)
            sc.set_object_pose(name, pos, matrix_to_quat(R))
            sc.forward()
            if sc.max_penetration([name]) > 0.003:
                continue
            sc.step(round(SETTLE_S / sc.model.opt.timestep))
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

    def _stable_poses(self, name: str) -> Sequence[int] | None:
        """The stable poses ``name`` is placed in (None: all); a task may narrow them."""
        return None

    # ---------------------------------------------------------- perception
    def _truth_poser(self) -> ScenePoser:
        """The scratch states the ground truth draws its candidate poses in (kept: made once
        per scene and renderer)."""
        if self._gt_poser is None:
            self._gt_poser = ScenePoser(self.scene, self.renderer)
        return self._gt_poser

    def _perceive(self, at_rest: bool = True) -> None:
        """Perceive; ``at_rest``: the object lies on the table (reset, after a resettle)."""
        sc, name = self.scene, self._object
        assert name is not None  # _begin_episode picks the object before perceiving
        sc.forward()
        image = self.renderer.rgb(sc.data)
        self._last_image = image
        cam = self.renderer.camera_pose(sc.data)
        K = self.renderer.K
        self._truth = (
            view_ground_truth(sc, self.renderer, name, self._truth_poser())
            if self.compute_ground_truth
            else None
        )
        if self._perceiver is None:
            t, q = sc.object_pose(name)
            cls = self.class_names.index(name)
            self._pose_set = oracle_pose_set(cls, t, q, cam, K, self._truth)
        else:
            support = sc.table_top_z if self.support_plane and at_rest else None
            self._pose_set = self._perceiver.perceive(image, K, cam, name, support)

    def _info(self) -> dict[str, Any]:
        name = self._object
        assert name is not None  # infos follow reset(), which picks the object
        t, q = self.scene.object_pose(name)
        info: dict[str, Any] = {
            "object": name,
            "object_position_m": t,
            "object_quat_wxyz": q,
            "perception": self.perception,
            "is_success": False,
        }
        if self._truth is not None:
            info.update(
                gt_ambiguous=self._truth.ambiguous,
                # One shape in every episode (vector envs stack infos): padded with zeros to
                # the env's largest symmetry set, the valid rows flagged by the mask.
                gt_equivalent_quats=_pad_rows(self._truth.equivalent_quats, self._max_equivalents),
                gt_equivalent_mask=np.arange(self._max_equivalents)
                < len(self._truth.equivalent_quats),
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
    def perceived_position(self) -> np.ndarray:
        """World position of the perceived object; the workspace centre if nothing was detected.

        Never the true position: with nothing detected a real robot knows only where it looks.
        """
        if self._pose_set is not None:
            return np.asarray(self._pose_set.translation_m, dtype=np.float64)
        return np.zeros(3)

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
        if self._object is None:
            raise RuntimeError("call reset() before true_rotation()")
        return quat_to_matrix(self.scene.object_pose(self._object)[1])


PerceivedObjectEnv.__signature__ = inspect.Signature(
    [p.replace(kind=p.KEYWORD_ONLY) for p in PerceivedObjectEnv._init_parameters()]
)
