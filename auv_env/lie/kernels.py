"""Compiled single-element kernels of SO(3) and SE(3): the one copy of every formula.

Conventions (design sections 1-2):

* twist ``xi = (Omega, v)``: angular part first, then linear, body frame;
* pose ``g = [[R, x], [0, 1]]`` with ``R`` body-to-inertial and ``x`` the origin in the inertial frame;
* ``Ad(g) = [[R, 0], [hat(x) R, R]]`` and ``ad(xi) = [[hat(Omega), 0], [hat(v), hat(Omega)]]``.

Every kernel works on one element and writes into ``out`` (no allocation), so that the batched public
API in :mod:`auv_env.lie` and the fused hot loops in :mod:`auv_env.dynamics` and the controller call
the very same code. Small-angle Taylor branches are per-element ``if`` statements inside compiled code,
which is what ``np.where`` does element-wise in vectorised code; no branch is ever taken for a whole
batch at once.

References: Rodrigues and the SE(3) ``V`` matrix: Barfoot, *State Estimation for Robotics* (2017),
eq. 7.37 and 7.85; the quaternion route of the log: Shepperd, J. Guidance Control 1 (1978) 223-224;
``dexp^-1``: Iserles, Munthe-Kaas, Norsett, Zanna, Acta Numerica 9 (2000), eq. 3.10.
"""

from __future__ import annotations

import math

from auv_env.jit import element_kernel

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
def _exp_coefficients(t):
    """``(cos t, sin t / t, (1 - cos t) / t^2, (t - sin t) / t^3)`` for every ``t >= 0``.

    Two trigonometric calls, on the half angle: ``sin t = 2 s c`` and ``1 - cos t = 2 s^2`` carry no
    cancellation; below ``SMALL_ANGLE`` the Taylor series replace the 0/0 forms. The last coefficient
    does cancel just above ``SMALL_ANGLE`` (``t - sin t ~ t^3 / 6``: about 9 digits left at 1e-3), which
    is harmless where it is used: it multiplies ``W^2 ~ t^2`` in ``V``, leaving an error near 6 eps.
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
    s = math.sin(0.5 * t)
    c = math.cos(0.5 * t)
    sin_t = 2.0 * s * c
    return 1.0 - 2.0 * s * s, sin_t / t, 2.0 * s * s / (t * t), (t - sin_t) / (t * t * t)


@element_kernel
def _rotation_from_coefficients(w, c, a, b, out):
    """``out = c I + a hat(w) + b w w^T`` (Rodrigues, with ``W^2 = w w^T - t^2 I`` folded in)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = b * w[i] * w[j]
        out[i, i] += c
    out[0, 1] -= a * w[2]
    out[0, 2] += a * w[1]
    out[1, 0] += a * w[2]
    out[1, 2] -= a * w[0]
    out[2, 0] -= a * w[1]
    out[2, 1] += a * w[0]


@element_kernel
def so3_exp_into(w, out):
    """Rodrigues: ``exp(hat w) = cos t I + (sin t / t) hat(w) + ((1 - cos t) / t^2) w w^T``."""
    t = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    c, a, b, _ = _exp_coefficients(t)
    _rotation_from_coefficients(w, c, a, b, out)


@element_kernel
def _so3_log_parts(R):
    """``(factor, qx, qy, qz, qw, n)``: the unit quaternion of ``R`` with ``qw >= 0``, ``n = |q_v|``
    (the sine of half the angle) and ``factor`` with ``log(R) = factor q_v`` (``2 atan2(n, qw) / n``).

    Shepperd's method (largest of trace and diagonal first, so no square root of a small number), then
    ``angle = 2 atan2(|q_v|, q_w)``. The textbook ``acos((tr R - 1) / 2)`` loses half the digits near 0
    and all of them near pi.
    """
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr >= R[0, 0] and tr >= R[1, 1] and tr >= R[2, 2]:
        qw = 0.5 * math.sqrt(max(1.0 + tr, 0.0))
        s = 0.25 / qw
        qx = (R[2, 1] - R[1, 2]) * s
        qy = (R[0, 2] - R[2, 0]) * s
        qz = (R[1, 0] - R[0, 1]) * s
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        qx = 0.5 * math.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 0.0))
        s = 0.25 / qx
        qw = (R[2, 1] - R[1, 2]) * s
        qy = (R[0, 1] + R[1, 0]) * s
        qz = (R[0, 2] + R[2, 0]) * s
    elif R[1, 1] >= R[2, 2]:
        qy = 0.5 * math.sqrt(max(1.0 - R[0, 0] + R[1, 1] - R[2, 2], 0.0))
        s = 0.25 / qy
        qw = (R[0, 2] - R[2, 0]) * s
        qx = (R[0, 1] + R[1, 0]) * s
        qz = (R[1, 2] + R[2, 1]) * s
    else:
        qz = 0.5 * math.sqrt(max(1.0 - R[0, 0] - R[1, 1] + R[2, 2], 0.0))
        s = 0.25 / qz
        qw = (R[1, 0] - R[0, 1]) * s
        qx = (R[0, 2] + R[2, 0]) * s
        qy = (R[1, 2] + R[2, 1]) * s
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
def so3_log_into(R, out):
    """Rotation vector of ``R`` with angle in ``[0, pi]``, accurate at every angle (through the unit
    quaternion: :func:`_so3_log_parts`)."""
    factor, qx, qy, qz, _, _ = _so3_log_parts(R)
    out[0] = factor * qx
    out[1] = factor * qy
    out[2] = factor * qz


