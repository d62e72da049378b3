"""Kirchhoff dynamics with damping and the RKMK4 Lie-group integrator (design sections 3-4).

Equations, body frame, ``(Omega, v)`` order, wrench ``phi = (tau, u)``:

    I xi_dot = ad(xi)^T I xi - D(xi_r) xi_r + phi + disturbance,     g_dot = g hat6(xi)

where ``xi_r = (Omega, v - R^T v_c)`` is the twist relative to the water (``v_c`` the inertial ocean
current, zero unless given), so the current acts through the damping only. Integration: RKMK4, the
classical RK4 tableau on ``u`` in the Lie algebra with ``g = g0 exp(u)``. Because ``xi`` is a body
twist (``g_dot = g hat6(xi)``), ``u_dot = dexp^-1_{-u}(xi) = xi + [u, xi] / 2 + [u, [u, xi]] / 12``:
the textbook ``- [u, a] / 2`` is the form for ``g = exp(u) g0`` and spatial twists (design section
4), and with body twists it makes the scheme second order (``test_rkmk4_is_fourth_order_...`` catches
it). The
wrench, disturbance and current are held constant over a step.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from auv_env import lie
from auv_env.dynamics.params import VehicleParams
from auv_env.jit import FIRST, element_kernel, kernel, noalloc_kernel, parallel_kernel, stack_array
from auv_env.lie import kernels as lk
from auv_env.lie.kernels import load6
from auv_env.threads import acquire_parallel, release_parallel

__all__ = [
    "body_acceleration",
    "kinetic_energy",
    "rkmk4_step",
    "rkmk4_step_where",
    "spatial_momentum",
]


STATUS_OK = 0
STATUS_OVERFLOW = 1  # ordered by severity: a batch reports its worst vehicle
STATUS_BAD_INPUT = 2
_STILL_WATER: dict[int, np.ndarray] = {}


def _still_water(n: int) -> np.ndarray:
    """A read-only ``(n, 3)`` zero current, cached per fleet size (this is on every step's path)."""
    zeros = _STILL_WATER.get(n)
    if zeros is None:
        zeros = np.zeros((n, 3))
        zeros.setflags(write=False)
        _STILL_WATER[n] = zeros
    return zeros


@element_kernel
def load66(A):
    """A 6x6 array as a tuple of its rows (tuples), loaded once per batch."""
    return (
        load6(A[0]), load6(A[1]), load6(A[2]), load6(A[3]), load6(A[4]), load6(A[5])
    )  # fmt: skip


@element_kernel
def _block_apply_t(A, x, diagonal=False):
    """``blockdiag(A[:3, :3], A[3:, 3:]) x`` for the block-diagonal generalised inertia: ``A`` a 6x6
    array or its rows as tuples (:func:`load66`), ``x`` a tuple. With ``diagonal`` (``A`` known to be
    diagonal) only the diagonal's products."""
    if diagonal:
        return A[0][0] * x[0], A[1][1] * x[1], A[2][2] * x[2], A[3][3] * x[3], A[4][4] * x[4], A[5][5] * x[5]
    return (
        A[0][0] * x[0] + A[0][1] * x[1] + A[0][2] * x[2],
        A[1][0] * x[0] + A[1][1] * x[1] + A[1][2] * x[2],
        A[2][0] * x[0] + A[2][1] * x[1] + A[2][2] * x[2],
        A[3][3] * x[3] + A[3][4] * x[4] + A[3][5] * x[5],
        A[4][3] * x[3] + A[4][4] * x[4] + A[4][5] * x[5],
        A[5][3] * x[3] + A[5][4] * x[4] + A[5][5] * x[5],
    )


@element_kernel
def _damping_row(i, rel, damping, damping_quad, diagonal):
    s = damping_quad[i] * abs(rel[i]) * rel[i]
    row = damping[i]
    if diagonal:
        return s + row[i] * rel[i]
    for j in range(6):
        s += row[j] * rel[j]
    return s


@element_kernel
def _damping_t(rel, damping, damping_quad, diagonal=False):
    """``D(rel) rel = D rel + diag(D_q) |rel| rel``, the dissipative wrench's magnitude (tuples); with
    ``diagonal`` (``D`` known to be diagonal) only the diagonal's products."""
    return (
        _damping_row(0, rel, damping, damping_quad, diagonal),
        _damping_row(1, rel, damping, damping_quad, diagonal),
        _damping_row(2, rel, damping, damping_quad, diagonal),
        _damping_row(3, rel, damping, damping_quad, diagonal),
        _damping_row(4, rel, damping, damping_quad, diagonal),
        _damping_row(5, rel, damping, damping_quad, diagonal),
    )


@element_kernel
def body_acceleration_t(
    R, xi, wrench, current, has_current, inertia, inertia_inv, damping, damping_quad, diagonal=False
):
    """``I^-1 (ad(xi)^T I xi - D(xi_r) xi_r + wrench)`` for one vehicle, on tuples.

    ``inertia`` and ``inertia_inv`` are ``blockdiag(J, M)`` and its inverse, ``damping`` is ``D``:
    6x6 arrays, or their rows as tuples (:func:`load66`: RKMK4 loads them once per batch);
    ``current`` is the inertial water velocity (3-tuple), used only
    when ``has_current`` (``R``, the 9-tuple attitude, then brings it into the body frame). With
    ``diagonal`` (:attr:`VehicleParams.diagonal`) the products with the matrices' zero entries are
    skipped: the same numbers, up to the sign of an exact zero.
    """
    mu = _block_apply_t(inertia, xi, diagonal)
    rel = xi
    if has_current:
        c0, c1, c2 = current
        rel = (
            xi[0], xi[1], xi[2],
            xi[3] - (R[0] * c0 + R[3] * c1 + R[6] * c2),
            xi[4] - (R[1] * c0 + R[4] * c1 + R[7] * c2),
            xi[5] - (R[2] * c0 + R[5] * c1 + R[8] * c2),
        )  # fmt: skip
    f = lk.coad_t(xi, mu)
    d = _damping_t(rel, damping, damping_quad, diagonal)
    force = (
        f[0] + (wrench[0] - d[0]), f[1] + (wrench[1] - d[1]), f[2] + (wrench[2] - d[2]),
        f[3] + (wrench[3] - d[3]), f[4] + (wrench[4] - d[4]), f[5] + (wrench[5] - d[5]),
    )  # fmt: skip
    return _block_apply_t(inertia_inv, force, diagonal)


@element_kernel
def _has_current(c):
    """Whether a current 3-tuple is non-zero (:func:`body_acceleration_t` reads it only then)."""
    return c[0] != 0.0 or c[1] != 0.0 or c[2] != 0.0


@element_kernel
def body_acceleration_into(R, xi, wrench, current, inertia, inertia_inv, damping, damping_quad, out):
    """:func:`body_acceleration_t` of arrays: ``R (3, 3)``, ``xi``, ``wrench (6,)``, ``current (3,)``
    (used only when non-zero), ``inertia``, ``inertia_inv``, ``damping (6, 6)``, ``damping_quad (6,)``."""
    c = lk.load3(current)
    acc = body_acceleration_t(
        lk.load_rotation(R), load6(xi), load6(wrench), c, _has_current(c), inertia, inertia_inv,
        damping, damping_quad,
    )  # fmt: skip
    lk.store6(acc, out)


@element_kernel
def inverse_dynamics_into(xi, acceleration, inertia, damping, damping_quad, out):
    """The wrench that gives body acceleration ``acceleration`` in still water (design section 6):

    ``out = I a - ad(xi)^T I xi + D(xi) xi``, the exact inverse of :func:`body_acceleration_into`
    with no current.
    """
    x = load6(xi)
    coad = lk.coad_t(x, _block_apply_t(inertia, x))
    d = _damping_t(x, damping, damping_quad)
    ia = _block_apply_t(inertia, load6(acceleration))
    for i in range(6):
        out[i] = ia[i] + (d[i] - coad[i])


@element_kernel
def _copy44(src, dst):
    for i in range(4):
        for j in range(4):
            dst[i, j] = src[i, j]


@element_kernel
def _stage_t(s, h, xi0, k, b, R, wrench, current, has_current, inertia, inertia_inv, damping, damping_quad,
             diagonal):  # fmt: skip
    """RKMK4's stage ``s`` (``h``: its fraction of the step, ``dt / 2`` or ``dt``): its slopes ``(k_s,
    b_s)`` of ``u`` and ``xi`` from the previous stage's ``(k, b)``; ``R`` is the stage's attitude
    ``g0 exp(h k)`` (read only with a current)."""
    if s == 0:
        xi = xi0
        k_s = xi0
    else:
        u = (h * k[0], h * k[1], h * k[2], h * k[3], h * k[4], h * k[5])
        xi = (
            xi0[0] + h * b[0], xi0[1] + h * b[1], xi0[2] + h * b[2],
            xi0[3] + h * b[3], xi0[4] + h * b[4], xi0[5] + h * b[5],
        )  # fmt: skip
        k_s = lk.dexp_inv_body_t(u, xi)
    b_s = body_acceleration_t(
        R, xi, wrench, current, has_current, inertia, inertia_inv, damping, damping_quad, diagonal
    )
    return k_s, b_s


@element_kernel
def _weighted_sums_t(s, k, b, sum_k, sum_b):
    """The tableau's ``k0 + 2 k1 + 2 k2 + k3`` (and of ``b``) after stage ``s``, in that order of
    additions."""
    if s == 0:
        return k, b
    weight = 1.0 if s == 3 else 2.0
    return (
        (
            sum_k[0] + weight * k[0], sum_k[1] + weight * k[1], sum_k[2] + weight * k[2],
            sum_k[3] + weight * k[3], sum_k[4] + weight * k[4], sum_k[5] + weight * k[5],
        ),
        (
            sum_b[0] + weight * b[0], sum_b[1] + weight * b[1], sum_b[2] + weight * b[2],
            sum_b[3] + weight * b[3], sum_b[4] + weight * b[4], sum_b[5] + weight * b[5],
        ),
    )  # fmt: skip


@element_kernel
def _step_increments_t(xi0, sum_k, sum_b, dt):
    """The step's ``u = dt / 6 (k0 + 2 k1 + 2 k2 + k3)`` and new twist ``xi0 + dt / 6 (b0 + ...)``."""
    sixth = dt / 6.0
    u = (
        sixth * sum_k[0], sixth * sum_k[1], sixth * sum_k[2],
        sixth * sum_k[3], sixth * sum_k[4], sixth * sum_k[5],
    )  # fmt: skip
    xi = (
        xi0[0] + sixth * sum_b[0], xi0[1] + sixth * sum_b[1], xi0[2] + sixth * sum_b[2],
        xi0[3] + sixth * sum_b[3], xi0[4] + sixth * sum_b[4], xi0[5] + sixth * sum_b[5],
    )  # fmt: skip
    return u, xi


@element_kernel
def _stage_fraction(s, dt):
    """The fraction of the step at which stage ``s`` evaluates (``dt / 2``, ``dt / 2``, ``dt``; stage 0
    takes none)."""
    return 0.5 * dt if s < 3 else dt


# ---- RKMK4 on lanes of vehicles --------------------------------------------------------------------
# LLVM vectorizes a loop over vehicles only when each quantity of consecutive vehicles sits in
# consecutive memory and the loop body makes no call. So vehicles go LANES at a time through a
# lane-major scratch (field f of lane l at f * LANES + l, on the stack: jit.stack_array): each stage is
# one loop over the lanes, and the half-angle sines and cosines, the only calls, are taken in loops of
# their own. No fast-math, so an IEEE result does not depend on the vector width: the numbers are those
# of one vehicle at a time in registers (0.9.0's RKMK4), bit for bit (byte-compared on batch traces; a
# test checks a batch against one vehicle per call). For 3,072 vehicles on one core (AVX-512) a step
# takes 219 us instead of 445, 316 instead of 594 with a current. numba has no SIMD types, hence this
# layout by hand. Lanes beyond a batch's end repeat its last vehicle, and a lane whose input is not
# finite holds a vehicle at rest; neither is stored.
LANES = 16
_POSE, _TWIST, _WRENCH, _CURRENT, _K, _B, _SUM_K, _SUM_B = 0, 12, 18, 24, 27, 33, 39, 45  # first fields
_TRIG, _ATTITUDE = 51, 54  # an angle, its half angle's sine and cosine; a stage's attitude (9)
_LANE_SCRATCH = 63 * LANES
_AT_REST = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)  # identity pose, 12-tuple


