"""The paper's point agent in the plane (sec. 4.1; design section 7): potential, dissipation, gyroscope.

    q_ddot = -grad V - D q_dot + S(q, q_dot) q_dot,   V = |q - q_T|^2 / 2,   D = 2 I

with ``S = [[0, -w], [w, 0]]`` and ``w`` from :func:`baselines.gyroscopic.gyroscopic_rate`, ``d`` the
vector to the nearest point of a convex obstacle (here a disc). ``S q_dot`` does no work, so the energy
``E = |q_dot|^2 / 2 + V`` obeys ``dE/dt = -2 |q_dot|^2 <= 0``.

Integrated with the velocity-Verlet-like scheme below only for illustration and tests: the gyroscopic
turn is applied as an exact rotation of the velocity by ``w dt`` (norm-preserving, like the continuous
gyroscope), dissipation as the exact decay ``exp(-2 dt)``.

The same agent under a potential field alone (``avoidance="potential"``, design section 16) replaces
the gyroscope by Khatib's repulsion ``-grad U_rep``, ``U_rep = eta / 2 (1/rho - 1/rho_0)^2`` for the
clearance ``rho < rho_0``; ``avoidance="corrected"`` multiplies it by the distance correction against
goal inaccessibility, ``U_rep |q - q_T|^2`` (Ge and Cui 2000, the idea of the paper's ref. 14), so that
the target stays the potential's minimum even next to an obstacle. Both are kicks of the splitting, as
the attraction is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from baselines.gyroscopic import gyroscopic_rate

__all__ = ["AVOIDANCE", "Disc", "PointAgentResult", "energy", "repulsive_force", "simulate_point_agent"]

#: The point agent's avoidance laws (module docstring).
AVOIDANCE = ("gyroscopic", "potential", "corrected")


@dataclass(frozen=True)
class Disc:
    """A convex obstacle in the plane: a disc of ``center (2,)`` and ``radius`` (m)."""

    center: tuple[float, float]
    radius: float

    def clearance(self, q: np.ndarray) -> float:
        """Distance (m) from ``q`` to the disc's edge; negative inside."""
        return float(np.linalg.norm(q - np.asarray(self.center, dtype=float)) - self.radius)

    def nearest_vector(self, q: np.ndarray) -> np.ndarray:
        """Vector from ``q`` to the disc's nearest point (zero inside the disc)."""
        if self.clearance(q) <= 0.0:
            return np.zeros(2)
        rel = np.asarray(self.center, dtype=float) - q
        return rel * (1.0 - self.radius / np.linalg.norm(rel))


@dataclass
class PointAgentResult:
    t: np.ndarray
    q: np.ndarray
    q_dot: np.ndarray
    energy: np.ndarray
    clearance: np.ndarray


def energy(q, q_dot, target) -> np.ndarray:
    """``|q_dot|^2 / 2 + |q - q_T|^2 / 2``."""
    q, q_dot = np.asarray(q), np.asarray(q_dot)
    return 0.5 * (q_dot**2).sum(-1) + 0.5 * ((q - np.asarray(target)) ** 2).sum(-1)


def repulsive_force(q, target, obstacle: Disc, eta: float, influence: float, corrected: bool = False):
    """``-grad`` of Khatib's ``U_rep`` at ``q (2,)`` (module docstring), or of ``U_rep |q - q_T|^2``
    if ``corrected``; zero at a clearance of ``influence`` or more (and inside the disc)."""
    q = np.asarray(q, dtype=float)
    rho = obstacle.clearance(q)
    if rho >= influence or rho <= 0.0:
        return np.zeros(2)
    away = -obstacle.nearest_vector(q) / rho  # grad rho: the unit vector away from the disc
    khatib = eta * (1.0 / rho - 1.0 / influence) / rho**2 * away
    if not corrected:
        return khatib
    to_target = q - np.asarray(target, dtype=float)
    u_rep = 0.5 * eta * (1.0 / rho - 1.0 / influence) ** 2
    return khatib * (to_target @ to_target) - 2.0 * u_rep * to_target


def simulate_point_agent(
    q0,
    q_dot0,
    target,
    obstacle: Disc,
    *,
    avoidance: str = "gyroscopic",
    v_max: float = 2.0,
    detection_range: float = 1.5,
    eta: float = 1.0,
    influence: float = 1.5,
    dt: float = 1e-3,
    duration: float = 20.0,
) -> PointAgentResult:
    """Integrate the point agent; a splitting scheme that keeps each part's structure.

    Per step: half a step of the potential kick, the gyroscopic rotation and the dissipative decay of
    the velocity, a drift, half a potential kick. Each part never adds energy, so neither does the step
    beyond O(dt^2) from the kicks. ``avoidance``: one of :data:`AVOIDANCE`; ``v_max`` and
    ``detection_range`` set the gyroscope, ``eta`` and ``influence`` (``rho_0``) the repulsion.
    """
    if avoidance not in AVOIDANCE:
        raise ValueError(f"avoidance must be one of {AVOIDANCE}, got {avoidance!r}")
    gyroscopic = avoidance == "gyroscopic"
    corrected = avoidance == "corrected"

    def kick(q):  # the potential's force: attraction, and the repulsion of a potential field
        force = -(q - target)
        if not gyroscopic:
            force = force + repulsive_force(q, target, obstacle, eta, influence, corrected)
        return force

    q = np.array(q0, dtype=float)
    v = np.array(q_dot0, dtype=float)
    target = np.asarray(target, dtype=float)
    steps = round(duration / dt)
    qs, vs = np.empty((steps + 1, 2)), np.empty((steps + 1, 2))
    clear = np.empty(steps + 1)
    qs[0], vs[0] = q, v
    clear[0] = obstacle.clearance(q)
    for s in range(steps):
        v = v + 0.5 * dt * kick(q)
        w = gyroscopic_rate(obstacle.nearest_vector(q), v, detection_range, v_max) if gyroscopic else 0.0
        c, sn = np.cos(w * dt), np.sin(w * dt)
        v = np.exp(-2.0 * dt) * np.array([c * v[0] - sn * v[1], sn * v[0] + c * v[1]])
        q = q + dt * v
        v = v + 0.5 * dt * kick(q)
        qs[s + 1], vs[s + 1] = q, v
        clear[s + 1] = obstacle.clearance(q)
    t = np.arange(steps + 1) * dt
    return PointAgentResult(t, qs, vs, energy(qs, vs, target), clear)
