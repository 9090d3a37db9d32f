"""Training loss of the multi-hypothesis detector (Manhardt et al., ICCV 2019, Sec. 3.2).

Per image (Eq. 8), over positive anchors Pos and hard-mined negatives Neg (3:1):

    L = sum_{Neg} L_class + sum_{Pos} (L_class + alpha L_fit + beta M(f(I), p)),

normalised by the number of positives, as SSD. ``L_fit`` is smooth-L1 on the SSD box offsets
and on the offsets of the projected object origin. The pose meta-loss ``M`` is the relaxed
winner-takes-all of Eq. 7 over the per-hypothesis loss of Eq. 10,

    L_j = arccos(2 <q_j, q'>^2 - 1) + lambda smoothL1(t_d,j - t_d'),

where ``t_d`` is the encoded log-depth (see :mod:`.model`). Quaternions are w-x-y-z; the
rotation term is invariant to the sign of either quaternion. Hypotheses dropout (supplement,
"Implementation Details") deactivates each hypothesis with probability p per image, never all.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

import torch
import torch.nn.functional as F

from .anchors import cxcywh_to_xyxy, encode_boxes, encode_centers, match_anchors
from .model import EstimatorConfig, ModelOutput

__all__ = [
    "EPSILON_MAX",
    "EncodedTargets",
    "LossSchedule",
    "LossTerms",
    "Target",
    "WTASchedule",
    "encode_targets",
    "hypothesis_dropout_mask",
    "loss_schedule",
    "meta_loss",
    "multi_hypothesis_loss",
    "rotation_angle",
    "winner_score_loss",
]

WTASchedule = Literal["relaxed", "annealed"]

_ACOS_CLAMP = 1.0 - 1e-6


class Target(NamedTuple):
    """Ground truth of one image (see :mod:`.data` for the sample contract)."""

    boxes: torch.Tensor
    """(N, 4) float32 xyxy pixels."""
    classes: torch.Tensor
    """(N,) int64 class index in [0, C)."""
    quaternions: torch.Tensor
    """(N, 4) float32 unit w-x-y-z, object -> camera (OpenCV)."""
    depths_m: torch.Tensor
    """(N,) float32 z of the object origin in the camera frame, metres."""
    centers_px: torch.Tensor
    """(N, 2) float32 projection of the object origin, pixels."""


class LossSchedule(NamedTuple):
    """Loss weights at one point of training."""

    epsilon: float
    """Relaxation weight of Eq. 7."""
    beta: float
    """Pose weight of Eq. 8."""
    top_k: int
    """Winners per target in the annealed (EWTA) schedule; 1 is plain winner-takes-all."""


class LossTerms(NamedTuple):
    """Loss of a batch; all but ``total`` are detached, per positive anchor."""

    total: torch.Tensor
    classification: torch.Tensor
    fit: torch.Tensor
    pose: torch.Tensor
    best_angle_rad: torch.Tensor
    """Mean over positives of the smallest hypothesis rotation error (radians)."""
    num_positives: int


@dataclass(frozen=True)
class EncodedTargets:
    """Anchor-level targets of a batch (B images, A anchors, P positive anchors in row-major
    (image, anchor) order)."""

    labels: torch.Tensor
    """(B, A) int64 class label per anchor, 0 = background, c + 1 = class c."""
    pos: torch.Tensor
    """(B, A) bool, positive anchors."""
    box: torch.Tensor
    """(P, 4) encoded box targets of the positives."""
    center: torch.Tensor
    """(P, 2) encoded object-origin targets."""
    quat: torch.Tensor
    """(P, 4) ground-truth quaternions (w-x-y-z)."""
    depth: torch.Tensor
    """(P,) encoded log-depth targets."""

    def pose_index(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(image_index (P,), anchor_index (P,))`` of the positives, for
        :meth:`~.model.MultiHypothesisSSD.forward`'s ``pose_index``."""
        idx = torch.nonzero(self.pos)
        return idx[:, 0], idx[:, 1]


EPSILON_MAX = 0.5
"""Largest relaxation weight: with two active hypotheses Eq. 7's winner weight
``1 - 2 eps`` reaches 0 there (both then weigh 1/2)."""


