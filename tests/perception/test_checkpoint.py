"""Estimator export/import and training state: round trips and named errors, never pickles."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from toy import toy_config, toy_sample

from ambigrasp.perception import load_estimator, save_estimator
from ambigrasp.perception.checkpoint import (
    latest_training_state,
    load_training_state,
    save_training_state,
)
from ambigrasp.perception.inference import Estimator
from ambigrasp.perception.model import MultiHypothesisSSD, preprocess


def _model(m: int = 3, seed: int = 0) -> MultiHypothesisSSD:
    torch.manual_seed(seed)
    model = MultiHypothesisSSD(toy_config(m, score_threshold=0.0, max_detections=3))
    # Non-trivial BatchNorm statistics, which must travel with the weights.
    model.train()
    with torch.no_grad():
        model(preprocess(torch.randint(0, 256, (4, 64, 64, 3), dtype=torch.uint8)))
    return model.eval()


def test_round_trip_identical_outputs(tmp_path: Path) -> None:
    model = _model()
    est = Estimator(model)
    weights, meta = save_estimator(
        est,
        model.config,
        tmp_path / "est",
        metrics={"adi": 0.5},
        command="ambigrasp train-estimator --preset smoke",
    )
    assert weights.name == "est.safetensors" and meta.name == "est.json"
    doc = json.loads(meta.read_text())
    assert doc["metrics"] == {"adi": 0.5} and doc["class_names"] == ["square", "marked"]
    assert doc["command"].startswith("ambigrasp train-estimator")
    images = np.stack([toy_sample(np.random.default_rng(i))["image"] for i in range(2)])
    ref_dense = est.forward(images)
    ref = est.detect(images)
    for path in (tmp_path / "est", weights, meta, str(meta)):
        # The in-memory model is contiguous (NCHW): the same layout loads to the same bits.
        loaded = load_estimator(path, channels_last=False)
        assert loaded.config == model.config
        dense = loaded.forward(images)
        for a, b in zip(ref_dense, dense, strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=0)
        dets = loaded.detect(images)
        assert [len(d) for d in dets] == [len(d) for d in ref] == [3, 3]
        for da, db in zip(ref[0] + ref[1], dets[0] + dets[1], strict=True):
            np.testing.assert_array_equal(da.quaternions, db.quaternions)
            np.testing.assert_array_equal(da.depths_m, db.depths_m)
            assert da.score == db.score


def test_figures_not_computed_are_written_as_json_null(tmp_path: Path) -> None:
    model = _model()
    metrics = {"bal_acc": float("nan"), "per_class": [1.0, float("inf")], "nested": {"x": -0.0}}
    _, meta = save_estimator(Estimator(model), model.config, tmp_path / "est", metrics=metrics)

    def refuse(name: str) -> float:
        raise AssertionError(f"{name} written: not standard JSON")

    doc = json.loads(meta.read_text(), parse_constant=refuse)
    assert doc["metrics"] == {"bal_acc": None, "per_class": [1.0, None], "nested": {"x": 0.0}}
    assert load_estimator(tmp_path / "est").config == model.config


def test_missing_files_are_named(tmp_path: Path) -> None:
    with pytest.raises(OSError, match=r"nothing.json"):
        load_estimator(tmp_path / "nothing")
    save_estimator(_model(), _model().config, tmp_path / "est")
    (tmp_path / "est.safetensors").unlink()
    with pytest.raises(OSError, match=r"est.safetensors"):
        load_estimator(tmp_path / "est.json")


def test_truncated_file_is_named(tmp_path: Path) -> None:
    model = _model()
    weights, _ = save_estimator(model, model.config, tmp_path / "est")
    data = weights.read_bytes()
    weights.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"est\.safetensors.*truncated"):
        load_estimator(tmp_path / "est")
    weights.write_bytes(data[:5])
    with pytest.raises(ValueError, match=r"est\.safetensors"):
        load_estimator(tmp_path / "est")


def test_pickle_renamed_is_refused_without_unpickling(tmp_path: Path) -> None:
    model = _model()
    weights, _ = save_estimator(model, model.config, tmp_path / "est")

    class Boom:
        def __reduce__(self):
            return (pytest.fail, ("the checkpoint loader unpickled a file",))

    weights.write_bytes(pickle.dumps(Boom()))
    with pytest.raises(ValueError, match=r"est\.safetensors is not a safetensors file.*pickle"):
        load_estimator(weights)
    torch_save_zip = tmp_path / "zip.safetensors"
    torch.save(model.state_dict(), torch_save_zip)
    (tmp_path / "zip.json").write_text((tmp_path / "est.json").read_text())
    with pytest.raises(ValueError, match=r"zip\.safetensors is not a safetensors file"):
        load_estimator(tmp_path / "zip")


def test_mismatched_config_is_named(tmp_path: Path) -> None:
    model = _model(m=3)
    _, meta = save_estimator(model, model.config, tmp_path / "est")
    doc = json.loads(meta.read_text())
    doc["config"]["num_hypotheses"] = 5
    meta.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"est\.safetensors does not match.*pose_predictors"):
        load_estimator(tmp_path / "est")
    doc["config"]["num_hypotheses"] = 0
    meta.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"est\.json.*num_hypotheses=0"):
        load_estimator(tmp_path / "est")
    meta.write_text("{not json")
    with pytest.raises(ValueError, match=r"est\.json is not valid JSON"):
        load_estimator(tmp_path / "est")
    doc["format_version"] = 99
    meta.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"est\.json has format_version=99"):
        load_estimator(tmp_path / "est")


def test_training_state_round_trip(tmp_path: Path) -> None:
    model = _model()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.train()
    out = model(preprocess(torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)))
    sum(o.float().mean() for o in out).backward()
    opt.step()
    torch.manual_seed(123)
    rng_before = torch.get_rng_state()
    for step in (5, 10, 15):
        save_training_state(tmp_path, step, model, opt, {"note": "x"}, keep=2)
    dirs = sorted(p.name for p in (tmp_path / "checkpoints").iterdir() if p.is_dir())
    assert dirs == ["step-00000010", "step-00000015"]
    latest = latest_training_state(tmp_path)
    assert latest is not None and latest.name == "step-00000015"
    torch.manual_seed(999)
    model2 = _model(seed=7)
    opt2 = torch.optim.Adam(model2.parameters(), lr=1e-3)
    doc = load_training_state(latest, model2, opt2)
    assert doc["step"] == 15 and doc["note"] == "x"
    assert torch.equal(torch.get_rng_state(), rng_before)
    for a, b in zip(model.state_dict().values(), model2.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    s1, s2 = opt.state_dict(), opt2.state_dict()
    assert s1["param_groups"][0]["lr"] == s2["param_groups"][0]["lr"]
    for pid, st in s1["state"].items():
        for key, value in st.items():
            assert torch.equal(torch.as_tensor(value), torch.as_tensor(s2["state"][pid][key]))
    assert latest_training_state(tmp_path / "none") is None


def test_channels_last_by_default_same_outputs_to_rounding(tmp_path: Path) -> None:
    """load_estimator keeps the convolutions in channels-last memory by default (a faster
    kernel on the CPU): the weights' values and the detections are the contiguous layout's, to
    float rounding; a non-bool is refused by name."""
    model = _model()
    save_estimator(Estimator(model), model.config, tmp_path / "est", command="test")
    fast = load_estimator(tmp_path / "est")
    plain = load_estimator(tmp_path / "est", channels_last=False)
    conv = fast.model.stages[0][0].weight
    assert conv.is_contiguous(memory_format=torch.channels_last) and not conv.is_contiguous()
    assert plain.model.stages[0][0].weight.is_contiguous()
    fast_state, plain_state = fast.model.state_dict(), plain.model.state_dict()
    assert list(fast_state) == list(plain_state)
    for name, a in fast_state.items():
        torch.testing.assert_close(a, plain_state[name], rtol=0, atol=0)  # values, not layouts
    images = np.stack([toy_sample(np.random.default_rng(i))["image"] for i in range(2)])
    for a, b in zip(fast.forward(images), plain.forward(images), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    dets_fast, dets_plain = fast.detect(images), plain.detect(images)
    assert [len(d) for d in dets_fast] == [len(d) for d in dets_plain] == [3, 3]
    for da, db in zip(dets_fast[0] + dets_fast[1], dets_plain[0] + dets_plain[1], strict=True):
        np.testing.assert_allclose(da.quaternions, db.quaternions, atol=1e-4)
        assert abs(da.score - db.score) < 1e-4
    with pytest.raises(ValueError, match=r"channels_last='yes'; allowed: True or False"):
        load_estimator(tmp_path / "est", channels_last="yes")  # type: ignore[arg-type]
