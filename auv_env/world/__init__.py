"""The world around the fleet: obstacles and their geometry, formations and topologies, scenarios."""

from auv_env.world.obstacles import (
    INSIDE,
    NO_SECTION,
    ON_SURFACE,
    OUTSIDE,
    Obstacles,
    PlaneSection,
    clearance,
    plane_sections,
)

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
