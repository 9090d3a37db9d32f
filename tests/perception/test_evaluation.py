"""perception.evaluation (the MuJoCo-free part of eval-estimator): symmetry-aware rotation
errors, the mode mixture's likelihood, records, aggregation and the markdown report, on values
built by hand. Scoring rendered views against a scene's ground truth is tested in
tests/envs/test_estimator_eval.py."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from ambigrasp.perception.bingham import normalization_constant
from ambigrasp.perception.evaluation import (
    SINGLE_HYPOTHESIS_CONCENTRATION,
    ViewRecord,
    aggregate,
    axis_error_deg,
    collapse_summary,
    format_value,
    markdown_table,
    mixture_log_likelihood,
    mixture_log_likelihood_grid,
    mixture_log_likelihoods,
    mode_mixture,
    per_object_markdown,
    sigma2_roc_auc,
    symmetric_rotation_errors,
)
from ambigrasp.perception.poseset import analyze_hypotheses
from ambigrasp.perception.rotations import (
    axis_angle_to_quat,
    quat_multiply,
    quat_to_matrix,
)

_K = np.array([[150.0, 0.0, 64.0], [0.0, 150.0, 64.0], [0.0, 0.0, 1.0]])
_Q_GT = axis_angle_to_quat(np.array([0.3, -0.5, 0.8]), 2.2)
_DEPTH_M = 0.5
_CENTER = np.array([64.0, 60.0])


def _rec(**changes: object) -> ViewRecord:
    """A detected, unambiguous, perfect view of a 0.1 m object; ``changes`` override."""
    base = ViewRecord(
        object="box",
        index=0,
        detected=True,
        tp=1,
        fp=0,
        fn=0,
        score=0.9,
        adi_m=0.0,
        add_m=0.0,
        diameter_m=0.1,
        vss=1.0,
        rot_err_deg=0.0,
        trans_err_mm=0.0,
        gt_ambiguous=False,
        pred_ambiguous=False,
        axis_err_deg=math.nan,
        best_hyp_rot_err_deg=0.0,
        spread_deg=0.0,
        log_likelihood=1.0,
        rotation_std_deg=0.0,
        num_modes=1,
        valid_fraction=1.0,
        covered_fraction=1.0,
        sigma2=0.0,
    )
    return dataclasses.replace(base, **changes)


def _miss(index: int = 1) -> ViewRecord:
    nan = math.nan
    return _rec(
        index=index,
        detected=False,
        tp=0,
        fn=1,
        score=nan,
        adi_m=math.inf,
        add_m=math.inf,
        vss=0.0,
        rot_err_deg=nan,
        trans_err_mm=nan,
        pred_ambiguous=None,
        best_hyp_rot_err_deg=nan,
        spread_deg=nan,
        log_likelihood=nan,
        rotation_std_deg=nan,
        num_modes=0,
        valid_fraction=nan,
        covered_fraction=nan,
        sigma2=nan,
    )


def test_continuous_symmetry_error_is_exact_between_listed_steps() -> None:
    axis = quat_to_matrix(_Q_GT) @ np.array([0.0, 0.0, 1.0])
    listed = _Q_GT[None]
    turned = quat_multiply(axis_angle_to_quat(axis, math.radians(3.0)), _Q_GT)
    coarse = symmetric_rotation_errors(turned[None], listed)
    exact = symmetric_rotation_errors(turned[None], listed, axis, math.radians(5.0))
    assert math.degrees(coarse[0]) == pytest.approx(3.0, abs=1e-6)
    assert exact[0] == pytest.approx(0.0, abs=1e-7)
    # Beyond the window only the excess remains; off-axis error is untouched.
    far = quat_multiply(axis_angle_to_quat(axis, math.radians(8.0)), _Q_GT)
    assert math.degrees(
        symmetric_rotation_errors(far[None], listed, axis, math.radians(5.0))[0]
    ) == (pytest.approx(3.0, abs=1e-6))


def test_rotation_errors_take_the_nearest_equivalent_and_ignore_the_sign() -> None:
    flip = axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), math.pi)
    equivalents = np.stack([_Q_GT, quat_multiply(_Q_GT, flip)])
    off = quat_multiply(quat_multiply(_Q_GT, flip), axis_angle_to_quat(np.ones(3), 0.2))
    err = symmetric_rotation_errors(np.stack([off, -off]), equivalents)
    np.testing.assert_allclose(err, [0.2, 0.2], atol=1e-9)
    with pytest.raises(ValueError, match="need >= 1 rotation"):
        symmetric_rotation_errors(np.zeros((0, 4)), equivalents)
    with pytest.raises(ValueError, match="axis_cam must be a finite non-zero 3-vector"):
        symmetric_rotation_errors(off[None], equivalents, np.zeros(3), 0.1)


def test_single_hypothesis_log_likelihood_uses_fixed_concentration() -> None:
    ps = analyze_hypotheses(_Q_GT[None], [_DEPTH_M], _CENTER, _K)
    c = SINGLE_HYPOTHESIS_CONCENTRATION
    expected = math.log(2.0) - math.log(normalization_constant([-c, -c, -c]))
    assert mixture_log_likelihood(ps, _Q_GT[None]) == pytest.approx(expected, rel=1e-9)
    other = axis_angle_to_quat(np.array([1.0, 0.0, 0.0]), 1.0)
    assert mixture_log_likelihood(ps, other[None]) < expected


def test_two_mode_mixture_covers_both_equivalent_poses(rng: np.random.Generator) -> None:
    flip = axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), math.pi)
    other = quat_multiply(_Q_GT, flip)
    jitter = axis_angle_to_quat(rng.normal(size=(20, 3)), rng.uniform(0.02, 0.05, size=20))
    hyps = np.concatenate([quat_multiply(jitter[:10], _Q_GT), quat_multiply(jitter[10:], other)])
    ps = analyze_hypotheses(hyps, np.full(20, _DEPTH_M), _CENTER, _K, cluster_unambiguous=True)
    assert ps.num_modes == 2
    both = mixture_log_likelihood(ps, np.stack([_Q_GT, other]))
    uniform = -math.log(math.pi**2)
    assert both > uniform + 3.0
    # A rotation far from both modes is much less likely than the truth.
    far = quat_multiply(_Q_GT, axis_angle_to_quat(np.array([1.0, 0.0, 0.0]), math.pi / 2))
    assert mixture_log_likelihood(ps, far[None]) < both - 10.0


def test_axis_error_is_sign_invariant() -> None:
    assert axis_error_deg(np.array([0.0, 0.0, 2.0]), np.array([0.0, 0.0, -1.0])) == 0.0
    assert axis_error_deg(np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])) == 90.0
    assert axis_error_deg(np.array([1.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])) == (
        pytest.approx(45.0)
    )


def test_aggregate_counts_misses_as_failures_and_takes_medians_over_detections() -> None:
    good = _rec(rot_err_deg=2.0, trans_err_mm=4.0)
    bad = _rec(index=2, add_m=0.02, adi_m=0.005, rot_err_deg=30.0, trans_err_mm=10.0, vss=0.5)
    agg = aggregate([good, bad, _miss(3)])
    assert agg["images"] == 3 and agg["detected"] == 2
    # ADD 0.02 m is 0.2 diameters (a failure), ADI 0.05 diameters (a success); a miss fails.
    assert agg["add"] == pytest.approx(1 / 3) and agg["adi"] == pytest.approx(2 / 3)
    assert agg["vss"] == pytest.approx(0.5)
    assert agg["rot_err_deg"] == pytest.approx(16.0) and agg["trans_err_mm"] == 7.0
    assert agg["detection_precision"] == 1.0 and agg["detection_recall"] == pytest.approx(2 / 3)
    assert agg["f1"] == pytest.approx(0.8)
    assert agg["ambiguity_accuracy"] == 1.0 and agg["axis_err_deg"] is None
    with pytest.raises(ValueError, match="at least one ViewRecord"):
        aggregate([])


def test_collapse_summary_splits_by_the_ground_truth_label() -> None:
    recs = [
        _rec(valid_fraction=1.0, sigma2=0.01),
        _rec(index=1, valid_fraction=0.8, sigma2=0.03),
        _rec(index=2, gt_ambiguous=True, valid_fraction=0.4, covered_fraction=0.5, sigma2=0.6),
        _miss(3),
    ]
    out = collapse_summary(recs)
    assert set(out) == {"all", "ambiguous", "unambiguous"}
    assert out["all"]["views"] == 3 and out["unambiguous"]["views"] == 2
    assert out["unambiguous"]["valid_fraction"] == pytest.approx(0.9)
    assert out["ambiguous"]["covered_fraction"] == 0.5
    assert out["ambiguous"]["sigma2_median"] == 0.6


def test_sigma2_roc_auc_needs_both_labels() -> None:
    recs = [_rec(sigma2=s, gt_ambiguous=a) for s, a in ((0.1, False), (0.2, False), (0.7, True))]
    assert sigma2_roc_auc(recs) == 1.0
    swapped = [dataclasses.replace(r, gt_ambiguous=not r.gt_ambiguous) for r in recs]
    assert sigma2_roc_auc(swapped) == 0.0
    assert sigma2_roc_auc(recs[:2]) is None


def test_records_round_trip_through_json_with_none_for_non_finite() -> None:
    miss = _miss()
    doc = json.loads(json.dumps(miss.to_dict(), allow_nan=False))
    assert doc["adi_m"] is None and doc["rot_err_deg"] is None
    back = ViewRecord.from_dict(doc)
    assert back.adi_m == math.inf and math.isnan(back.rot_err_deg) and back.detected is False
    # NaN != NaN: compare the JSON forms.
    assert ViewRecord.from_dict(_rec().to_dict()).to_dict() == _rec().to_dict()


def test_markdown_report() -> None:
    assert format_value(None, "pct") == "–"
    assert format_value(0.1234, "pct") == "12.3"
    assert format_value(3.14159, "f2") == "3.14"
    assert format_value(7.9, "int") == "7"
    assert markdown_table(["a", "b"], [["1", "2"]]) == "| a | b |\n|---|---|\n| 1 | 2 |\n"
    table = per_object_markdown({"box": aggregate([_rec(), _miss()])})
    header, rule, row = table.strip().split("\n")
    assert header.startswith("| Object | ADI [%] | VSS [%] |")
    assert row.startswith("| box | 50.0 | 50.0 | 50.0 |") and row.endswith("| 2 |")
    assert rule.count("---") == header.count("|") - 1


def test_concentration_cap_widens_the_modes_and_never_sharpens_them(
    rng: np.random.Generator,
) -> None:
    """``max_concentration`` clips each mode's fitted concentrations (the calibrated density):
    a truth 12 deg off a repeated hypothesis scores higher under a wider cap; a cap
    above the fit changes nothing; M = 1 uses the cap as its one Bingham's concentration."""
    off = quat_multiply(axis_angle_to_quat(np.array([0.0, 1.0, 0.0]), math.radians(12.0)), _Q_GT)
    repeated = analyze_hypotheses(np.tile(off, (10, 1)), np.full(10, _DEPTH_M), _CENTER, _K)
    sharp = mixture_log_likelihood(repeated, _Q_GT[None])
    wide = mixture_log_likelihood(repeated, _Q_GT[None], 100.0)
    assert sharp == pytest.approx(mixture_log_likelihood(repeated, _Q_GT[None], 900.0))
    assert wide > sharp + 1.0
    grid = mixture_log_likelihoods(repeated, _Q_GT[None], [None, 100.0, 900.0])
    np.testing.assert_allclose(grid, [sharp, wide, sharp], rtol=1e-12)
    jitter = axis_angle_to_quat(rng.normal(size=(20, 3)), rng.uniform(0.2, 0.3, size=20))
    spread = analyze_hypotheses(quat_multiply(jitter, _Q_GT), np.full(20, _DEPTH_M), _CENTER, _K)
    ((_, fitted),) = mode_mixture(spread)
    assert -fitted.Z[0] < 800.0  # a real spread: the cap at 900 does not bind
    assert mixture_log_likelihood(spread, off[None], 900.0) == pytest.approx(
        mixture_log_likelihood(spread, off[None])
    )
    single = analyze_hypotheses(_Q_GT[None], [_DEPTH_M], _CENTER, _K)
    expected = math.log(2.0) - math.log(normalization_constant([-40.0] * 3))
    assert mixture_log_likelihood(single, _Q_GT[None], 40.0) == pytest.approx(expected, rel=1e-9)
    with pytest.raises(ValueError, match="max_concentration"):
        mixture_log_likelihood(single, _Q_GT[None], 0.5)


