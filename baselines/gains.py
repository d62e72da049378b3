"""Gains of the consensus law from the poles of its linearised closed loop.

With all attitudes at the identity the law reduces to double-integrator consensus
``x_ddot = -k1 L x - k2 L x_dot`` with ``L = I - abar`` the normalised Laplacian. Each eigenvalue
``lambda`` of ``L`` gives a mode ``s^2 + k2 lambda s + k1 lambda = 0``. The slowest mode is that of the
algebraic connectivity ``lambda_2``; the fastest, ``lambda_max``, must stay well sampled by the zero-order
hold of one control step ``dt``. On the paper's graph (complete, N = 3: ``lambda = 3/2``) the defaults
``k1 = 1.5, k2 = 2.0`` put a double pole at ``s = -1.5``: critically damped, 2% settling in about 4 s.
"""

from __future__ import annotations

import numpy as np

__all__ = ["laplacian_spectrum", "linearised_poles", "tuned_gains"]


def laplacian_spectrum(weights) -> np.ndarray:
    """Sorted real parts of the eigenvalues of ``L = I - abar`` (``abar`` rows summing to 1)."""
    w = np.asarray(weights, dtype=np.float64)
    return np.sort(np.linalg.eigvals(np.eye(len(w)) - w).real)


def linearised_poles(k1: float, k2: float, weights) -> np.ndarray:
    """The ``2 (N - 1)`` closed-loop poles of the non-consensus modes, ``(N - 1, 2)`` complex."""
    lam = laplacian_spectrum(weights)[1:]
    disc = np.sqrt((k2 * lam) ** 2 - 4 * k1 * lam + 0j)
    return np.stack([(-k2 * lam + disc) / 2, (-k2 * lam - disc) / 2], axis=-1)


def tuned_gains(weights, dt: float, rate: float = 1.5) -> tuple[float, float]:
    """``(k1, k2)`` that make the slowest mode critically damped with decay ``rate`` (1/s).

    ``k2`` is capped so that ``k2 lambda_max dt <= 1`` (the velocity loop's zero-order hold stays well
    inside its stability limit of 2); then ``k1 = k2^2 lambda_2 / 4``. For the paper's graph and
    ``dt = 0.1`` this returns the defaults ``(1.5, 2.0)``.
    """
    lam = laplacian_spectrum(weights)
    lam2, lam_max = lam[1], lam[-1]
    if lam2 <= 1e-12:
        raise ValueError("the graph is not connected: its Laplacian has a repeated zero eigenvalue")
    k2 = min(2.0 * rate / lam2, 1.0 / (lam_max * dt))
    return float(k2 * k2 * lam2 / 4.0), float(k2)
