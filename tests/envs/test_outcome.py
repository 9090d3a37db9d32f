"""TaskOutcome (envs.outcome): the typed task predicates the envs derive success, termination
and the outcome's info entries from."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ambigrasp.envs.outcome import TaskOutcome


def test_info_entries_are_the_defined_predicates_only() -> None:
    grasp = TaskOutcome(success=True, lift_height_m=0.12, both_pads_contact=True, diverged=False)
    assert grasp.info() == {
        "is_success": True,
        "lift_height_m": 0.12,
        "both_pads_contact": True,
        "physics_diverged": False,
    }
    # Lift-v0 at reset: no physics ran, so no physics_diverged entry; the goal distance.
    reset = TaskOutcome(success=False, lift_height_m=0, both_pads_contact=False, distance_m=0.16)
    assert reset.info() == {
        "is_success": False,
        "lift_height_m": 0.0,
        "both_pads_contact": False,
        "distance_m": 0.16,
    }
    assert isinstance(reset.lift_height_m, float)
    orient = dataclasses.replace(grasp, feature_error_deg=16.7, at_rest=True, held_on=True)
    info = orient.info()
    assert info["feature_error_deg"] == 16.7 and info["at_rest"] is True
    assert "held_on" not in info  # the task names what was held


@pytest.mark.parametrize(
    ("field", "value", "allowed"),
    [
        ("success", np.bool_(True), "True or False"),
        ("both_pads_contact", 1, "True or False"),
        ("lift_height_m", float("nan"), "a finite float"),
        ("lift_height_m", True, "a finite float"),
        ("diverged", "no", "True or False or None"),
        ("distance_m", float("inf"), "a finite float"),
    ],
)
def test_bad_values_are_named(field: str, value: object, allowed: str) -> None:
    kwargs: dict[str, object] = dict(success=False, lift_height_m=0.0, both_pads_contact=False)
    kwargs[field] = value
    with pytest.raises(ValueError, match=f"TaskOutcome.{field}=.*allowed: {allowed}"):
        TaskOutcome(**kwargs)  # type: ignore[arg-type]


def test_the_old_dict_keys_still_read_with_a_deprecation_warning() -> None:
    out = TaskOutcome(success=True, lift_height_m=0.11, both_pads_contact=True, diverged=False)
    with pytest.warns(
        DeprecationWarning, match=r'outcome\["lift_m"\] is deprecated.*lift_height_m'
    ):
        assert out["lift_m"] == 0.11
    with pytest.warns(DeprecationWarning):
        assert out["success"] is True and out["grasped"] is True and out["diverged"] is False
    with pytest.warns(DeprecationWarning), pytest.raises(KeyError):
        out["held_on"]  # undefined without hold geoms, as the old dict lacked the key
    with pytest.raises(KeyError):
        out["nonsense"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.success = False  # type: ignore[misc]