def test_uniform_part_bounds_what_a_missed_pose_costs() -> None:
    """``uniform_weight`` mixes the uniform density on SO(3) into the modes':
    ``log((1 - w) p + w / pi^2)`` per rotation, checked by hand; a pose far from every mode
    then costs about ``log(w) - 2.29`` instead of a sharp Bingham's tail, and the grid gives
    the same numbers as one call per pair."""
    far = quat_multiply(axis_angle_to_quat(np.array([1.0, 0.0, 0.0]), math.radians(120.0)), _Q_GT)
    ps = analyze_hypotheses(np.tile(_Q_GT, (10, 1)), np.full(10, _DEPTH_M), _CENTER, _K)
    pair = np.stack([_Q_GT, far])
    w = 0.01
    per_pose = [mixture_log_likelihood(ps, q[None], 400.0) for q in pair]
    expected = np.mean([math.log((1 - w) * math.exp(lp) + w / math.pi**2) for lp in per_pose])
    got = mixture_log_likelihood(ps, pair, 400.0, w)
    assert got == pytest.approx(expected, rel=1e-9)
    assert per_pose[1] < -50.0  # the missed pose under the modes alone
    missed = mixture_log_likelihood(ps, far[None], 400.0, w)
    assert missed == pytest.approx(math.log(w) - math.log(math.pi**2), abs=1e-6)
    assert mixture_log_likelihood(ps, pair, 400.0, 0.0) == pytest.approx(np.mean(per_pose))
    grid = mixture_log_likelihood_grid(ps, pair, [100.0, 400.0], [0.0, w])
    assert grid.shape == (2, 2)
    assert grid[1, 1] == pytest.approx(got, rel=1e-12)
    assert grid[0, 0] == pytest.approx(mixture_log_likelihood(ps, pair, 100.0), rel=1e-12)
    np.testing.assert_allclose(mixture_log_likelihoods(ps, pair, [100.0, 400.0]), grid[:, 0])
    for bad in (-0.1, 1.0, True):
        with pytest.raises(ValueError, match="uniform_weight"):
            mixture_log_likelihood(ps, pair, 400.0, bad)
