"""The paper's point agent in the plane (sec. 4.1; design section 7): potential, dissipation, gyroscope.

    q_ddot = -grad V - D q_dot + S(q, q_dot) q_dot,   V = |q - q_T|^2 / 2,   D = 2 I

with ``S = [[0, -w], [w, 0]]`` and ``w`` from :func:`baselines.gyroscopic.gyroscopic_rate`, ``d`` the
vector to the nearest point of a convex obstacle (here a disc). ``S q_dot`` does no work, so the energy
``E = |q_dot|^2 / 2 + V`` obeys ``dE/dt = -2 |q_dot|^2 <= 0``.

Integrated with the velocity-Verlet-like scheme below only for illustration and tests: the gyroscopic
turn is applied as an exact rotation of the velocity by ``w dt`` (norm-preserving, like the continuous
gyroscope), dissipation as the exact decay ``exp(-2 dt)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from baselines.gyroscopic import gyroscopic_rate

__all__ = ["Disc", "PointAgentResult", "energy", "simulate_point_agent"]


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


def simulate_point_agent(
    q0,
    q_dot0,
    target,
    obstacle: Disc,
    *,
    v_max: float = 2.0,
    detection_range: float = 1.5,
    dt: float = 1e-3,
    duration: float = 20.0,
) -> PointAgentResult:
    """Integrate the point agent; a splitting scheme that keeps each part's structure.

    Per step: half a step of the potential kick, the gyroscopic rotation and the dissipative decay of
    the velocity, a drift, half a potential kick. Each part never adds energy, so neither does the step
    beyond O(dt^2) from the kicks.
    """
    q = np.array(q0, dtype=float)
    v = np.array(q_dot0, dtype=float)
    target = np.asarray(target, dtype=float)
    steps = round(duration / dt)
    qs, vs = np.empty((steps + 1, 2)), np.empty((steps + 1, 2))
    clear = np.empty(steps + 1)
    qs[0], vs[0] = q, v
    clear[0] = obstacle.clearance(q)
    for s in range(steps):
        v = v - 0.5 * dt * (q - target)
        w = gyroscopic_rate(obstacle.nearest_vector(q), v, detection_range, v_max)
        c, sn = np.cos(w * dt), np.sin(w * dt)
        v = np.exp(-2.0 * dt) * np.array([c * v[0] - sn * v[1], sn * v[0] + c * v[1]])
        q = q + dt * v
        v = v - 0.5 * dt * (q - target)
        qs[s + 1], vs[s + 1] = q, v
        clear[s + 1] = obstacle.clearance(q)
    t = np.arange(steps + 1) * dt
    return PointAgentResult(t, qs, vs, energy(qs, vs, target), clear)
