"""The multi-hypothesis SSD detector and pose estimator (Manhardt et al., ICCV 2019, Sec. 3.2).

Per anchor the network predicts C + 1 class logits (index 0 is background), 4 SSD box offsets,
2 offsets of the projected object origin from the anchor centre, and M pose hypotheses of
P = 5 values each: an explicitly normalised quaternion (w-x-y-z, rotation object -> camera,
OpenCV camera frame) and a depth.

Two documented departures from the paper, both for a small CPU budget:

* The backbone is a small plain CNN trained from scratch (no pretrained InceptionV4 exists
  here), with a light top-down pathway so that the finest map sees context.
* Translation: the paper back-projects the 2-D box centre. The projection of the object origin
  is generally not the box centre (perspective, asymmetric shapes, occlusion), so two extra
  outputs regress the projected origin ``centers_px`` with SSD's centre encoding (variance 0.1).
  Back-projecting that point with the predicted depth gives the translation.

Depth is encoded relative to the anchor: an object of a fixed size at depth ``d`` appears with a
size proportional to ``1 / d``, so the anchor size gives a prior
``d_anchor = depth_reference_m * depth_reference_px / sqrt(w_anchor * h_anchor)`` and the net
predicts ``t_d = log(depth / d_anchor) / depth_variance``. The loss is smooth-L1 on ``t_d``
(Eq. 10's depth term, in this encoding), so depth errors are relative, as the apparent size is.

Input size: 128 x 128 RGB. CPU cost grows with the pixel count (a 1.2M-parameter CNN measured
6.5 ms per image at 128 px and 3 ms at 64 px on these machines); at 64 px a 5 cm object 0.5 m
away spans only ~10 px, too few for its in-plane orientation and for 2-D detection of several
objects, while 128 px gives ~20 px at the same distance and still fits the 10 ms budget of
CNN + Algorithm 1 with this backbone.
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple, cast

import torch
import torch.nn.functional as F
from torch import nn

from .anchors import generate_anchors

# The configs live in the torch-free :mod:`.config`; imported from here as well.
from .config import (
    ANALYSIS_FIELDS,
    ARCHITECTURE_FIELDS,
    DEFAULT_POSE_HIDDEN,
    MODE_CHECKS,
    AnalysisConfig,
    EstimatorConfig,
    ModeCheckName,
)

__all__ = [
    "ANALYSIS_FIELDS",
    "ARCHITECTURE_FIELDS",
    "DEFAULT_POSE_HIDDEN",
    "MODE_CHECKS",
    "AnalysisConfig",
    "EstimatorConfig",
    "ModeCheckName",
    "ModelOutput",
    "MultiHypothesisSSD",
    "preprocess",
]


class ModelOutput(NamedTuple):
    """Dense per-anchor outputs for a batch of B images and A anchors."""

    logits: torch.Tensor
    """(B, A, C + 1) class logits, index 0 = background."""
    box_offsets: torch.Tensor
    """(B, A, 4) SSD box offsets (see :func:`.anchors.encode_boxes`)."""
    center_offsets: torch.Tensor
    """(B, A, 2) offsets of the projected object origin (see :func:`.anchors.encode_centers`)."""
    quaternions: torch.Tensor
    """(B, A, M, 4) unit quaternions w-x-y-z, object -> camera (OpenCV), either hemisphere;
    (P, M, 4) for the anchors selected by ``pose_index`` (see :meth:`MultiHypothesisSSD.forward`)."""
    depth_offsets: torch.Tensor
    """(B, A, M) encoded log-depths ``log(depth / d_anchor) / depth_variance``; (P, M) when
    selected."""


def preprocess(images: torch.Tensor) -> torch.Tensor:
    """``(B, H, W, 3)`` uint8 RGB -> ``(B, 3, H, W)`` float32 in [-1, 1] (the network input)."""
    return images.permute(0, 3, 1, 2).to(torch.float32).mul_(2.0 / 255.0).sub_(1.0)


def _conv_bn(c_in: int, c_out: int, stride: int = 1, kernel: int = 3) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=kernel // 2, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class MultiHypothesisSSD(nn.Module):
    """Small SSD-style detector with M pose hypotheses per anchor.

    Backbone: a strided 3x3 stem, then one stage per further entry of ``widths`` (a strided and a
    plain 3x3 conv, BatchNorm, ReLU). The last ``len(anchor_sizes)`` stages feed a top-down
    pathway (1x1 laterals + nearest upsampling, as FPN), then per level a 3x3 conv and two 1x1
    predictors: detection (C + 1 + 4 + 2 per anchor) and pose (5 M per anchor). With
    ``config.pose_hidden`` the pose predictor reads the cell's features through that many
    1x1 conv + ReLU layers (a per-cell MLP, shared by the anchor shapes of a level) instead of
    directly: a linear read-out of this small backbone's 64 features cannot express an
    object's rotation over all views (a linear probe on the features of a model trained with
    the linear head: median error 95 deg on the asymmetric bracket, against 44 deg for an MLP,
    ``benchmarks/pose_probe.py``), so each hypothesis slot of a linear head is right only on
    the views it wins.

    Input: ``(B, 3, H, W)`` from :func:`preprocess`. Output: :class:`ModelOutput`.
    """

    anchors: torch.Tensor
    """(A, 4) cxcywh anchors, pixels (a non-persistent buffer)."""

    def __init__(self, config: EstimatorConfig) -> None:
        super().__init__()
        self.config = config
        w = config.widths
        stages: list[nn.Module] = [_conv_bn(3, w[0], stride=2)]
        for c_in, c_out in itertools.pairwise(w):
            stages.append(nn.Sequential(_conv_bn(c_in, c_out, stride=2), _conv_bn(c_out, c_out)))
        self.stages = nn.ModuleList(stages)
        num_levels = len(config.anchor_sizes)
        level_widths = w[-num_levels:]
        h = config.head_width
        self.laterals = nn.ModuleList(nn.Conv2d(c, h, 1) for c in level_widths)
        self.heads = nn.ModuleList(_conv_bn(h, h) for _ in level_widths)
        self.num_det = config.num_classes + 1 + 4 + 2
        self.num_pose = 5 * config.num_hypotheses
        self.det_predictors = nn.ModuleList(
            nn.Conv2d(h, a * self.num_det, 1) for a in config.anchors_per_cell
        )
        pose_in = config.pose_hidden[-1] if config.pose_hidden else h
        self.pose_hidden = nn.ModuleList(
            nn.ModuleList(
                nn.Conv2d(c_in, c_out, 1)
                for c_in, c_out in itertools.pairwise((h, *config.pose_hidden))
            )
            for _ in level_widths
        )
        self.pose_predictors = nn.ModuleList(
            nn.Conv2d(pose_in, a * self.num_pose, 1) for a in config.anchors_per_cell
        )
        self.register_buffer(
            "anchors",
            generate_anchors(
                config.image_size, config.strides, config.anchor_sizes, config.aspect_ratios
            ),
            persistent=False,
        )
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        # Background prior 0.99 so the untrained net does not flood the loss with false
        # positives (as RetinaNet); the pose predictors start small and near-random.
        prior = math.log(0.99 * self.config.num_classes / 0.01)
        for pred, a in zip(self.det_predictors, self.config.anchors_per_cell, strict=True):
            assert isinstance(pred, nn.Conv2d) and pred.bias is not None
            nn.init.normal_(pred.weight, std=0.01)
            bias = pred.bias.detach().view(a, self.num_det)
            bias[:, 0] = prior
        for pred in self.pose_predictors:
            assert isinstance(pred, nn.Conv2d) and pred.bias is not None
            nn.init.normal_(pred.weight, std=0.01)
            nn.init.normal_(pred.bias, std=1.0)

    def head_features(self, x: torch.Tensor) -> list[torch.Tensor]:
        """``(B, 3, H, W)`` -> per level ``(B, head_width, H_l, W_l)`` head features."""
        feats: list[torch.Tensor] = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        feats = feats[-len(self.laterals) :]
        tops: list[torch.Tensor] = []
        top: torch.Tensor | None = None
        for lateral, f in zip(reversed(self.laterals), reversed(feats), strict=True):
            y = lateral(f)
            if top is not None:
                y = y + F.interpolate(top, size=y.shape[-2:], mode="nearest")
            top = y
            tops.append(y)
        return [head(t) for head, t in zip(self.heads, reversed(tops), strict=True)]

    def _pose_features(self, level: int, f: torch.Tensor) -> torch.Tensor:
        """The pose branch's hidden layers on a ``(B, h, H, W)`` map of ``level``."""
        for conv in cast(nn.ModuleList, self.pose_hidden[level]):
            f = F.relu(conv(f))
        return f

    def _pose_vectors(self, level: int, vec: torch.Tensor) -> torch.Tensor:
        """The same layers on ``(K, h)`` cell features (a 1x1 conv is a linear map per cell)."""
        for conv in cast(nn.ModuleList, self.pose_hidden[level]):
            assert isinstance(conv, nn.Conv2d)
            vec = F.relu(F.linear(vec, conv.weight.flatten(1), conv.bias))
        return vec

    def forward(
        self, x: torch.Tensor, pose_index: tuple[torch.Tensor, torch.Tensor] | None = None
    ) -> ModelOutput:
        """Run the network.

        Args:
            x: ``(B, 3, H, W)`` from :func:`preprocess`.
            pose_index: optional ``(image_index (P,), anchor_index (P,))``: compute the pose
                outputs of these anchors only (training needs them at the positive anchors
                alone, which saves most of the pose head's cost at large M).

        Returns:
            :class:`ModelOutput`; with ``pose_index`` its ``quaternions`` are ``(P, M, 4)`` and
            ``depth_offsets`` ``(P, M)``, in the order of ``pose_index``.
        """
        b = x.shape[0]
        m = self.config.num_hypotheses
        feats = self.head_features(x)
        det = [
            dp(f).permute(0, 2, 3, 1).reshape(b, -1, self.num_det)
            for f, dp in zip(feats, self.det_predictors, strict=True)
        ]
        d = torch.cat(det, dim=1)
        if pose_index is None:
            p = torch.cat(
                [
                    pp(self._pose_features(lv, f)).permute(0, 2, 3, 1).reshape(b, -1, m, 5)
                    for lv, (f, pp) in enumerate(zip(feats, self.pose_predictors, strict=True))
                ],
                dim=1,
            )
            quats, depth = F.normalize(p[..., :4], dim=-1, eps=1e-8), p[..., 4]
        else:
            quats, depth = self.pose_at(feats, *pose_index)
        c1 = self.config.num_classes + 1
        return ModelOutput(
            logits=d[..., :c1],
            box_offsets=d[..., c1 : c1 + 4],
            center_offsets=d[..., c1 + 4 : c1 + 6],
            quaternions=quats,
            depth_offsets=depth,
        )

    def pose_at(
        self, features: list[torch.Tensor], image_index: torch.Tensor, anchor_index: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Pose outputs of selected anchors only (the pose predictor is a 1x1 conv, i.e. a linear
        map of one cell's feature), which keeps inference cheap at large M.

        Args:
            features: :meth:`head_features` of the batch.
            image_index: ``(K,)`` int64 image of each selected anchor.
            anchor_index: ``(K,)`` int64 anchor index into :attr:`anchors`.

        Returns:
            ``(K, M, 4)`` unit quaternions (w-x-y-z) and ``(K, M)`` encoded log-depths.
        """
        m = self.config.num_hypotheses
        out = features[0].new_zeros(anchor_index.shape[0], 5 * m)
        start = 0
        for lv, (f, pp, a) in enumerate(
            zip(features, self.pose_predictors, self.config.anchors_per_cell, strict=True)
        ):
            stop = start + f.shape[-2] * f.shape[-1] * a
            # Every level enters the graph, even with no anchor selected, so that each
            # parameter gets a (zero) gradient -- DDP's reducer expects all of them.
            sel = torch.nonzero((anchor_index >= start) & (anchor_index < stop)).squeeze(1)
            local = anchor_index[sel] - start
            cell, shape = local // a, local % a
            vec = self._pose_vectors(lv, f.flatten(2)[image_index[sel], :, cell])  # (k_l, in)
            assert isinstance(pp, nn.Conv2d) and pp.bias is not None
            weight = pp.weight.view(a, self.num_pose, -1)[shape]  # (k_l, 5M, in)
            bias = pp.bias.view(a, self.num_pose)[shape]
            level_out = torch.bmm(weight, vec[:, :, None])[..., 0] + bias
            out = out.index_copy(0, sel, level_out)
            start = stop
        out = out.view(-1, m, 5)
        return F.normalize(out[..., :4], dim=-1, eps=1e-8), out[..., 4]

    def depth_anchor_m(self) -> torch.Tensor:
        """``(A,)`` depth prior of every anchor, metres (see the module docstring)."""
        wh = self.anchors[:, 2] * self.anchors[:, 3]
        cfg = self.config
        return cfg.depth_reference_m * cfg.depth_reference_px / torch.sqrt(wh)