@noalloc_kernel
def _lane3(S, f, lane):
    return S[f * LANES + lane], S[(f + 1) * LANES + lane], S[(f + 2) * LANES + lane]


@noalloc_kernel
def _lane6(S, f, lane):
    a = _lane3(S, f, lane)
    b = _lane3(S, f + 3, lane)
    return a[0], a[1], a[2], b[0], b[1], b[2]


@noalloc_kernel
def _lane_pose(S, lane):
    a = _lane6(S, _POSE, lane)
    b = _lane6(S, _POSE + 6, lane)
    return a[0], a[1], a[2], a[3], a[4], a[5], b[0], b[1], b[2], b[3], b[4], b[5]


@noalloc_kernel
def _set_lane3(S, f, lane, v):
    S[f * LANES + lane] = v[0]
    S[(f + 1) * LANES + lane] = v[1]
    S[(f + 2) * LANES + lane] = v[2]


@noalloc_kernel
def _set_lane6(S, f, lane, v):
    _set_lane3(S, f, lane, (v[0], v[1], v[2]))
    _set_lane3(S, f + 3, lane, (v[3], v[4], v[5]))


@noalloc_kernel
def _set_lane_pose(S, lane, g):
    _set_lane6(S, _POSE, lane, (g[0], g[1], g[2], g[3], g[4], g[5]))
    _set_lane6(S, _POSE + 6, lane, (g[6], g[7], g[8], g[9], g[10], g[11]))


