"""`ambigrasp demo` (Quick start line 1) on one object: pictures, summary, mode check."""

from __future__ import annotations

import json

import pytest

from ambigrasp import demo
from ambigrasp.cli import main


def test_demo_writes_its_pictures_and_summary(tmp_path) -> None:
    out = tmp_path / "demo"
    argv = [
        "demo",
        "--objects",
        "asym_bracket",
        "--out",
        str(out),
        "--json",
        str(tmp_path / "s.json"),
    ]
    assert main(argv) == 0
    doc = json.loads((tmp_path / "s.json").read_text())
    # The shipped checkpoint's own analysis: the paper's contour check and PCA test.
    assert doc["perception"] == "multi" and doc["mode_check"] == "contour"
    rec = doc["objects"]["asym_bracket"]
    # Its hypotheses collapse on the asymmetric bracket: the PCA test sees it as unambiguous.
    assert rec["detected"] and rec["ambiguous"] is False and rec["gt_ambiguous"] is False
    assert rec["rot_err_deg"] < 20.0 and rec["success"] is True
    for suffix in ("hypotheses.png", "camera.png", "bingham.png", "grasp.gif"):
        assert (out / f"asym_bracket_{suffix}").stat().st_size > 0
    assert not list(out.glob(".*tmp"))
    argv[-1] = str(tmp_path / "c.json")
    assert main([*argv, "--mode-check", "photometric"]) == 0
    assert json.loads((tmp_path / "c.json").read_text())["mode_check"] == "photometric"


def test_old_module_path_still_works_and_warns() -> None:
    import ambigrasp.policies.demo as old

    for name in ("run_demo", "default_perception"):
        with pytest.warns(DeprecationWarning, match=rf"use ambigrasp\.demo\.{name}$"):
            assert getattr(old, name) is getattr(demo, name)
    with pytest.raises(AttributeError, match=r"'ambigrasp\.policies\.demo' has no attribute 'x'"):
        _ = old.x
