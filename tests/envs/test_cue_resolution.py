"""benchmarks/cue_resolution.py: a turn along an exact symmetry changes (almost) no pixel of
the perception image, a turn of an asymmetric object changes many, and the cue axes are the
objects' own."""

from __future__ import annotations

import numpy as np
import pytest
from bench_helpers import load_benchmark

from ambigrasp.envs.objects import load_object


def _module():
    return load_benchmark("cue_resolution")


def test_cue_axes_are_the_symmetry_axes() -> None:
    cue = _module()
    for name in ("part_multi_sym", "cylinder", "marked_cylinder", "asym_bracket"):
        axis, point = cue.cue_axis(load_object(name))
        assert abs(abs(axis[2]) - 1.0) < 1e-6, name  # the z axis, as the objects are built
        # A point of the axis: the symmetry maps it to itself.
        obj = load_object(name)
        for S in obj.shape_symmetries_discrete:
            S = np.asarray(S)
            np.testing.assert_allclose(S[:3, :3] @ point + S[:3, 3], point, atol=1e-6)


def test_an_exact_symmetry_changes_nothing_and_an_asymmetric_turn_changes_much() -> None:
    cue = _module()
    plain = cue.measure("cylinder", views=3, image_size=64, threshold=25.0, seed=7)
    bracket = cue.measure("asym_bracket", views=3, image_size=64, threshold=25.0, seed=7)
    assert plain["views"] == bracket["views"] == 3
    assert plain["changed_px"]["15"]["median"] < 10  # faceting only
    assert bracket["changed_px"]["15"]["median"] > 40
    assert bracket["changed_px"]["30"]["median"] >= bracket["changed_px"]["5"]["median"]


def test_bad_arguments_are_named() -> None:
    cue = _module()
    with pytest.raises(SystemExit):
        cue.main(["--views", "0"])
    with pytest.raises(SystemExit):
        cue.main(["--objects", "teapot"])
