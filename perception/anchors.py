"""SSD anchors, box encoding, matching and non-maximum suppression (Liu et al., ECCV 2016).

Boxes are in pixels of the network input image: ``xyxy`` is (x_min, y_min, x_max, y_max) and
``cxcywh`` is (centre x, centre y, width, height), x to the right, y down. Anchors are
``cxcywh``. The offset encoding is SSD's, with variances (0.1, 0.2):

    t_xy = (c_box - c_anchor) / (wh_anchor * var_xy)
    t_wh = log(wh_box / wh_anchor) / var_wh

The same centre encoding is reused for the projected object origin (``centers_px``) and the
depth is encoded as ``log(depth / depth_anchor) / var_depth`` (see :mod:`.model`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

__all__ = [
    "batched_nms",
    "box_iou",
    "cxcywh_to_xyxy",
    "decode_boxes",
    "decode_centers",
    "encode_boxes",
    "encode_centers",
    "generate_anchors",
    "match_anchors",
    "nms",
    "xyxy_to_cxcywh",
]


def generate_anchors(
    image_size: int,
    strides: Sequence[int],
    sizes: Sequence[Sequence[float]],
    aspect_ratios: Sequence[float],
) -> torch.Tensor:
    """Anchors of every feature map, in the order the model's heads emit them.

    For a feature map of stride ``s`` (``image_size // s`` cells per side), every cell centre
    ``((i + 0.5) s, (j + 0.5) s)`` carries one square anchor per entry of ``sizes[k]`` and one
    anchor per aspect ratio ``r`` (width / height) with area ``g^2``, where ``g`` is the
    geometric mean of ``sizes[k]`` -- SSD's scheme with fewer boxes, to keep the heads cheap.

    Args:
        image_size: side of the square input image, pixels.
        strides: stride of each feature map, pixels.
        sizes: per feature map, the sides of its square anchors, pixels.
        aspect_ratios: extra anchor shapes (width / height), shared by all maps.

    Returns:
        ``(A, 4)`` float32 anchors ``cxcywh`` in pixels, ordered map by map, then row (y),
        column (x), then anchor shape (squares first, then aspect ratios).
    """
    if len(strides) != len(sizes):
        raise ValueError(
            f"strides has {len(strides)} entries but sizes has {len(sizes)}; one list of anchor "
            "sizes is needed per feature map"
        )
    out: list[torch.Tensor] = []
    for stride, level_sizes in zip(strides, sizes, strict=True):
        cells = image_size // stride
        shapes: list[tuple[float, float]] = [(float(s), float(s)) for s in level_sizes]
        g = math.exp(sum(math.log(s) for s in level_sizes) / len(level_sizes))
        shapes += [(g * math.sqrt(r), g / math.sqrt(r)) for r in aspect_ratios]
        wh = torch.tensor(shapes, dtype=torch.float32)  # (S, 2)
        centres = (torch.arange(cells, dtype=torch.float32) + 0.5) * stride
        cy, cx = torch.meshgrid(centres, centres, indexing="ij")
        cxy = torch.stack([cx, cy], dim=-1).reshape(-1, 1, 2).expand(-1, len(shapes), 2)
        level = torch.cat([cxy, wh.expand(cells * cells, -1, -1)], dim=-1)
        out.append(level.reshape(-1, 4))
    return torch.cat(out, dim=0)


def xyxy_to_cxcywh(boxes: torch.Tensor) -> torch.Tensor:
    """``(..., 4)`` xyxy -> ``(..., 4)`` cxcywh (pixels)."""
    xy0, xy1 = boxes[..., :2], boxes[..., 2:]
    return torch.cat([(xy0 + xy1) * 0.5, xy1 - xy0], dim=-1)


def cxcywh_to_xyxy(boxes: torch.Tensor) -> torch.Tensor:
    """``(..., 4)`` cxcywh -> ``(..., 4)`` xyxy (pixels)."""
    c, wh = boxes[..., :2], boxes[..., 2:]
    return torch.cat([c - wh * 0.5, c + wh * 0.5], dim=-1)


def encode_boxes(
    boxes_xyxy: torch.Tensor, anchors: torch.Tensor, variances: tuple[float, float]
) -> torch.Tensor:
    """SSD offsets of ``(..., 4)`` xyxy boxes against broadcastable ``(..., 4)`` cxcywh anchors."""
    b = xyxy_to_cxcywh(boxes_xyxy)
    t_xy = (b[..., :2] - anchors[..., :2]) / (anchors[..., 2:] * variances[0])
    t_wh = torch.log(b[..., 2:].clamp_min(1e-6) / anchors[..., 2:]) / variances[1]
    return torch.cat([t_xy, t_wh], dim=-1)


def decode_boxes(
    offsets: torch.Tensor, anchors: torch.Tensor, variances: tuple[float, float]
) -> torch.Tensor:
    """Inverse of :func:`encode_boxes`: ``(..., 4)`` offsets -> ``(..., 4)`` xyxy pixels.

    The size offset is clamped at ``log(1000) / var_wh`` so that an untrained network cannot
    overflow ``exp``.
    """
    c = anchors[..., :2] + offsets[..., :2] * variances[0] * anchors[..., 2:]
    wh = anchors[..., 2:] * torch.exp((offsets[..., 2:] * variances[1]).clamp(max=math.log(1e3)))
    return cxcywh_to_xyxy(torch.cat([c, wh], dim=-1))


def encode_centers(
    centers_px: torch.Tensor, anchors: torch.Tensor, variance: float
) -> torch.Tensor:
    """Offset of ``(..., 2)`` pixel points from the anchor centres, as SSD's centre term."""
    return (centers_px - anchors[..., :2]) / (anchors[..., 2:] * variance)


def decode_centers(offsets: torch.Tensor, anchors: torch.Tensor, variance: float) -> torch.Tensor:
    """Inverse of :func:`encode_centers`: ``(..., 2)`` offsets -> ``(..., 2)`` pixels."""
    return anchors[..., :2] + offsets * variance * anchors[..., 2:]


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise IoU of ``(N, 4)`` and ``(K, 4)`` xyxy boxes -> ``(N, K)``; empty boxes give 0."""
    area_a = (a[:, 2] - a[:, 0]).clamp_min(0) * (a[:, 3] - a[:, 1]).clamp_min(0)
    area_b = (b[:, 2] - b[:, 0]).clamp_min(0) * (b[:, 3] - b[:, 1]).clamp_min(0)
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp_min(0).prod(dim=-1)
    union = area_a[:, None] + area_b[None, :] - inter
    return torch.where(union > 0, inter / union.clamp_min(1e-12), torch.zeros_like(inter))


def match_anchors(
    gt_boxes_xyxy: torch.Tensor, anchors_xyxy: torch.Tensor, iou_threshold: float
) -> torch.Tensor:
    """SSD matching: every anchor takes the ground-truth box it overlaps most if that IoU is at
    least ``iou_threshold``; every ground-truth box also claims its best anchor, so no object
    goes unmatched.

    Args:
        gt_boxes_xyxy: ``(N, 4)`` ground-truth boxes, pixels.
        anchors_xyxy: ``(A, 4)`` anchors as xyxy, pixels.
        iou_threshold: minimum IoU of a positive anchor.

    Returns:
        ``(A,)`` int64 index of the matched ground-truth box, -1 for background.
    """
    num_anchors = anchors_xyxy.shape[0]
    if gt_boxes_xyxy.shape[0] == 0:
        return torch.full((num_anchors,), -1, dtype=torch.int64)
    iou = box_iou(gt_boxes_xyxy, anchors_xyxy)  # (N, A)
    best_iou, best_gt = iou.max(dim=0)
    matched = torch.where(best_iou >= iou_threshold, best_gt, torch.full_like(best_gt, -1))
    best_anchor = iou.argmax(dim=1)  # (N,)
    # Later objects win a contested anchor, as in the reference SSD implementation.
    matched[best_anchor] = torch.arange(gt_boxes_xyxy.shape[0], dtype=torch.int64)
    return matched


def nms(boxes_xyxy: torch.Tensor, scores: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Greedy non-maximum suppression.

    Args:
        boxes_xyxy: ``(N, 4)`` boxes, pixels.
        scores: ``(N,)`` scores; higher is kept first (ties keep the lower index first).
        iou_threshold: a box is suppressed when its IoU with a kept box exceeds this.

    Returns:
        ``(K,)`` int64 indices of the kept boxes, by decreasing score.
    """
    if boxes_xyxy.shape[0] == 0:
        return torch.zeros(0, dtype=torch.int64)
    order = torch.sort(scores, descending=True, stable=True).indices
    iou = box_iou(boxes_xyxy[order], boxes_xyxy[order])
    over = (iou > iou_threshold).numpy()
    suppressed = np.zeros(order.shape[0], dtype=bool)
    keep: list[int] = []
    for i in range(order.shape[0]):
        if suppressed[i]:
            continue
        keep.append(i)
        suppressed |= over[i]
    return order[torch.tensor(keep, dtype=torch.int64)]


def batched_nms(
    boxes_xyxy: torch.Tensor, scores: torch.Tensor, classes: torch.Tensor, iou_threshold: float
) -> torch.Tensor:
    """Class-wise NMS: boxes of different ``classes`` never suppress each other.

    Implemented by shifting each class's boxes by a class-dependent offset larger than every
    coordinate, so that boxes of different classes never overlap, then one :func:`nms`.

    Returns:
        ``(K,)`` int64 indices of the kept boxes, by decreasing score.
    """
    if boxes_xyxy.shape[0] == 0:
        return torch.zeros(0, dtype=torch.int64)
    span = boxes_xyxy.abs().max() * 2.0 + 1.0
    shifted = boxes_xyxy + (classes.to(boxes_xyxy.dtype) * span)[:, None]
    return nms(shifted, scores, iou_threshold)
