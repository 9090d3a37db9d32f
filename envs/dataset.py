"""Rendering training and evaluation data for the pose estimator from the tabletop scene.

Scenes hold one to three library objects in stable resting poses (the others parked), with
the env's domain randomisation plus wider camera variation (distance and tilt) so the detector
sees objects at several scales. Each sample follows the contract of
:mod:`ambigrasp.perception.data`: exactly one ground-truth pose per object even when the view
is ambiguous (as the paper), and — for evaluation only — the ground-truth ambiguity label,
the set of equivalent poses and the ambiguity axis, computed by
:func:`ambigrasp.envs.ground_truth.view_ground_truth`.

Every sample is a pure function of ``(seed, split, index)``: its generator is
``numpy.random.default_rng([seed, SPLIT_IDS[split], index])``, so the splits never share a
scene and on-the-fly training is reproducible.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ambigrasp.envs.camera import project
from ambigrasp.envs.ground_truth import count_feature_pixels, view_ground_truth
from ambigrasp.envs.objects import OBJECT_NAMES, load_object
from ambigrasp.envs.rendering import SceneRenderer
from ambigrasp.envs.scene import AppearanceRandomization, Scene, sample_resting_pose
from ambigrasp.envs.scene_poser import ScenePoser
from ambigrasp.perception.rotations import (
    axis_angle_to_quat,
    matrix_to_quat,
    quat_multiply,
    quat_to_matrix,
)

if TYPE_CHECKING:  # perception.data imports torch; the sampler itself does not need it
    from ambigrasp.perception.data import Sample

SPLIT_IDS: dict[str, int] = {"train": 0, "val": 1, "test": 2}
DATASET_WORKSPACE_HALF_EXTENT_M = 0.09
MIN_VISIBLE_PIXELS = 24  # objects seen by fewer pixels are not labelled
_MAX_TRIES = 50


def default_cache_dir() -> Path:
    """Where rendered data lives: ``$AMBIGRASP_CACHE`` or ``~/.cache/ambigrasp`` (never the repo)."""
    return Path(os.environ.get("AMBIGRASP_CACHE", Path.home() / ".cache" / "ambigrasp"))


@dataclass(frozen=True)
class DatasetConfig:
    """What the rendered scenes contain.

    Attributes:
        objects: library objects that may appear (class ids index ``OBJECT_NAMES``).
        image_size: square image side in pixels.
        max_objects: objects per scene are drawn from 1..max_objects (weights 0.6, 0.3, 0.1).
        camera_distance_jitter_m: camera moved along its optical axis by up to this.
        camera_jitter_m, camera_jitter_rad: further position/rotation jitter of the camera.
        ground_truth: add the evaluation-only ambiguity labels, equivalent poses and masks.
        pair_turn_deg: > 0 renders every scene twice, the second time with each object turned
            about the vertical through its origin by an angle drawn uniformly in
            +-``pair_turn_deg`` (it stays at rest on the table); the two images are consecutive
            samples (``2k``, ``2k + 1``) with the same objects in the same order. Their known
            relative rotation (from the two labels, no symmetry knowledge) trains the pose
            stage's motion consistency (``PoseStageTrainConfig.consistency_weight``).
        roi_size: > 0 adds, per labelled object, a region-of-interest render of its box's
            window drawn natively at ``roi_size`` px (``roi_images``, ``roi_windows``; see
            :func:`~ambigrasp.perception.pose_stage.roi_windows` with ``roi_context`` and
            ``roi_margin``): what a pose stage with that ``roi_size`` crops.
        roi_context, roi_margin: the window's geometry; they must be the pose stage's
            ``context`` and ``roi_margin``.
    """

    objects: tuple[str, ...] = OBJECT_NAMES
    image_size: int = 128
    max_objects: int = 3
    camera_distance_jitter_m: float = 0.08
    camera_jitter_m: float = 0.02
    camera_jitter_rad: float = 0.06
    ground_truth: bool = False
    pair_turn_deg: float = 0.0
    roi_size: int = 0
    roi_context: float = 1.25
    roi_margin: float = 0.15

    def __post_init__(self) -> None:
        from ambigrasp.perception.pose_stage import check_roi_geometry

        check_roi_geometry(self.roi_size, self.roi_margin)
        if not 1.0 <= self.roi_context <= 3.0:
            raise ValueError(f"roi_context={self.roi_context!r}; allowed: [1.0, 3.0]")
        if not 0.0 <= self.pair_turn_deg <= 90.0:
            raise ValueError(
                f"pair_turn_deg={self.pair_turn_deg!r}; allowed: [0, 90] degrees (0: no pairs)"
            )
        bad = [o for o in self.objects if o not in OBJECT_NAMES]
        if bad or not self.objects:
            raise ValueError(f"unknown objects {bad}; allowed: {list(OBJECT_NAMES)}")
        if not 32 <= self.image_size <= 512:
            raise ValueError(f"image_size must be in [32, 512] px, got {self.image_size}")
        if not 1 <= self.max_objects <= min(3, len(self.objects)):
            raise ValueError(
                f"max_objects must be in [1, {min(3, len(self.objects))}], got {self.max_objects}"
            )


class SceneSampler:
    """Renders dataset samples; one MuJoCo model and renderer, reused for every sample.

    Call it as ``sampler(rng)`` (the on-the-fly form used by training) or use
    :meth:`sample` with ``(seed, split, index)``.
    """

    def __init__(self, config: DatasetConfig = DatasetConfig(), window_px: int = 0):
        self.config = config
        self.scene = Scene([load_object(n) for n in config.objects])
        self.renderer = SceneRenderer(
            self.scene.model,
            "perception",
            config.image_size,
            config.image_size,
            window_px=max(config.roi_size, window_px),
        )
        # The ground truth's scratch states for its candidate poses (train shards carry no
        # ground truth and need none).
        self._truth_poser = ScenePoser(self.scene, self.renderer) if config.ground_truth else None
        self.randomization = AppearanceRandomization(
            camera_jitter_m=config.camera_jitter_m, camera_jitter_rad=config.camera_jitter_rad
        )
        self.class_names = OBJECT_NAMES
        self._cam_id = self.scene.camera_id
        self._cam_pos0 = self.scene.model.cam_pos[self._cam_id].copy()

    def sample(self, seed: int, split: str, index: int) -> Sample:
        """Sample ``index`` of ``split`` ("train", "val" or "test") of dataset ``seed``; its
        keys, dtypes and shapes are :class:`~ambigrasp.perception.data.Sample`'s (the
        evaluation-only ones with ``DatasetConfig.ground_truth``)."""
        if split not in SPLIT_IDS:
            raise ValueError(f"split must be one of {list(SPLIT_IDS)}, got {split!r}")
        return self(np.random.default_rng([seed, SPLIT_IDS[split], index]))

    def sample_pair(self, seed: int, split: str, index: int) -> tuple[Sample, Sample]:
        """Pair ``index`` of ``split`` (``DatasetConfig.pair_turn_deg`` > 0): the scene and
        the same scene with each object turned about its vertical (see :class:`DatasetConfig`);
        both samples label the same objects in the same order."""
        if split not in SPLIT_IDS:
            raise ValueError(f"split must be one of {list(SPLIT_IDS)}, got {split!r}")
        return self.pair(np.random.default_rng([seed, SPLIT_IDS[split], index]))

    def roi_renderer(self, index: np.ndarray, windows: np.ndarray, size: int) -> np.ndarray:
        """Region-of-interest renders of the scene of the last sample drawn
        (:data:`~ambigrasp.perception.inference.RoiRenderer`; one image)."""
        return self.renderer.rgb_windows(self.scene.data, windows, size)

    def __call__(self, rng: np.random.Generator) -> Sample:
        names = self._compose(rng)
        sample = self._label(names)
        if not len(sample["classes"]):
            return self(rng)
        return sample

    def pair(self, rng: np.random.Generator) -> tuple[Sample, Sample]:
        """A scene and its turned twin (:meth:`sample_pair`), drawn from ``rng``."""
        if self.config.pair_turn_deg <= 0.0:
            raise ValueError("pair_turn_deg=0 renders no pairs; allowed: (0, 90] degrees")
        sc = self.scene
        limit = np.deg2rad(self.config.pair_turn_deg)
        while True:
            names = self._visible(self._compose(rng))
            if not names:
                continue
            turns = rng.uniform(-limit, limit, len(names))
            first = self._label(names)
            for name, turn in zip(names, turns, strict=True):
                pos, quat = sc.object_pose(name)
                spin = axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), turn)
                sc.set_object_pose(name, pos, quat_multiply(spin, quat))
            sc.forward()
            # A turn may push an object into a neighbour or hide it: draw another scene.
            if sc.max_penetration(names) < 0.004 and self._visible(names) == names:
                return first, self._label(names)

    def _compose(self, rng: np.random.Generator) -> list[str]:
        """Reset, randomise and place a scene; the names of the placed objects."""
        cfg = self.config
        sc = self.scene
        while True:
            sc.reset()
            sc.randomize_appearance(rng, self.randomization)
            # Move the camera along its optical axis (multi-scale detection, as the paper's
            # varying view-sphere radius); the optical axis is the MuJoCo camera's -z.
            mj_R = quat_to_matrix(sc.model.cam_quat[self._cam_id])
            shift = rng.uniform(-1.0, 1.0) * cfg.camera_distance_jitter_m
            sc.model.cam_pos[self._cam_id] = sc.model.cam_pos[self._cam_id] - shift * mj_R[:, 2]
            n = int(rng.choice([1, 2, 3][: cfg.max_objects], p=_count_probs(cfg.max_objects)))
            names = [str(x) for x in rng.choice(cfg.objects, size=n, replace=False)]
            if self._place(names, rng):
                break
        sc.forward()
        return names

    def _visible(self, names: Sequence[str]) -> list[str]:
        """Those of ``names`` seen by at least ``MIN_VISIBLE_PIXELS`` pixels (the labelled ones)."""
        seg = self.renderer.segmentation(self.scene.data)
        out = []
        for name in names:
            ids = list(self.scene.handles[name].visual_geom_ids.values())
            if np.isin(seg, ids).sum() >= MIN_VISIBLE_PIXELS:
                out.append(name)
        return out

    def _place(self, names: Sequence[str], rng: np.random.Generator) -> bool:
        sc = self.scene
        placed: list[tuple[np.ndarray, float]] = []
        for name in names:
            obj = sc.objects[name]
            for _ in range(_MAX_TRIES):
                pos, R = sample_resting_pose(obj, rng, DATASET_WORKSPACE_HALF_EXTENT_M)
                radius = 0.5 * obj.diameter_m
                if all(np.linalg.norm(pos[:2] - c) > radius + r for c, r in placed):
                    sc.set_object_pose(name, pos, matrix_to_quat(R))
                    placed.append((pos[:2].copy(), radius))
                    break
            else:
                return False
        sc.forward()
        return sc.max_penetration(list(names)) < 0.004

    def _label(self, names: Sequence[str]) -> Sample:
        sc = self.scene
        image = self.renderer.rgb(sc.data)
        seg = self.renderer.segmentation(sc.data)
        cam = self.renderer.camera_pose(sc.data)
        K = self.renderer.K
        cols: dict[str, list[Any]] = {
            k: [] for k in ("boxes", "classes", "quaternions", "depths_m", "centers_px")
        }
        extra: dict[str, list[Any]] = {k: [] for k in ("ambiguous", "axes", "masks", "eq")}
        feature_pixels: list[int] = []
        for name in names:
            ids = list(sc.handles[name].visual_geom_ids.values())
            mask = np.isin(seg, ids)
            if mask.sum() < MIN_VISIBLE_PIXELS:
                continue
            vs, us = np.nonzero(mask)
            t_w, q_w = sc.object_pose(name)
            R_cam = cam.R_world_cam.T @ quat_to_matrix(q_w)
            t_cam = cam.world_to_cam(t_w)
            cols["boxes"].append([us.min() - 0.5, vs.min() - 0.5, us.max() + 0.5, vs.max() + 0.5])
            cols["classes"].append(self.class_names.index(name))
            cols["quaternions"].append(matrix_to_quat(R_cam))
            cols["depths_m"].append(t_cam[2])
            cols["centers_px"].append(project(K, t_cam))
            feature_pixels.append(count_feature_pixels(sc, self.renderer, name, seg))
            if self.config.ground_truth:
                assert self._truth_poser is not None  # made when ground_truth is on
                gt = view_ground_truth(sc, self.renderer, name, self._truth_poser)
                R_cw = cam.R_world_cam.T
                eq_cam = np.stack(
                    [matrix_to_quat(R_cw @ quat_to_matrix(q)) for q in gt.equivalent_quats]
                )
                extra["ambiguous"].append(gt.ambiguous)
                extra["axes"].append(R_cw @ gt.axis)
                extra["masks"].append(mask)
                extra["eq"].append(eq_cam)
        n = len(cols["classes"])
        size = self.config.image_size
        sample: Sample = {
            "image": image,
            "K": K,
            "boxes": np.asarray(cols["boxes"], np.float32).reshape(n, 4),
            "classes": np.asarray(cols["classes"], np.int64).reshape(n),
            "quaternions": np.asarray(cols["quaternions"], np.float32).reshape(n, 4),
            "depths_m": np.asarray(cols["depths_m"], np.float32).reshape(n),
            "centers_px": np.asarray(cols["centers_px"], np.float32).reshape(n, 2),
            "feature_pixels": np.asarray(feature_pixels, np.int32).reshape(n),
        }
        if self.config.roi_size:
            import torch

            from ambigrasp.perception.pose_stage import roi_windows

            cfg = self.config
            windows = roi_windows(
                torch.from_numpy(sample["boxes"].astype(np.float64)),
                cfg.roi_context,
                cfg.roi_margin,
            ).numpy()
            sample["roi_windows"] = windows.astype(np.float32)
            sample["roi_images"] = (
                self.renderer.rgb_windows(sc.data, windows, cfg.roi_size)
                if n
                else np.zeros((0, cfg.roi_size, cfg.roi_size, 3), np.uint8)
            )
        if self.config.ground_truth:
            sample["ambiguous"] = np.asarray(extra["ambiguous"], bool).reshape(n)
            sample["axes"] = np.asarray(extra["axes"], np.float32).reshape(n, 3)
            sample["masks"] = np.asarray(extra["masks"], bool).reshape(n, size, size)
            eqs = extra["eq"]
            sample["equivalent_quaternions"] = (
                np.concatenate(eqs).astype(np.float32) if eqs else np.zeros((0, 4), np.float32)
            )
            sample["equivalent_offsets"] = np.concatenate(
                [[0], np.cumsum([len(e) for e in eqs])]
            ).astype(np.int64)
        return sample

    def close(self) -> None:
        self.renderer.close()


class ReRenderedShards:
    """Shards of ``render-dataset`` whose scenes can be drawn again: ``data[i]`` is the shard's
    sample i, and :meth:`roi_renderer` then draws windows of that sample's scene (rebuilt from
    ``(seed, split, i)``, every sample being a pure function of them), which an estimator
    whose pose stage crops region-of-interest renders needs (calibration on validation shards,
    :func:`~ambigrasp.perception.calibration.calibrate`). The rebuilt scene is checked
    against the shard's labels.

    Args:
        data: a :class:`~ambigrasp.perception.data.ShardDataset` of one split, written in order
            from index 0 (not in pairs).
        window_px: the largest window side that will be asked for.
    """

    def __init__(self, data: Any, window_px: int) -> None:
        meta = dict(getattr(data, "meta", {}))
        missing = [k for k in ("seed", "split", "objects", "generator") if k not in meta]
        if missing or meta.get("generator") != "ambigrasp.envs.dataset":
            raise ValueError(
                f"shards without {missing or ['generator=ambigrasp.envs.dataset']} in their meta "
                "cannot be drawn again; allowed: shards written by `ambigrasp render-dataset`"
            )
        if meta.get("pair_turn_deg", 0.0):
            raise ValueError(
                "shards rendered in pairs cannot be drawn again here; allowed: unpaired"
            )
        objects = tuple(meta["objects"])
        self.data = data
        self.seed, self.split = int(meta["seed"]), str(meta["split"])
        self.sampler = SceneSampler(
            DatasetConfig(
                objects=objects,
                image_size=int(meta["image_size"]),
                max_objects=int(meta.get("max_objects", min(3, len(objects)))),
            ),
            window_px=window_px,
        )
        self._last = -1

    def __len__(self) -> int:
        return len(self.data)

    def __getitem__(self, index: int) -> Sample:
        s = self.data[index]
        again = self.sampler.sample(self.seed, self.split, int(index))
        if again["boxes"].shape != s["boxes"].shape or not np.allclose(
            again["boxes"], s["boxes"], atol=1.0
        ):
            raise ValueError(
                f"sample {index} of {self.split} seed {self.seed} drawn again does not match its "
                "shard (another dataset config or generator version); allowed: shards written "
                "by this version of `ambigrasp render-dataset`"
            )
        self._last = int(index)
        return s

    def roi_renderer(self, index: np.ndarray, windows: np.ndarray, size: int) -> np.ndarray:
        """Windows of the scene of the sample indexed last
        (:data:`~ambigrasp.perception.inference.RoiRenderer`)."""
        if self._last < 0:
            raise RuntimeError("index a sample first: the windows are drawn from its scene")
        return self.sampler.roi_renderer(index, windows, size)

    def close(self) -> None:
        self.sampler.close()


def _count_probs(max_objects: int) -> np.ndarray:
    p = np.array([0.6, 0.3, 0.1][:max_objects])
    return p / p.sum()


def render_dataset(
    out_dir: Path,
    split: str,
    num_images: int,
    seed: int,
    config: DatasetConfig,
    shard_size: int = 500,
    progress: bool = True,
) -> dict[str, Any]:
    """Render ``num_images`` samples of ``split`` into shards under ``out_dir``.

    Shards that already exist (complete, since they are written atomically) are skipped, so
    an interrupted run resumes where it stopped.
    """
    from tqdm import tqdm

    from ambigrasp.perception.data import write_shard

    if num_images < 1:
        raise ValueError(f"num_images must be >= 1, got {num_images}")
    if shard_size < 1:
        raise ValueError(f"shard_size must be >= 1, got {shard_size}")
    pairs = config.pair_turn_deg > 0.0
    if pairs and (num_images % 2 or shard_size % 2):
        raise ValueError(
            f"pair_turn_deg={config.pair_turn_deg} renders pairs: num_images ({num_images}) "
            f"and shard_size ({shard_size}) must be even"
        )
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sampler = SceneSampler(config)
    meta = {
        "class_names": list(OBJECT_NAMES),
        "seed": seed,
        "split": split,
        "objects": list(config.objects),
        "ground_truth": config.ground_truth,
        "max_objects": config.max_objects,
        "generator": "ambigrasp.envs.dataset",
        **({"pair_turn_deg": config.pair_turn_deg} if pairs else {}),
        **(
            {
                "roi_size": config.roi_size,
                "roi_context": config.roi_context,
                "roi_margin": config.roi_margin,
            }
            if config.roi_size
            else {}
        ),
    }
    shards = []
    try:
        bar = tqdm(total=num_images, disable=not progress, desc=f"render {split}", unit="img")
        for start in range(0, num_images, shard_size):
            stop = min(num_images, start + shard_size)
            path = out_dir / f"{split}_{start:07d}.npz"
            if not path.exists():
                if pairs:  # images 2k and 2k + 1 are pair k
                    samples = [
                        s
                        for k in range(start // 2, stop // 2)
                        for s in sampler.sample_pair(seed, split, k)
                    ]
                else:
                    samples = [sampler.sample(seed, split, i) for i in range(start, stop)]
                write_shard(path, samples, {**meta, "first_index": start})
            shards.append(path.name)
            bar.update(stop - start)
        bar.close()
    finally:
        sampler.close()
    return {
        "out_dir": str(out_dir),
        "split": split,
        "num_images": num_images,
        "shards": shards,
        "seed": seed,
    }
