"""The vehicle's wrench limits: a commanded body wrench saturated per axis, as the thrusters deliver it."""

from __future__ import annotations

import numpy as np

from auv_env.dynamics.params import VehicleParams
from auv_env.jit import element_kernel, kernel

__all__ = ["saturate", "saturated"]


@element_kernel
def saturated(x, limit):
    """``x`` clipped to ``[-limit, limit]``: ``np.clip``'s result, NaN included."""
    if x < -limit:
        return -limit
    if x > limit:
        return limit
    return x


@kernel
def _saturate_kernel(wrench, limit, out):
    for a in range(wrench.shape[0]):
        for j in range(6):
            out[a, j] = saturated(wrench[a, j], limit[j])


def saturate(wrench: np.ndarray, vehicle: VehicleParams) -> np.ndarray:
    """The body wrench ``(..., 6)`` (N m, N; ``(tau, u)`` order) clipped per axis at the vehicle's
    limits; unchanged where a limit is absent (a new array only when the vehicle has a limit)."""
    if vehicle.max_torque is None and vehicle.max_force is None:
        return np.asarray(wrench, dtype=np.float64)
    w = np.ascontiguousarray(wrench, dtype=np.float64)
    out = np.empty(w.shape)
    _saturate_kernel(w.reshape(-1, 6), vehicle.saturation, out.reshape(-1, 6))
    return out
