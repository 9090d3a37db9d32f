"""ambigrasp: Gymnasium grasping environments with multi-hypothesis 6D pose perception."""

__version__ = "0.1.0"