@noalloc_kernel
def _lane_coefficients(S, f, h):
    """For every lane, the angle of ``h`` times the rotation part of field ``f`` (a twist) and its half
    angle's sine and cosine, into ``_TRIG``: one loop of arithmetic, then one of the calls."""
    for lane in range(LANES):
        w = _lane3(S, f, lane)
        S[_TRIG * LANES + lane] = lk.angle3(h * w[0], h * w[1], h * w[2])
    for lane in range(LANES):
        half = 0.5 * S[_TRIG * LANES + lane]
        S[(_TRIG + 1) * LANES + lane] = math.sin(half)
        S[(_TRIG + 2) * LANES + lane] = math.cos(half)


@element_kernel
def _lane_exp_coefficients(S, lane):
    t, s, c = _lane3(S, _TRIG, lane)
    return lk.exp_coefficients_from(t, s, c)


@element_kernel
def _all_finite(values):
    """Whether every entry of a tuple is finite, with no early exit (so a loop around it vectorizes)."""
    finite = True
    for j in range(len(values)):
        finite &= np.isfinite(values[j])
    return finite


@noalloc_kernel
def _lane_attitudes(S, s, h):
    """For every lane, stage ``s``'s attitude into ``_ATTITUDE``: ``R0`` at stage 0, else ``R0 exp(h k_w)``
    (its sines and cosines from :func:`_lane_coefficients`). Only the current reads it."""
    if s > 0:
        _lane_coefficients(S, _K, h)
    for lane in range(LANES):
        g = _lane_pose(S, lane)
        R = (g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7], g[8])
        if s > 0:
            k = _lane6(S, _K, lane)
            R = lk.rotation_compose_t(
                R, lk.so3_exp_with_t(h * k[0], h * k[1], h * k[2], _lane_exp_coefficients(S, lane))
            )
        _set_lane3(S, _ATTITUDE, lane, (R[0], R[1], R[2]))
        _set_lane6(S, _ATTITUDE + 3, lane, (R[3], R[4], R[5], R[6], R[7], R[8]))


