"""Gyroscopic obstacle avoidance (paper sec. 4, after Chang & Marsden 2003; design section 7).

In a plane with coordinates ``(q_1, q_2)``, the gyroscopic force ``S q_dot`` with
``S = [[0, -w], [w, 0]]`` is orthogonal to ``q_dot``: it does no work and only turns the velocity. Its
rate, with ``d`` the vector from the agent to the closest obstacle point, is

    w = +pi V_max / |d|   if |d| <= r_det and d . q_dot > 0 and det[d, q_dot] >= 0
    w = -pi V_max / |d|   if |d| <= r_det and d . q_dot > 0 and det[d, q_dot] <  0
    w = 0                 otherwise,            det[a, b] = a_1 b_2 - a_2 b_1,

so an agent heading at an obstacle turns away from it, to the side its velocity already leans to.

Two edge cases the formula leaves open, closed here (design section 7): the gain ``pi V_max / |d|`` is
unbounded as ``|d| -> 0``, so the controller floors ``|d|`` at its safety radius (``min_distance``);
the in-plane distance is never below the 3D clearance, so the floor binds only in a collision and
changes nothing in a collision-free run. And at ``d = 0`` (on the obstacle) neither test has a
direction: a moving agent turns left (the ``det = 0`` case) at the floored rate instead of stopping.
"""

from __future__ import annotations

import math

import numpy as np

from auv_env.jit import element_kernel

__all__ = ["gyroscopic_rate", "inter_agent_direction", "signed_angle_within"]


@element_kernel
def gyro_rate_scalar(d0, d1, q0, q1, r_det, v_max, keep_sign, approach_margin, min_distance):
    """The rate ``w`` (rad/s) above.

    ``keep_sign`` (+-1) forces the turning direction (0 leaves it free); ``approach_margin`` relaxes
    the approach test to ``d . q_dot > -approach_margin |d| |q_dot|`` (0 is the paper's test). Both are
    the hysteresis of an avoidance already under way. ``min_distance`` (m) floors ``|d|`` in the gain
    (0: the paper's unbounded gain).
    """
    dist = math.sqrt(d0 * d0 + d1 * d1)
    speed = math.sqrt(q0 * q0 + q1 * q1)
    sign = keep_sign if keep_sign != 0.0 else 1.0
    if dist > r_det:
        return 0.0
    if dist == 0.0:  # on the obstacle: no direction to test; a moving agent turns at the floored rate
        return sign * math.pi * v_max / min_distance if (speed > 0.0 and min_distance > 0.0) else 0.0
    if d0 * q0 + d1 * q1 <= -approach_margin * dist * speed:
        return 0.0
    if keep_sign == 0.0:
        sign = 1.0 if d0 * q1 - d1 * q0 >= 0.0 else -1.0
    return sign * math.pi * v_max / max(dist, min_distance)


def gyroscopic_rate(d, q_dot, detection_range: float, v_max: float, min_distance: float = 0.0) -> np.ndarray:
    """Vectorised ``w`` for ``d (..., 2)`` and ``q_dot (..., 2)``; see the module docstring."""
    d = np.asarray(d, dtype=np.float64)
    q_dot = np.asarray(q_dot, dtype=np.float64)
    d, q_dot = np.broadcast_arrays(d, q_dot)
    out = np.empty(d.shape[:-1])
    flat_d, flat_q, flat_out = d.reshape(-1, 2), q_dot.reshape(-1, 2), out.reshape(-1)
    for n in range(flat_out.shape[0]):
        flat_out[n] = gyro_rate_scalar(
            flat_d[n, 0],
            flat_d[n, 1],
            flat_q[n, 0],
            flat_q[n, 1],
            detection_range,
            v_max,
            0.0,
            0.0,
            min_distance,
        )
    return out


@element_kernel
def signed_angle_within(v0, v1, w0, w1):
    """The paper's ``varpi(v, w)``: signed angle from ``v`` to ``w`` if ``v . w >= 0``, else 0."""
    if v0 * w0 + v1 * w1 < 0.0:
        return 0.0
    return math.atan2(v0 * w1 - v1 * w0, v0 * w0 + v1 * w1)


@element_kernel
def inter_agent_direction(q21_0, q21_1, v1_0, v1_1, v2_0, v2_1):
    """The paper's mapping ``f`` (sec. 4.2, cases 1-4) for agent 1 near agent 2, in the plane.

    ``q21`` is the vector from agent 1 to agent 2, ``v1`` and ``v2`` their velocities. Case 1 (1 heads
    towards 2, 2 heads away): compare the angles of both velocities from ``q21``. Case 2 (head-on):
    compare ``v1`` with ``-v2``. Case 3 (2 closes in from behind): compare both from ``q12 = -q21``.
    Case 4 (moving apart): 0. The extraction lost the signs in cases 2 and 3; these are the choices
    under which each case turns agent 1 away from agent 2's path.
    """
    a1 = q21_0 * v1_0 + q21_1 * v1_1
    a2 = q21_0 * v2_0 + q21_1 * v2_1
    if a1 >= 0.0 and a2 >= 0.0:
        return (
            1.0
            if signed_angle_within(q21_0, q21_1, v1_0, v1_1) >= signed_angle_within(q21_0, q21_1, v2_0, v2_1)
            else -1.0
        )
    if a1 >= 0.0 and a2 < 0.0:
        return (
            1.0
            if signed_angle_within(q21_0, q21_1, v1_0, v1_1)
            >= signed_angle_within(q21_0, q21_1, -v2_0, -v2_1)
            else -1.0
        )
    if a1 < 0.0 and a2 < 0.0:
        return (
            1.0
            if signed_angle_within(-q21_0, -q21_1, v1_0, v1_1)
            > signed_angle_within(-q21_0, -q21_1, v2_0, v2_1)
            else -1.0
        )
    return 0.0
