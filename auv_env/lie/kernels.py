"""Compiled single-element kernels of SO(3) and SE(3): the one copy of every formula.

Conventions (design sections 1-2):

* twist ``xi = (Omega, v)``: angular part first, then linear, body frame;
* pose ``g = [[R, x], [0, 1]]`` with ``R`` body-to-inertial and ``x`` the origin in the inertial frame;
* ``Ad(g) = [[R, 0], [hat(x) R, R]]`` and ``ad(xi) = [[hat(Omega), 0], [hat(v), hat(Omega)]]``.

Every kernel works on one element and writes into ``out`` (no allocation), so that the batched public
API in :mod:`auv_env.lie` and the fused hot loops in :mod:`auv_env.dynamics` and the controller call
the very same code. The formulas RKMK4 chains (exp, compose, the round-off retraction, brackets,
``dexp^-1``) are written on tuples of floats (``*_t``: a 3-vector, a twist ``(Omega, v)``, a rotation as
its 9 entries row by row, a pose as those and then ``x``), which the compiler keeps in registers; their
``*_into`` forms load, call the tuple form and store. A chain of tuple forms never goes through memory
(RKMK4 for 3,072 vehicles: 0.77 -> 0.57 ms), with the same numbers bit for bit. The few that take a
sine or cosine also have a form that is given them (:func:`exp_coefficients_from`, ``*_with_t``), so that
RKMK4's loop over lanes of vehicles, which must make no call to vectorize, can take them from a loop of
their own (:mod:`auv_env.dynamics.rigid_body`).

Small-angle Taylor branches are per-element ``if`` statements inside compiled code, which is what
``np.where`` does element-wise in vectorised code; no branch is ever taken for a whole batch at once.

References: Rodrigues and the SE(3) ``V`` matrix: Barfoot, *State Estimation for Robotics* (2017),
eq. 7.37 and 7.85; the quaternion route of the log: Shepperd, J. Guidance Control 1 (1978) 223-224;
``dexp^-1``: Iserles, Munthe-Kaas, Norsett, Zanna, Acta Numerica 9 (2000), eq. 3.10.
"""

from __future__ import annotations

import math

from auv_env.jit import element_kernel, noalloc_kernel

#: Below this rotation angle (rad) the Taylor series replace the closed forms; the series are
#: truncated where their next term is below 1e-21 at this angle.
SMALL_ANGLE = 1e-3
#: Below this sine of the half angle the log uses its series (``atan2(s, c) / s`` is 0/0 at 0).
SMALL_HALF_SINE = 1e-8


@element_kernel
def hat_into(w, out):
    """``out = hat(w)``, the 3x3 skew matrix with ``hat(w) @ y = w x y``."""
    out[0, 0] = 0.0
    out[0, 1] = -w[2]
    out[0, 2] = w[1]
    out[1, 0] = w[2]
    out[1, 1] = 0.0
    out[1, 2] = -w[0]
    out[2, 0] = -w[1]
    out[2, 1] = w[0]
    out[2, 2] = 0.0


@element_kernel
def vee_into(W, out):
    """Inverse of :func:`hat_into`: reads the three entries below the diagonal's skew pattern."""
    out[0] = W[2, 1]
    out[1] = W[0, 2]
    out[2] = W[1, 0]


@element_kernel
def hat6_into(xi, out):
    """``out = [[hat(Omega), v], [0, 0]]`` (4x4) for ``xi = (Omega, v)``."""
    hat_into(xi[0:3], out[0:3, 0:3])
    out[0, 3] = xi[3]
    out[1, 3] = xi[4]
    out[2, 3] = xi[5]
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 0.0


@element_kernel
def vee6_into(X, out):
    """Inverse of :func:`hat6_into`."""
    vee_into(X[0:3, 0:3], out[0:3])
    out[3] = X[0, 3]
    out[4] = X[1, 3]
    out[5] = X[2, 3]