@noalloc_kernel
def _clear_attitudes(S):
    """Identity attitudes in every lane: what the stages read, unused, in blocks without a current."""
    for lane in range(LANES):
        _set_lane3(S, _ATTITUDE, lane, (1.0, 0.0, 0.0))
        _set_lane6(S, _ATTITUDE + 3, lane, (0.0, 1.0, 0.0, 0.0, 0.0, 1.0))


@noalloc_kernel
def _lane_stage(S, s, h, inertia, inertia_inv, damping, damping_quad, diagonal):
    """RKMK4's stage ``s`` (:func:`_stage_t`) for every lane, the attitude (read only with a current)
    from ``_ATTITUDE``."""
    for lane in range(LANES):
        row0 = _lane3(S, _ATTITUDE, lane)
        rows12 = _lane6(S, _ATTITUDE + 3, lane)
        R = row0 + rows12  # 9-tuple, row-major
        c = _lane3(S, _CURRENT, lane)
        k, b = _stage_t(
            s, h, _lane6(S, _TWIST, lane), _lane6(S, _K, lane), _lane6(S, _B, lane), R,
            _lane6(S, _WRENCH, lane), c, _has_current(c), inertia, inertia_inv, damping, damping_quad,
            diagonal,
        )  # fmt: skip
        sum_k, sum_b = _weighted_sums_t(s, k, b, _lane6(S, _SUM_K, lane), _lane6(S, _SUM_B, lane))
        _set_lane6(S, _K, lane, k)
        _set_lane6(S, _B, lane, b)
        _set_lane6(S, _SUM_K, lane, sum_k)
        _set_lane6(S, _SUM_B, lane, sum_b)


