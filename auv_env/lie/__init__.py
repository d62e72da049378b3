"""Batched, pure SO(3) and SE(3) operations (design section 2).

Conventions:

* twist ``xi = (Omega, v)`` in R^6: **angular first**, body frame (jaxlie and manif use ``(v, omega)``);
* pose ``g = [[R, x], [0, 1]]``, ``R`` maps body to inertial, ``x`` is the origin in the inertial frame;
* ``Ad(g) = [[R, 0], [hat(x) R, R]]``, ``ad(xi) = [[hat(Omega), 0], [hat(v), hat(Omega)]]``, and the
  Lie bracket is ``[a, b] = ad(a) b``;
* every function takes arrays with any number of leading batch axes: rotation vectors ``(..., 3)``,
  rotations ``(..., 3, 3)``, twists ``(..., 6)``, poses ``(..., 4, 4)``; binary functions broadcast.

Every function returns a new array and never modifies its input. Wrong trailing shapes and non-finite
entries raise ``ValueError``; rotations and poses that are not on the group raise ``ValueError`` too.
The formulas live once, in :mod:`auv_env.lie.kernels`, shared with the compiled hot loops.
"""

from __future__ import annotations

import math

import numpy as np

from auv_env.jit import kernel
from auv_env.lie import kernels as _k

__all__ = [
    "Ad",
    "Ad_apply",
    "Ad_inv_apply",
    "ad",
    "bracket",
    "coad",
    "dexp_inv",
    "dexp_inv_body",
    "hat",
    "hat6",
    "se3_compose",
    "se3_exp",
    "se3_from_rotvec",
    "se3_inv",
    "se3_log",
    "so3_exp",
    "so3_log",
    "vee",
    "vee6",
]

#: Largest ``|R^T R - I|`` (entry-wise) accepted as a rotation by the public functions.
ORTHONORMALITY_TOLERANCE = 1e-8


def _unary_loop(core):
    @kernel
    def loop(x, out):
        for n in range(x.shape[0]):
            core(x[n], out[n])

    return loop


def _binary_loop(core):
    @kernel
    def loop(a, b, out):
        for n in range(a.shape[0]):
            core(a[n], b[n], out[n])

    return loop


@kernel
def _dexp_inv_core(u, a, out):
    _k.dexp_inv_into(u, a, np.empty(6), out)


@kernel
def _dexp_inv_body_core(u, a, out):
    _k.dexp_inv_body_into(u, a, np.empty(6), out)


_LOOPS = {
    "hat": _unary_loop(_k.hat_into),
    "vee": _unary_loop(_k.vee_into),
    "hat6": _unary_loop(_k.hat6_into),
    "vee6": _unary_loop(_k.vee6_into),
    "so3_exp": _unary_loop(_k.so3_exp_into),
    "so3_log": _unary_loop(_k.so3_log_into),
    "se3_exp": _unary_loop(_k.se3_exp_into),
    "se3_log": _unary_loop(_k.se3_log_into),
    "se3_inv": _unary_loop(_k.se3_inv_into),
    "Ad": _unary_loop(_k.Ad_into),
    "ad": _unary_loop(_k.ad_into),
    "se3_compose": _binary_loop(_k.se3_compose_into),
    "Ad_apply": _binary_loop(_k.Ad_apply_into),
    "Ad_inv_apply": _binary_loop(_k.Ad_inv_apply_into),
    "bracket": _binary_loop(_k.bracket_into),
    "coad": _binary_loop(_k.coad_into),
    "dexp_inv": _binary_loop(_dexp_inv_core),
    "dexp_inv_body": _binary_loop(_dexp_inv_body_core),
}


#: Largest rotation-angle entry (rad) the exponentials take: past 2^52 rad, float64 no longer resolves
#: the angle to within a turn, so the rotation is undetermined (and its square overflows past 1e154).
MAX_ANGLE = 2.0**52


