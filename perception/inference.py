"""Raw inference of the multi-hypothesis detector and the hand-off to pose-set analysis.

:meth:`Estimator.detect` runs the CNN on a batch and decodes it (Algorithm 1, supplement, up to
"Extract Rotation and Depth hypotheses"): softmax, confidence threshold, top-k, class-wise NMS,
then the M hypotheses of every kept anchor. :meth:`Estimator.perceive` hands each detection to
``poseset.analyze_hypotheses`` for the rest of Algorithm 1 (PCA ambiguity test, mean shift or
geodesic median, median depth, back-projection).

Quaternions are w-x-y-z, unit, rotation object -> camera in the OpenCV camera frame (x right,
y down, z forward), in either hemisphere (``analyze_hypotheses`` maps them to w >= 0).
"""

from __future__ import annotations

import contextlib
import dataclasses
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from .anchors import batched_nms, decode_boxes, decode_centers
from .config import ANALYSIS_FIELDS, ARCHITECTURE_FIELDS, AnalysisConfig
from .device import resolve_device
from .model import EstimatorConfig, ModelOutput, MultiHypothesisSSD, preprocess
from .pose_stage import (
    CropPoseNet,
    box_depth_prior_m,
    crop_boxes,
    resample_slots,
    roi_boxes,
    roi_windows,
    to_camera,
)

if TYPE_CHECKING:  # analyze() imports poseset where it runs
    from .poseset import ModeScorer, PoseSet

RoiRenderer = Callable[[np.ndarray, np.ndarray, int], np.ndarray]
"""Region-of-interest renders for a pose stage with ``roi_size`` S > 0: called with each
candidate's image index ``(N,)``, its window ``(N, 4)`` x0, y0, x1, y1 in image pixels
(:func:`~.pose_stage.roi_windows`) and S, it returns ``(N, S, S, 3)`` uint8 RGB of those
windows drawn natively at S px (``SceneRenderer.rgb_windows`` of the image's scene)."""

__all__ = [
    "PERCEPTION_THREADS",
    "Candidates",
    "Estimator",
    "RawDetection",
    "RoiRenderer",
    "fixed_threads",
    "select_candidates",
]


def __getattr__(name: str) -> Any:
    # INFERENCE_FIELDS: deprecated for one release (the fields are AnalysisConfig's now).
    if name == "INFERENCE_FIELDS":
        warnings.warn(
            "ambigrasp.perception.inference.INFERENCE_FIELDS is deprecated: the settings that "
            "do not change the weights are the fields of EstimatorConfig.analysis; use "
            "ambigrasp.perception.config.ANALYSIS_FIELDS (or dataclasses.fields(AnalysisConfig))",
            DeprecationWarning,
            stacklevel=2,
        )
        return frozenset(ANALYSIS_FIELDS)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class RawDetection(NamedTuple):
    """One detection with its M pose hypotheses (numpy, float32 unless noted)."""

    class_id: int
    """Object class in [0, C)."""
    score: float
    """Softmax confidence of ``class_id``."""
    box_xyxy: np.ndarray
    """(4,) 2-D box, pixels of the input image."""
    center_px: np.ndarray
    """(2,) predicted projection of the object origin, pixels."""
    quaternions: np.ndarray
    """(M, 4) unit w-x-y-z hypotheses, object -> camera (OpenCV)."""
    depths_m: np.ndarray
    """(M,) depth (z of the object origin in the camera frame) per hypothesis, metres."""


class Candidates(NamedTuple):
    """Detections of a batch after threshold and NMS, before the pose hypotheses."""

    image_index: torch.Tensor  # (K,) int64
    anchor_index: torch.Tensor  # (K,) int64
    class_id: torch.Tensor  # (K,) int64 in [0, C)
    score: torch.Tensor  # (K,) float32
    box_xyxy: torch.Tensor  # (K, 4) pixels
    center_px: torch.Tensor  # (K, 2) pixels


