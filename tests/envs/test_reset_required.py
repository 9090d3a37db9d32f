"""What the envs do before and after the first reset (the episode's object is set by reset)."""

from __future__ import annotations

import numpy as np
import pytest

from ambigrasp.envs.grasp import GraspEnv
from ambigrasp.perception.rotations import quat_to_matrix


def test_true_rotation_needs_a_reset_then_is_the_objects():
    env = GraspEnv(object="box", ground_truth=False)
    try:
        assert env.object_name is None
        with pytest.raises(RuntimeError, match=r"reset\(\)"):
            env.true_rotation()
        env.reset(seed=3)
        R = env.true_rotation()
        q = env.scene.object_pose("box")[1]
        np.testing.assert_allclose(R, quat_to_matrix(q), atol=1e-12)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)
    finally:
        env.close()
