"""The typed result of a task's evaluation: what one act (or one control step) achieved.

In the spirit of ManiSkill's ``evaluate()``: each env computes its task predicates once, in one
place, as a :class:`TaskOutcome`; ``step`` derives the reward terms, ``terminated`` and the
``info`` entries from it, so success has one definition per task:

* ``Grasp-v0`` and ``ActiveGrasp-v0``: the act's physics returns it
  (:meth:`~ambigrasp.envs.grasp.GraspEnv.execute_grasp`,
  :meth:`~ambigrasp.envs.active.ActiveGraspEnv.execute_task`), because success needs the whole
  hold, not only the final state;
* ``Lift-v0``: :meth:`~ambigrasp.envs.lift.LiftEnv.evaluate` reads the current state and
  goals at reset and after every step.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, fields
from typing import Any

_LEGACY_KEYS = {
    "success": "success",
    "lift_m": "lift_height_m",
    "grasped": "both_pads_contact",
    "diverged": "diverged",
    "held_on": "held_on",
    "held_on_handle": "held_on",
    "feature_error_deg": "feature_error_deg",
    "at_rest": "at_rest",
}
"""Keys of the dicts ``execute_grasp``/``execute_task`` returned before this type -> fields."""
_BOOL_FIELDS = frozenset({"success", "both_pads_contact", "diverged", "held_on", "at_rest"})


@dataclass(frozen=True)
class TaskOutcome:
    """The task predicates of one act or step; optional fields are None where the task does
    not define them (and then give no ``info`` entry).

    Attributes:
        success: the task's success predicate (``info["is_success"]``).
        lift_height_m: how far the object's origin rose (Grasp/ActiveGrasp: from the act's
            start to the end of the hold, 0 after a divergence; Lift: above its resting height).
        both_pads_contact: both finger pads touched the object (Grasp/ActiveGrasp: after
            closing; Lift: now).
        diverged: the physics diverged during the act or step (MuJoCo reset the state; the
            env truncates); None where no physics ran (``Lift-v0``'s reset).
        distance_m: ``Lift-v0``: distance of the object's origin from the goal.
        held_on: both pads touched the given hold geoms (the cup's handle) through the whole
            hold and at its end, and the lift succeeded; None when no hold geoms were given.
        feature_error_deg: ``orient``: azimuth error of the placed object's feature (180 when
            the feature's azimuth is undefined).
        at_rest: ``orient``: the placed object rests on the table.
    """

    success: bool
    lift_height_m: float
    both_pads_contact: bool
    diverged: bool | None = None
    distance_m: float | None = None
    held_on: bool | None = None
    feature_error_deg: float | None = None
    at_rest: bool | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            optional = f.default is None
            if value is None and optional:
                continue
            allowed = ("True or False" if f.name in _BOOL_FIELDS else "a finite float") + (
                " or None" if optional else ""
            )
            if f.name in _BOOL_FIELDS:
                ok = isinstance(value, bool)
            else:
                ok = (
                    isinstance(value, (int, float))
                    and not isinstance(value, bool)
                    and math.isfinite(value)
                )
                if ok:
                    object.__setattr__(self, f.name, float(value))
            if not ok:
                raise ValueError(f"TaskOutcome.{f.name}={value!r}; allowed: {allowed}")

    def info(self) -> dict[str, Any]:
        """The ``info`` entries every task reports from its outcome: ``is_success``,
        ``lift_height_m``, ``both_pads_contact``, and ``physics_diverged``, ``distance_m``,
        ``feature_error_deg``, ``at_rest`` where defined. ``held_on`` is left to the task,
        which names what was held (``ActiveGrasp-v0``: ``held_on_handle``)."""
        out: dict[str, Any] = {
            "is_success": self.success,
            "lift_height_m": self.lift_height_m,
            "both_pads_contact": self.both_pads_contact,
        }
        if self.diverged is not None:
            out["physics_diverged"] = self.diverged
        for name in ("distance_m", "feature_error_deg", "at_rest"):
            value = getattr(self, name)
            if value is not None:
                out[name] = value
        return out

    def __getitem__(self, key: str) -> Any:
        """Deprecated: the dict the act methods returned before (``outcome["lift_m"]``);
        read the attributes instead (``outcome.lift_height_m``)."""
        if key not in _LEGACY_KEYS:
            raise KeyError(key)
        name = _LEGACY_KEYS[key]
        warnings.warn(
            f'outcome["{key}"] is deprecated: the act returns a TaskOutcome; use outcome.{name}',
            DeprecationWarning,
            stacklevel=2,
        )
        value = getattr(self, name)
        if value is None:
            raise KeyError(key)
        return value