@noalloc_kernel
def _lane_step_end(S, dt):
    """The step's end for every lane: the pose ``g0 exp(u)``, retracted, and the twist, back into ``S``."""
    _lane_coefficients(S, _SUM_K, dt / 6.0)  # the angle of u, as _step_increments_t computes u
    for lane in range(LANES):
        u, xi = _step_increments_t(
            _lane6(S, _TWIST, lane), _lane6(S, _SUM_K, lane), _lane6(S, _SUM_B, lane), dt
        )
        step = lk.se3_exp_with_t(u, _lane_exp_coefficients(S, lane))
        _set_lane_pose(S, lane, lk.se3_retract_t(lk.se3_compose_t(_lane_pose(S, lane), step)))
        _set_lane6(S, _TWIST, lane, xi)


@noalloc_kernel
def _load_lanes(S, a0, count, pose, twist, wrench, current, status_out):
    """Vehicles ``a0 <= a < a0 + count`` (at most ``LANES``) into the lanes of ``S``, each one's input
    status into ``status_out``; the lanes beyond ``count`` repeat the last vehicle (they are not stored).
    A vehicle whose inputs are not all finite (``STATUS_BAD_INPUT``) gets a vehicle at rest instead.
    Returns whether any lane has a current."""
    finite = True
    currents = False
    for lane in range(LANES):
        a = a0 + min(lane, count - 1)
        g, xi, w, c = lk.load_pose(pose[a]), load6(twist[a]), load6(wrench[a]), lk.load3(current[a])
        _set_lane_pose(S, lane, g)
        _set_lane6(S, _TWIST, lane, xi)
        _set_lane6(S, _WRENCH, lane, w)
        _set_lane3(S, _CURRENT, lane, c)
        # every input RKMK4 reads, with no early exit (a dozen branches per vehicle cost more)
        ok = _all_finite(g) & _all_finite(xi) & _all_finite(w) & _all_finite(c)
        status_out[a] = STATUS_OK if ok else STATUS_BAD_INPUT
        finite &= ok
        currents |= _has_current(c)
    if not finite:  # rare: those lanes at rest
        zero = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        currents = False
        for lane in range(LANES):
            if status_out[a0 + min(lane, count - 1)] != STATUS_OK:
                _set_lane_pose(S, lane, _AT_REST)
                _set_lane6(S, _TWIST, lane, zero)
                _set_lane6(S, _WRENCH, lane, zero)
                _set_lane3(S, _CURRENT, lane, (0.0, 0.0, 0.0))
            currents |= _has_current(_lane3(S, _CURRENT, lane))
    return currents


@noalloc_kernel
def _store_lanes(S, a0, count, pose_out, twist_out, status_out):
    """The lanes of vehicles ``a0 <= a < a0 + count`` whose inputs were finite into the outputs, their
    status ``STATUS_OVERFLOW`` where the state did not stay finite; returns the worst status."""
    worst = STATUS_OK
    for lane in range(count):
        a = a0 + lane
        if status_out[a] == STATUS_OK:
            g = _lane_pose(S, lane)
            xi = _lane6(S, _TWIST, lane)
            lk.store_pose(g, pose_out[a])
            lk.store6(xi, twist_out[a])
            if not (_all_finite(g) & _all_finite(xi)):
                status_out[a] = STATUS_OVERFLOW
        worst = max(worst, status_out[a])
    return worst