def loss_schedule(
    progress: float,
    num_hypotheses: int,
    wta: WTASchedule = "relaxed",
    epsilon_start: float = 0.05,
    epsilon_end: float = 0.01,
) -> LossSchedule:
    """Schedules of the supplement: epsilon decays linearly 0.05 -> 0.01 (by default; the
    endpoints are parameters) and beta rises linearly 3 -> 10 over training. For
    ``wta="annealed"`` (EWTA, Makansi et al., CVPR 2019) the number of winners halves
    geometrically from M to 1 over the first half of training.

    Args:
        progress: fraction of training done, in [0, 1].
        num_hypotheses: M.
        wta: ``"relaxed"`` (Eq. 7) or ``"annealed"``.
        epsilon_start, epsilon_end: relaxation weight at progress 0 and 1, in
            ``[0, EPSILON_MAX]``.
    """
    if not 0.0 <= progress <= 1.0:
        raise ValueError(f"progress={progress!r}; allowed: [0, 1]")
    if wta not in ("relaxed", "annealed"):
        raise ValueError(f"wta={wta!r}; allowed: 'relaxed', 'annealed'")
    for name, value in (("epsilon_start", epsilon_start), ("epsilon_end", epsilon_end)):
        if not 0.0 <= value <= EPSILON_MAX:
            raise ValueError(f"{name}={value!r}; allowed: [0, {EPSILON_MAX}]")
    epsilon = epsilon_start + (epsilon_end - epsilon_start) * progress
    beta = 3.0 + (10.0 - 3.0) * progress
    top_k = 1
    if wta == "annealed":
        top_k = max(1, round(num_hypotheses ** (1.0 - min(1.0, 2.0 * progress))))
    return LossSchedule(epsilon=epsilon, beta=beta, top_k=top_k)


def rotation_angle(q: torch.Tensor, q_ref: torch.Tensor) -> torch.Tensor:
    """Rotation angle between unit quaternions, ``arccos(2 <q, q'>^2 - 1)`` (Eq. 9), radians.

    Broadcasts over leading dims of ``(..., 4)`` inputs (w-x-y-z). The arccos argument is
    clamped to ``[-1 + 1e-6, 1 - 1e-6]`` so that the gradient stays finite when ``q = +-q'``.
    """
    dot = (q * q_ref).sum(dim=-1)
    return torch.acos((2.0 * dot * dot - 1.0).clamp(-_ACOS_CLAMP, _ACOS_CLAMP))