@element_kernel
def _cross_into(a, b, out):
    """``out = a x b``; ``out`` must not alias ``a`` or ``b``."""
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@element_kernel
def _v_matrix_apply(w, v, coef_b, coef_c, out):
    """``out = v + coef_b (w x v) + coef_c (w x (w x v))``, the shape of both ``V`` and ``V^-1``."""
    wv0 = w[1] * v[2] - w[2] * v[1]
    wv1 = w[2] * v[0] - w[0] * v[2]
    wv2 = w[0] * v[1] - w[1] * v[0]
    out[0] = v[0] + coef_b * wv0 + coef_c * (w[1] * wv2 - w[2] * wv1)
    out[1] = v[1] + coef_b * wv1 + coef_c * (w[2] * wv0 - w[0] * wv2)
    out[2] = v[2] + coef_b * wv2 + coef_c * (w[0] * wv1 - w[1] * wv0)


@element_kernel
def se3_exp_into(xi, out):
    """``exp(hat6 xi) = [[exp(hat Omega), V(Omega) v], [0, 1]]``, ``V = I + B W + C W^2``.

    ``B = (1 - cos t) / t^2``, ``C = (t - sin t) / t^3`` (Barfoot eq. 7.85), ``t = |Omega|``.
    """
    w = xi[0:3]
    t = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    c, a, b, cc = _exp_coefficients(t)
    _rotation_from_coefficients(w, c, a, b, out)
    _v_matrix_apply(w, xi[3:6], b, cc, out[0:3, 3])
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@element_kernel
def se3_log_into(g, out):
    """Inverse of :func:`se3_exp_into`: ``Omega = log(R)``, ``v = V^-1(Omega) x``.

    ``V^-1 = I - W / 2 + D W^2`` with ``D = (1 - (t / 2) cot(t / 2)) / t^2`` (Barfoot eq. 7.86),
    finite for every ``t`` in ``[0, pi]``. ``cot(t / 2)`` is ``q_w / |q_v|`` of the quaternion the
    rotation's log already has, so the log takes no sine or cosine.
    """
    factor, qx, qy, qz, qw, n = _so3_log_parts(g[0:3, 0:3])
    w0 = factor * qx
    w1 = factor * qy
    w2 = factor * qz
    out[0] = w0
    out[1] = w1
    out[2] = w2
    t = factor * n  # the angle, 2 atan2(n, qw)
    if t < SMALL_ANGLE:
        t2 = t * t
        d = 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
    else:
        d = (1.0 - 0.5 * t * qw / n) / (t * t)
    x0 = g[0, 3]
    x1 = g[1, 3]
    x2 = g[2, 3]
    wx0 = w1 * x2 - w2 * x1
    wx1 = w2 * x0 - w0 * x2
    wx2 = w0 * x1 - w1 * x0
    out[3] = x0 - 0.5 * wx0 + d * (w1 * wx2 - w2 * wx1)
    out[4] = x1 - 0.5 * wx1 + d * (w2 * wx0 - w0 * wx2)
    out[5] = x2 - 0.5 * wx2 + d * (w0 * wx1 - w1 * wx0)


@element_kernel
def se3_inv_into(g, out):
    """``g^-1 = [[R^T, -R^T x], [0, 1]]``; ``out`` must not alias ``g``."""
    for i in range(3):
        for j in range(3):
            out[i, j] = g[j, i]
        out[i, 3] = -(g[0, i] * g[0, 3] + g[1, i] * g[1, 3] + g[2, i] * g[2, 3])
        out[3, i] = 0.0
    out[3, 3] = 1.0


@element_kernel
def se3_compose_into(a, b, out):
    """``out = a @ b`` for poses; ``out`` must not alias ``a`` or ``b``."""
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]
        out[i, 3] = a[i, 0] * b[0, 3] + a[i, 1] * b[1, 3] + a[i, 2] * b[2, 3] + a[i, 3]
        out[3, i] = 0.0
    out[3, 3] = 1.0