@element_kernel
def exp_coefficients_from(t, s, c):
    """``(cos t, sin t / t, (1 - cos t) / t^2, (t - sin t) / t^3)`` for every ``t >= 0``, given the
    half angle's ``s = sin(t / 2)`` and ``c = cos(t / 2)`` (unused below ``SMALL_ANGLE``).

    ``sin t = 2 s c`` and ``1 - cos t = 2 s^2`` carry no cancellation; below ``SMALL_ANGLE`` the Taylor
    series replace the 0/0 forms. The last coefficient does cancel just above ``SMALL_ANGLE`` (``t -
    sin t ~ t^3 / 6``: about 9 digits left at 1e-3), which is harmless where it is used: it multiplies
    ``W^2 ~ t^2`` in ``V``, leaving an error near 6 eps. No call and no side effect, so a loop over
    vehicles that takes its sines from elsewhere still vectorizes (RKMK4's lanes).
    """
    if t < SMALL_ANGLE:
        t2 = t * t
        b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
        return (
            1.0 - b * t2,
            1.0 - t2 / 6.0 + t2 * t2 / 120.0,
            b,
            1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0,
        )
    sin_t = 2.0 * s * c
    return 1.0 - 2.0 * s * s, sin_t / t, 2.0 * s * s / (t * t), (t - sin_t) / (t * t * t)


@element_kernel
def _exp_coefficients(t):
    """:func:`exp_coefficients_from` with the half angle's sine and cosine taken here (two calls, and
    none below ``SMALL_ANGLE``)."""
    if t < SMALL_ANGLE:
        return exp_coefficients_from(t, 0.0, 1.0)
    return exp_coefficients_from(t, math.sin(0.5 * t), math.cos(0.5 * t))


@element_kernel
def angle3(w0, w1, w2):
    """``|w|``, the angle of the rotation vector ``w`` (as :func:`so3_exp_t` and :func:`se3_exp_t` take
    it)."""
    return math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)


# The loads and stores between arrays and tuples are compiled once and called, not inlined by numba:
# LLVM inlines them anyway (a few instructions each, no reference counts), while numba's own inlining
# at each of their many call sites cost 1.6 s of the main job's compile, for the same speed.
@noalloc_kernel
def load3(a):
    """``a[0:3]`` as a tuple."""
    return a[0], a[1], a[2]


@noalloc_kernel
def load6(a):
    """A twist (or wrench) array as a tuple."""
    return a[0], a[1], a[2], a[3], a[4], a[5]


@noalloc_kernel
def store6(t, out):
    for i in range(6):
        out[i] = t[i]


@noalloc_kernel
def load_rotation(R):
    """A 3x3 array as a row-major 9-tuple."""
    return R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2], R[2, 0], R[2, 1], R[2, 2]


@noalloc_kernel
def store_rotation(r, out):
    out[0, 0], out[0, 1], out[0, 2] = r[0], r[1], r[2]
    out[1, 0], out[1, 1], out[1, 2] = r[3], r[4], r[5]
    out[2, 0], out[2, 1], out[2, 2] = r[6], r[7], r[8]


@noalloc_kernel
def load_pose(g):
    """A 4x4 pose as a 12-tuple: ``R`` row by row, then ``x``."""
    return (
        g[0, 0], g[0, 1], g[0, 2], g[1, 0], g[1, 1], g[1, 2], g[2, 0], g[2, 1], g[2, 2],
        g[0, 3], g[1, 3], g[2, 3],
    )  # fmt: skip


@noalloc_kernel
def store_pose(p, out):
    """A 12-tuple pose into a 4x4 array, bottom row ``(0, 0, 0, 1)``."""
    out[0, 0], out[0, 1], out[0, 2], out[0, 3] = p[0], p[1], p[2], p[9]
    out[1, 0], out[1, 1], out[1, 2], out[1, 3] = p[3], p[4], p[5], p[10]
    out[2, 0], out[2, 1], out[2, 2], out[2, 3] = p[6], p[7], p[8], p[11]
    out[3, 0], out[3, 1], out[3, 2], out[3, 3] = 0.0, 0.0, 0.0, 1.0