@noalloc_kernel
def _advance_range(
    pose,
    twist,
    wrench,
    current,
    inertia,
    inertia_inv,
    damping,
    damping_quad,
    diagonal,
    dt,
    substeps,
    pose_out,
    twist_out,
    status_out,
    lo,
    hi,
):
    """RKMK4 for vehicles ``lo <= a < hi``, ``LANES`` at a time (see above), each vehicle's status in
    ``status_out`` (``pose_out`` and ``twist_out`` are not written where the input was not finite);
    returns the worst. The outputs may be the inputs. No reference counts (:mod:`auv_env.jit`)."""
    rows_inertia = load66(inertia)
    rows_inertia_inv = load66(inertia_inv)
    rows_damping = load66(damping)
    quad = load6(damping_quad)
    S = stack_array(_LANE_SCRATCH)
    _clear_attitudes(S)
    worst = STATUS_OK
    for a0 in range(lo, hi, LANES):
        count = min(LANES, hi - a0)
        currents = _load_lanes(S, a0, count, pose, twist, wrench, current, status_out)
        for _ in range(substeps):
            for s in range(4):
                h = _stage_fraction(s, dt)
                if currents:  # else the attitudes go unread
                    _lane_attitudes(S, s, h)
                _lane_stage(S, s, h, rows_inertia, rows_inertia_inv, rows_damping, quad, diagonal)
            _lane_step_end(S, dt)
        worst = max(worst, _store_lanes(S, a0, count, pose_out, twist_out, status_out))
    return worst


@parallel_kernel
def rkmk4_kernel_parallel(
    pose,
    twist,
    wrench,
    current,
    inertia,
    inertia_inv,
    damping,
    damping_quad,
    diagonal,
    dt,
    substeps,
    pose_out,
    twist_out,
    status_out,
    chunks,
):
    """:func:`_advance_range` over all cores in ``chunks`` blocks of vehicles; the same numbers bit for
    bit as one serial call."""
    n = pose.shape[0]
    status = np.zeros(chunks, dtype=np.int64)
    for c in numba.prange(chunks):
        status[c] = _advance_range(
            pose,
            twist,
            wrench,
            current,
            inertia,
            inertia_inv,
            damping,
            damping_quad,
            diagonal,
            dt,
            substeps,
            pose_out,
            twist_out,
            status_out,
            c * n // chunks,
            (c + 1) * n // chunks,
        )
    return status.max()


@noalloc_kernel
def _rkmk4_where(
    mask, pose, twist, wrench, limit, inertia, inertia_inv, damping, damping_quad, diagonal, dt, substeps,
    work,
):  # fmt: skip
    """:func:`_advance_range` for the vehicles where ``mask (E, N)`` holds, in place, the wrench first
    clipped at ``limit (6,)``: gathered into ``work``'s arrays, stepped, scattered back."""
    pose_in, twist_in, wrench_in, current, pose_out, twist_out, status = work
    count = 0
    for e in range(mask.shape[0]):
        for i in range(mask.shape[1]):
            if mask[e, i]:
                _copy44(pose[e, i], pose_in[count])
                for j in range(6):
                    twist_in[count, j] = twist[e, i, j]
                    x = wrench[e, i, j]  # np.clip's result, as saturate gives it
                    if x < -limit[j]:
                        x = -limit[j]
                    elif x > limit[j]:
                        x = limit[j]
                    wrench_in[count, j] = x
                count += 1
    worst = _advance_range(
        pose_in, twist_in, wrench_in, current, inertia, inertia_inv, damping, damping_quad, diagonal, dt,
        substeps, pose_out, twist_out, status, FIRST, np.int64(count),
    )  # fmt: skip
    count = 0
    for e in range(mask.shape[0]):
        for i in range(mask.shape[1]):
            if mask[e, i]:
                _copy44(pose_out[count], pose[e, i])
                for j in range(6):
                    twist[e, i, j] = twist_out[count, j]
                count += 1
    return worst


