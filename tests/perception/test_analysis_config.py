"""EstimatorConfig = architecture + AnalysisConfig: checkpoint compatibility, replace(), the
couplings, the closed sets and the deprecated spellings."""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path
from typing import Any, get_args

import pytest
import torch
from toy import toy_config

from ambigrasp.perception.checkpoint import load_estimator, read_safetensors, save_estimator
from ambigrasp.perception.config import (
    AMBIGUITY_TESTS,
    ANALYSIS_FIELDS,
    ARCHITECTURE_FIELDS,
    MODE_CHECKS,
    AmbiguityTest,
    AnalysisConfig,
    EstimatorConfig,
    ModeCheckName,
)
from ambigrasp.perception.inference import Estimator
from ambigrasp.perception.model import MultiHypothesisSSD

SHIPPED = Path(__file__).resolve().parents[2] / "assets" / "checkpoints"


def _value(v: Any) -> Any:
    """JSON's lists as the config's tuples."""
    return tuple(_value(x) for x in v) if isinstance(v, list) else v


@pytest.mark.parametrize("name", ["multi", "single"])
def test_shipped_checkpoint_loads_to_the_same_config_and_weights(name: str) -> None:
    stem = SHIPPED / name
    doc = json.loads(stem.with_suffix(".json").read_text())
    flat = dict(doc["config"])
    if flat["config_version"] == 2:  # written by this version: the analysis part nested
        analysis = flat.pop("analysis")
        assert set(analysis) == set(ANALYSIS_FIELDS) and not set(ANALYSIS_FIELDS) & set(flat)
        flat.update(analysis)
    else:
        assert flat["config_version"] == 1 and "analysis" not in flat  # the older form: flat
    est = load_estimator(stem)
    cfg = est.config
    for key, value in flat.items():
        if key == "config_version":
            continue
        owner = cfg.analysis if key in ANALYSIS_FIELDS else cfg
        assert getattr(owner, key) == _value(value), key
    # Every setting came from the file (none fell back to a default).
    assert set(ANALYSIS_FIELDS) <= set(flat) and set(ARCHITECTURE_FIELDS) <= set(flat)
    # The weights are the file's, bit for bit (the pose stage's stored as float16).
    tensors = read_safetensors(stem.with_suffix(".safetensors"))
    ssd, stage = est.model.state_dict(), est.pose_stage.state_dict() if est.pose_stage else {}
    for key, t in tensors.items():
        if key.startswith("pose_stage."):
            loaded = stage[key.removeprefix("pose_stage.")]
            assert torch.equal(t.to(loaded.dtype), loaded), key
        else:
            assert torch.equal(t, ssd[key]), key


@pytest.mark.parametrize("name", ["multi", "single"])
def test_resaving_a_shipped_checkpoint_keeps_weight_bytes_and_settings(
    name: str, tmp_path: Path
) -> None:
    est = load_estimator(SHIPPED / name)
    weights, meta = save_estimator(est, est.config, tmp_path / name, command="test")
    assert weights.read_bytes() == (SHIPPED / f"{name}.safetensors").read_bytes()
    written = json.loads(meta.read_text())["config"]
    assert written["config_version"] == 2 and set(written["analysis"]) == set(ANALYSIS_FIELDS)
    assert not set(ANALYSIS_FIELDS) & set(written)  # nested, not flat
    again = load_estimator(tmp_path / name)
    assert again.config == est.config and again.config.analysis == est.config.analysis


def test_config_reads_both_versions_and_names_bad_keys() -> None:
    cfg = toy_config(3).with_analysis(score_threshold=0.3, extra={"note": "x"})
    nested = json.loads(json.dumps(cfg.to_dict()))
    assert EstimatorConfig.from_dict(nested) == cfg
    flat = {**{k: v for k, v in nested.items() if k != "analysis"}, **nested["analysis"]}
    flat["config_version"] = 1
    assert EstimatorConfig.from_dict(flat) == cfg
    del flat["config_version"]  # files from before the version field: flat
    assert EstimatorConfig.from_dict(flat) == cfg
    with pytest.raises(ValueError, match=r"unknown EstimatorConfig keys \['score_threshold'\]"):
        EstimatorConfig.from_dict({**nested, "score_threshold": 0.3})  # flat key in version 2
    with pytest.raises(ValueError, match=r"unknown AnalysisConfig keys \['bogus'\]"):
        EstimatorConfig.from_dict({**nested, "analysis": {"bogus": 1}})
    with pytest.raises(ValueError, match=r"config_version=3; allowed: 1 \(flat\) or 2"):
        EstimatorConfig.from_dict({**nested, "config_version": 3})