def _checked(name: str, arg: str, x, core_shape: tuple[int, ...]) -> np.ndarray:
    """``x`` as a float64 array with trailing shape ``core_shape``; a ``TypeError`` for anything but
    real numbers (complex, strings, booleans), a ``ValueError`` for a wrong shape or non-finite entries."""
    x = np.asarray(x)
    if x.dtype.kind not in "iuf":
        raise TypeError(f"{name}: {arg} must be real numbers, got dtype {x.dtype}")
    x = x.astype(np.float64, copy=False)
    k = len(core_shape)
    if x.ndim < k or x.shape[x.ndim - k :] != core_shape:
        expected = "(..., " + ", ".join(map(str, core_shape)) + ")"
        raise ValueError(f"{name}: {arg} must have shape {expected}, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name}: {arg} has non-finite entries (NaN or inf)")
    return x


@kernel
def _group_defect(m, is_pose):
    """Largest ``|R^T R - I|`` entry of a batch ``(n, k, k)``; inf if ``det R <= 0`` or a bad last row."""
    worst = 0.0
    for a in range(m.shape[0]):
        R = m[a, 0:3, 0:3]
        det = (
            R[0, 0] * (R[1, 1] * R[2, 2] - R[1, 2] * R[2, 1])
            - R[0, 1] * (R[1, 0] * R[2, 2] - R[1, 2] * R[2, 0])
            + R[0, 2] * (R[1, 0] * R[2, 1] - R[1, 1] * R[2, 0])
        )
        if det <= 0.0:
            return np.inf
        if is_pose and (m[a, 3, 0] != 0.0 or m[a, 3, 1] != 0.0 or m[a, 3, 2] != 0.0 or m[a, 3, 3] != 1.0):
            return np.inf
        for i in range(3):
            for j in range(3):
                e = R[0, i] * R[0, j] + R[1, i] * R[1, j] + R[2, i] * R[2, j] - (1.0 if i == j else 0.0)
                worst = max(worst, abs(e))
    return worst


def _check_group(name: str, arg: str, m: np.ndarray) -> None:
    k = m.shape[-1]
    defect = _group_defect(np.ascontiguousarray(m).reshape(-1, k, k), k == 4)
    if defect > ORTHONORMALITY_TOLERANCE:
        what = "a pose (rotation block and last row [0, 0, 0, 1])" if k == 4 else "a rotation matrix"
        raise ValueError(f"{name}: {arg} is not {what}: defect {defect:.3g}")


def _flatten(x: np.ndarray, batch: tuple[int, ...], core: tuple[int, ...]) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(x, batch + core).reshape((-1,) + core))


def _run_unary(name, x, out_shape):
    core = _IN_SHAPES[name]
    batch = x.shape[: x.ndim - len(core)]
    out = np.empty((math.prod(batch),) + out_shape)
    _LOOPS[name](np.ascontiguousarray(x).reshape((-1,) + core), out)
    return _finite_result(name, out).reshape(batch + out_shape)


def _finite_result(name: str, out: np.ndarray) -> np.ndarray:
    """Finite inputs whose result is not (entries near 1e308 multiplied): an error, not inf or NaN."""
    if not np.isfinite(out).all():
        raise ValueError(f"{name}: the result overflowed float64; the inputs are too large")
    return out


def _run_binary(name, a, b, out_shape):
    core_a, core_b = _IN_SHAPES[name]
    batch = np.broadcast_shapes(a.shape[: a.ndim - len(core_a)], b.shape[: b.ndim - len(core_b)])
    out = np.empty((math.prod(batch),) + out_shape)
    _LOOPS[name](_flatten(a, batch, core_a), _flatten(b, batch, core_b), out)
    return _finite_result(name, out).reshape(batch + out_shape)


_IN_SHAPES = {
    "hat": (3,),
    "vee": (3, 3),
    "hat6": (6,),
    "vee6": (4, 4),
    "so3_exp": (3,),
    "so3_log": (3, 3),
    "se3_exp": (6,),
    "se3_log": (4, 4),
    "se3_inv": (4, 4),
    "Ad": (4, 4),
    "ad": (6,),
    "se3_compose": ((4, 4), (4, 4)),
    "Ad_apply": ((4, 4), (6,)),
    "Ad_inv_apply": ((4, 4), (6,)),
    "bracket": ((6,), (6,)),
    "coad": ((6,), (6,)),
    "dexp_inv": ((6,), (6,)),
    "dexp_inv_body": ((6,), (6,)),
}


