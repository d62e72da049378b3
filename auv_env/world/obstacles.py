"""Spherical obstacles in constant-velocity motion, and the AUV-to-obstacle geometry (design section 7).

Frames: obstacle centres and velocities are inertial (m, m/s). The in-plane geometry is that of the
plane through an AUV's centre spanned by its body axes ``b1, b2`` (``"horizontal"``, normal ``R e3``) or
``b1, b3`` (``"vertical"``, normal ``R e2``). For a sphere of centre ``c`` and radius ``r`` that plane
cuts a circle of centre ``c - h n`` and radius ``sqrt(r^2 - h^2)``, ``h = (c - x) . n``; there is no
section when ``|h| >= r`` (a tangent plane touches a single point, which is taken as no section).

Safety, one definition for the envs, the controller and the metrics: every AUV carries a *safety
sphere* of radius ``r_s`` (``controller.safety_radius``) about its centre, and a collision is a safety
sphere touching an obstacle (the 3D clearance from the AUV's centre to the surface is below ``r_s``) or
another AUV's safety sphere (the *gap* ``|x_a - x_b| - 2 r_s`` between the two spheres is below 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from auv_env.jit import element_kernel, kernel, noalloc_kernel

__all__ = [
    "INSIDE",
    "NO_SECTION",
    "ON_SURFACE",
    "OUTSIDE",
    "PLANES",
    "Obstacles",
    "PlaneSection",
    "auv_gaps",
    "clearance",
    "plane_sections",
    "plane_sections_batch",
]

#: Section status codes (``PlaneSection.status``).
OUTSIDE = 0  #: the AUV is outside the section circle; ``d`` points to its nearest point
NO_SECTION = 1  #: the plane misses the sphere; ``d = 0`` and the distance is ``inf``
ON_SURFACE = 2  #: the AUV is on the circle (within ``SURFACE_TOLERANCE``); ``d = 0``, distance 0
INSIDE = 3  #: the AUV is inside the circle; ``d`` points to the nearest circle point, distance < 0

#: Body axes ``(first, second, normal)`` of each avoidance plane, as column indices of ``R``.
PLANES = {"horizontal": (0, 1, 2), "vertical": (0, 2, 1)}
#: Distance (m) within which an AUV counts as on a surface.
SURFACE_TOLERANCE = 1e-12


class PlaneSection(NamedTuple):
    """In-plane geometry of ``N`` AUVs against ``K`` spheres, each field batched as ``(..., N, K, ...)``.

    Attributes:
        d_world: ``(..., N, K, 3)`` inertial vector from the AUV to the nearest point of the circle.
        d_plane: ``(..., N, K, 2)`` the same vector in the plane's body coordinates ``(b1, b2)`` or
            ``(b1, b3)``.
        distance: ``(..., N, K)`` signed in-plane distance to the circle (m): ``|d|`` outside,
            negative inside, 0 on it, ``inf`` with no section.
        status: ``(..., N, K)`` int8: ``OUTSIDE``, ``NO_SECTION``, ``ON_SURFACE`` or ``INSIDE``.
    """

    d_world: np.ndarray
    d_plane: np.ndarray
    distance: np.ndarray
    status: np.ndarray


@element_kernel
def section_into(R, x, c, r, axes, d_world, d_plane):
    """One AUV (rotation ``R``, position ``x``) against one sphere; returns ``(distance, status)``."""
    n0 = R[0, axes[2]]
    n1 = R[1, axes[2]]
    n2 = R[2, axes[2]]
    # relative position first: c - x is exact when the two are close, c - h n - x is not
    r0 = c[0] - x[0]
    r1 = c[1] - x[1]
    r2 = c[2] - x[2]
    h = r0 * n0 + r1 * n1 + r2 * n2
    for i in range(3):
        d_world[i] = 0.0
    d_plane[0] = 0.0
    d_plane[1] = 0.0
    if abs(h) >= r:
        return math.inf, NO_SECTION
    rho = math.sqrt((r - h) * (r + h))
    # vector from the AUV to the circle's centre c - h n; it lies in the plane
    e0 = r0 - h * n0
    e1 = r1 - h * n1
    e2 = r2 - h * n2
    # remove the round-off left along the normal: near the circle's centre it would tilt d out of plane
    en = e0 * n0 + e1 * n1 + e2 * n2
    e0 -= en * n0
    e1 -= en * n1
    e2 -= en * n2
    # direction to the centre, scaled by the largest component first so tiny offsets neither
    # underflow nor overflow; within round-off of the centre every direction is nearest: d = 0
    big = max(abs(e0), abs(e1), abs(e2))
    scale = abs(r0) + abs(r1) + abs(r2) + r
    if big <= 1e-13 * scale:
        return -rho, INSIDE if rho > SURFACE_TOLERANCE else ON_SURFACE
    e0 /= big
    e1 /= big
    e2 /= big
    norm = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    signed = big * norm - rho
    if abs(signed) <= SURFACE_TOLERANCE:
        return 0.0, ON_SURFACE
    scale = signed / norm
    d_world[0] = scale * e0
    d_world[1] = scale * e1
    d_world[2] = scale * e2
    for k in range(2):
        col = axes[k]
        d_plane[k] = R[0, col] * d_world[0] + R[1, col] * d_world[1] + R[2, col] * d_world[2]
    return signed, OUTSIDE if signed > 0.0 else INSIDE


_OK, _BAD_POSE, _BAD_SPHERE = 0, 1, 2


@kernel
def _check_inputs(points, centers, radii):
    """Status of the inputs: every entry finite and every radius positive."""
    for a in range(points.shape[0]):
        for i in range(points.shape[1]):
            for j in range(points.shape[2]):
                if not np.isfinite(points[a, i, j]):
                    return _BAD_POSE
    for k in range(centers.shape[0]):
        if not (np.isfinite(radii[k]) and radii[k] > 0.0):
            return _BAD_SPHERE
        for i in range(3):
            if not np.isfinite(centers[k, i]):
                return _BAD_SPHERE
    return _OK


@kernel
def sections_kernel(pose, centers, radii, axes, d_world, d_plane, distance, status):
    """All pairs: ``pose (N, 4, 4)``, ``centers (K, 3)``, ``radii (K,)``; outputs ``(N, K, ...)``."""
    code = _check_inputs(pose, centers, radii)
    if code != _OK:
        return code
    for a in range(pose.shape[0]):
        R = pose[a, 0:3, 0:3]
        x = pose[a, 0:3, 3]
        for k in range(centers.shape[0]):
            dist, code = section_into(R, x, centers[k], radii[k], axes, d_world[a, k], d_plane[a, k])
            distance[a, k] = dist
            status[a, k] = code
    return _OK


@kernel
def sections_batch_kernel(pose, centers, radii, axes, d_world, d_plane, distance, status):
    """:func:`sections_kernel` per episode: ``pose (E, N, 4, 4)``, ``centers (E, K, 3)``, ``radii (E,
    K)``; outputs ``(E, N, K, ...)``."""
    for e in range(pose.shape[0]):
        code = sections_kernel(
            pose[e], centers[e], radii[e], axes, d_world[e], d_plane[e], distance[e], status[e]
        )
        if code != _OK:
            return code
    return _OK


@element_kernel
def distance3(p, q):
    """``|p - q|`` of two 3-vectors (m), summed in the order NumPy sums ``((p - q) ** 2).sum()``."""
    s = 0.0
    for i in range(3):
        dx = p[i] - q[i]
        s += dx * dx
    return math.sqrt(s)


@element_kernel
def relative_velocity_component(pose, twist, velocity, axis):
    """Body-axis ``axis`` component of an AUV's velocity relative to a body moving at ``velocity``
    (inertial, m/s): ``v[axis] - (R^T velocity)[axis]``, ``pose (4, 4)``, body ``twist (6,)``."""
    v = twist[3 + axis]
    for q in range(3):
        v -= pose[q, axis] * velocity[q]
    return v


@kernel
def clearance_kernel(positions, centers, radii, out):
    """3D distance from each position ``(N, 1, 3)`` to each sphere's surface: ``(N, K)``, negative inside."""
    code = _check_inputs(positions, centers, radii)
    if code != _OK:
        return code
    for a in range(positions.shape[0]):
        for k in range(centers.shape[0]):
            out[a, k] = distance3(positions[a, 0], centers[k]) - radii[k]
    return _OK