def rkmk4_step_where(
    mask, pose, twist, wrench, params: VehicleParams, dt: float, *, substeps: int = 1, limit=None
):
    """:func:`rkmk4_step` in still water for the vehicles where ``mask (E, N)`` holds, updating ``pose
    (E, N, 4, 4)`` and ``twist (E, N, 6)`` in place, under ``wrench (E, N, 6)`` clipped at ``limit``
    (``VehicleParams.saturation`` of the vehicle whose limits apply; none by default). The same numbers
    as ``rkmk4_step`` on ``pose[mask]``, in one compiled call.

    Raises:
        ValueError: non-finite inputs where ``mask`` holds.
        FloatingPointError: the integration overflowed.
    """
    n = int(np.count_nonzero(mask))
    limit = np.full(6, np.inf) if limit is None else limit
    work = (
        np.empty((n, 4, 4)),
        np.empty((n, 6)),
        np.empty((n, 6)),
        _still_water(n),  # read-only, as rkmk4_step passes it: one compiled signature for both
        np.empty((n, 4, 4)),
        np.empty((n, 6)),
        np.empty(n, dtype=np.int8),
    )
    status = _rkmk4_where(
        mask, pose, twist, wrench, limit, params.generalised_inertia, params.generalised_inertia_inv,
        params.damping, params.damping_quadratic, params.diagonal, float(dt), int(substeps), work,
    )  # fmt: skip
    if status == STATUS_BAD_INPUT:
        raise ValueError("rkmk4_step: pose, twist, wrench, disturbance and current must be finite")
    if status == STATUS_OVERFLOW:
        raise FloatingPointError(f"rkmk4_step: the state overflowed in a step of dt={dt}")


#: Fleets at least this large are stepped on all cores (below it, thread start-up costs more).
PARALLEL_THRESHOLD = 512


def _float_array(name: str, value, core: tuple[int, ...]) -> np.ndarray:
    a = (
        value
        if type(value) is np.ndarray and value.dtype == np.float64
        else np.asarray(value, dtype=np.float64)
    )
    if a.shape[a.ndim - len(core) :] != core or a.ndim < len(core):
        expected = "(..., " + ", ".join(map(str, core)) + ")"
        raise ValueError(f"{name} must have shape {expected}, got {a.shape}")
    return a


def rkmk4_step(
    pose,
    twist,
    wrench,
    params: VehicleParams,
    dt: float,
    *,
    disturbance=None,
    current=None,
    substeps: int = 1,
    report_overflow: bool = False,
):
    """Advance vehicles by ``substeps`` RKMK4 steps of ``dt`` seconds.

    Args:
        pose: ``(..., 4, 4)`` poses in SE(3).
        twist: ``(..., 6)`` body twists ``(Omega, v)`` (rad/s, m/s).
        wrench: ``(..., 6)`` body wrenches ``(tau, u)`` (N m, N), held constant over the steps.
        params: the vehicle, shared by every vehicle of the batch.
        dt: step (s), positive.
        disturbance: optional ``(..., 6)`` body wrench added to ``wrench``.
        current: optional ``(..., 3)`` inertial water velocity (m/s), acting through the damping.
        substeps: number of steps to take with the same inputs.
        report_overflow: instead of raising on overflow, also return ``finite``, a bool array of the
            batch shape (the overflowed vehicles' outputs are then not finite).

    Returns:
        ``(pose, twist)``, new arrays of the input shapes (and ``finite`` with ``report_overflow``).

    Raises:
        ValueError: wrong shapes, non-finite inputs, a non-positive ``dt`` or ``substeps``.
        FloatingPointError: the integration overflowed (the state is no longer finite).
    """
    pose = _float_array("pose", pose, (4, 4))
    batch = pose.shape[:-2]
    twist = _float_array("twist", twist, (6,))
    wrench = _float_array("wrench", wrench, (6,))
    if twist.shape[:-1] != batch or wrench.shape[:-1] != batch:
        raise ValueError(
            f"pose, twist and wrench must share their batch shape: got {pose.shape}, {twist.shape}, "
            f"{wrench.shape}"
        )
    if disturbance is not None:
        disturbance = _float_array("disturbance", disturbance, (6,))
        wrench = wrench + np.broadcast_to(disturbance, wrench.shape)
    n = math.prod(batch)
    if current is None:
        current = _still_water(n)
    else:
        current = _float_array("current", current, (3,))
        if current.shape != batch + (3,):  # one per vehicle, contiguous (a copy only when broadcast)
            current = np.broadcast_to(current, batch + (3,))
        current = np.ascontiguousarray(current).reshape(n, 3)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    pose_out = np.empty((n, 4, 4))
    twist_out = np.empty((n, 6))
    status_out = np.empty(n, dtype=np.int8)
    parallel = n >= PARALLEL_THRESHOLD and acquire_parallel()
    try:
        args = (
            pose.reshape(n, 4, 4),
            twist.reshape(n, 6),
            wrench.reshape(n, 6),
            current,
            params.generalised_inertia,
            params.generalised_inertia_inv,
            params.damping,
            params.damping_quadratic,
            params.diagonal,
            float(dt),
            int(substeps),
            pose_out,
            twist_out,
            status_out,
        )
        if parallel:
            status = rkmk4_kernel_parallel(*args, 4 * numba.get_num_threads())
        else:
            status = _advance_range(*args, FIRST, np.int64(n))
    finally:
        if parallel:
            release_parallel()
    if status == STATUS_BAD_INPUT:
        raise ValueError("rkmk4_step: pose, twist, wrench, disturbance and current must be finite")
    pose_out, twist_out = pose_out.reshape(batch + (4, 4)), twist_out.reshape(batch + (6,))
    if report_overflow:
        return pose_out, twist_out, (status_out == STATUS_OK).reshape(batch)
    if status == STATUS_OVERFLOW:
        raise FloatingPointError(f"rkmk4_step: the state overflowed in a step of dt={dt}")
    return pose_out, twist_out