def test_replace_changes_the_analysis_and_refuses_architecture_fields() -> None:
    torch.manual_seed(0)
    est = Estimator(MultiHypothesisSSD(toy_config(2)))
    fewer = est.replace(max_detections=2, ambiguity_threshold=0.1)
    assert fewer.model is est.model and fewer.config.analysis.max_detections == 2
    assert fewer.config.architecture() == est.config.architecture()
    assert est.config.analysis.max_detections == 10  # the original is untouched
    other = AnalysisConfig(score_threshold=0.9)
    assert est.replace(analysis=other).config.analysis == other
    assert est.replace(analysis=other, nms_iou=0.3).config.analysis.nms_iou == 0.3
    with pytest.raises(
        ValueError, match=r"cannot replace \['num_hypotheses', 'widths'\]: architecture fields"
    ):
        est.replace(num_hypotheses=3, widths=(8, 8))
    with pytest.raises(ValueError, match=r"cannot replace \['score'\]: not EstimatorConfig"):
        est.replace(score=0.3)
    with pytest.raises(ValueError, match=r"cannot change \['image_size'\] without retraining"):
        est.config.with_analysis(image_size=32)
    with pytest.raises(ValueError, match=r"architecture fields \['num_hypotheses'\]"):
        Estimator(est.model, toy_config(3))
    # A config that differs in its analysis only wraps the same network.
    assert Estimator(est.model, fewer.config).config.analysis.max_detections == 2


def test_couplings_are_validated_together() -> None:
    with pytest.raises(ValueError, match="allowed with mode_check='photometric' only"):
        AnalysisConfig(ambiguity_test="render")
    render = AnalysisConfig(mode_check="photometric", ambiguity_test="render")
    with pytest.raises(
        ValueError, match="allowed with mode_check='photometric' only, got 'contour'"
    ):
        render.replace(mode_check="contour")
    assert render.replace(mode_check="contour", ambiguity_test="pca").ambiguity_test == "pca"
    with pytest.raises(ValueError, match=r"max_detections=20 exceeds pre_nms_top_k=10"):
        AnalysisConfig(pre_nms_top_k=10, max_detections=20)
    est = Estimator(MultiHypothesisSSD(toy_config(2)))
    with pytest.raises(ValueError, match="allowed with mode_check='photometric' only"):
        est.replace(ambiguity_test="render")
    assert est.replace(mode_check="photometric", ambiguity_test="render").config.ambiguity_test
    bad = [
        (dict(mode_check="edges"), r"mode_check='edges'; allowed: \['contour', 'photometric'\]"),
        (dict(ambiguity_test="sift"), r"ambiguity_test='sift'; allowed: \['pca', 'render'\]"),
        (dict(score_threshold=1.5), r"score_threshold=1.5 is out of range; allowed: \[0.0, 1.0\]"),
        (dict(pre_nms_top_k=2.5), r"pre_nms_top_k=2.5; allowed: an integer"),
        (dict(cluster_unambiguous="yes"), r"cluster_unambiguous='yes'; allowed: True or False"),
        (dict(equivalence_threshold=-0.1), r"equivalence_threshold=-0.1 is out of range"),
        (dict(density_uniform_weight=(0.0, 1.0)), r"density_uniform_weight\[...\]=1.0 is out"),
        (dict(density_uniform_weight="0.1"), r"density_uniform_weight='0.1'; allowed: a seq"),
        (
            dict(density_concentration=(100.0,), density_uniform_weight=(0.0, 0.1)),
            r"density_uniform_weight has 2 entries and density_concentration 1",
        ),
    ]
    for kwargs, match in bad:
        with pytest.raises(ValueError, match=match):
            AnalysisConfig(**kwargs)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"unknown AnalysisConfig fields \['threshold'\]"):
        AnalysisConfig().replace(threshold=0.1)


