"""eval-estimator: metric aggregation on constructed detections, end to end on a tiny
checkpoint, and CLI errors."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from ambigrasp.envs.camera import intrinsics_from_fovy
from ambigrasp.envs.estimator_eval import score_view
from ambigrasp.envs.objects import OBJECT_NAMES, load_object
from ambigrasp.perception.evaluation import (
    ViewRecord,
    aggregate,
    ambiguity_summary,
    reliability_bins,
    reliability_table,
)
from ambigrasp.perception.inference import RawDetection
from ambigrasp.perception.poseset import analyze_hypotheses
from ambigrasp.perception.rotations import (
    axis_angle_to_quat,
    geodesic_distance,
    matrix_to_quat,
    quat_multiply,
    quat_to_matrix,
)

_K = intrinsics_from_fovy(45.0, 128, 128)
_Q_GT = axis_angle_to_quat(np.array([0.3, -0.5, 0.8]), 2.2)
_DEPTH_M = 0.5
_CENTER = np.array([64.0, 60.0])
_BOX = np.array([40.0, 30.0, 90.0, 95.0])


def _sample(name: str, ambiguous: bool = True) -> dict:
    """A single-object ground-truth sample built by hand (no rendering)."""
    obj = load_object(name)
    R = quat_to_matrix(_Q_GT)
    eq = (
        np.stack([matrix_to_quat(R @ S[:3, :3]) for S in obj.symmetries])
        if ambiguous
        else _Q_GT[None]
    )
    return {
        "K": _K,
        "boxes": _BOX[None].astype(np.float32),
        "classes": np.array([OBJECT_NAMES.index(name)]),
        "quaternions": _Q_GT[None].astype(np.float32),
        "depths_m": np.array([_DEPTH_M], np.float32),
        "centers_px": _CENTER[None].astype(np.float32),
        "ambiguous": np.array([ambiguous]),
        "axes": np.full((1, 3), np.nan, np.float32),
        "equivalent_quaternions": eq.astype(np.float32),
        "equivalent_offsets": np.array([0, len(eq)]),
    }


def _detection(name: str, q: np.ndarray, m: int = 30) -> RawDetection:
    return RawDetection(
        class_id=OBJECT_NAMES.index(name),
        score=0.9,
        box_xyxy=_BOX.astype(np.float32),
        center_px=_CENTER.astype(np.float32),
        quaternions=np.tile(q, (m, 1)).astype(np.float32),
        depths_m=np.full(m, _DEPTH_M, np.float32),
    )


def _record(name: str, q: np.ndarray, ambiguous: bool = True, index: int = 0):
    det = _detection(name, q)
    ps = analyze_hypotheses(det.quaternions, det.depths_m, det.center_px, _K, box_xyxy=_BOX)
    mask = np.zeros((128, 128), bool)
    mask[30:95, 40:90] = True
    sample = _sample(name, ambiguous)
    return score_view(
        load_object(name), sample, [det], ps, OBJECT_NAMES.index(name), index, (mask, mask)
    )


def test_perfect_detection_scores_perfectly() -> None:
    agg = aggregate([_record("asym_bracket", _Q_GT, ambiguous=False)])
    assert agg["adi"] == 1.0 and agg["add"] == 1.0 and agg["vss"] == 1.0 and agg["f1"] == 1.0
    assert agg["rot_err_deg"] == pytest.approx(0.0, abs=1e-3)
    assert agg["trans_err_mm"] == pytest.approx(0.0, abs=1e-3)
    assert agg["best_hyp_rot_err_deg"] == pytest.approx(0.0, abs=1e-3)
    assert agg["spread_deg"] == pytest.approx(0.0, abs=1e-3)
    assert agg["ambiguity_accuracy"] == 1.0 and agg["axis_err_deg"] is None
    # Collapsed on the truth: every hypothesis valid, sigma_2 zero.
    assert agg["valid_fraction"] == 1.0 and agg["covered_fraction"] == 1.0
    assert agg["sigma2_median"] == pytest.approx(0.0, abs=1e-6)
    assert set(agg["collapse"]) == {"all", "unambiguous"}
    assert agg["collapse"]["unambiguous"]["views"] == 1


def test_box_turned_half_way_is_right_up_to_symmetry() -> None:
    flip = axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), math.pi)  # the box's 2-fold z axis
    assert any(
        np.allclose(S[:3, :3], quat_to_matrix(flip), atol=1e-9)
        for S in load_object("box").symmetries
    )
    agg = aggregate([_record("box", quat_multiply(_Q_GT, flip))])
    assert agg["valid_fraction"] == 1.0  # valid up to the symmetry
    assert 0.0 < agg["covered_fraction"] < 1.0  # one of the box's equivalent poses
    assert agg["adi"] == 1.0
    assert agg["add"] == 0.0  # the model points moved: ADD is not symmetry-aware
    assert agg["rot_err_deg"] == pytest.approx(0.0, abs=1e-3)


def test_missed_detection_lowers_recall_and_f1() -> None:
    hit = _record("asym_bracket", _Q_GT, ambiguous=False)
    miss = score_view(
        load_object("asym_bracket"),
        _sample("asym_bracket", ambiguous=False),
        [],
        None,
        OBJECT_NAMES.index("asym_bracket"),
        1,
    )
    assert not miss.detected and miss.vss == 0.0
    agg = aggregate([hit, miss])
    assert agg["adi"] == 0.5 and agg["add"] == 0.5 and agg["vss"] == 0.5
    assert agg["f1"] == pytest.approx(2 * 1.0 * 0.5 / 1.5)
    assert agg["rot_err_deg"] == pytest.approx(0.0, abs=1e-3)  # medians over detections
    assert agg["images"] == 2 and agg["detected"] == 1
    json.dumps(miss.to_dict(), allow_nan=False)


def test_reliability_and_ambiguity_tables() -> None:
    recs = [_record("box", _Q_GT, index=i) for i in range(4)]
    rows = reliability_table(recs, [0.5, math.inf])
    assert rows[-1]["views"] == 4 and rows[-1]["rejects"] == 0.0 and rows[-1]["adi"] == 1.0
    assert len(reliability_bins(recs, 2)) == 2
    # Binned by the mode check's agreement: sorted by it, views without a score left out.
    assert math.isnan(recs[0].mode_score)  # no mode check ran
    scored = [
        dataclasses.replace(r, mode_score=sc, rot_err_deg=err)
        for r, sc, err in zip(recs, (0.99, 0.90, 0.95, 0.97), (2.0, 40.0, 10.0, 5.0), strict=True)
    ]
    by_score = reliability_bins([*scored, recs[0]], 2, key="mode_score")
    assert [(b["min"], b["max"], b["views"]) for b in by_score] == [
        (0.90, 0.95, 2),
        (0.97, 0.99, 2),
    ]
    assert [b["rot_err_deg"] for b in by_score] == [25.0, 3.5]
    with pytest.raises(ValueError, match="key='score'; allowed"):
        reliability_bins(recs, 2, key="score")
    old = scored[0].to_dict()
    del old["mode_score"]  # records written before the field
    assert math.isnan(ViewRecord.from_dict(old).mode_score)
    # 30 identical hypotheses: unambiguous by PCA, but the box view is labelled ambiguous.
    summary = ambiguity_summary(recs)
    assert summary["accuracy_ambiguous"] == 0.0 and summary["accuracy_unambiguous"] is None


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory):
    """An untrained estimator exported as a checkpoint (seconds, unlike a smoke training)."""
    import torch

    from ambigrasp.perception.checkpoint import save_estimator
    from ambigrasp.perception.config import AnalysisConfig
    from ambigrasp.perception.model import EstimatorConfig, MultiHypothesisSSD

    torch.manual_seed(0)
    cfg = EstimatorConfig(
        num_classes=len(OBJECT_NAMES),
        class_names=OBJECT_NAMES,
        num_hypotheses=6,
        analysis=AnalysisConfig(score_threshold=0.0),
    )
    stem = tmp_path_factory.mktemp("ckpt") / "tiny"
    save_estimator(MultiHypothesisSSD(cfg), cfg, stem, command="test")
    return stem


def test_eval_estimator_end_to_end(tiny_checkpoint, tmp_path) -> None:
    from ambigrasp.cli import main

    out, md = tmp_path / "eval.json", tmp_path / "eval.md"
    argv = ["eval-estimator", "--checkpoint", str(tiny_checkpoint), "--objects", "cube,cup"]
    argv += ["--num-images", "2", "--seed", "3", "--json", str(out), "--markdown", str(md)]
    assert main([*argv, "--quiet"]) == 0
    doc = json.loads(out.read_text())
    assert doc["num_hypotheses"] == 6 and set(doc["per_object"]) == {"cube", "cup"}
    keys = {
        "adi", "vss", "add", "rot_err_deg", "trans_err_mm", "f1", "ambiguity_accuracy",
        "axis_err_deg", "best_hyp_rot_err_deg", "spread_deg", "log_likelihood", "images",
    }  # fmt: skip
    for m in doc["per_object"].values():
        assert keys <= set(m) and m["images"] == 2
        for k in ("adi", "vss", "add", "f1"):
            assert 0.0 <= m[k] <= 1.0
        for k in ("rot_err_deg", "best_hyp_rot_err_deg", "spread_deg"):
            assert m[k] is None or 0.0 <= m[k] <= 180.0
        assert m["axis_err_deg"] is None or 0.0 <= m["axis_err_deg"] <= 90.0
        assert m["ambiguity_accuracy"] is None or 0.0 <= m["ambiguity_accuracy"] <= 1.0
    assert md.read_text().count("\n| c") == 2  # cube and cup rows


def test_eval_estimator_bad_checkpoint_names_the_file(tmp_path, capsys) -> None:
    from ambigrasp.cli import main

    missing = tmp_path / "nothing"
    assert main(["eval-estimator", "--checkpoint", str(missing), "--objects", "cube"]) == 2
    err = capsys.readouterr().err
    assert f"{missing}.safetensors" in err and "does not exist" in err
    (tmp_path / "half.safetensors").write_bytes(b"not a safetensors file")
    (tmp_path / "half.json").write_text("{}")
    assert (
        main(["eval-estimator", "--checkpoint", str(tmp_path / "half"), "--objects", "cube"]) == 2
    )
    assert "half.json" in capsys.readouterr().err


def test_records_round_trip_through_json() -> None:
    from ambigrasp.envs.estimator_eval import EvaluationResult

    hit = _record("box", _Q_GT)
    miss = score_view(load_object("box"), _sample("box"), [], None, OBJECT_NAMES.index("box"))
    res = EvaluationResult("x", 30, 0, {"box": [hit, miss]})
    doc = json.loads(json.dumps(res.to_dict(include_views=True), allow_nan=False))
    back = EvaluationResult.from_dict(doc)
    assert back.per_object() == res.per_object()
    assert ViewRecord.from_dict(miss.to_dict()).adi_m == math.inf


def test_tables_script_writes_every_table(tiny_checkpoint, tmp_path) -> None:
    from bench_helpers import load_benchmark

    module = load_benchmark("estimator_tables")
    out = tmp_path / "results"
    argv = ["--multi", str(tiny_checkpoint), "--single", str(tiny_checkpoint), "--quiet"]
    argv += ["--checkpoints", str(tiny_checkpoint), "--objects", "cup,cube", "--num-images", "1"]
    argv += ["--out", str(out), "--records", str(tmp_path / "records")]
    assert module.main(argv) == 0
    for table in (
        "toy",
        "ambiguity",
        "reliability",
        "ablation",
        "distribution",
        "collapse",
        "eval_multi",
    ):
        assert json.loads((out / f"estimator_{table}.json").read_text())
        assert (out / f"estimator_{table}.md").read_text().startswith("Command: `")
    # multi = single: evaluated once, plus once with the photometric check and render test.
    assert len(list((tmp_path / "records").glob("tiny-*.json"))) == 2
    amb = json.loads((out / "estimator_ambiguity.json").read_text())
    assert "render_test" in amb and "sigma2_roc_auc" in amb["all"]
    # Records are keyed by the code too: a change to perception or envs never reuses them.
    ev = module.Evaluations(1, 0, False, None, tmp_path / "records")
    key = ev._disk_path(tiny_checkpoint, ["cup"])
    module._code_fingerprint = lambda: b"other code"
    assert ev._disk_path(tiny_checkpoint, ["cup"]) != key


def test_tables_script_writes_no_figures_for_an_empty_figures_flag(
    tiny_checkpoint, tmp_path, monkeypatch
) -> None:
    from bench_helpers import load_benchmark

    module = load_benchmark("estimator_tables")
    monkeypatch.chdir(tmp_path)  # '' once meant Path('') = '.', and the PNGs landed here
    argv = ["--multi", str(tiny_checkpoint), "--objects", "cup", "--num-images", "1", "--quiet"]
    argv += ["--tables", "collapse", "--out", "results", "--no-records", "--figures", ""]
    assert module.main(argv) == 0
    assert (tmp_path / "results" / "estimator_collapse.json").is_file()
    assert not list(tmp_path.glob("*.png"))


def test_mode_check_overrides_and_the_photometric_eval(tiny_checkpoint, tmp_path) -> None:
    from ambigrasp.cli import main
    from ambigrasp.envs.estimator_eval import iterate_views, load_for_evaluation

    est, _ = load_for_evaluation(str(tiny_checkpoint), None, "photometric", "render")
    assert (est.config.mode_check, est.config.ambiguity_test) == ("photometric", "render")
    back, _ = load_for_evaluation(str(tiny_checkpoint), None, "contour")
    assert (back.config.mode_check, back.config.ambiguity_test) == ("contour", "pca")
    with pytest.raises(ValueError, match="allowed with mode_check='photometric' only"):
        load_for_evaluation(str(tiny_checkpoint), None, "contour", "render")
    # Every view's best mode is the photometric check's top score, and the modes the render
    # test calls equivalent are other modes at least 30 deg from it.
    shipped, _ = load_for_evaluation("multi", None, "photometric", "render")
    for view in iterate_views(shipped, "cube", range(3), 0):
        ps = view.pose_set
        assert ps is not None and np.all(np.isfinite(ps.mode_scores))
        assert np.all((ps.mode_scores >= 0.0) & (ps.mode_scores <= 1.0))
        assert ps.mode_scores[ps.best_mode] == ps.mode_scores.max()
        assert ps.ambiguous == bool(ps.equivalent_modes)  # a cube always is
        assert ps.best_mode not in ps.equivalent_modes
        for j in ps.equivalent_modes:
            assert geodesic_distance(ps.modes[j], ps.rotation) >= np.radians(30.0) - 1e-9
    out = tmp_path / "eval.json"
    argv = ["eval-estimator", "--checkpoint", str(tiny_checkpoint), "--objects", "cup"]
    argv += ["--num-images", "2", "--mode-check", "photometric", "--ambiguity-test", "render"]
    assert main([*argv, "--json", str(out), "--quiet"]) == 0
    m = json.loads(out.read_text())["per_object"]["cup"]
    assert m["images"] == 2 and 0.0 <= m["ambiguity_accuracy"] <= 1.0


def test_render_test_calibration_on_validation_views() -> None:
    from ambigrasp.envs.estimator_training import calibrate_render_test
    from ambigrasp.perception.checkpoint import load_estimator

    est = load_estimator("assets/checkpoints/multi")
    cfg, figures = calibrate_render_test(est, 2)
    assert (cfg.mode_check, cfg.ambiguity_test) == ("photometric", "render")
    assert cfg.equivalence_threshold == figures["equivalence_threshold"]
    assert 0.05 <= cfg.equivalence_threshold <= 1.0
    assert 8 <= figures["equivalence_calibration_views"] <= 16  # 2 views of 8 objects
    assert 0.5 <= figures["equivalence_balanced_accuracy_val"] <= 1.0
    with pytest.raises(ValueError, match="M = 1, allowed: M >= 2"):
        calibrate_render_test(load_estimator("assets/checkpoints/single"), 2)
    with pytest.raises(ValueError, match="views_per_object=0; allowed"):
        calibrate_render_test(est, 0)


def test_refinement_by_render_and_compare_recovers_a_perturbed_pose() -> None:
    """A pose 5 deg and 9 mm off the truth: on one view it comes back to < 1 deg and 1 mm; on
    another the search stops in a local optimum, still 8x closer in translation, never worse."""
    from ambigrasp.envs.dataset import DatasetConfig, SceneSampler
    from ambigrasp.envs.estimator_eval import PoseRenderer
    from ambigrasp.perception.poseset import backproject

    sampler = SceneSampler(
        DatasetConfig(objects=("asym_bracket",), image_size=128, max_objects=1, ground_truth=True)
    )
    try:
        view = PoseRenderer(sampler)
        errors = []
        for index in (5, 3):
            s = sampler.sample(0, "test", index)
            cam = sampler.renderer.camera_pose(sampler.scene.data)
            q_gt = s["quaternions"][0].astype(np.float64)
            t_gt = backproject(s["centers_px"][0], float(s["depths_m"][0]), s["K"])
            turn = axis_angle_to_quat(np.array([0.3, 1.0, 0.2]), np.radians(5.0))
            q0 = quat_multiply(turn, q_gt)
            t0 = t_gt + np.array([0.003, -0.002, 0.008])
            ps = analyze_hypotheses(q0[None], [t0[2]], [0.0, 0.0], s["K"]).refined(q0, t0)
            out = view.refine(s["image"], cam, "asym_bracket", ps)
            np.testing.assert_array_equal(out.modes[out.best_mode], out.rotation)
            errors.append(
                (
                    1000 * np.linalg.norm(out.translation_m - t_gt),
                    np.degrees(geodesic_distance(out.rotation, q_gt)),
                )
            )
        assert errors[0][0] < 1.0 and errors[0][1] < 1.0
        assert errors[1][0] < 8.8 / 8 and errors[1][1] < 5.0
    finally:
        sampler.close()


def test_the_evaluation_scores_modes_as_the_envs_do() -> None:
    """One view, the same candidate poses: the evaluation's contour check and the envs'
    perceiver give the same scores (they had drifted apart once)."""
    from types import SimpleNamespace

    from ambigrasp.envs.estimator_eval import PoseRenderer
    from ambigrasp.envs.grasp import GraspEnv
    from ambigrasp.perception.rotations import axis_angle_to_quat

    env = GraspEnv(object="box", perception="multi", mode_check="contour")
    try:
        env.reset(seed=3)
        image, cam = env.last_image, env.renderer.camera_pose(env.scene.data)
        t_w, q_w = env.scene.object_pose("box")
        q_cam = quat_multiply(matrix_to_quat(cam.R_world_cam.T), q_w)
        t_cam = cam.world_to_cam(t_w)
        turns = [axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), a) for a in (0.0, 0.3, 1.2, 2.5)]
        quats = np.stack([quat_multiply(q_cam, r) for r in turns])
        ts = np.tile(t_cam, (4, 1))
        perceiver = env._perceiver
        assert perceiver is not None
        envs_scores = perceiver.render_scores(image, cam, "box", quats, ts)
        view = PoseRenderer(SimpleNamespace(scene=env.scene, renderer=env.renderer))
        eval_scores = view.edge_scores(image, cam, "box", quats, ts)
        np.testing.assert_allclose(eval_scores, envs_scores, rtol=0, atol=1e-12)
        assert envs_scores[0] > envs_scores[2]  # the true pose fits the image best
    finally:
        env.close()


@pytest.mark.parametrize("check", ["photometric", "contour"])
def test_perceiver_and_evaluation_give_the_same_mode_scores_and_poses(check: str) -> None:
    """The same view and detection through the envs' perceiver and through the evaluation's
    scorer and refinement (both on ScenePoser): identical mode scores, modes and poses, bit
    for bit, on views of several modes (every mode scored on both sides)."""
    from types import SimpleNamespace

    from ambigrasp.envs.estimator_eval import PoseRenderer
    from ambigrasp.envs.estimator_perception import EstimatorPerceiver
    from ambigrasp.envs.grasp import GraspEnv

    # The cube: every view has many modes (23-26 with the shipped multi), so the comparison
    # covers more modes than the envs' default 4 whatever the checkpoint's collapse elsewhere.
    env = GraspEnv(object="cube", perception="multi", mode_check=check)
    try:
        assert env._perceiver is not None
        # The evaluation scores every mode; the envs the 4 heaviest unless told otherwise.
        perceiver = EstimatorPerceiver(
            env._perceiver.estimator, env, max_verified_modes=64, mode_check=check
        )
        view = PoseRenderer(SimpleNamespace(scene=env.scene, renderer=env.renderer))
        modes = []
        for seed in (0, 1):
            env.reset(seed=seed)
            image, K = env.last_image, env.renderer.K
            cam = env.renderer.camera_pose(env.scene.data)
            det = max(perceiver.detect(image, K), key=lambda d: d.score)
            name = perceiver.estimator.class_names[det.class_id]
            envs_ps = perceiver.perceive(image, K, cam, name)  # world frame, no table placement
            eval_cam = perceiver.estimator.analyze(det, K, view.scorer(image, cam, name, check))
            eval_ps = eval_cam.transformed(cam.T_world_cam)
            assert envs_ps is not None
            modes.append(envs_ps.num_modes)
            for f in ("mode_scores", "modes", "mode_translations_m", "rotation", "translation_m"):
                np.testing.assert_array_equal(getattr(envs_ps, f), getattr(eval_ps, f), err_msg=f)
            assert envs_ps.best_mode == eval_ps.best_mode
            assert envs_ps.equivalent_modes == eval_ps.equivalent_modes
            assert envs_ps.ambiguous == eval_ps.ambiguous
            assert np.all((envs_ps.mode_scores >= 0.0) & (envs_ps.mode_scores <= 1.0))
        assert max(modes) > 4  # more modes than the envs' default 4 are scored
        if check == "photometric":  # one refinement: the same render-and-compare search
            refined_envs = perceiver.refine_pose(image, cam, name, eval_cam)
            refined_eval = view.refine(image, cam, name, eval_cam)
            np.testing.assert_array_equal(refined_envs.rotation, refined_eval.rotation)
            np.testing.assert_array_equal(refined_envs.translation_m, refined_eval.translation_m)
            assert not np.array_equal(refined_eval.translation_m, eval_cam.translation_m)
    finally:
        env.close()


def test_moved_names_stay_importable_from_envs() -> None:
    """perception.evaluation and perception.calibration hold the MuJoCo-free code; the envs
    modules they came from re-export the very same objects."""
    from ambigrasp.envs import estimator_eval, estimator_training
    from ambigrasp.perception import calibration, evaluation

    # The names that moved (names added to perception since are not re-exported).
    added = {"mixture_log_likelihoods", "DENSITY_CONCENTRATIONS", "calibrate_density"}
    added |= {"density_log_likelihoods", "mixture_log_likelihood_grid"}
    added |= {"DENSITY_UNIFORM_WEIGHTS", "DensityCalibration"}
    for module, home in ((estimator_eval, evaluation), (estimator_training, calibration)):
        for name in set(home.__all__) - added:
            assert getattr(module, name) is getattr(home, name), name
    assert set(evaluation.__all__) - added <= set(estimator_eval.__all__)


def test_evaluation_settings_record_the_calibrated_density() -> None:
    """The eval JSON states the density each class's log-likelihood was scored under."""
    from ambigrasp.envs.estimator_eval import evaluation_settings, load_for_evaluation

    est, _ = load_for_evaluation("multi")
    settings = evaluation_settings(est)
    # The shipped pose stage reads 96 px window renders, and the JSON says so.
    assert settings["pose_source"] == "window pose stage (96 px window renders)"
    caps = settings["density_concentration"]
    assert list(caps) == list(est.class_names)
    assert tuple(caps.values()) == est.config.analysis.density_concentration
    assert all(1.0 <= c <= 900.0 for c in caps.values())
    weights = settings["density_uniform_weight"]
    assert list(weights) == list(est.class_names)
    assert tuple(weights.values()) == est.config.analysis.density_uniform_weight
    assert all(0.0 <= w < 1.0 for w in weights.values())
    bare = est.replace(density_concentration=(), density_uniform_weight=())
    assert evaluation_settings(bare)["density_concentration"] is None
    assert evaluation_settings(bare)["density_uniform_weight"] is None