def hat(w) -> np.ndarray:
    """``(..., 3) -> (..., 3, 3)``: the skew matrix with ``hat(w) @ y == cross(w, y)``."""
    return _run_unary("hat", _checked("hat", "w", w, (3,)), (3, 3))


def vee(W) -> np.ndarray:
    """``(..., 3, 3) -> (..., 3)``: inverse of :func:`hat` (reads ``W[2,1], W[0,2], W[1,0]``)."""
    return _run_unary("vee", _checked("vee", "W", W, (3, 3)), (3,))


def hat6(xi) -> np.ndarray:
    """``(..., 6) -> (..., 4, 4)``: ``[[hat(Omega), v], [0, 0]]`` for ``xi = (Omega, v)``."""
    return _run_unary("hat6", _checked("hat6", "xi", xi, (6,)), (4, 4))


def vee6(X) -> np.ndarray:
    """``(..., 4, 4) -> (..., 6)``: inverse of :func:`hat6`, ``(Omega, v)`` order."""
    return _run_unary("vee6", _checked("vee6", "X", X, (4, 4)), (6,))


def _angle_checked(name: str, arg: str, w: np.ndarray) -> np.ndarray:
    if w.size and np.abs(w).max() > MAX_ANGLE:
        raise ValueError(
            f"{name}: {arg} has an angle entry of {np.abs(w).max():.3g} rad, beyond 2^52 rad where float64 "
            "no longer resolves whole turns; reduce it modulo 2 pi first"
        )
    return w


def so3_exp(w) -> np.ndarray:
    """``(..., 3) -> (..., 3, 3)``: Rodrigues' formula, rotation of angle ``|w|`` about ``w``."""
    return _run_unary("so3_exp", _angle_checked("so3_exp", "w", _checked("so3_exp", "w", w, (3,))), (3, 3))


def so3_log(R) -> np.ndarray:
    """``(..., 3, 3) -> (..., 3)``: rotation vector with angle in ``[0, pi]``, stable at 0 and pi.

    At exactly pi both ``w`` and ``-w`` are logarithms; the one returned is the quaternion's with
    ``q_w = 0`` as Shepperd's method produces it.
    """
    R = _checked("so3_log", "R", R, (3, 3))
    _check_group("so3_log", "R", R)
    return _run_unary("so3_log", R, (3,))


def se3_exp(xi) -> np.ndarray:
    """``(..., 6) -> (..., 4, 4)``: ``[[exp(hat Omega), V(Omega) v], [0, 1]]``."""
    xi = _checked("se3_exp", "xi", xi, (6,))
    _angle_checked("se3_exp", "xi", xi[..., :3])
    return _run_unary("se3_exp", xi, (4, 4))


def se3_log(g) -> np.ndarray:
    """``(..., 4, 4) -> (..., 6)``: inverse of :func:`se3_exp` with ``|Omega| <= pi``."""
    g = _checked("se3_log", "g", g, (4, 4))
    _check_group("se3_log", "g", g)
    return _run_unary("se3_log", g, (6,))


def se3_inv(g) -> np.ndarray:
    """``(..., 4, 4) -> (..., 4, 4)``: ``[[R^T, -R^T x], [0, 1]]``."""
    g = _checked("se3_inv", "g", g, (4, 4))
    _check_group("se3_inv", "g", g)
    return _run_unary("se3_inv", g, (4, 4))


def se3_compose(a, b) -> np.ndarray:
    """``(..., 4, 4) x (..., 4, 4) -> (..., 4, 4)``: the product ``a b``, with an exact last row."""
    a = _checked("se3_compose", "a", a, (4, 4))
    b = _checked("se3_compose", "b", b, (4, 4))
    return _run_binary("se3_compose", a, b, (4, 4))


