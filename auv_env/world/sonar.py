"""A forward-looking sonar per AUV: obstacles are known only inside a cone around the body x axis, with
range and bearing noise (design section 18).

``[sonar]`` in a scenario file; without it every AUV knows every obstacle exactly (the paper's
assumption). Keys, all optional:

| key | unit | default | meaning |
|---|---|---|---|
| ``half_angle`` | deg | 60 | half-angle of the cone around the body x axis |
| ``range`` | m | 50 | the farthest surface seen |
| ``range_noise`` | m | 0.1 | standard deviation of the measured range to a sphere's centre |
| ``bearing_noise`` | deg | 0.5 | standard deviation of its azimuth and of its elevation (body frame) |

A sphere is seen when some of it lies inside the cone and within range: its surface is at most
``range`` away and the angle between the body x axis and its centre is at most ``half_angle +
asin(radius / distance)`` (an AUV inside a sphere sees it). The sonar then measures the centre's range,
azimuth and elevation with Gaussian noise (three standard normals per AUV and obstacle, from the
episode's generator, drawn whether it is seen or not so that the draws never depend on the state);
radius and velocity come from the obstacle's track (known exactly). Nothing is remembered: a sphere
that leaves the cone is no longer known.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from auv_env.jit import element_kernel
from auv_env.tables import check_table, number

__all__ = ["SONAR_DRAWS", "Sonar", "SonarArrays", "sonar_into"]

#: Standard normals per AUV and obstacle: range, azimuth, elevation.
SONAR_DRAWS = 3

CHECKS = {
    "half_angle": number(0, 180),
    "range": number(0, 1e6),
    "range_noise": number(0, 1e3),
    "bearing_noise": number(0, 180),
}


class SonarArrays(NamedTuple):
    """A :class:`Sonar` as the compiled step reads it (radians, metres)."""

    half_angle: float
    range: float
    range_noise: float
    bearing_noise: float
    cos_half: float
    sin_half: float


@dataclass(frozen=True)
class Sonar:
    """The ``[sonar]`` table (see the module docstring)."""

    half_angle: float = 60.0
    range: float = 50.0
    range_noise: float = 0.1
    bearing_noise: float = 0.5

    @classmethod
    def from_table(cls, table: dict) -> Sonar:
        check_table(table, CHECKS, "sonar")
        return cls(**{k: float(v) for k, v in table.items()})

    def arrays(self) -> SonarArrays:
        half = math.radians(self.half_angle)
        noise = (float(self.range_noise), math.radians(self.bearing_noise))
        return SonarArrays(half, float(self.range), *noise, math.cos(half), math.sin(half))


@element_kernel
def _turned(c, s, angle):
    """``(cos, sin)`` of an angle whose ``(cos, sin)`` are ``(c, s)``, plus ``angle`` (rad)."""
    ca, sa = math.cos(angle), math.sin(angle)
    return c * ca - s * sa, s * ca + c * sa


@element_kernel
def sonar_into(pose, center, radius, normals, sonar, out_center):
    """One AUV's sonar on one sphere: whether it is seen, and its measured centre (inertial, m) in
    ``out_center (3,)`` (untouched when unseen). ``pose (4, 4)`` true, ``normals (3,)`` standard."""
    p0 = p1 = p2 = 0.0
    for r in range(3):  # the centre in body coordinates: R^T (c - x)
        d = center[r] - pose[r, 3]
        p0 += pose[r, 0] * d
        p1 += pose[r, 1] * d
        p2 += pose[r, 2] * d
    dist = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    if dist - radius > sonar.range:
        return False
    if dist > radius:  # outside the sphere: some of it must be inside the cone, without a trig call:
        # angle <= half_angle + asin(r / d)  <=>  cos(angle) >= cos(half_angle + asin(r / d))
        s_b = radius / dist
        c_b = math.sqrt(1.0 - s_b * s_b)
        # (a cone wider than a hemisphere may already hold every direction: half_angle + asin >= pi)
        below_pi = sonar.half_angle <= 0.5 * math.pi or s_b < sonar.sin_half
        if below_pi and p0 < dist * (sonar.cos_half * c_b - sonar.sin_half * s_b):
            return False
    measured = max(dist + sonar.range_noise * normals[0], 0.0)
    # the measured direction: azimuth and elevation of the true one (their cosines and sines from the
    # components, no atan2), each turned by its noise angle; at the poles (rho = 0) the azimuth is 0
    rho = math.sqrt(p0 * p0 + p1 * p1)
    c_az, s_az = (p0 / rho, p1 / rho) if rho > 0.0 else (1.0, 0.0)
    c_el, s_el = (rho / dist, p2 / dist) if dist > 0.0 else (1.0, 0.0)
    if sonar.bearing_noise > 0.0:
        c_az, s_az = _turned(c_az, s_az, sonar.bearing_noise * normals[1])
        c_el, s_el = _turned(c_el, s_el, sonar.bearing_noise * normals[2])
    b0 = measured * c_el * c_az
    b1 = measured * c_el * s_az
    b2 = measured * s_el
    for r in range(3):
        out_center[r] = pose[r, 3] + pose[r, 0] * b0 + pose[r, 1] * b1 + pose[r, 2] * b2
    return True