@element_kernel
def safety_gap(p, q, safety_radius):
    """Gap (m) between the safety spheres of two AUVs at positions ``p`` and ``q`` (3-vectors):
    ``|p - q| - 2 r_s``; below 0 they collide."""
    return distance3(p, q) - 2.0 * safety_radius


@element_kernel
def _sphere_clearances_into(centre_distances, radii, safety_radius, present, clearance_out, hit_out):
    """Per AUV: its least clearance to a sphere (inf for one not ``present`` or without spheres), and
    ``hit_out`` whether it is below ``safety_radius``."""
    for a in range(centre_distances.shape[0]):
        least = math.inf
        if present[a]:
            for k in range(radii.shape[0]):
                least = min(least, centre_distances[a, k] - radii[k])
        clearance_out[a] = least
        hit_out[a] = least < safety_radius


@element_kernel
def fleet_safety_into(pose, centre_distances, radii, safety_radius, present, clearance_out, hit_out):
    """Per AUV: least 3D clearance to any sphere (inf without spheres) and whether it collides: its
    safety sphere touches an obstacle (clearance below ``safety_radius``) or another AUV's.
    ``centre_distances (N, K)``: :func:`distance3` from each AUV's position to each sphere's centre
    (m), which the observation has already taken. An AUV no longer ``present (N,)`` touches nothing
    (clearance inf)."""
    n = pose.shape[0]
    _sphere_clearances_into(centre_distances, radii, safety_radius, present, clearance_out, hit_out)
    for a in range(n):  # each pair once: |x_a - x_b| and |x_b - x_a| are the same number
        if not present[a]:
            continue
        for b in range(a + 1, n):
            if present[b] and safety_gap(pose[a, :3, 3], pose[b, :3, 3], safety_radius) < 0.0:
                hit_out[a] = True
                hit_out[b] = True


