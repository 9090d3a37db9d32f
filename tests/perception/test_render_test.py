"""The photometric mode check and the render-equivalence ambiguity test (ours; the paper's
PCA test needs hypotheses that collapse on unambiguous views)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ambigrasp.perception import poseset as P
from ambigrasp.perception import rotations as R
from ambigrasp.perception.ambiguity import equivalence_axis
from ambigrasp.perception.model import EstimatorConfig
from ambigrasp.perception.verify import appearance_agreement, box_region, photometric_check

K = np.array([[120.0, 0.0, 64.0], [0.0, 110.0, 60.0], [0.0, 0.0, 1.0]])


def _scene(x0: int, colour: tuple[int, int, int] = (200, 40, 40)) -> tuple[np.ndarray, np.ndarray]:
    """A grey 32x32 'scene' with a coloured 8x8 'object' at column x0, and its silhouette."""
    img = np.full((32, 32, 3), 100, np.uint8)
    mask = np.zeros((32, 32), bool)
    mask[10:18, x0 : x0 + 8] = True
    img[mask] = colour
    return img, mask


def test_appearance_agreement_values_and_errors() -> None:
    a, m = _scene(4)
    assert appearance_agreement(a, a, m) == 1.0
    b = a.copy()
    b[m] = 255 - b[m]  # (200,40,40) -> (55,215,215): mean |diff| = (145+175+175)/3
    assert appearance_agreement(a, b, m) == pytest.approx(1.0 - (145 + 175 + 175) / 3 / 255)
    assert appearance_agreement(a, b, ~m) == 1.0  # outside the object nothing differs
    assert appearance_agreement(a, b, np.zeros_like(m)) == 0.0
    with pytest.raises(ValueError, match="uint8 RGB"):
        appearance_agreement(a.astype(np.float32), b, m)
    with pytest.raises(ValueError, match="region must have shape"):
        appearance_agreement(a, b, m[:10])


def test_box_region_spans_the_union() -> None:
    _, m1 = _scene(2)
    _, m2 = _scene(20)
    box = box_region(np.stack([m1, m2]))
    assert box[10:18, 2:28].all() and box.sum() == 8 * 26
    assert not box_region(np.zeros((2, 32, 32), bool)).any()
    grown = box_region(m1[None], 3)  # rows 10-17, cols 2-9 -> 7-20, 0-12 (clipped at 0)
    assert grown[7:21, 0:13].all() and grown.sum() == 14 * 13
    with pytest.raises(ValueError, match="margin=-1; allowed"):
        box_region(m1[None], -1)
    with pytest.raises(ValueError, match=r"\(K, H, W\)"):
        box_region(m1)


def test_photometric_check_ranks_the_matching_render_first() -> None:
    image, _ = _scene(12)
    renders, masks = zip(
        *[_scene(4), _scene(12), _scene(13), _scene(12, (40, 200, 40))], strict=True
    )
    scores, sim = photometric_check(image, np.stack(renders), np.stack(masks))
    assert scores.shape == (4,) and int(np.argmax(scores)) == 1 and scores[1] == 1.0
    assert scores[2] > scores[0]  # one column off beats eight columns off
    assert scores[3] < scores[1]  # same place, wrong colour
    np.testing.assert_allclose(sim, sim.T)
    np.testing.assert_array_equal(np.diag(sim), 1.0)
    # Renders 1 and 3 differ only in the object's colour, over its 64 pixels.
    assert sim[1, 3] == pytest.approx(1.0 - (160 + 160 + 0) / 3 / 255)
    with pytest.raises(ValueError, match="masks must have shape"):
        photometric_check(image, np.stack(renders), np.stack(masks)[:2])


def _two_modes(q0: np.ndarray, angle: float) -> np.ndarray:
    rng = np.random.default_rng(0)
    other = R.quat_multiply(R.axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), angle), q0)
    noise = R.quat_exp(rng.normal(scale=0.02, size=(20, 3)))
    return np.concatenate([R.quat_multiply(noise[:10], q0), R.quat_multiply(noise[10:], other)])


def _check(similar: float) -> P.ModeScorer:
    def scorer(modes: np.ndarray, _t: np.ndarray) -> P.ModeCheck:
        k = len(modes)
        sim = np.full((k, k), similar)
        np.fill_diagonal(sim, 1.0)
        return P.ModeCheck(np.arange(k, dtype=float)[::-1], sim)  # mode 0 wins

    return scorer


def test_render_test_decides_ambiguity_and_axis() -> None:
    q0 = R.axis_angle_to_quat(np.array([0.3, -0.5, 0.8]), 1.1)
    q = _two_modes(q0, math.pi / 2)
    d = np.full(20, 0.5)
    kw = {"ambiguity_test": "render", "equivalence_threshold": 0.9, "threshold": 0.7}
    # The PCA test calls two modes 90 deg apart unambiguous at threshold 0.7 (sigma_2 ~ 0.38)...
    assert not P.analyze_hypotheses(q, d, [64.0, 60.0], K, threshold=0.7).ambiguous
    # ...the render test asks whether the other mode renders like the best one.
    same = P.analyze_hypotheses(q, d, [64.0, 60.0], K, mode_scorer=_check(0.95), **kw)
    assert same.ambiguous and same.num_modes == 2 and same.equivalent_modes == (1,)
    np.testing.assert_allclose(np.abs(same.axis), [0.0, 0.0, 1.0], atol=0.05)
    differ = P.analyze_hypotheses(q, d, [64.0, 60.0], K, mode_scorer=_check(0.5), **kw)
    assert not differ.ambiguous and differ.equivalent_modes == ()
    # Not ambiguous, the axis is still the likeliest confusion's: the other mode differs about z.
    np.testing.assert_allclose(np.abs(differ.axis), [0.0, 0.0, 1.0], atol=0.05)
    # Bare scores carry no similarity: the PCA flag stays (here: unambiguous).
    bare = P.analyze_hypotheses(
        q, d, [64.0, 60.0], K, mode_scorer=lambda m, t: _check(1.0)(m, t).scores, **kw
    )
    assert not bare.ambiguous and bare.num_modes == 2
    # The world frame keeps the equivalent modes.
    assert same.transformed(np.eye(4)).equivalent_modes == (1,)


def test_render_test_ignores_near_modes_and_unrendered_ones() -> None:
    q0 = R.axis_angle_to_quat(np.array([1.0, 0.0, 0.0]), 0.4)
    q = _two_modes(q0, math.radians(20.0))  # two modes only 20 deg apart
    d = np.full(20, 0.5)
    ps = P.analyze_hypotheses(
        q,
        d,
        [64.0, 60.0],
        K,
        mode_scorer=_check(0.99),
        ambiguity_test="render",
        bandwidth=0.1,
        equivalence_threshold=0.9,
    )
    assert ps.num_modes == 2 and not ps.ambiguous  # closer than the 30 deg minimum
    far = _two_modes(q0, math.pi)

    def unrendered(modes: np.ndarray, _t: np.ndarray) -> P.ModeCheck:
        return P.ModeCheck([1.0, 0.0], [[1.0, np.nan], [np.nan, 1.0]])

    ps = P.analyze_hypotheses(
        far,
        d,
        [64.0, 60.0],
        K,
        mode_scorer=unrendered,
        ambiguity_test="render",
        equivalence_threshold=0.0,
    )
    assert not ps.ambiguous


def test_render_test_validation() -> None:
    q0 = R.axis_angle_to_quat(np.array([0.0, 1.0, 0.0]), 0.3)
    q = _two_modes(q0, math.pi)
    d = np.full(20, 0.5)
    with pytest.raises(ValueError, match=r"ambiguity_test='mixed'; allowed"):
        P.analyze_hypotheses(q, d, [64.0, 60.0], K, ambiguity_test="mixed")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"equivalence_threshold=1\.5; allowed"):
        P.analyze_hypotheses(q, d, [64.0, 60.0], K, equivalence_threshold=1.5)
    with pytest.raises(ValueError, match=r"equivalence_min_angle_rad=0\.0; allowed"):
        P.analyze_hypotheses(q, d, [64.0, 60.0], K, equivalence_min_angle_rad=0.0)
    with pytest.raises(ValueError, match=r"similarity must be a \(2, 2\) matrix"):
        P.analyze_hypotheses(
            q,
            d,
            [64.0, 60.0],
            K,
            ambiguity_test="render",
            mode_scorer=lambda m, t: P.ModeCheck([1.0, 0.0], np.eye(3)),
        )


def test_equivalence_statistic() -> None:
    modes = np.stack(
        [
            R.axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), a)
            for a in (0.0, math.radians(10.0), math.radians(90.0), math.radians(180.0))
        ]
    )
    sim = np.array(
        [[1.0, 0.99, 0.7, 0.8], [0.99, 1.0, 0.6, 0.6], [0.7, 0.6, 1.0, 0.5], [0.8, 0.6, 0.5, 1.0]]
    )
    # Mode 1 is too close to the best (10 deg < 30 deg); of the far ones mode 3 agrees most.
    assert P.equivalence_statistic(modes, 0, sim) == pytest.approx(0.8)
    assert P.equivalence_statistic(modes[:2], 0, sim[:2, :2]) == 0.0
    with pytest.raises(ValueError, match=r"best=4; allowed"):
        P.equivalence_statistic(modes, 4, sim)


def test_equivalence_axis_of_an_arc_with_flips() -> None:
    s = np.array([0.2, -0.3, 0.93])
    s /= np.linalg.norm(s)
    ref = R.axis_angle_to_quat(np.array([0.5, 0.5, 0.1]), 0.9)
    turns = [R.quat_multiply(R.axis_angle_to_quat(s, a), ref) for a in (0.3, 1.0, 2.0, -0.8)]
    ortho = np.cross(s, [1.0, 0.0, 0.0])
    flips = [R.quat_multiply(R.axis_angle_to_quat(ortho, math.pi), ref)]
    axis = equivalence_axis(ref, np.stack(turns + flips))
    assert abs(float(axis @ s)) > 0.99
    # Two flips about different axes orthogonal to s, no turn: the flips' relative rotation is
    # a turn about s (twice the angle between their axes), which wins over the flips.
    other = np.cross(s, ortho)
    tilted = np.cos(0.7) * ortho / np.linalg.norm(ortho) + np.sin(0.7) * other / np.linalg.norm(
        other
    )
    two_flips = [R.quat_multiply(R.axis_angle_to_quat(ax, math.pi), ref) for ax in (ortho, tilted)]
    assert abs(float(equivalence_axis(ref, np.stack(two_flips)) @ s)) > 0.999
    # A two-fold symmetry alone: the half turn's own axis.
    half = R.quat_multiply(R.axis_angle_to_quat(s, math.pi), ref)
    assert abs(float(equivalence_axis(ref, half[None]) @ s)) > 0.999
    np.testing.assert_array_equal(equivalence_axis(ref, ref[None]), [0.0, 0.0, 1.0])


def test_config_fields_validate_and_round_trip() -> None:
    base = {"num_classes": 1, "class_names": ("cube",)}
    cfg = EstimatorConfig(
        **base, mode_check="photometric", ambiguity_test="render", equivalence_threshold=0.93
    )
    assert EstimatorConfig.from_dict(cfg.to_dict()) == cfg
    nested = EstimatorConfig(**base).to_dict()
    # A JSON written before the fields existed: the flat config_version 1 without them.
    old = {**{k: v for k, v in nested.items() if k != "analysis"}, **nested["analysis"]}
    old["config_version"] = 1
    for key in ("mode_check", "ambiguity_test", "equivalence_threshold"):
        del old[key]
    legacy = EstimatorConfig.from_dict(old)
    assert (legacy.mode_check, legacy.ambiguity_test) == ("contour", "pca")
    with pytest.raises(ValueError, match="mode_check='edges'; allowed"):
        EstimatorConfig(**base, mode_check="edges")
    with pytest.raises(ValueError, match="allowed with mode_check='photometric' only"):
        EstimatorConfig(**base, ambiguity_test="render")
    with pytest.raises(ValueError, match="equivalence_threshold"):
        EstimatorConfig(**base, equivalence_threshold=-0.1)
