"""Scripted policies: the paper's consensus + gyroscopic-avoidance controller, and free drift."""

from baselines.consensus_gyro import ConsensusGyroPolicy, ControllerMemory
from baselines.zero import ZeroPolicy

__all__ = ["ConsensusGyroPolicy", "ControllerMemory", "ZeroPolicy"]