def test_closed_sets_are_their_literals() -> None:
    assert MODE_CHECKS == get_args(ModeCheckName) == ("contour", "photometric")
    assert AMBIGUITY_TESTS == get_args(AmbiguityTest) == ("pca", "render")
    hints = {f.name: f.type for f in dataclasses.fields(AnalysisConfig)}
    assert hints["mode_check"] == "ModeCheckName" and hints["ambiguity_test"] == "AmbiguityTest"


def test_flat_reads_are_silent_and_flat_construction_is_deprecated() -> None:
    cfg = toy_config(2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for name in ANALYSIS_FIELDS:  # reads: the same values, no warning
            assert getattr(cfg, name) == getattr(cfg.analysis, name)
        EstimatorConfig(num_classes=1, class_names=("a",), analysis=AnalysisConfig())
    with pytest.warns(DeprecationWarning, match=r"pass analysis=AnalysisConfig\(score_thresh"):
        old = EstimatorConfig(num_classes=1, class_names=("a",), score_threshold=0.3)
    assert old.analysis == AnalysisConfig(score_threshold=0.3)
    with pytest.warns(DeprecationWarning, match="EstimatorConfig.analysis"):
        replaced = dataclasses.replace(old, ambiguity_threshold=0.1)
    assert replaced.analysis == AnalysisConfig(score_threshold=0.3, ambiguity_threshold=0.1)
    with pytest.warns(DeprecationWarning), pytest.raises(ValueError, match="score_threshold=2"):
        EstimatorConfig(num_classes=1, class_names=("a",), score_threshold=2)


def test_inference_fields_is_a_deprecated_alias() -> None:
    import ambigrasp.perception.inference as inference

    with pytest.warns(DeprecationWarning, match="use ambigrasp.perception.config.ANALYSIS_FIELDS"):
        fields = inference.INFERENCE_FIELDS
    assert fields == frozenset(ANALYSIS_FIELDS)
    assert fields >= {
        "score_threshold",
        "nms_iou",
        "pre_nms_top_k",
        "max_detections",
        "ambiguity_threshold",
        "meanshift_bandwidth",
        "cluster_unambiguous",
        "mode_check",
        "ambiguity_test",
        "equivalence_threshold",
        "extra",
    }  # the names the constant held before the split (new analysis fields join it)
    assert "INFERENCE_FIELDS" not in inference.__all__
    with pytest.raises(AttributeError, match="has no attribute 'nope'"):
        _ = inference.nope


def test_estimator_train_config_rename_keeps_a_deprecated_alias() -> None:
    import ambigrasp.perception as perception
    import ambigrasp.perception.train as train

    with pytest.warns(DeprecationWarning, match="it is EstimatorTrainConfig now"):
        old = train.TrainConfig
    assert old is train.EstimatorTrainConfig
    with pytest.warns(DeprecationWarning, match="EstimatorTrainConfig"):
        assert perception.TrainConfig is train.EstimatorTrainConfig
    assert perception.EstimatorTrainConfig is train.EstimatorTrainConfig
    assert perception.AnalysisConfig is AnalysisConfig
    with pytest.raises(ValueError, match=r"wta='hard'; allowed: \['relaxed', 'annealed'\]"):
        train.EstimatorTrainConfig(wta="hard")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"lr_schedule='step'; allowed: \['constant', 'cosine'\]"):
        train.EstimatorTrainConfig(lr_schedule="step")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown EstimatorTrainConfig keys"):
        train.EstimatorTrainConfig.from_dict({"bogus": 1})


def test_density_uniform_weight_per_class() -> None:
    """One weight per class, 0 when uncalibrated; the estimator's config wants one per class."""
    cfg = AnalysisConfig(density_concentration=(50.0, 900.0), density_uniform_weight=[0.1, 0])
    assert cfg.density_uniform_weight == (0.1, 0.0)
    assert cfg.density_uniform_weight_of(0) == 0.1 and cfg.density_uniform_weight_of(1) == 0.0
    assert AnalysisConfig().density_uniform_weight_of(5) == 0.0
    with pytest.raises(ValueError, match=r"class_id=2; allowed: \[0, 1\]"):
        cfg.density_uniform_weight_of(2)
    assert AnalysisConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    est = Estimator(MultiHypothesisSSD(toy_config(2)))
    with pytest.raises(ValueError, match="density_uniform_weight has 3 entries"):
        est.replace(density_uniform_weight=(0.0, 0.1, 0.2))