@element_kernel
def _rotation_from_coefficients_t(w0, w1, w2, c, a, b):
    """``c I + a hat(w) + b w w^T`` (Rodrigues, with ``W^2 = w w^T - t^2 I`` folded in)."""
    return (
        b * w0 * w0 + c, b * w0 * w1 - a * w2, b * w0 * w2 + a * w1,
        b * w1 * w0 + a * w2, b * w1 * w1 + c, b * w1 * w2 - a * w0,
        b * w2 * w0 - a * w1, b * w2 * w1 + a * w0, b * w2 * w2 + c,
    )  # fmt: skip


@element_kernel
def so3_exp_t(w0, w1, w2):
    """Rodrigues: ``exp(hat w) = cos t I + (sin t / t) hat(w) + ((1 - cos t) / t^2) w w^T``."""
    return so3_exp_with_t(w0, w1, w2, _exp_coefficients(angle3(w0, w1, w2)))


@element_kernel
def so3_exp_with_t(w0, w1, w2, coefficients):
    """:func:`so3_exp_t` from the coefficients of its angle (:func:`exp_coefficients_from`)."""
    c, a, b, _ = coefficients
    return _rotation_from_coefficients_t(w0, w1, w2, c, a, b)


@element_kernel
def so3_exp_into(w, out):
    """:func:`so3_exp_t` of an array ``w (3,)`` into ``out (3, 3)``."""
    store_rotation(so3_exp_t(w[0], w[1], w[2]), out)


@element_kernel
def rotation_compose_t(r, q):
    """``R Q`` for row-major 9-tuples."""
    return (
        r[0] * q[0] + r[1] * q[3] + r[2] * q[6], r[0] * q[1] + r[1] * q[4] + r[2] * q[7],
        r[0] * q[2] + r[1] * q[5] + r[2] * q[8],
        r[3] * q[0] + r[4] * q[3] + r[5] * q[6], r[3] * q[1] + r[4] * q[4] + r[5] * q[7],
        r[3] * q[2] + r[4] * q[5] + r[5] * q[8],
        r[6] * q[0] + r[7] * q[3] + r[8] * q[6], r[6] * q[1] + r[7] * q[4] + r[8] * q[7],
        r[6] * q[2] + r[7] * q[5] + r[8] * q[8],
    )  # fmt: skip


@element_kernel
def _so3_log_parts_t(R):
    """``(factor, qx, qy, qz, qw, n)``: the unit quaternion of ``R`` (a row-major 9-tuple) with
    ``qw >= 0``, ``n = |q_v|`` (the sine of half the angle) and ``factor`` with ``log(R) = factor q_v``
    (``2 atan2(n, qw) / n``).

    Shepperd's method (largest of trace and diagonal first, so no square root of a small number), then
    ``angle = 2 atan2(|q_v|, q_w)``. The textbook ``acos((tr R - 1) / 2)`` loses half the digits near 0
    and all of them near pi.
    """
    tr = R[0] + R[4] + R[8]
    if tr >= R[0] and tr >= R[4] and tr >= R[8]:
        qw = 0.5 * math.sqrt(max(1.0 + tr, 0.0))
        s = 0.25 / qw
        qx = (R[7] - R[5]) * s
        qy = (R[2] - R[6]) * s
        qz = (R[3] - R[1]) * s
    elif R[0] >= R[4] and R[0] >= R[8]:
        qx = 0.5 * math.sqrt(max(1.0 + R[0] - R[4] - R[8], 0.0))
        s = 0.25 / qx
        qw = (R[7] - R[5]) * s
        qy = (R[1] + R[3]) * s
        qz = (R[2] + R[6]) * s
    elif R[4] >= R[8]:
        qy = 0.5 * math.sqrt(max(1.0 - R[0] + R[4] - R[8], 0.0))
        s = 0.25 / qy
        qw = (R[2] - R[6]) * s
        qx = (R[1] + R[3]) * s
        qz = (R[5] + R[7]) * s
    else:
        qz = 0.5 * math.sqrt(max(1.0 - R[0] - R[4] + R[8], 0.0))
        s = 0.25 / qz
        qw = (R[3] - R[1]) * s
        qx = (R[2] + R[6]) * s
        qy = (R[5] + R[7]) * s
    if qw < 0.0:  # q and -q are the same rotation; pick the one with angle <= pi
        qw, qx, qy, qz = -qw, -qx, -qy, -qz
    n = math.sqrt(qx * qx + qy * qy + qz * qz)
    if n < SMALL_HALF_SINE:
        # atan2(n, qw) / n = (1 - n^2 / (3 qw^2)) / qw + O(n^4), with qw ~ 1 here
        factor = 2.0 / qw * (1.0 - n * n / (3.0 * qw * qw))
    else:
        factor = 2.0 * math.atan2(n, qw) / n
    return factor, qx, qy, qz, qw, n