@element_kernel
def so3_retract_roundoff(R):
    """One Newton-Schulz step ``R <- R (3 I - R^T R) / 2`` in place.

    For ``R`` within round-off of SO(3) this changes it only at round-off level and brings
    ``|R^T R - I|`` back to ~1e-16. Products of exponentials need it: a body spinning steadily about
    one axis repeats the same rounding of ``exp`` every step, and the part of it along the spin axis is
    invariant under the spin, so it adds up linearly (4e-12 after 1e5 steps in the tests without it).
    """
    # E = (I - R^T R) / 2 is symmetric: six distinct entries
    e00 = 0.5 * (1.0 - (R[0, 0] * R[0, 0] + R[1, 0] * R[1, 0] + R[2, 0] * R[2, 0]))
    e11 = 0.5 * (1.0 - (R[0, 1] * R[0, 1] + R[1, 1] * R[1, 1] + R[2, 1] * R[2, 1]))
    e22 = 0.5 * (1.0 - (R[0, 2] * R[0, 2] + R[1, 2] * R[1, 2] + R[2, 2] * R[2, 2]))
    e01 = -0.5 * (R[0, 0] * R[0, 1] + R[1, 0] * R[1, 1] + R[2, 0] * R[2, 1])
    e02 = -0.5 * (R[0, 0] * R[0, 2] + R[1, 0] * R[1, 2] + R[2, 0] * R[2, 2])
    e12 = -0.5 * (R[0, 1] * R[0, 2] + R[1, 1] * R[1, 2] + R[2, 1] * R[2, 2])
    for i in range(3):
        r0, r1, r2 = R[i, 0], R[i, 1], R[i, 2]
        R[i, 0] = r0 + r0 * e00 + r1 * e01 + r2 * e02
        R[i, 1] = r1 + r0 * e01 + r1 * e11 + r2 * e12
        R[i, 2] = r2 + r0 * e02 + r1 * e12 + r2 * e22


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
def Ad_apply_into(g, xi, out):
    """``out = Ad(g) xi = (R Omega, x x (R Omega) + R v)`` without forming the 6x6 matrix."""
    for i in range(3):
        out[i] = g[i, 0] * xi[0] + g[i, 1] * xi[1] + g[i, 2] * xi[2]
    rv0 = g[0, 0] * xi[3] + g[0, 1] * xi[4] + g[0, 2] * xi[5]
    rv1 = g[1, 0] * xi[3] + g[1, 1] * xi[4] + g[1, 2] * xi[5]
    rv2 = g[2, 0] * xi[3] + g[2, 1] * xi[4] + g[2, 2] * xi[5]
    out[3] = g[1, 3] * out[2] - g[2, 3] * out[1] + rv0
    out[4] = g[2, 3] * out[0] - g[0, 3] * out[2] + rv1
    out[5] = g[0, 3] * out[1] - g[1, 3] * out[0] + rv2


@element_kernel
def Ad_inv_apply_into(g, xi, out):
    """``out = Ad(g^-1) xi = (R^T Omega, R^T (v - x x Omega))``."""
    u0 = xi[3] - (g[1, 3] * xi[2] - g[2, 3] * xi[1])
    u1 = xi[4] - (g[2, 3] * xi[0] - g[0, 3] * xi[2])
    u2 = xi[5] - (g[0, 3] * xi[1] - g[1, 3] * xi[0])
    for i in range(3):
        out[i] = g[0, i] * xi[0] + g[1, i] * xi[1] + g[2, i] * xi[2]
        out[i + 3] = g[0, i] * u0 + g[1, i] * u1 + g[2, i] * u2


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
def bracket_into(a, b, out):
    """Lie bracket ``[a, b] = ad(a) b = (a_w x b_w, a_v x b_w + a_w x b_v)``; no aliasing."""
    _cross_into(a[0:3], b[0:3], out[0:3])
    out[3] = a[4] * b[2] - a[5] * b[1] + a[1] * b[5] - a[2] * b[4]
    out[4] = a[5] * b[0] - a[3] * b[2] + a[2] * b[3] - a[0] * b[5]
    out[5] = a[3] * b[1] - a[4] * b[0] + a[0] * b[4] - a[1] * b[3]


@element_kernel
def coad_into(xi, mu, out):
    """Co-adjoint ``ad(xi)^T mu = (mu_w x Omega + mu_v x v, mu_v x Omega)``; no aliasing."""
    out[0] = mu[1] * xi[2] - mu[2] * xi[1] + mu[4] * xi[5] - mu[5] * xi[4]
    out[1] = mu[2] * xi[0] - mu[0] * xi[2] + mu[5] * xi[3] - mu[3] * xi[5]
    out[2] = mu[0] * xi[1] - mu[1] * xi[0] + mu[3] * xi[4] - mu[4] * xi[3]
    out[3] = mu[4] * xi[2] - mu[5] * xi[1]
    out[4] = mu[5] * xi[0] - mu[3] * xi[2]
    out[5] = mu[3] * xi[1] - mu[4] * xi[0]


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
    bracket_into(u, a, scratch)
    bracket_into(u, scratch, out)
    for i in range(6):
        out[i] = a[i] + 0.5 * scratch[i] + out[i] / 12.0
