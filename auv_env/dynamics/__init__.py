"""Vehicle parameters and the Lie-group integration of Kirchhoff's equations with damping."""

from auv_env.dynamics.limits import saturate, saturated
from auv_env.dynamics.params import VehicleParams
from auv_env.dynamics.rigid_body import (
    body_acceleration,
    kinetic_energy,
    rkmk4_step,
    rkmk4_step_where,
    spatial_momentum,
)

__all__ = [
    "VehicleParams",
    "body_acceleration",
    "kinetic_energy",
    "rkmk4_step",
    "rkmk4_step_where",
    "saturate",
    "saturated",
    "spatial_momentum",
]
