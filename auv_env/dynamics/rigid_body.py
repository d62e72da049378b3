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
import threading

import numba
import numpy as np

from auv_env import lie
from auv_env.dynamics.params import VehicleParams
from auv_env.jit import FIRST, element_kernel, kernel, noalloc_kernel, parallel_kernel
from auv_env.lie import kernels as lk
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
def _block_apply(A, x, out):
    """``out = blockdiag(A[:3, :3], A[3:, 3:]) x`` for the block-diagonal generalised inertia."""
    for i in range(3):
        out[i] = A[i, 0] * x[0] + A[i, 1] * x[1] + A[i, 2] * x[2]
        out[i + 3] = A[i + 3, 3] * x[3] + A[i + 3, 4] * x[4] + A[i + 3, 5] * x[5]


@element_kernel
def _damping_into(rel, damping, damping_quad, out):
    """``out = D(rel) rel = D rel + diag(D_q) |rel| rel``, the dissipative wrench's magnitude."""
    for i in range(6):
        s = damping_quad[i] * abs(rel[i]) * rel[i]
        for j in range(6):
            s += damping[i, j] * rel[j]
        out[i] = s


@element_kernel
def body_acceleration_into(R, xi, wrench, current, inertia, inertia_inv, damping, damping_quad, work, out):
    """``out = I^-1 (ad(xi)^T I xi - D(xi_r) xi_r + wrench)`` for one vehicle.

    ``inertia`` is ``blockdiag(J, M)`` (6x6) and ``inertia_inv`` its inverse; ``current`` is the
    inertial water velocity (3,), used only when non-zero (``R`` then brings it into the body frame).
    ``work`` is a (3, 6) scratch array.
    """
    mu = work[0]
    force = work[1]
    rel = work[2]
    _block_apply(inertia, xi, mu)
    for i in range(6):
        rel[i] = xi[i]
    if current[0] != 0.0 or current[1] != 0.0 or current[2] != 0.0:
        for i in range(3):
            rel[3 + i] -= R[0, i] * current[0] + R[1, i] * current[1] + R[2, i] * current[2]
    lk.coad_into(xi, mu, force)
    _damping_into(rel, damping, damping_quad, mu)  # mu is free again
    for i in range(6):
        force[i] += wrench[i] - mu[i]
    _block_apply(inertia_inv, force, out)


@element_kernel
def inverse_dynamics_into(xi, acceleration, inertia, damping, damping_quad, work, out):
    """The wrench that gives body acceleration ``acceleration`` in still water (design section 6):

    ``out = I a - ad(xi)^T I xi + D(xi) xi``, the exact inverse of :func:`body_acceleration_into`
    with no current. ``work`` is a (3, 6) scratch array.
    """
    mu = work[0]
    coad = work[1]
    _block_apply(inertia, xi, mu)
    lk.coad_into(xi, mu, coad)
    _damping_into(xi, damping, damping_quad, mu)
    _block_apply(inertia, acceleration, out)
    for i in range(6):
        out[i] += mu[i] - coad[i]


@element_kernel
def _stage_rotation(R0, u, work33, out):
    """``out = R0 exp(hat u_Omega)``: the stage attitude, needed only for the current."""
    lk.so3_exp_into(u[0:3], work33)
    for i in range(3):
        for j in range(3):
            out[i, j] = R0[i, 0] * work33[0, j] + R0[i, 1] * work33[1, j] + R0[i, 2] * work33[2, j]


@element_kernel
def _check_inputs(pose, twist, wrench, current, a):
    for i in range(6):
        if not (np.isfinite(twist[a, i]) and np.isfinite(wrench[a, i])):
            return STATUS_BAD_INPUT
    for i in range(3):
        if not np.isfinite(current[a, i]):
            return STATUS_BAD_INPUT
        for j in range(4):
            if not np.isfinite(pose[a, i, j]):
                return STATUS_BAD_INPUT
    return STATUS_OK


@element_kernel
def _is_finite_state(g, xi):
    for i in range(6):
        if not np.isfinite(xi[i]):
            return False
    for i in range(3):
        for j in range(4):
            if not np.isfinite(g[i, j]):
                return False
    return True


@element_kernel
def _copy44(src, dst):
    for i in range(4):
        for j in range(4):
            dst[i, j] = src[i, j]


@kernel
def _rkmk4_work():
    """Scratch of :func:`_advance_range`: stage slopes of ``u`` (dexp^-1 of the stage twists), stage
    accelerations of ``xi``, ``u``, ``xi``, a 6-vector, the dynamics' (3, 6), two 3x3, two 4x4."""
    return (
        np.empty((4, 6)),
        np.empty((4, 6)),
        np.empty(6),
        np.empty(6),
        np.empty(6),
        np.empty((3, 6)),
        np.empty((3, 3)),
        np.empty((3, 3)),
        np.empty((4, 4)),
        np.empty((4, 4)),
    )


