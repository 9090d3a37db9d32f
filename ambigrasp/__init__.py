"""ambigrasp: Gymnasium grasping environments with multi-hypothesis 6D pose perception.

Importing the package registers the environments (``gym.make("ambigrasp/Grasp-v0")``);
``gym.make("ambigrasp:ambigrasp/Grasp-v0")`` imports and registers in one go.
"""

from ambigrasp._registration import ENV_IDS, register_envs

__version__ = "0.1.0"
__all__ = ["ENV_IDS", "__version__", "register_envs"]

register_envs()