@noalloc_kernel  # called, not inlined: compiled once, not into each observing kernel
def fleet_safety_swept_into(
    centre_distances, radii, safety_radius, present, xs, order, m, clearance_out, hit_out
):
    """:func:`fleet_safety_into` with the AUV pairs swept along x: ``order[:m]`` the present AUVs
    sorted by their x, ``xs (N, 3)`` the positions (:func:`~auv_env.env.observation.present_by_x_into`).
    Two safety spheres can touch only if their centres are within ``2 r_s`` in x, so each AUV checks
    only those after it in ``order`` until the gap in x exceeds that (plus a nanometre, for the
    rounding of the distance): the same collisions at a cost that grows with ``N``, not ``N^2``, for a
    fleet spread in the plane."""
    _sphere_clearances_into(centre_distances, radii, safety_radius, present, clearance_out, hit_out)
    reach = 2.0 * safety_radius + 1e-9
    for r in range(m):
        a = order[r]
        for q in range(r + 1, m):
            b = order[q]
            if xs[b, 0] - xs[a, 0] > reach:
                break
            if safety_gap(xs[a], xs[b], safety_radius) < 0.0:
                hit_out[a] = True
                hit_out[b] = True


@kernel
def _gaps_kernel(x, safety_radius, out):
    for m in range(x.shape[0]):
        for a in range(x.shape[1]):
            out[m, a, a] = math.inf
            for b in range(a + 1, x.shape[1]):
                g = safety_gap(x[m, a], x[m, b], safety_radius)
                out[m, a, b] = g
                out[m, b, a] = g


def auv_gaps(positions, safety_radius: float) -> np.ndarray:
    """Gaps ``(..., N, N)`` (m) between the AUVs' safety spheres, ``|x_a - x_b| - 2 r_s``, for positions
    ``(..., N, 3)`` (inertial); ``inf`` on the diagonal. A negative gap is a collision."""
    x = _shaped("positions", positions, (3,))
    if x.ndim < 2:
        raise ValueError(f"positions must have shape (..., N, 3), got {x.shape}")
    flat = np.ascontiguousarray(x.reshape((-1,) + x.shape[-2:]))
    out = np.empty(flat.shape[:2] + (flat.shape[1],))
    _gaps_kernel(flat, float(safety_radius), out)
    return out.reshape(x.shape[:-1] + (x.shape[-2],))