@noalloc_kernel
def _advance_range(
    scratch_arrays,
    pose,
    twist,
    wrench,
    current,
    inertia,
    inertia_inv,
    damping,
    damping_quad,
    dt,
    substeps,
    pose_out,
    twist_out,
    status_out,
    lo,
    hi,
):
    """RKMK4 for vehicles ``lo <= a < hi``, each vehicle's status in ``status_out``; returns the worst.
    ``scratch_arrays`` comes from :func:`_rkmk4_work`; no reference counts (see :mod:`auv_env.jit`)."""
    k, b, u, xi, scratch, work, R, work33, g, step = scratch_arrays
    half = 0.5 * dt
    sixth = dt / 6.0
    worst = STATUS_OK
    for a in range(lo, hi):
        code = _check_inputs(pose, twist, wrench, current, a)
        status_out[a] = code
        if code != STATUS_OK:
            worst = max(worst, code)
            continue
        has_current = current[a, 0] != 0.0 or current[a, 1] != 0.0 or current[a, 2] != 0.0
        # element loops rather than slice assignments: those compile numba's shape-mismatch messages
        _copy44(pose[a], g)
        xi0 = twist_out[a]
        for i in range(6):
            xi0[i] = twist[a, i]
        for _ in range(substeps):
            # one stage body for the four stages: each inlined copy of the dynamics costs compile time
            for s in range(4):
                if s == 0:
                    for i in range(3):
                        for j in range(3):
                            R[i, j] = g[i, j]
                    for i in range(6):
                        k[0, i] = xi0[i]
                        xi[i] = xi0[i]
                else:
                    h = half if s < 3 else dt
                    for i in range(6):
                        u[i] = h * k[s - 1, i]
                        xi[i] = xi0[i] + h * b[s - 1, i]
                    lk.dexp_inv_body_into(u, xi, scratch, k[s])
                    if has_current:
                        _stage_rotation(g[0:3, 0:3], u, work33, R)
                body_acceleration_into(
                    R, xi, wrench[a], current[a], inertia, inertia_inv, damping, damping_quad, work, b[s]
                )
            for i in range(6):
                u[i] = sixth * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])
                xi0[i] += sixth * (b[0, i] + 2.0 * b[1, i] + 2.0 * b[2, i] + b[3, i])
            lk.se3_exp_into(u, step)
            lk.se3_compose_into(g, step, pose_out[a])
            lk.so3_retract_roundoff(pose_out[a, 0:3, 0:3])
            _copy44(pose_out[a], g)
        if not _is_finite_state(g, xi0):
            status_out[a] = STATUS_OVERFLOW
            worst = max(worst, STATUS_OVERFLOW)
    return worst


_serial = threading.local()  # per thread: the serial integrator's scratch, reused by every call


def _serial_scratch() -> tuple:
    """The scratch of :func:`_advance_range` for serial calls from Python (allocated once per thread):
    the compiled function is called directly, without a compiled wrapper (its compile alone was 0.9 s)."""
    arrays = getattr(_serial, "arrays", None)
    if arrays is None:
        arrays = _serial.arrays = _rkmk4_work.py_func()  # the same shapes, built by NumPy
    return arrays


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
            _rkmk4_work(),
            pose,
            twist,
            wrench,
            current,
            inertia,
            inertia_inv,
            damping,
            damping_quad,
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
    mask, pose, twist, wrench, limit, inertia, inertia_inv, damping, damping_quad, dt, substeps, work
):
    """:func:`_advance_range` for the vehicles where ``mask (E, N)`` holds, in place, the wrench first
    clipped at ``limit (6,)``: gathered into ``work``'s arrays, stepped, scattered back."""
    scratch, pose_in, twist_in, wrench_in, current, pose_out, twist_out, status = work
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
        scratch, pose_in, twist_in, wrench_in, current, inertia, inertia_inv, damping, damping_quad, dt,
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
        _serial_scratch(),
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
        params.damping, params.damping_quadratic, float(dt), int(substeps), work,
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
            float(dt),
            int(substeps),
            pose_out,
            twist_out,
            status_out,
        )
        if parallel:
            status = rkmk4_kernel_parallel(*args, 4 * numba.get_num_threads())
        else:
            status = _advance_range(_serial_scratch(), *args, FIRST, np.int64(n))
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
    work = np.empty((3, 6))
    for a in range(twist.shape[0]):
        body_acceleration_into(
            pose[a, 0:3, 0:3],
            twist[a],
            wrench[a],
            current[a],
            inertia,
            inertia_inv,
            damping,
            damping_quad,
            work,
            out[a],
        )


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