@element_kernel
def _so3_log_parts(R):
    """:func:`_so3_log_parts_t` of a 3x3 array."""
    return _so3_log_parts_t(load_rotation(R))


@element_kernel
def so3_log_into(R, out):
    """Rotation vector of ``R`` with angle in ``[0, pi]``, accurate at every angle (through the unit
    quaternion: :func:`_so3_log_parts`)."""
    factor, qx, qy, qz, _, _ = _so3_log_parts(R)
    out[0] = factor * qx
    out[1] = factor * qy
    out[2] = factor * qz


@element_kernel
def _v_apply_t(w0, w1, w2, v0, v1, v2, coef_b, coef_c):
    """``v + coef_b (w x v) + coef_c (w x (w x v))``: the shape of both ``V`` (exp) and ``V^-1`` (log)."""
    wv0 = w1 * v2 - w2 * v1
    wv1 = w2 * v0 - w0 * v2
    wv2 = w0 * v1 - w1 * v0
    return (
        v0 + coef_b * wv0 + coef_c * (w1 * wv2 - w2 * wv1),
        v1 + coef_b * wv1 + coef_c * (w2 * wv0 - w0 * wv2),
        v2 + coef_b * wv2 + coef_c * (w0 * wv1 - w1 * wv0),
    )


@element_kernel
def se3_exp_t(xi):
    """``exp(hat6 xi) = [[exp(hat Omega), V(Omega) v], [0, 1]]``, ``V = I + B W + C W^2``, as a 12-tuple.

    ``B = (1 - cos t) / t^2``, ``C = (t - sin t) / t^3`` (Barfoot eq. 7.85), ``t = |Omega|``.
    """
    return se3_exp_with_t(xi, _exp_coefficients(angle3(xi[0], xi[1], xi[2])))


@element_kernel
def se3_exp_with_t(xi, coefficients):
    """:func:`se3_exp_t` from the coefficients of its angle (:func:`exp_coefficients_from`)."""
    w0, w1, w2, v0, v1, v2 = xi
    c, a, b, cc = coefficients
    r = _rotation_from_coefficients_t(w0, w1, w2, c, a, b)
    x = _v_apply_t(w0, w1, w2, v0, v1, v2, b, cc)
    return r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], x[0], x[1], x[2]


@element_kernel
def se3_exp_into(xi, out):
    """:func:`se3_exp_t` of an array ``xi (6,)`` into ``out (4, 4)``."""
    store_pose(se3_exp_t(load6(xi)), out)


@element_kernel
def se3_log_t(g):
    """Inverse of :func:`se3_exp_t`, on 12-tuples: ``Omega = log(R)``, ``v = V^-1(Omega) x``.

    ``V^-1 = I - W / 2 + D W^2`` with ``D = (1 - (t / 2) cot(t / 2)) / t^2`` (Barfoot eq. 7.86),
    finite for every ``t`` in ``[0, pi]``. ``cot(t / 2)`` is ``q_w / |q_v|`` of the quaternion the
    rotation's log already has, so the log takes no sine or cosine.
    """
    factor, qx, qy, qz, qw, n = _so3_log_parts_t(g)
    w0 = factor * qx
    w1 = factor * qy
    w2 = factor * qz
    t = factor * n  # the angle, 2 atan2(n, qw)
    if t < SMALL_ANGLE:
        t2 = t * t
        d = 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
    else:
        d = (1.0 - 0.5 * t * qw / n) / (t * t)
    v = _v_apply_t(w0, w1, w2, g[9], g[10], g[11], -0.5, d)  # x - 0.5 (w x x) + d (w x (w x x))
    return w0, w1, w2, v[0], v[1], v[2]