def hypothesis_dropout_mask(
    batch: int, num_hypotheses: int, p: float, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Hypotheses dropout: ``(batch, M)`` bool, True = active, each hypothesis dropped with
    probability ``p`` per image; an image whose draw drops all keeps one, chosen uniformly.
    """
    if not 0.0 <= p < 1.0:
        raise ValueError(f"hypothesis dropout p={p!r}; allowed: [0, 1)")
    keep = torch.rand(batch, num_hypotheses, generator=generator) >= p
    rescue = torch.randint(num_hypotheses, (batch,), generator=generator)
    none_kept = ~keep.any(dim=1)
    keep[none_kept, rescue[none_kept]] = True
    return keep


def meta_loss(
    losses: torch.Tensor,
    active: torch.Tensor,
    epsilon: float,
    wta: WTASchedule = "relaxed",
    top_k: int = 1,
    soft_scale: float = 0.0,
) -> torch.Tensor:
    """Meta-loss over hypotheses for each target.

    ``"relaxed"`` is Eq. 7 over the active hypotheses (M' of them):
    ``(1 - eps M'/(M'-1)) min_j L_j + eps/(M'-1) sum_j L_j``; with M' = 1 it is ``L_1``.
    With ``soft_scale`` s > 0 the winner term ``min_j L_j`` becomes ``sum_j r_j L_j``, the
    responsibilities ``r = softmax_j(-(L_j / s)^2 / 2)`` over the active hypotheses (no
    gradient; an EM E-step): every hypothesis within ~s of the target is pulled to it as the
    winner is, those far from it (at another pose the view allows) are not. s -> 0 gives
    Eq. 7 again. ``"annealed"`` averages the ``top_k`` smallest active losses (EWTA).

    Args:
        losses: ``(P, M)`` per-hypothesis losses L_j.
        active: ``(P, M)`` bool, at least one True per row.
        epsilon: relaxation weight in [0, 1).
        wta: schedule, see above.
        top_k: winners for ``"annealed"``.
        soft_scale: ``"relaxed"``: the responsibilities' scale s in the losses' units
            (radians for the rotation term); 0: the hard minimum (the paper).

    Returns:
        ``(P,)`` meta-loss per target.
    """
    if not soft_scale >= 0.0:
        raise ValueError(f"soft_scale={soft_scale!r}; allowed: >= 0 (0: the hard minimum)")
    inf = torch.full_like(losses, float("inf"))
    masked = torch.where(active, losses, inf)
    m_eff = active.sum(dim=1).to(losses.dtype)
    if wta == "annealed":
        k = min(top_k, losses.shape[1])
        smallest = torch.topk(masked, k, dim=1, largest=False).values
        valid = torch.isfinite(smallest)
        total = torch.where(valid, smallest, torch.zeros_like(smallest)).sum(dim=1)
        return total / valid.sum(dim=1).to(losses.dtype)
    if wta != "relaxed":
        raise ValueError(f"wta={wta!r}; allowed: 'relaxed', 'annealed'")
    if soft_scale > 0.0:
        with torch.no_grad():
            z2 = (masked / soft_scale).square()  # inactive: inf, so exp(-inf) = 0
            resp = torch.softmax(-0.5 * (z2 - z2.min(dim=1, keepdim=True).values), dim=1)
        best = (resp * torch.where(active, losses, torch.zeros_like(losses))).sum(dim=1)
    else:
        best = masked.min(dim=1).values
    summed = torch.where(active, losses, torch.zeros_like(losses)).sum(dim=1)
    single = m_eff <= 1
    denom = torch.where(single, torch.ones_like(m_eff), m_eff - 1.0)
    w_min = torch.where(single, torch.ones_like(m_eff), 1.0 - epsilon * m_eff / denom)
    w_sum = torch.where(single, torch.zeros_like(m_eff), epsilon / denom)
    return w_min * best + w_sum * summed


def winner_score_loss(losses: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of the slots' score logits on the winner, the hypothesis of least loss
    over all M (MCL with scoring): the softmax of the scores learns the probability that
    each slot is the one nearest the truth, i.e. the mixture weights of the hypotheses.

    Args:
        losses: ``(P, M)`` per-hypothesis losses (not differentiated through).
        logits: ``(P, M)`` score logits.

    Returns:
        ``()`` mean cross-entropy.
    """
    if losses.shape != logits.shape:
        raise ValueError(
            f"losses {tuple(losses.shape)} and logits {tuple(logits.shape)}; allowed: equal"
        )
    return F.cross_entropy(logits, losses.detach().argmin(dim=1))


def encode_targets(
    targets: Sequence[Target],
    anchors: torch.Tensor,
    depth_anchor_m: torch.Tensor,
    config: EstimatorConfig,
) -> EncodedTargets:
    """SSD matching (:func:`~.anchors.match_anchors`) and target encoding of a batch."""
    anchors_xyxy = cxcywh_to_xyxy(anchors)
    labels, box, center, quat, depth = [], [], [], [], []
    for t in targets:
        matched = match_anchors(t.boxes, anchors_xyxy, config.match_iou)
        pos = matched >= 0
        idx = matched[pos]
        lab = torch.zeros(anchors.shape[0], dtype=torch.int64, device=anchors.device)
        lab[pos] = t.classes[idx] + 1
        labels.append(lab)
        a = anchors[pos]
        box.append(encode_boxes(t.boxes[idx], a, config.box_variances))
        center.append(encode_centers(t.centers_px[idx], a, config.box_variances[0]))
        quat.append(t.quaternions[idx])
        depth.append(torch.log(t.depths_m[idx] / depth_anchor_m[pos]) / config.depth_variance)
    lab_all = torch.stack(labels)
    return EncodedTargets(
        labels=lab_all,
        pos=lab_all > 0,
        box=torch.cat(box),
        center=torch.cat(center),
        quat=torch.cat(quat),
        depth=torch.cat(depth),
    )


def multi_hypothesis_loss(
    output: ModelOutput,
    targets: Sequence[Target],
    anchors: torch.Tensor,
    depth_anchor_m: torch.Tensor,
    config: EstimatorConfig,
    schedule: LossSchedule,
    *,
    wta: WTASchedule = "relaxed",
    alpha: float = 1.0,
    lam: float = 3.0,
    dropout_p: float = 0.5,
    neg_pos_ratio: int = 3,
    generator: torch.Generator | None = None,
    encoded: EncodedTargets | None = None,
) -> LossTerms:
    """The full loss of Eq. 8 for a batch.

    Args:
        output: dense network outputs for B images.
        targets: B per-image ground truths.
        anchors: ``(A, 4)`` cxcywh anchors (pixels) matching ``output``.
        depth_anchor_m: ``(A,)`` depth prior of every anchor (metres).
        config: the estimator config (matching IoU, variances).
        schedule: epsilon, beta and top-k at this step (:func:`loss_schedule`).
        wta: meta-loss, ``"relaxed"`` (Eq. 7, default, as the paper) or ``"annealed"``.
        alpha: weight of the box fit (paper: 1).
        lam: weight of the depth term in Eq. 10 (paper: 3).
        dropout_p: hypotheses dropout probability (paper: 0.5; 0 disables, e.g. validation).
        neg_pos_ratio: hard negatives per positive (3, as SSD).
        generator: torch generator of the dropout draw (determinism).
        encoded: :func:`encode_targets` of ``targets`` when already computed -- required when
            ``output`` holds the pose of the positive anchors only (``pose_index``).
    """
    if len(targets) != output.logits.shape[0]:
        raise ValueError(
            f"{len(targets)} targets for a batch of {output.logits.shape[0]} images; allowed: "
            "one target per image"
        )
    enc = (
        encoded if encoded is not None else encode_targets(targets, anchors, depth_anchor_m, config)
    )
    b, a, _ = output.logits.shape
    num_pos_img = enc.pos.sum(dim=1)
    num_pos = int(num_pos_img.sum())
    norm = float(max(num_pos, 1))

    # Classification with hard negative mining: per image keep the neg_pos_ratio * max(P, 1)
    # background anchors with the largest loss (SSD; the max keeps empty images informative).
    ce = F.cross_entropy(output.logits.reshape(b * a, -1), enc.labels.reshape(-1), reduction="none")
    ce = ce.view(b, a)
    neg_score = torch.where(enc.pos, torch.full_like(ce, -1.0), ce.detach())
    rank = neg_score.argsort(dim=1, descending=True).argsort(dim=1)
    num_neg = (neg_pos_ratio * num_pos_img.clamp_min(1)).clamp_max(a)[:, None]
    neg = (rank < num_neg) & ~enc.pos
    cls_loss = (ce * (enc.pos | neg)).sum()

    pos = enc.pos
    fit_pred = torch.cat([output.box_offsets[pos], output.center_offsets[pos]], dim=-1)
    fit_target = torch.cat([enc.box, enc.center], dim=-1)
    fit_loss = F.smooth_l1_loss(fit_pred, fit_target, reduction="sum", beta=1.0)

    sparse = output.quaternions.dim() == 3
    q_pred = output.quaternions if sparse else output.quaternions[pos]  # (P, M, 4)
    d_pred = output.depth_offsets if sparse else output.depth_offsets[pos]  # (P, M)
    if q_pred.shape[0] != num_pos:
        raise ValueError(
            f"output holds the pose of {q_pred.shape[0]} anchors but the targets have {num_pos} "
            "positives; pass pose_index=encoded.pose_index() to the model and encoded= here"
        )
    m = q_pred.shape[1]
    angles = rotation_angle(q_pred, enc.quat[:, None, :])  # (P, M)
    depth_err = F.smooth_l1_loss(
        d_pred, enc.depth[:, None].expand(-1, m), reduction="none", beta=1.0
    )
    per_hyp = angles + lam * depth_err
    if dropout_p > 0.0 and m > 1:
        # Drawn on the generator's device (the CPU: the same masks whatever device trains).
        keep_img = hypothesis_dropout_mask(b, m, dropout_p, generator).to(pos.device)
    else:
        keep_img = torch.ones(b, m, dtype=torch.bool, device=pos.device)
    image_of_pos = torch.arange(b, device=pos.device)[:, None].expand(b, a)[pos]
    active = keep_img[image_of_pos]
    pose_loss = meta_loss(per_hyp, active, schedule.epsilon, wta, schedule.top_k).sum()

    total = (cls_loss + alpha * fit_loss + schedule.beta * pose_loss) / norm
    best = angles.detach().min(dim=1).values.mean() if num_pos else angles.new_zeros(())
    return LossTerms(
        total=total,
        classification=cls_loss.detach() / norm,
        fit=fit_loss.detach() / norm,
        pose=pose_loss.detach() / norm,
        best_angle_rad=best,
        num_positives=num_pos,
    )
