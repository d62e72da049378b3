"""The world around the fleet: obstacles and their geometry, formations and topologies, scenarios.

The names below are imported when first used (PEP 562): ``auv_env.world.state`` (what a policy reads)
stays importable without the compiled geometry.
"""

import importlib

__all__ = [
    "INSIDE",
    "NO_SECTION",
    "ON_SURFACE",
    "OUTSIDE",
    "Obstacles",
    "PlaneSection",
    "clearance",
    "plane_sections",
]


def __getattr__(name):
    if name in __all__:
        return getattr(importlib.import_module("auv_env.world.obstacles"), name)
    raise AttributeError(f"module 'auv_env.world' has no attribute {name!r}")