@element_kernel
def se3_log_into(g, out):
    """:func:`se3_log_t` of a 4x4 array into ``out (6,)``."""
    store6(se3_log_t(load_pose(g)), out)


@element_kernel
def se3_inv_t(g):
    """``g^-1 = [[R^T, -R^T x], [0, 1]]`` of a 12-tuple pose."""
    return (
        g[0], g[3], g[6], g[1], g[4], g[7], g[2], g[5], g[8],
        -(g[0] * g[9] + g[3] * g[10] + g[6] * g[11]),
        -(g[1] * g[9] + g[4] * g[10] + g[7] * g[11]),
        -(g[2] * g[9] + g[5] * g[10] + g[8] * g[11]),
    )  # fmt: skip


@element_kernel
def se3_inv_into(g, out):
    """:func:`se3_inv_t` of a 4x4 array; ``out`` may alias ``g``."""
    store_pose(se3_inv_t(load_pose(g)), out)


@element_kernel
def se3_compose_t(g, h):
    """``g h`` for 12-tuple poses."""
    r = rotation_compose_t(g, h)
    return (
        r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8],
        g[0] * h[9] + g[1] * h[10] + g[2] * h[11] + g[9],
        g[3] * h[9] + g[4] * h[10] + g[5] * h[11] + g[10],
        g[6] * h[9] + g[7] * h[10] + g[8] * h[11] + g[11],
    )  # fmt: skip


@element_kernel
def se3_compose_into(a, b, out):
    """``out = a @ b`` for 4x4 poses (:func:`se3_compose_t`); ``out`` may alias ``a`` or ``b``."""
    store_pose(se3_compose_t(load_pose(a), load_pose(b)), out)


@element_kernel
def so3_retract_t(R):
    """One Newton-Schulz step ``R (3 I - R^T R) / 2`` of a row-major 9-tuple (see
    :func:`so3_retract_roundoff`)."""
    # E = (I - R^T R) / 2 is symmetric: six distinct entries
    e00 = 0.5 * (1.0 - (R[0] * R[0] + R[3] * R[3] + R[6] * R[6]))
    e11 = 0.5 * (1.0 - (R[1] * R[1] + R[4] * R[4] + R[7] * R[7]))
    e22 = 0.5 * (1.0 - (R[2] * R[2] + R[5] * R[5] + R[8] * R[8]))
    e01 = -0.5 * (R[0] * R[1] + R[3] * R[4] + R[6] * R[7])
    e02 = -0.5 * (R[0] * R[2] + R[3] * R[5] + R[6] * R[8])
    e12 = -0.5 * (R[1] * R[2] + R[4] * R[5] + R[7] * R[8])
    return (
        R[0] + R[0] * e00 + R[1] * e01 + R[2] * e02,
        R[1] + R[0] * e01 + R[1] * e11 + R[2] * e12,
        R[2] + R[0] * e02 + R[1] * e12 + R[2] * e22,
        R[3] + R[3] * e00 + R[4] * e01 + R[5] * e02,
        R[4] + R[3] * e01 + R[4] * e11 + R[5] * e12,
        R[5] + R[3] * e02 + R[4] * e12 + R[5] * e22,
        R[6] + R[6] * e00 + R[7] * e01 + R[8] * e02,
        R[7] + R[6] * e01 + R[7] * e11 + R[8] * e12,
        R[8] + R[6] * e02 + R[7] * e12 + R[8] * e22,
    )


@element_kernel
def se3_retract_t(g):
    """:func:`so3_retract_t` of a 12-tuple pose's rotation."""
    r = so3_retract_t(g)
    return r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], g[9], g[10], g[11]