def select_candidates(
    logits: torch.Tensor,
    box_offsets: torch.Tensor,
    center_offsets: torch.Tensor,
    anchors: torch.Tensor,
    config: EstimatorConfig,
) -> Candidates:
    """Confidence threshold, per-image top-k, class-wise NMS and ``max_detections``.

    Args:
        logits: ``(B, A, C + 1)`` class logits (0 = background).
        box_offsets: ``(B, A, 4)`` SSD offsets.
        center_offsets: ``(B, A, 2)`` object-origin offsets.
        anchors: ``(A, 4)`` cxcywh anchors, pixels.
        config: the box variances (architecture) and the thresholds (``config.analysis``).

    Returns:
        :class:`Candidates`, grouped by image and within an image by decreasing score.
    """
    settings = config.analysis
    probs = F.softmax(logits, dim=-1)[..., 1:]  # (B, A, C)
    b, _, c = probs.shape
    out: list[tuple[torch.Tensor, ...]] = []
    for i in range(b):
        p = probs[i].reshape(-1)
        keep = torch.nonzero(p >= settings.score_threshold).squeeze(1)
        if keep.numel() > settings.pre_nms_top_k:
            keep = keep[torch.topk(p[keep], settings.pre_nms_top_k).indices]
        anchor_idx, cls = keep // c, keep % c
        boxes = decode_boxes(box_offsets[i, anchor_idx], anchors[anchor_idx], config.box_variances)
        kept = batched_nms(boxes, p[keep], cls, settings.nms_iou)[: settings.max_detections]
        anchor_idx, cls = anchor_idx[kept], cls[kept]
        centers = decode_centers(
            center_offsets[i, anchor_idx], anchors[anchor_idx], config.box_variances[0]
        )
        out.append(
            (
                torch.full_like(anchor_idx, i),
                anchor_idx,
                cls,
                p[keep][kept],
                boxes[kept],
                centers,
            )
        )
    fields = [torch.cat([o[j] for o in out]) for j in range(6)]
    return Candidates(*fields)


PERCEPTION_THREADS = 1
"""Intra-op threads of the estimator's forward pass. torch's CPU kernels (oneDNN) split
reductions by thread count, and on some CPUs (Intel Xeon here) 1 and 2 threads give different
last bits, which a mode check near a tie turns into a different episode. Fixing the count makes
perception bit-identical whatever ``torch.set_num_threads`` the caller uses; one thread is also
what the RL loops run with (the CNN at batch 1 gains little from a second core)."""


def in_memory_format_of(net: torch.nn.Module, x: torch.Tensor) -> torch.Tensor:
    """``x`` in the memory format of ``net``'s convolution weights (its first 4-D parameter's):
    channels-last (NHWC) when they are, as :func:`~.checkpoint.load_estimator` makes them, else
    unchanged. The values are the same either way; only the kernels that run differ."""
    weight = next((p for p in net.parameters() if p.dim() == 4), None)
    if weight is not None and weight.is_contiguous(memory_format=torch.channels_last):
        return x.contiguous(memory_format=torch.channels_last)
    return x