def se3_from_rotvec(rotvec, position) -> np.ndarray:
    """``(..., 3) x (..., 3) -> (..., 4, 4)``: the pose with ``R = so3_exp(rotvec)`` at ``position``."""
    R = so3_exp(rotvec)
    x = _checked("se3_from_rotvec", "position", position, (3,))
    batch = np.broadcast_shapes(R.shape[:-2], x.shape[:-1])
    g = np.zeros(batch + (4, 4))
    g[..., :3, :3] = R
    g[..., :3, 3] = x
    g[..., 3, 3] = 1.0
    return g


def Ad(g) -> np.ndarray:
    """``(..., 4, 4) -> (..., 6, 6)``: ``[[R, 0], [hat(x) R, R]]`` for the ``(Omega, v)`` order."""
    g = _checked("Ad", "g", g, (4, 4))
    _check_group("Ad", "g", g)
    return _run_unary("Ad", g, (6, 6))


def Ad_apply(g, xi) -> np.ndarray:
    """``(..., 4, 4) x (..., 6) -> (..., 6)``: ``Ad(g) @ xi`` without forming ``Ad(g)``."""
    g = _checked("Ad_apply", "g", g, (4, 4))
    _check_group("Ad_apply", "g", g)
    return _run_binary("Ad_apply", g, _checked("Ad_apply", "xi", xi, (6,)), (6,))


def Ad_inv_apply(g, xi) -> np.ndarray:
    """``(..., 4, 4) x (..., 6) -> (..., 6)``: ``Ad(g^-1) @ xi``."""
    g = _checked("Ad_inv_apply", "g", g, (4, 4))
    _check_group("Ad_inv_apply", "g", g)
    return _run_binary("Ad_inv_apply", g, _checked("Ad_inv_apply", "xi", xi, (6,)), (6,))


def ad(xi) -> np.ndarray:
    """``(..., 6) -> (..., 6, 6)``: ``[[hat(Omega), 0], [hat(v), hat(Omega)]]``."""
    return _run_unary("ad", _checked("ad", "xi", xi, (6,)), (6, 6))


def bracket(a, b) -> np.ndarray:
    """``(..., 6) x (..., 6) -> (..., 6)``: the Lie bracket ``[a, b] = ad(a) b``."""
    return _run_binary("bracket", _checked("bracket", "a", a, (6,)), _checked("bracket", "b", b, (6,)), (6,))


def coad(xi, mu) -> np.ndarray:
    """``(..., 6) x (..., 6) -> (..., 6)``: the co-adjoint action ``ad(xi)^T mu``."""
    return _run_binary("coad", _checked("coad", "xi", xi, (6,)), _checked("coad", "mu", mu, (6,)), (6,))


def dexp_inv(u, a) -> np.ndarray:
    """``(..., 6) x (..., 6) -> (..., 6)``: ``a - [u, a] / 2 + [u, [u, a]] / 12``, the left-trivialised
    inverse derivative of ``exp`` to second order: for ``g = exp(u) g0`` and ``g_dot = hat(a) g``,
    ``u_dot = dexp_inv(u, a)``. Body twists need :func:`dexp_inv_body`."""
    return _run_binary(
        "dexp_inv", _checked("dexp_inv", "u", u, (6,)), _checked("dexp_inv", "a", a, (6,)), (6,)
    )


def dexp_inv_body(u, a) -> np.ndarray:
    """``(..., 6) x (..., 6) -> (..., 6)``: ``a + [u, a] / 2 + [u, [u, a]] / 12``, the form RKMK4 uses on
    body twists: for ``g = g0 exp(u)`` and ``g_dot = g hat(a)``, ``u_dot = dexp_inv_body(u, a)``
    (``dexp_inv`` at ``-u``: the first-order term changes sign, the second does not)."""
    return _run_binary(
        "dexp_inv_body",
        _checked("dexp_inv_body", "u", u, (6,)),
        _checked("dexp_inv_body", "a", a, (6,)),
        (6,),
    )