@element_kernel
def so3_retract_roundoff(R):
    """One Newton-Schulz step ``R <- R (3 I - R^T R) / 2`` in place (:func:`so3_retract_t`).

    For ``R`` within round-off of SO(3) this changes it only at round-off level and brings
    ``|R^T R - I|`` back to ~1e-16. Products of exponentials need it: a body spinning steadily about
    one axis repeats the same rounding of ``exp`` every step, and the part of it along the spin axis is
    invariant under the spin, so it adds up linearly (4e-12 after 1e5 steps in the tests without it).
    """
    store_rotation(so3_retract_t(load_rotation(R)), R)


@element_kernel
def Ad_into(g, out):
    """``Ad(g) = [[R, 0], [hat(x) R, R]]`` (6x6, angular-first order)."""
    x0 = g[0, 3]
    x1 = g[1, 3]
    x2 = g[2, 3]
    for j in range(3):
        r0 = g[0, j]
        r1 = g[1, j]
        r2 = g[2, j]
        for i in range(3):
            out[i, j] = g[i, j]
            out[i, j + 3] = 0.0
            out[i + 3, j + 3] = g[i, j]
        out[3, j] = x1 * r2 - x2 * r1
        out[4, j] = x2 * r0 - x0 * r2
        out[5, j] = x0 * r1 - x1 * r0


@element_kernel
def Ad_apply_t(g, xi):
    """``Ad(g) xi = (R Omega, x x (R Omega) + R v)`` for a 12-tuple pose and a twist tuple."""
    o0 = g[0] * xi[0] + g[1] * xi[1] + g[2] * xi[2]
    o1 = g[3] * xi[0] + g[4] * xi[1] + g[5] * xi[2]
    o2 = g[6] * xi[0] + g[7] * xi[1] + g[8] * xi[2]
    rv0 = g[0] * xi[3] + g[1] * xi[4] + g[2] * xi[5]
    rv1 = g[3] * xi[3] + g[4] * xi[4] + g[5] * xi[5]
    rv2 = g[6] * xi[3] + g[7] * xi[4] + g[8] * xi[5]
    return (
        o0,
        o1,
        o2,
        g[10] * o2 - g[11] * o1 + rv0,
        g[11] * o0 - g[9] * o2 + rv1,
        g[9] * o1 - g[10] * o0 + rv2,
    )


@element_kernel
def Ad_apply_into(g, xi, out):
    """``out = Ad(g) xi`` (:func:`Ad_apply_t`) without forming the 6x6 matrix; ``out`` may alias ``xi``."""
    store6(Ad_apply_t(load_pose(g), load6(xi)), out)


@element_kernel
def Ad_inv_apply_t(g, xi):
    """``Ad(g^-1) xi = (R^T Omega, R^T (v - x x Omega))`` for a 12-tuple pose and a twist tuple."""
    u0 = xi[3] - (g[10] * xi[2] - g[11] * xi[1])
    u1 = xi[4] - (g[11] * xi[0] - g[9] * xi[2])
    u2 = xi[5] - (g[9] * xi[1] - g[10] * xi[0])
    return (
        g[0] * xi[0] + g[3] * xi[1] + g[6] * xi[2],
        g[1] * xi[0] + g[4] * xi[1] + g[7] * xi[2],
        g[2] * xi[0] + g[5] * xi[1] + g[8] * xi[2],
        g[0] * u0 + g[3] * u1 + g[6] * u2,
        g[1] * u0 + g[4] * u1 + g[7] * u2,
        g[2] * u0 + g[5] * u1 + g[8] * u2,
    )


@element_kernel
def Ad_inv_apply_into(g, xi, out):
    """``out = Ad(g^-1) xi`` (:func:`Ad_inv_apply_t`); ``out`` may alias ``xi``."""
    store6(Ad_inv_apply_t(load_pose(g), load6(xi)), out)