@contextlib.contextmanager
def fixed_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``torch.set_num_threads(n)`` and restore the caller's count
    (``None``: leave it alone)."""
    if n is None:
        yield
        return
    before = torch.get_num_threads()
    if before != n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if before != n:
            torch.set_num_threads(before)


class Estimator:
    """The trained network with its config: batched detection and pose-set perception.

    Build it with :func:`~.checkpoint.load_estimator` or directly from a model. It runs in
    eval mode under ``torch.inference_mode``, on :data:`PERCEPTION_THREADS` intra-op threads
    (``num_threads``; None = the caller's ``torch.set_num_threads``), so that its outputs do
    not depend on the caller's thread count.

    The networks run on :attr:`device` (the model's; :meth:`to` moves them, default the
    CPU); decoding (threshold, NMS, back-projection) and the outputs stay on the CPU, as numpy.
    """

    num_threads: int | None = PERCEPTION_THREADS

    def __init__(
        self,
        model: MultiHypothesisSSD,
        config: EstimatorConfig | None = None,
        pose_stage: CropPoseNet | None = None,
    ) -> None:
        """Wrap ``model``; ``config`` may differ from the model's in its ``analysis``
        (thresholds, NMS, top-k, pose-set analysis: :class:`~.config.AnalysisConfig`) only.

        With ``pose_stage`` (:mod:`.pose_stage`) the M hypotheses of every detection come from
        the crop pose stage (crop around the detected box, the detected class's slots,
        allocentric rotation turned into the camera frame along the ray through the predicted
        object origin); the SSD's own pose branch is then not run."""
        self.config = config if config is not None else model.config
        differ = [
            f for f in ARCHITECTURE_FIELDS if getattr(self.config, f) != getattr(model.config, f)
        ]
        if differ:
            raise ValueError(
                f"config differs from the model's in architecture fields {differ}; allowed: "
                "differences in its analysis settings (EstimatorConfig.analysis) only"
            )
        self.model = model.eval()
        self.pose_stage = pose_stage.eval() if pose_stage is not None else None
        if pose_stage is not None and pose_stage.config.num_classes != self.config.num_classes:
            raise ValueError(
                f"pose_stage has {pose_stage.config.num_classes} classes, the detector "
                f"{self.config.num_classes}; allowed: equal"
            )
        # CPU copies for decoding, whatever device the networks run on.
        self._anchors = model.anchors.cpu()
        self._depth_anchor_m = model.depth_anchor_m().cpu()

    @property
    def device(self) -> torch.device:
        """Where the networks run."""
        return self.model.anchors.device

    def to(self, device: str | torch.device) -> Estimator:
        """Move the networks to ``device`` (``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"auto"`` or a
        ``torch.device``) in place and return ``self``. Estimators made by :meth:`replace`
        share the networks, so they move too.

        Raises:
            ValueError: a device that is misspelt or not available here (the message lists the
                available ones).
        """
        if isinstance(device, torch.device) and device.type not in ("cpu", "cuda"):
            raise ValueError(f"device={str(device)!r}; allowed: 'auto', 'cpu', 'cuda', 'cuda:N'")
        dev = resolve_device(str(device))
        if dev != self.device:
            self.model.to(dev)
            if self.pose_stage is not None:
                self.pose_stage.to(dev)
        return self

    def replace(self, analysis: AnalysisConfig | None = None, **changes: Any) -> Estimator:
        """The same networks with other analysis settings (:class:`~.config.AnalysisConfig`),
        e.g. ``est.replace(score_threshold=0.3, ambiguity_threshold=0.15)``, or
        ``est.replace(analysis=other_analysis)``; ``changes`` apply on top of ``analysis``
        (default: this estimator's) and are validated together.

        Raises:
            ValueError: an architecture field (the weights depend on it: retrain instead), an
                unknown name, or settings that are invalid together (the message says which).
        """
        base = self.config.analysis if analysis is None else analysis
        if not isinstance(base, AnalysisConfig):
            raise ValueError(f"analysis={base!r}; allowed: an AnalysisConfig or None")
        arch = sorted(set(changes) & set(ARCHITECTURE_FIELDS))
        if arch:
            raise ValueError(
                f"cannot replace {arch}: architecture fields, which the weights depend on "
                f"(retrain instead); allowed: the analysis settings {list(ANALYSIS_FIELDS)}"
            )
        unknown = sorted(set(changes) - set(ANALYSIS_FIELDS))
        if unknown:
            raise ValueError(
                f"cannot replace {unknown}: not EstimatorConfig fields; allowed: the analysis "
                f"settings {list(ANALYSIS_FIELDS)}"
            )
        return Estimator(
            self.model,
            dataclasses.replace(self.config, analysis=base.replace(**changes)),
            pose_stage=self.pose_stage,
        )

    @property
    def num_hypotheses(self) -> int:
        """M, hypotheses per detection (the pose stage's when there is one)."""
        if self.pose_stage is not None:
            return self.pose_stage.config.num_hypotheses
        return self.config.num_hypotheses

    @property
    def class_names(self) -> tuple[str, ...]:
        """Class names, index = ``class_id``."""
        return self.config.class_names

    def _check_images(self, images: np.ndarray) -> tuple[np.ndarray, bool]:
        s = self.config.image_size
        if not isinstance(images, np.ndarray):
            raise ValueError(
                f"images is a {type(images).__name__}; allowed: a numpy uint8 array "
                f"(H, W, 3) or (B, H, W, 3) with H = W = {s}"
            )
        if images.dtype != np.uint8:
            raise ValueError(f"images has dtype {images.dtype}; allowed: uint8 RGB")
        single = images.ndim == 3
        batch = images[None] if single else images
        if batch.ndim != 4 or batch.shape[1:] != (s, s, 3) or batch.shape[0] == 0:
            raise ValueError(
                f"images has shape {images.shape}; allowed: ({s}, {s}, 3) or (B, {s}, {s}, 3) "
                "with B >= 1 (the estimator's image_size)"
            )
        return batch, single

    def forward(self, images: np.ndarray) -> ModelOutput:
        """Dense network outputs of ``(B, H, W, 3)`` uint8 images (no decoding)."""
        batch, _ = self._check_images(images)
        dev = self.device
        with torch.inference_mode(), fixed_threads(self.num_threads):
            x = preprocess(torch.from_numpy(np.ascontiguousarray(batch)).to(dev))
            out = self.model(in_memory_format_of(self.model, x))
        if dev.type == "cpu":
            return out
        return ModelOutput(*(t.cpu() for t in out))

    def detect(
        self,
        images: np.ndarray,
        K: np.ndarray | None = None,
        per_image: int | None = None,
        roi_renderer: RoiRenderer | None = None,
    ) -> list[list[RawDetection]]:
        """Detections with their M pose hypotheses.

        Args:
            images: ``(H, W, 3)`` or ``(B, H, W, 3)`` uint8 RGB, ``H = W = image_size``.
            K: ``(3, 3)`` or ``(B, 3, 3)`` OpenCV intrinsics; required with a pose stage (its
                rotations are relative to the viewing ray and its depth prior uses ``fx``).
            per_image: keep only this many of each image's most confident detections (and
                compute no hypotheses for the rest); None keeps ``max_detections``.
            roi_renderer: required with a pose stage that crops region-of-interest renders
                (:attr:`roi_size` > 0; :data:`RoiRenderer`); ignored otherwise.

        Returns:
            Per image (one list even for a single image), detections by decreasing score.
        """
        batch, _ = self._check_images(images)
        model, cfg, dev = self.model, self.config, self.device
        with torch.inference_mode(), fixed_threads(self.num_threads):
            x, feats, cand = self._candidates(batch, per_image)
            if self.pose_stage is not None:
                quats, depths = self._pose_stage_hypotheses(
                    x, cand, self._intrinsics(K, len(x)), roi_renderer
                )
            else:
                # Only the kept anchors need their 5 M pose outputs (MultiHypothesisSSD.pose_at).
                quats, depth_enc = model.pose_at(
                    feats, cand.image_index.to(dev), cand.anchor_index.to(dev)
                )
                quats, depth_enc = quats.cpu(), depth_enc.cpu()
                depths = self._depth_anchor_m[cand.anchor_index][:, None] * torch.exp(
                    depth_enc * cfg.depth_variance
                )
        return _to_detections(cand, quats, depths, batch.shape[0])

    def _candidates(
        self, batch: np.ndarray, per_image: int | None
    ) -> tuple[torch.Tensor, list[torch.Tensor], Candidates]:
        """The preprocessed images, the detector's head features and the decoded candidates
        (thresholded, NMS, ``per_image`` most confident per image) of a checked batch; called
        under inference mode with the estimator's threads."""
        model, cfg, dev = self.model, self.config, self.device
        x = preprocess(torch.from_numpy(np.ascontiguousarray(batch)).to(dev))
        feats = model.head_features(in_memory_format_of(model, x))
        det = [
            pred(f).permute(0, 2, 3, 1).reshape(x.shape[0], -1, model.num_det)
            for f, pred in zip(feats, model.det_predictors, strict=True)
        ]
        # Decoding runs on the CPU (the .cpu() calls are no-ops there): the dense outputs
        # are small, and NMS over a few candidates gains nothing on a GPU.
        d = torch.cat(det, dim=1).cpu()
        c1 = cfg.num_classes + 1
        cand = select_candidates(
            d[..., :c1], d[..., c1 : c1 + 4], d[..., c1 + 4 : c1 + 6], self._anchors, cfg
        )
        if per_image is not None:
            cand = _first_per_image(cand, per_image)
        return x, feats, cand

    def detect_candidates(
        self, images: np.ndarray, per_image: int | None = None
    ) -> list[Candidates]:
        """The first half of :meth:`detect` for a pose stage that crops region-of-interest
        renders (:attr:`roi_size` > 0): each image's decoded detections, before their pose
        hypotheses, which :meth:`roi_hypotheses` computes where the image's scene can be
        rendered. A batched detection service runs the detector for many envs' images with it
        (:mod:`ambigrasp.envs.batched_perception`).

        Returns:
            Per image, its :class:`Candidates` (``image_index`` all 0: each its own batch).

        Raises:
            ValueError: this estimator's hypotheses do not come from region-of-interest
                renders (:meth:`detect` computes them in one go).
        """
        if not self.roi_size:
            raise ValueError(
                "detect_candidates() is the detector half of a region-of-interest pose stage "
                f"(roi_size > 0); this estimator has roi_size={self.roi_size}; allowed: "
                "detect() for estimators without one"
            )
        batch, _ = self._check_images(images)
        with torch.inference_mode(), fixed_threads(self.num_threads):
            _, _, cand = self._candidates(batch, per_image)
        out = []
        for i in range(batch.shape[0]):
            keep = cand.image_index == i
            fields = [f[keep] for f in cand]
            fields[0] = torch.zeros_like(fields[0])
            out.append(Candidates(*fields))
        return out

    def roi_hypotheses(
        self, cand: Candidates, K: np.ndarray, roi_renderer: RoiRenderer
    ) -> list[RawDetection]:
        """The second half of :meth:`detect` for a region-of-interest pose stage: the M pose
        hypotheses of one image's candidates (:meth:`detect_candidates`), from renders of
        their windows by ``roi_renderer``; what :meth:`detect` gives for that image, up to the
        rounding of the detector's batch."""
        if not self.roi_size:
            raise ValueError(
                f"roi_hypotheses() needs a region-of-interest pose stage (roi_size > 0); this "
                f"estimator has roi_size={self.roi_size}; allowed: detect()"
            )
        if not isinstance(cand, Candidates) or (
            cand.image_index.numel() and int(cand.image_index.max()) != 0
        ):
            raise ValueError(
                f"cand must be one image's Candidates (image_index all 0), got {type(cand).__name__}"
            )
        with torch.inference_mode(), fixed_threads(self.num_threads):
            # The window renders replace the image: the pose stage needs no image tensor.
            quats, depths = self._pose_stage_hypotheses(
                None, cand, self._intrinsics(K, 1), roi_renderer
            )
        return _to_detections(cand, quats, depths, 1)[0]

    @staticmethod
    def _intrinsics(K: np.ndarray | None, b: int) -> torch.Tensor:
        if K is None:
            raise ValueError(
                "this estimator has a crop pose stage, whose rotations are relative to the "
                "viewing ray: detect() needs K; allowed: a (3, 3) or (B, 3, 3) intrinsics array"
            )
        k = np.asarray(K, dtype=np.float64)
        if k.shape == (3, 3):
            k = np.broadcast_to(k, (b, 3, 3))
        if k.shape != (b, 3, 3) or not np.all(np.isfinite(k)):
            raise ValueError(
                f"K has shape {np.shape(K)}; allowed: finite (3, 3) or ({b}, 3, 3) for {b} images"
            )
        return torch.from_numpy(np.array(k))

    @property
    def roi_size(self) -> int:
        """Side of the region-of-interest renders the pose stage crops (0: none; it crops the
        perception image). With S > 0, :meth:`detect` needs a ``roi_renderer``."""
        return self.pose_stage.config.roi_size if self.pose_stage is not None else 0

    def _roi_crops(
        self, cand: Candidates, roi_renderer: RoiRenderer | None, dev: torch.device
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The pose stage's crops from region-of-interest renders of the candidates' windows,
        and the boxes' larger sides in image pixels (for the depth prior)."""
        stage = self.pose_stage
        assert stage is not None
        pc = stage.config
        if roi_renderer is None:
            raise ValueError(
                f"this estimator's pose stage crops region-of-interest renders (roi_size="
                f"{pc.roi_size}): detect() needs roi_renderer; allowed: a callable (image "
                "index (N,), windows (N, 4), size) -> (N, size, size, 3) uint8, e.g. "
                "SceneRenderer.rgb_windows of each image's scene"
            )
        boxes = cand.box_xyxy.to(torch.float64)
        n, s = boxes.shape[0], pc.roi_size
        windows = roi_windows(boxes, pc.context, pc.roi_margin)
        renders = roi_renderer(cand.image_index.numpy(), windows.numpy(), s)
        if (
            not isinstance(renders, np.ndarray)
            or renders.dtype != np.uint8
            or renders.shape != (n, s, s, 3)
        ):
            got = (type(renders).__name__, getattr(renders, "dtype", None), np.shape(renders))
            raise ValueError(
                f"roi_renderer returned {got}; allowed: uint8 ({n}, {s}, {s}, 3) (one render "
                "per window)"
            )
        rx = preprocess(torch.from_numpy(np.ascontiguousarray(renders)).to(dev))
        inner = roi_boxes(boxes, windows, s).to(rx.dtype).to(dev)
        crops, _ = crop_boxes(rx, torch.arange(n, device=dev), inner, pc.crop_size, pc.context)
        side = torch.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]).clamp(min=1.0)
        return crops, side.to(rx.dtype)

    def _pose_stage_hypotheses(
        self,
        x: torch.Tensor | None,
        cand: Candidates,
        K: torch.Tensor,
        roi_renderer: RoiRenderer | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Camera-frame ``(K, M, 4)`` hypotheses and ``(K, M)`` depths (m) of the candidates
        from the crop pose stage: crops and the network on ``x``'s device (this estimator's
        for a region-of-interest stage, which crops window renders and takes ``x=None``), the
        rest (CPU candidates and ``K``) on the CPU."""
        stage = self.pose_stage
        assert stage is not None
        pc = stage.config
        if x is None and not pc.roi_size:
            raise ValueError(
                "x=None is for a region-of-interest pose stage (roi_size > 0); this one crops "
                "the preprocessed images: allowed: a (B, 3, H, W) tensor"
            )
        dev = self.device if x is None else x.device
        m = pc.num_hypotheses
        if pc.roi_size:
            if cand.box_xyxy.shape[0] == 0:
                return torch.zeros(0, m, 4), torch.zeros(0, m)
            crops, side = self._roi_crops(cand, roi_renderer, dev)
        else:
            assert x is not None
            crops, side = crop_boxes(
                x, cand.image_index.to(dev), cand.box_xyxy.to(dev), pc.crop_size, pc.context
            )
            if crops.shape[0] == 0:
                return torch.zeros(0, m, 4, dtype=x.dtype), torch.zeros(0, m, dtype=x.dtype)
        crops = in_memory_format_of(stage, crops)
        q_allo, d_enc, logits = stage(crops, cand.class_id.to(dev), with_scores=True)
        q_allo, d_enc, side = q_allo.cpu(), d_enc.cpu(), side.cpu()
        if pc.slot_scores:
            # The M hypotheses are drawn from the slots by their learned weights.
            q_allo, d_enc = resample_slots(q_allo, d_enc, logits.cpu())
        k = K[cand.image_index]
        quats = to_camera(k, cand.center_px, q_allo, pc.allocentric)
        prior = box_depth_prior_m(k[:, 0, 0].to(side.dtype), side, pc.size_reference_m)
        return quats, prior[:, None] * torch.exp(d_enc * pc.depth_variance)

    def analyze(
        self,
        detection: RawDetection,
        K: np.ndarray,
        mode_scorer: ModeScorer | None = None,
    ) -> PoseSet:
        """Algorithm 1's pose-set analysis (``poseset.analyze_hypotheses``) of one detection
        with this estimator's threshold, bandwidth, ``cluster_unambiguous`` and ambiguity
        test; camera frame."""
        from .poseset import analyze_hypotheses

        cfg = self.config.analysis
        return analyze_hypotheses(
            detection.quaternions,
            detection.depths_m,
            detection.center_px,
            K,
            threshold=cfg.ambiguity_threshold,
            bandwidth=cfg.meanshift_bandwidth,
            mode_scorer=mode_scorer,
            class_id=detection.class_id,
            score=detection.score,
            box_xyxy=detection.box_xyxy,
            cluster_unambiguous=cfg.cluster_unambiguous,
            ambiguity_test=cfg.ambiguity_test,
            equivalence_threshold=cfg.equivalence_threshold,
        )

    def perceive(
        self,
        images: np.ndarray,
        K: np.ndarray,
        mode_scorer: ModeScorer | Sequence[ModeScorer | None] | None = None,
    ) -> list[list[PoseSet]]:
        """Detections analysed into pose sets (Algorithm 1).

        Args:
            images: ``(H, W, 3)`` or ``(B, H, W, 3)`` uint8 RGB.
            K: ``(3, 3)`` intrinsics shared by all images, or ``(B, 3, 3)``; OpenCV convention,
                pixels of the network input.
            mode_scorer: passed to ``analyze_hypotheses`` (best mode by the edge check against
                renders); one callable for all images, or a sequence with one per image (a mode
                scorer usually needs its own image).

        Returns:
            Per image, one ``PoseSet`` per detection (see ``poseset.analyze_hypotheses``).
        """
        batch, _ = self._check_images(images)
        b = batch.shape[0]
        k = self._intrinsics(K, b).numpy()
        if mode_scorer is None or callable(mode_scorer):
            scorers: Sequence[ModeScorer | None] = [mode_scorer] * b
        else:
            scorers = list(mode_scorer)
            if len(scorers) != b:
                raise ValueError(
                    f"mode_scorer has {len(scorers)} entries; allowed: one callable, or one "
                    f"per image ({b})"
                )
        results: list[list[PoseSet]] = []
        for i, dets in enumerate(self.detect(batch, k)):
            results.append([self.analyze(d, k[i], scorers[i]) for d in dets])
        return results


def _first_per_image(cand: Candidates, k: int) -> Candidates:
    """The first ``k`` candidates of each image (they come grouped by image, by score)."""
    if k < 1:
        raise ValueError(f"per_image={k!r}; allowed: an integer >= 1 or None")
    idx = cand.image_index
    if idx.numel() == 0:
        return cand
    start = torch.ones_like(idx, dtype=torch.bool)
    start[1:] = idx[1:] != idx[:-1]
    first = torch.nonzero(start).squeeze(1)
    group = torch.cumsum(start.long(), 0) - 1
    rank = torch.arange(idx.numel()) - first[group]
    keep = rank < k
    return Candidates(*(f[keep] for f in cand))


def _to_detections(
    cand: Candidates, quats: torch.Tensor, depths: torch.Tensor, batch: int
) -> list[list[RawDetection]]:
    out: list[list[RawDetection]] = [[] for _ in range(batch)]
    image_index = cand.image_index.tolist()
    class_id = cand.class_id.tolist()
    score = cand.score.tolist()
    boxes = cand.box_xyxy.numpy().astype(np.float32)
    centers = cand.center_px.numpy().astype(np.float32)
    q = quats.numpy().astype(np.float32)
    dm = depths.numpy().astype(np.float32)
    for j, i in enumerate(image_index):
        out[i].append(
            RawDetection(
                class_id=int(class_id[j]),
                score=float(score[j]),
                box_xyxy=boxes[j],
                center_px=centers[j],
                quaternions=q[j],
                depths_m=dm[j],
            )
        )
    return out