def _shaped(name: str, value, core: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim < len(core) or a.shape[a.ndim - len(core) :] != core:
        expected = "(..., " + ", ".join(map(str, core)) + ")"
        raise ValueError(f"{name} must have shape {expected}, got {a.shape}")
    return a


def _spheres(centers, radii) -> tuple[np.ndarray, np.ndarray]:
    # writable contiguous copies (K is small): a scenario's read-only arrays are another compiled signature
    centers = np.array(centers, dtype=np.float64, order="C")
    radii = np.array(radii, dtype=np.float64, order="C")
    if centers.ndim != 2 or centers.shape[1] != 3 or radii.shape != (centers.shape[0],):
        raise ValueError(f"centers must be (K, 3) and radii (K,), got {centers.shape} and {radii.shape}")
    return centers, radii


def _raise_for(code: int, what: str) -> None:
    if code == _BAD_POSE:
        raise ValueError(f"{what} has non-finite entries")
    if code == _BAD_SPHERE:
        raise ValueError("centers must be finite and radii finite and positive")


def clearance(positions, centers, radii) -> np.ndarray:
    """3D clearance (m) from AUV centres ``(..., N, 3)`` to sphere surfaces: ``(..., N, K)``.

    Negative inside a sphere; a collision is a clearance below the safety radius (design section 10).
    """
    positions = _shaped("positions", positions, (3,))
    centers, radii = _spheres(centers, radii)
    batch = positions.shape[:-1]
    out = np.empty((math.prod(batch), centers.shape[0]))
    code = clearance_kernel(np.ascontiguousarray(positions).reshape(-1, 1, 3), centers, radii, out)
    _raise_for(code, "positions")
    return out.reshape(batch + (centers.shape[0],))


_PLANE_AXES = {name: np.array(axes, dtype=np.int64) for name, axes in PLANES.items()}


def plane_sections(pose, centers, radii, plane: str = "horizontal") -> PlaneSection:
    """In-plane vector ``d`` and distance from each AUV ``(..., N, 4, 4)`` to each sphere (design
    section 7)."""
    axes = _PLANE_AXES.get(plane)
    if axes is None:
        raise ValueError(f"plane must be one of {sorted(PLANES)}, got {plane!r}")
    pose = _shaped("pose", pose, (4, 4))
    centers, radii = _spheres(centers, radii)
    batch = pose.shape[:-2]
    n, k = math.prod(batch), centers.shape[0]
    d_world = np.empty((n, k, 3))
    d_plane = np.empty((n, k, 2))
    distance = np.empty((n, k))
    status = np.empty((n, k), dtype=np.int8)
    code = sections_kernel(
        np.ascontiguousarray(pose).reshape(n, 4, 4), centers, radii, axes, d_world, d_plane, distance, status
    )
    _raise_for(code, "pose")
    return PlaneSection(
        d_world.reshape(batch + (k, 3)),
        d_plane.reshape(batch + (k, 2)),
        distance.reshape(batch + (k,)),
        status.reshape(batch + (k,)),
    )


def plane_sections_batch(pose, centers, radii, plane: str = "horizontal") -> PlaneSection:
    """:func:`plane_sections` for ``E`` episodes with their own spheres: ``pose (E, N, 4, 4)``,
    ``centers (E, K, 3)``, ``radii (E, K)``; fields ``(E, N, K, ...)``."""
    axes = _PLANE_AXES.get(plane)
    if axes is None:
        raise ValueError(f"plane must be one of {sorted(PLANES)}, got {plane!r}")
    pose = np.ascontiguousarray(pose, dtype=np.float64)
    centers = np.ascontiguousarray(centers, dtype=np.float64)
    radii = np.ascontiguousarray(radii, dtype=np.float64)
    e, n = pose.shape[:2]
    if (
        pose.shape[2:] != (4, 4)
        or centers.shape[0] != e
        or centers.shape[2:] != (3,)
        or radii.shape != centers.shape[:2]
    ):
        raise ValueError(
            f"expected pose (E, N, 4, 4), centers (E, K, 3) and radii (E, K), got {pose.shape}, "
            f"{centers.shape} and {radii.shape}"
        )
    k = centers.shape[1]
    out = PlaneSection(
        np.empty((e, n, k, 3)),
        np.empty((e, n, k, 2)),
        np.empty((e, n, k)),
        np.empty((e, n, k), dtype=np.int8),
    )
    code = sections_batch_kernel(pose, centers, radii, axes, *out)
    _raise_for(code, "pose")
    return out


@dataclass(frozen=True, eq=False)
class Obstacles:
    """``K`` spheres moving at constant inertial velocity: ``c_k(t) = c_k(0) + v_k t``.

    Args:
        centers: ``(K, 3)`` centres at ``t = 0`` (m, inertial).
        radii: ``(K,)`` radii (m), positive.
        velocities: ``(K, 3)`` velocities (m/s, inertial); zeros by default.
    """

    centers: np.ndarray
    radii: np.ndarray
    velocities: np.ndarray = field(default=None)

    def __post_init__(self) -> None:
        centers = np.asarray(self.centers, dtype=np.float64)
        centers = centers.reshape(-1, 3) if centers.size else np.zeros((0, 3))
        radii = np.asarray(self.radii, dtype=np.float64).reshape(-1)
        velocities = np.zeros_like(centers) if self.velocities is None else np.asarray(self.velocities, float)
        if centers.shape[0] and not (np.isfinite(centers).all()):
            raise ValueError(f"Obstacles.centers must be finite, got {centers.tolist()}")
        if radii.shape != (centers.shape[0],) or not (np.isfinite(radii).all() and (radii > 0).all()):
            raise ValueError(
                f"Obstacles.radii must be {centers.shape[0]} positive numbers, got {radii.tolist()}"
            )
        if velocities.shape != centers.shape or not np.isfinite(velocities).all():
            raise ValueError(
                f"Obstacles.velocities must be finite with shape {centers.shape}, got {velocities.tolist()}"
            )
        for name, a in (("centers", centers), ("radii", radii), ("velocities", velocities)):
            a = a.copy()
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    def __len__(self) -> int:
        return self.radii.shape[0]
