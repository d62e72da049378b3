"""auv-env: multi-AUV formation control and gyroscopic obstacle avoidance on SE(3)."""

__version__ = "0.1.0"
