"""Non-learned grasp policies: the scripted planner fed by a perception mode.

``ScriptedGraspPolicy`` reads the observation only (never the simulator), so fed oracle
perception it proves the objects, gripper and physics are graspable, and fed estimated
perception it is the naive pipeline that trusts the single robust pose.
"""

from __future__ import annotations

import numpy as np

from ambigrasp.envs.grasp import action_from_grasp
from ambigrasp.envs.objects import OBJECT_NAMES, load_object
from ambigrasp.envs.planner import plan_top_down_grasp
from ambigrasp.perception.rotations import quat_to_matrix


class ScriptedGraspPolicy:
    """Plan a centred top-down grasp across the narrow side of the observed robust pose.

    Args:
        class_names: the env's detector classes (``env.unwrapped.class_names``).
    """

    def __init__(self, class_names: tuple[str, ...] = OBJECT_NAMES):
        self.class_names = tuple(class_names)

    def predict(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Return the action for one (unbatched) observation."""
        if obs["detection"][0] < 0.5:
            # Nothing detected: a vertical grasp at the anchor is the least harmful guess.
            return np.zeros(4, dtype=np.float32)
        name = self.class_names[int(np.argmax(obs["object_class"]))]
        pose = np.asarray(obs["pose"], dtype=np.float64)
        grasp = plan_top_down_grasp(load_object(name), quat_to_matrix(pose[3:]), pose[:3])
        return action_from_grasp(grasp, pose[:3])