@kernel
def _acceleration_batch(pose, twist, wrench, current, inertia, inertia_inv, damping, damping_quad, out):
    for a in range(twist.shape[0]):
        body_acceleration_into(
            pose[a, 0:3, 0:3], twist[a], wrench[a], current[a], inertia, inertia_inv, damping, damping_quad,
            out[a],
        )  # fmt: skip


def body_acceleration(twist, wrench, params: VehicleParams, *, pose=None, current=None) -> np.ndarray:
    """``xi_dot`` (``(..., 6)``, rad/s^2 and m/s^2) of design section 3; ``pose`` is needed with a current."""
    twist = _float_array("twist", twist, (6,))
    wrench = np.broadcast_to(_float_array("wrench", wrench, (6,)), twist.shape)
    batch = twist.shape[:-1]
    if current is None:
        current = np.zeros(batch + (3,))
        pose = np.broadcast_to(np.eye(4), batch + (4, 4)) if pose is None else pose
    elif pose is None:
        raise ValueError("body_acceleration: a current needs the pose (the current is inertial)")
    pose = np.broadcast_to(_float_array("pose", pose, (4, 4)), batch + (4, 4))
    current = np.broadcast_to(_float_array("current", current, (3,)), batch + (3,))
    for name, a in (("twist", twist), ("wrench", wrench), ("pose", pose), ("current", current)):
        if not np.isfinite(a).all():
            raise ValueError(f"body_acceleration: {name} has non-finite entries")
    n = math.prod(batch)
    out = np.empty((n, 6))
    _acceleration_batch(
        np.ascontiguousarray(pose.reshape(n, 4, 4)),
        np.ascontiguousarray(twist.reshape(n, 6)),
        np.ascontiguousarray(wrench.reshape(n, 6)),
        np.ascontiguousarray(current.reshape(n, 3)),
        params.generalised_inertia,
        params.generalised_inertia_inv,
        params.damping,
        params.damping_quadratic,
        out,
    )
    return out.reshape(batch + (6,))


def kinetic_energy(twist, params: VehicleParams) -> np.ndarray:
    """``1/2 xi^T I xi`` (J), shape ``(...)``."""
    twist = np.asarray(twist, dtype=np.float64)
    return 0.5 * np.einsum("...i,ij,...j->...", twist, params.generalised_inertia, twist)


def spatial_momentum(pose, twist, params: VehicleParams) -> np.ndarray:
    """``Ad(g^-1)^T I xi`` (``(..., 6)``): the inertial-frame momentum, conserved in free motion."""
    mu = np.einsum("ij,...j->...i", params.generalised_inertia, np.asarray(twist, dtype=np.float64))
    Ad_inv = lie.Ad(lie.se3_inv(pose))
    return np.einsum("...ji,...j->...i", Ad_inv, mu)