@element_kernel
def ad_into(xi, out):
    """``ad(xi) = [[hat(Omega), 0], [hat(v), hat(Omega)]]`` (6x6)."""
    for i in range(3):
        for j in range(3):
            out[i, j + 3] = 0.0
    hat_into(xi[0:3], out[0:3, 0:3])
    hat_into(xi[0:3], out[3:6, 3:6])
    hat_into(xi[3:6], out[3:6, 0:3])


@element_kernel
def bracket_t(a, b):
    """Lie bracket ``[a, b] = ad(a) b = (a_w x b_w, a_v x b_w + a_w x b_v)`` of twist tuples."""
    return (
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
        a[4] * b[2] - a[5] * b[1] + a[1] * b[5] - a[2] * b[4],
        a[5] * b[0] - a[3] * b[2] + a[2] * b[3] - a[0] * b[5],
        a[3] * b[1] - a[4] * b[0] + a[0] * b[4] - a[1] * b[3],
    )


@element_kernel
def bracket_into(a, b, out):
    """:func:`bracket_t` of arrays; ``out`` may alias the inputs."""
    store6(bracket_t(load6(a), load6(b)), out)


@element_kernel
def coad_t(xi, mu):
    """Co-adjoint ``ad(xi)^T mu = (mu_w x Omega + mu_v x v, mu_v x Omega)`` of tuples."""
    return (
        mu[1] * xi[2] - mu[2] * xi[1] + mu[4] * xi[5] - mu[5] * xi[4],
        mu[2] * xi[0] - mu[0] * xi[2] + mu[5] * xi[3] - mu[3] * xi[5],
        mu[0] * xi[1] - mu[1] * xi[0] + mu[3] * xi[4] - mu[4] * xi[3],
        mu[4] * xi[2] - mu[5] * xi[1],
        mu[5] * xi[0] - mu[3] * xi[2],
        mu[3] * xi[1] - mu[4] * xi[0],
    )


@element_kernel
def coad_into(xi, mu, out):
    """:func:`coad_t` of arrays; ``out`` may alias the inputs."""
    store6(coad_t(load6(xi), load6(mu)), out)


@element_kernel
def dexp_inv_into(u, a, scratch, out):
    """``dexp^-1_u(a) = a - [u, a] / 2 + [u, [u, a]] / 12``, the truncation RKMK4 needs.

    This is the inverse derivative of the exponential in the left trivialisation: ``g = exp(u) g0``
    with ``g_dot = hat(a) g`` gives ``u_dot = dexp^-1_u(a)``. For body twists (``g = g0 exp(u)``,
    ``g_dot = g hat(a)``), use ``dexp^-1_{-u}(a)``, i.e. ``u -> -u``, which flips the sign of the
    ``1/2`` term. ``scratch`` is a length-6 work array; ``out`` must not alias the inputs.
    """
    bracket_into(u, a, scratch)
    bracket_into(u, scratch, out)
    for i in range(6):
        out[i] = a[i] - 0.5 * scratch[i] + out[i] / 12.0


@element_kernel
def dexp_inv_body_into(u, a, scratch, out):
    """``u_dot`` for ``g = g0 exp(u)``, ``g_dot = g hat(a)``: ``a + [u, a] / 2 + [u, [u, a]] / 12``.

    ``dexp^-1_{-u}(a)``; the second-order term is even in ``u`` and keeps its sign.
    """
    store6(dexp_inv_body_t(load6(u), load6(a)), out)


@element_kernel
def dexp_inv_body_t(u, a):
    """:func:`dexp_inv_body_into` of twist tuples."""
    s = bracket_t(u, a)
    o = bracket_t(u, s)
    return (
        a[0] + 0.5 * s[0] + o[0] / 12.0,
        a[1] + 0.5 * s[1] + o[1] / 12.0,
        a[2] + 0.5 * s[2] + o[2] / 12.0,
        a[3] + 0.5 * s[3] + o[3] / 12.0,
        a[4] + 0.5 * s[4] + o[4] / 12.0,
        a[5] + 0.5 * s[5] + o[5] / 12.0,
    )
