"""The object-centric pose stage: M pose hypotheses per detection, from a crop around its box.

Why a second stage (a recorded departure from the paper's single-shot SSD pose branch, Sec. 3.2):
the paper's claim that "the distribution collapses to a single outcome when the visual
appearance uniquely identifies just one valid pose" needs every hypothesis to be able to follow
the pose over all views, which Eq. 7's strong early pull then gathers onto one mode. The SSD's
per-anchor pose branch on our small CPU backbone could not (its M = 1 twin was 21.7 deg off on
the asymmetric bracket; the slots partitioned the yaw circle instead of following it, sigma_2
stayed at the uniform-SO(3) value 0.51). Three changes made the hypotheses collapse in the
experiments behind issue 15 (``shared/research/collapse``):

* **Object-centric crops.** Each detection box is cut out of the camera image (side
  ``context`` x its larger side, centred on it) and resampled to ``crop_size`` pixels, so the
  object fills the input at every distance.
* **Allocentric rotation.** The target is the rotation relative to the viewing ray through the
  projected object origin, ``q_allo = q_ray^-1 q_cam`` (``q_ray`` turns the optical axis onto
  that ray). Two objects that look the same from their rays have the same target wherever they
  sit in the frame (the ray is up to 19 deg off the optical axis here); the camera-frame
  rotation is ``q_ray q_allo``.
* **One set of M slots per class.** Slots shared by classes have to split between objects;
  the detected class picks its own M slots.

Depth follows the pinhole model: an object of extent ``size_reference_m`` at depth ``d`` spans
``fx * size_reference_m / d`` pixels, so the crop's box gives the prior
``d_box = fx * size_reference_m / box_side_px`` and the net predicts
``t_d = log(depth / d_box) / depth_variance`` per hypothesis (Eq. 10's depth term, relative,
as the SSD's).

Quaternions are w-x-y-z, unit, object -> camera in the OpenCV camera frame (x right, y down,
z forward). Everything here is torch; no MuJoCo.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "CropPoseNet",
    "PoseStageConfig",
    "allocentric_targets",
    "box_depth_prior_m",
    "check_roi_geometry",
    "crop_boxes",
    "quat_multiply_t",
    "ray_quaternions",
    "resample_slots",
    "roi_boxes",
    "roi_windows",
    "slot_weights",
    "to_camera",
]

_CONFIG_VERSION = 1


@dataclass(frozen=True)
class PoseStageConfig:
    """Architecture of the crop pose stage; stored in the checkpoint JSON (``pose_stage``)."""

    num_classes: int
    """Object classes C; each has its own M slots."""
    num_hypotheses: int = 30
    """M, hypotheses per detection (1 is the single-hypothesis baseline)."""
    crop_size: int = 64
    """Side of the square crop fed to the network, pixels (a multiple of 16)."""
    context: float = 1.25
    """Crop side = ``context`` x the larger side of the detection box."""
    widths: tuple[int, ...] = (32, 64, 128, 192)
    """Channels of the four backbone stages (each a strided and a plain 3x3 conv)."""
    reduce_width: int = 64
    """1x1 conv channels before the spatial features are flattened."""
    hidden: int = 256
    """Width of the two fully connected layers before the predictor."""
    size_reference_m: float = 0.1
    """Nominal object extent of the depth prior (see the module docstring)."""
    allocentric: bool = True
    """Rotations relative to the viewing ray (perspective renders, the default); False keeps
    camera-frame targets, for images drawn without perspective (the unit tests' toys)."""
    depth_variance: float = 0.2
    """Variance of the encoded log-depth."""
    roi_size: int = 0
    """0: crops are resampled from the perception image. S > 0: from a region-of-interest
    render (:func:`roi_windows`) of each box's window, drawn natively at S x S pixels (the
    pipeline renders it; a finer sensor's crop), so small cues (a printed mark) keep the
    pixels the perception image lacks."""
    roi_margin: float = 0.15
    """With ``roi_size``: the render's window is ``1 + 2 roi_margin`` times the crop's side,
    so that training's jittered crops (``box_jitter`` <= ``roi_margin``) stay inside it."""
    slot_scores: bool = False
    """A learned score per slot: the logit of the probability that it is the hypothesis
    nearest the truth (a softmax over the M slots, trained on the winner; multiple choice
    learning with scoring). The pipeline then resamples the M hypotheses by these weights
    (:func:`resample_slots`), so slots that do not explain this view drop out."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "widths", tuple(int(w) for w in self.widths))
        if not isinstance(self.num_classes, int) or self.num_classes < 1:
            raise ValueError(f"num_classes={self.num_classes!r}; allowed: an integer >= 1")
        if not isinstance(self.num_hypotheses, int) or not 1 <= self.num_hypotheses <= 256:
            raise ValueError(
                f"num_hypotheses={self.num_hypotheses!r}; allowed: an integer in [1, 256]"
            )
        if self.crop_size % 16 or not 16 <= self.crop_size <= 256:
            raise ValueError(
                f"crop_size={self.crop_size!r}; allowed: a multiple of 16 in [16, 256]"
            )
        if not 1.0 <= self.context <= 3.0:
            raise ValueError(f"context={self.context!r}; allowed: [1.0, 3.0]")
        if len(self.widths) != 4 or any(not 4 <= w <= 1024 for w in self.widths):
            raise ValueError(f"widths={self.widths!r}; allowed: 4 stage widths in [4, 1024]")
        for name in ("reduce_width", "hidden"):
            v = getattr(self, name)
            if not isinstance(v, int) or not 4 <= v <= 4096:
                raise ValueError(f"{name}={v!r}; allowed: an integer in [4, 4096]")
        if not 1e-3 <= self.size_reference_m <= 10.0:
            raise ValueError(f"size_reference_m={self.size_reference_m!r}; allowed: [1e-3, 10]")
        if not isinstance(self.allocentric, bool):
            raise ValueError(f"allocentric={self.allocentric!r}; allowed: True or False")
        if not 1e-3 <= self.depth_variance <= 10.0:
            raise ValueError(f"depth_variance={self.depth_variance!r}; allowed: [1e-3, 10]")
        check_roi_geometry(self.roi_size, self.roi_margin)
        if not isinstance(self.slot_scores, bool):
            raise ValueError(f"slot_scores={self.slot_scores!r}; allowed: True or False")

    @property
    def outputs_per_slot(self) -> int:
        """Predictor outputs per slot: quaternion (4), log-depth (1), score logit (0 or 1)."""
        return 5 + int(self.slot_scores)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict with a format version."""
        d = asdict(self)
        d["config_version"] = _CONFIG_VERSION
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PoseStageConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError naming them."""
        data = dict(data)
        version = data.pop("config_version", _CONFIG_VERSION)
        if version != _CONFIG_VERSION:
            raise ValueError(
                f"PoseStageConfig config_version={version!r}; allowed: {_CONFIG_VERSION}"
            )
        unknown = sorted(set(data) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(
                f"unknown PoseStageConfig keys {unknown}; allowed: "
                f"{sorted(cls.__dataclass_fields__)}"
            )
        if "widths" in data:
            data["widths"] = tuple(data["widths"])
        return cls(**data)


def _conv_bn(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class CropPoseNet(nn.Module):
    """Crop ``(N, 3, S, S)`` in [-1, 1] + class ``(N,)`` -> ``(N, M, 4)`` unit allocentric
    quaternions (w-x-y-z) and ``(N, M)`` encoded log-depths.

    Four stages (strided + plain 3x3 conv, BatchNorm, ReLU) take the crop to S/16, a 1x1 conv
    reduces the channels, the map is flattened (the layout of the object in the crop is what
    tells its rotation; global pooling would discard it), two fully connected layers follow,
    and one linear predictor gives ``C x M x P`` outputs of which the class's ``M x P`` are
    kept (P = 5, or 6 with ``slot_scores``: quaternion, log-depth, score logit). The predictor
    bias starts with std 1 so that the slots start spread over SO(3); score logits start at 0.
    """

    def __init__(self, config: PoseStageConfig) -> None:
        super().__init__()
        self.config = config
        w = config.widths
        layers: list[nn.Module] = []
        c_in = 3
        for c in w:
            layers += [_conv_bn(c_in, c, stride=2), _conv_bn(c, c)]
            c_in = c
        layers += [nn.Conv2d(c_in, config.reduce_width, 1), nn.ReLU(inplace=True)]
        self.features = nn.Sequential(*layers)
        cells = (config.crop_size // 16) ** 2
        self.mlp = nn.Sequential(
            nn.Flatten(),
            nn.Linear(config.reduce_width * cells, config.hidden),
            nn.ReLU(inplace=True),
            nn.Linear(config.hidden, config.hidden),
            nn.ReLU(inplace=True),
        )
        p = config.outputs_per_slot
        self.predictor = nn.Linear(config.hidden, config.num_classes * config.num_hypotheses * p)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        nn.init.normal_(self.predictor.weight, std=0.01)
        nn.init.normal_(self.predictor.bias, std=1.0)
        with torch.no_grad():
            # Depth offsets start at the box prior, score logits at 0 (uniform weights).
            self.predictor.bias.view(-1, p)[:, 4:] = 0.0

    def forward(
        self, crops: torch.Tensor, class_id: torch.Tensor, with_scores: bool = False
    ) -> tuple[torch.Tensor, ...]:
        """``(q, d)``, or ``(q, d, logits)`` with ``with_scores`` (``(N, M)`` score logits;
        zeros, i.e. uniform weights, without ``slot_scores``)."""
        cfg = self.config
        n = crops.shape[0]
        out = self.predictor(self.mlp(self.features(crops)))
        out = out.view(n, cfg.num_classes, cfg.num_hypotheses, cfg.outputs_per_slot)
        out = out[torch.arange(n, device=out.device), class_id]
        q = F.normalize(out[..., :4], dim=-1, eps=1e-8)
        if not with_scores:
            return q, out[..., 4]
        logits = out[..., 5] if cfg.slot_scores else torch.zeros_like(out[..., 4])
        return q, out[..., 4], logits


def slot_weights(logits: torch.Tensor) -> torch.Tensor:
    """``(N, M)`` score logits -> the slots' mixture weights (softmax over M, float64)."""
    return torch.softmax(logits.to(torch.float64), dim=-1)


def resample_slots(
    quaternions: torch.Tensor, depths: torch.Tensor, logits: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """M hypotheses drawn from the slots by their weights: deterministic systematic
    resampling (positions ``(k + 1/2) / M`` on the weights' cumulative sum), so a slot of
    weight w appears about ``w M`` times and slots below ``1 / (2M)`` may vanish.

    Args:
        quaternions: ``(N, M, 4)``; depths: ``(N, M)``; logits: ``(N, M)`` score logits.

    Returns:
        ``(N, M, 4)`` and ``(N, M)``, the drawn slots in slot order.
    """
    n, m = logits.shape
    if n == 0:
        return quaternions, depths
    cum = torch.cumsum(slot_weights(logits), dim=-1)
    positions = (torch.arange(m, dtype=torch.float64, device=cum.device) + 0.5) / m
    idx = torch.searchsorted(cum, positions.expand(n, m).contiguous()).clamp(max=m - 1)
    idx = idx.to(quaternions.device)
    q = torch.gather(quaternions, 1, idx[..., None].expand(n, m, 4))
    return q, torch.gather(depths, 1, idx)


def crop_boxes(
    images: torch.Tensor,
    image_index: torch.Tensor,
    boxes_xyxy: torch.Tensor,
    crop_size: int,
    context: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Square crops around boxes, bilinearly resampled (zeros outside the image).

    Args:
        images: ``(B, 3, H, W)`` float network input (see ``model.preprocess``).
        image_index: ``(N,)`` int64 image of each box.
        boxes_xyxy: ``(N, 4)`` boxes, pixels of ``images``.
        crop_size: output side, pixels.
        context: crop side = ``context`` x the larger box side.

    Returns:
        ``(N, 3, crop_size, crop_size)`` crops and ``(N,)`` larger box sides, pixels.
    """
    n = boxes_xyxy.shape[0]
    h, w = images.shape[-2:]
    if n == 0:
        empty = images.new_zeros(0, images.shape[1], crop_size, crop_size)
        return empty, images.new_zeros(0)
    boxes = boxes_xyxy.to(images.dtype)
    cx = 0.5 * (boxes[:, 0] + boxes[:, 2])
    cy = 0.5 * (boxes[:, 1] + boxes[:, 3])
    side = torch.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]).clamp(min=1.0)
    half = 0.5 * context * side
    # affine_grid works in normalised coordinates with align_corners=False: pixel edges at -1, 1.
    theta = images.new_zeros(n, 2, 3)
    theta[:, 0, 0] = 2.0 * half / w
    theta[:, 0, 2] = 2.0 * cx / w - 1.0
    theta[:, 1, 1] = 2.0 * half / h
    theta[:, 1, 2] = 2.0 * cy / h - 1.0
    grid = F.affine_grid(theta, [n, images.shape[1], crop_size, crop_size], align_corners=False)
    crops = F.grid_sample(
        images[image_index], grid, mode="bilinear", padding_mode="zeros", align_corners=False
    )
    return crops, side


def check_roi_geometry(roi_size: object, roi_margin: object) -> None:
    """ValueError naming the value unless ``roi_size`` is 0 or an int in [16, 512] and
    ``roi_margin`` a number in [0, 0.5] (the region-of-interest settings of
    :class:`PoseStageConfig` and of the dataset that feeds it)."""
    if isinstance(roi_size, bool) or not isinstance(roi_size, int):
        raise ValueError(f"roi_size={roi_size!r}; allowed: 0 or an integer in [16, 512]")
    if roi_size != 0 and not 16 <= roi_size <= 512:
        raise ValueError(f"roi_size={roi_size!r}; allowed: 0 or an integer in [16, 512]")
    if isinstance(roi_margin, bool) or not isinstance(roi_margin, (int, float)):
        raise ValueError(f"roi_margin={roi_margin!r}; allowed: a number in [0, 0.5]")
    if not 0.0 <= roi_margin <= 0.5:
        raise ValueError(f"roi_margin={roi_margin!r}; allowed: [0, 0.5]")


def roi_windows(boxes_xyxy: torch.Tensor, context: float, margin: float) -> torch.Tensor:
    """Square render windows ``(N, 4)`` x0, y0, x1, y1 (image pixels) around boxes: centred on
    each box, side ``context * (1 + 2 margin)`` x its larger side (at least 1 px), i.e. the
    crop :func:`crop_boxes` takes with ``context`` plus a ``margin`` of that side all round."""
    boxes = boxes_xyxy.to(torch.float64)
    cx = 0.5 * (boxes[:, 0] + boxes[:, 2])
    cy = 0.5 * (boxes[:, 1] + boxes[:, 3])
    side = torch.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]).clamp(min=1.0)
    half = 0.5 * float(context) * (1.0 + 2.0 * float(margin)) * side
    return torch.stack([cx - half, cy - half, cx + half, cy + half], dim=1)


def roi_boxes(boxes_xyxy: torch.Tensor, windows_xyxy: torch.Tensor, roi_size: int) -> torch.Tensor:
    """``boxes_xyxy`` (image pixels) in the pixels of their windows' ``roi_size`` renders."""
    w = windows_xyxy.to(boxes_xyxy.dtype)
    scale = float(roi_size) / (w[:, 2] - w[:, 0])
    origin = w[:, :2].repeat(1, 2)
    return (boxes_xyxy - origin) * scale[:, None]


def quat_multiply_t(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of ``(..., 4)`` w-x-y-z quaternions (broadcasting), torch."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def ray_quaternions(K: torch.Tensor, center_px: torch.Tensor) -> torch.Tensor:
    """``(N, 4)`` w-x-y-z rotations turning the optical axis (0, 0, 1) onto the viewing ray
    through ``center_px`` (the shortest such rotation, about an axis in the image plane).

    Args:
        K: ``(3, 3)`` or ``(N, 3, 3)`` OpenCV intrinsics.
        center_px: ``(N, 2)`` pixels.
    """
    k = K.to(torch.float64)
    c = center_px.to(torch.float64)
    if k.dim() == 2:
        k = k.expand(c.shape[0], 3, 3)
    x = (c[:, 0] - k[:, 0, 2] - k[:, 0, 1] * (c[:, 1] - k[:, 1, 2]) / k[:, 1, 1]) / k[:, 0, 0]
    y = (c[:, 1] - k[:, 1, 2]) / k[:, 1, 1]
    d = F.normalize(torch.stack([x, y, torch.ones_like(x)], dim=-1), dim=-1)
    # Half-way vector between z and d gives the quaternion (cos a/2, sin a/2 axis) directly.
    half = F.normalize(d + d.new_tensor([0.0, 0.0, 1.0]), dim=-1)
    w = half[:, 2]
    xyz = torch.linalg.cross(d.new_tensor([0.0, 0.0, 1.0]).expand_as(half), half, dim=-1)
    return torch.cat([w[:, None], xyz], dim=-1).to(center_px.dtype)


def box_depth_prior_m(
    fx: torch.Tensor, box_side_px: torch.Tensor, size_reference_m: float
) -> torch.Tensor:
    """Pinhole depth prior ``fx * size_reference_m / box_side_px``, metres (broadcasts)."""
    return fx * size_reference_m / box_side_px.clamp(min=1.0)


def allocentric_targets(
    K: torch.Tensor, center_px: torch.Tensor, quaternions: torch.Tensor, allocentric: bool = True
) -> torch.Tensor:
    """Camera-frame ``(N, 4)`` rotations -> allocentric ones, ``q_ray^-1 q_cam`` (unchanged
    with ``allocentric=False``)."""
    if not allocentric:
        return quaternions
    q_ray = ray_quaternions(K, center_px).to(quaternions.dtype)
    conj = q_ray * q_ray.new_tensor([1.0, -1.0, -1.0, -1.0])
    return quat_multiply_t(conj, quaternions)


def to_camera(
    K: torch.Tensor, center_px: torch.Tensor, q_allo: torch.Tensor, allocentric: bool = True
) -> torch.Tensor:
    """Allocentric ``(N, M, 4)`` hypotheses -> camera-frame ones, ``q_ray q_allo``
    (unchanged with ``allocentric=False``)."""
    if not allocentric:
        return q_allo
    q_ray = ray_quaternions(K, center_px).to(q_allo.dtype)
    return quat_multiply_t(q_ray[:, None, :], q_allo)
