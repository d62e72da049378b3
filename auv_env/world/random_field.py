"""A seeded family of random scenarios: a formation crossing a field of spheres.

``random_field(seed, n_auvs=..., shape=..., n_obstacles=...)`` places the formation near the origin at
depth 5 m, heading +x, and scatters spheres (some moving) in a corridor ahead of it. Spawns are valid
by construction: obstacles are re-drawn (a bounded number of times, then a clear error) until no AUV
starts within ``spawn_margin`` of a surface; AUVs never start within each other's safety radius.
"""

from __future__ import annotations

import numpy as np

from auv_env import lie
from auv_env.world.scenario import Scenario, ScenarioError, scenario_from_dict
from auv_env.world.state import FleetState

__all__ = ["FORMATION_SHAPES", "formation_shape", "initial_state_of", "random_field", "random_field_raw"]

FORMATION_SHAPES = ("wedge", "line", "column", "circle", "grid")


def formation_shape(shape: str, n: int, spacing: float) -> np.ndarray:
    """Slot positions ``(n, 3)`` (m) of a named shape, slot 0 at the origin, the fleet heading +x.

    ``wedge``: the paper's V (slot 0 ahead); ``line``: abreast along y; ``column``: in file along -x;
    ``circle``: on a circle of radius ``spacing`` behind slot 0; ``grid``: rows of ``ceil(sqrt(n))``.
    """
    if shape not in FORMATION_SHAPES:
        raise ScenarioError(f"random_field: shape must be one of {list(FORMATION_SHAPES)}, got {shape!r}")
    k = np.arange(n)
    if shape == "wedge":
        rank = (k + 1) // 2
        side = np.where(k % 2 == 1, -1.0, 1.0)
        pos = np.stack([-spacing * rank, side * spacing * rank, 0 * k], axis=1)
    elif shape == "line":
        pos = np.stack([0 * k, spacing * (k - (n - 1) / 2), 0 * k], axis=1)
        pos -= pos[0]
    elif shape == "column":
        pos = np.stack([-spacing * k, 0 * k, 0 * k], axis=1)
    elif shape == "circle":
        angle = 2 * np.pi * k / n
        pos = np.stack([spacing * (np.cos(angle) - 1), spacing * np.sin(angle), 0 * k], axis=1)
    else:
        side = int(np.ceil(np.sqrt(n)))
        pos = np.stack([-spacing * (k // side), spacing * (k % side), 0 * k], axis=1)
    return pos.astype(float)


def random_field(seed=None, **kwargs) -> Scenario:
    """A random scenario; the same ``seed`` (or the same state of ``rng``) gives the same scenario.

    Keyword arguments are those of :func:`random_field_raw`.
    """
    return scenario_from_dict(random_field_raw(seed, **kwargs))


def initial_state_of(raw: dict) -> FleetState:
    """The initial state of a :func:`random_field_raw` dictionary without building the whole scenario.

    Bit for bit ``initial_state(scenario_from_dict(raw))``: the batched simulator resets episodes with it
    (the draw is valid by construction, so the scenario's validation would only cost time).
    """
    positions = np.array([a["position"] for a in raw["auv"]], dtype=np.float64)
    twists = np.array([a["twist"] for a in raw["auv"]], dtype=np.float64)
    obstacles = raw["obstacle"]
    centers = np.array([o["center"] for o in obstacles], dtype=np.float64).reshape(-1, 3)
    velocities = np.array([o["velocity"] for o in obstacles], dtype=np.float64).reshape(-1, 3)
    radii = np.array([o["radius"] for o in obstacles], dtype=np.float64)
    current = np.array(raw.get("disturbance", {}).get("current", [0.0, 0.0, 0.0]), dtype=np.float64)
    pose = lie.se3_from_rotvec(np.zeros_like(positions), positions)
    return FleetState(0.0, pose, twists, centers, velocities, radii, current)


def random_field_raw(
    seed=None,
    *,
    n_auvs: int = 3,
    shape: str = "wedge",
    spacing: float = 10.0,
    n_obstacles: int = 5,
    radius_range: tuple[float, float] = (1.0, 2.5),
    speed_range: tuple[float, float] = (0.0, 0.3),
    moving_fraction: float = 0.3,
    cruise_speed: float = 2.0 / 3.0,
    corridor: float = 40.0,
    duration: float = 50.0,
    spawn_margin: float = 1.5,
    max_tries: int = 200,
    controller: dict | None = None,
    vehicle: dict | None = None,
    disturbance: dict | None = None,
    rng: np.random.Generator | None = None,
) -> dict:
    """The TOML-shaped dictionary of a random scenario (see :func:`random_field`).

    Args:
        seed: seed of a fresh ``numpy`` generator (ignored when ``rng`` is given).
        n_auvs: fleet size (>= 2). shape: one of :data:`FORMATION_SHAPES`. spacing: slot spacing (m).
        n_obstacles: spheres in the corridor. radius_range: radii (m). speed_range: speeds (m/s) of the
            moving ones, a ``moving_fraction`` of all, in random horizontal directions.
        cruise_speed: the fleet's mean initial speed along +x (m/s). corridor: length (m) of the field.
        duration: episode length (s). spawn_margin: least start clearance (m) to any surface.
        max_tries: draws per obstacle before giving up with :class:`ScenarioError`.
        controller, vehicle, disturbance: ``[controller]``, ``[vehicle]``, ``[disturbance]`` tables of
            the scenario schema.
    """
    if isinstance(n_auvs, bool) or not isinstance(n_auvs, (int, np.integer)) or n_auvs < 2:
        raise ScenarioError(f"random_field: n_auvs must be an integer >= 2, got {n_auvs!r}")
    if isinstance(n_obstacles, bool) or not isinstance(n_obstacles, (int, np.integer)) or n_obstacles < 0:
        raise ScenarioError(f"random_field: n_obstacles must be an integer >= 0, got {n_obstacles!r}")
    lo, hi = radius_range
    if not (0 < lo <= hi):
        raise ScenarioError(f"random_field: radius_range must be 0 < low <= high, got {radius_range!r}")
    if not (0 <= speed_range[0] <= speed_range[1]):
        raise ScenarioError(f"random_field: speed_range must be 0 <= low <= high, got {speed_range!r}")
    rng = np.random.default_rng(seed) if rng is None else rng
    slots = formation_shape(shape, int(n_auvs), spacing)
    centre = slots.mean(axis=0)
    start = slots - centre + rng.normal(scale=0.15 * spacing, size=slots.shape) * [1, 1, 0.1]
    start[:, 2] += -5.0
    for i in range(1, n_auvs):  # keep the starts apart (the safety radius is well below 1 m)
        while np.linalg.norm(start[:i] - start[i], axis=1).min() < 1.0:
            start[i] += rng.normal(size=3) * [1, 1, 0]
    velocity = cruise_speed + rng.normal(scale=0.3, size=n_auvs)
    velocity -= velocity.mean() - cruise_speed
    half_width = np.abs(slots[:, 1] - centre[1]).max() + spacing
    obstacles = []
    placed = np.empty((n_obstacles, 4))  # centre and radius of the spheres placed so far
    low = np.array([10.0, -half_width, -0.6])
    high = np.array([10.0 + corridor, half_width, 0.6])
    for k in range(n_obstacles):
        # one draw of (radius, x, y, relative depth) per try, made in blocks of tries to stay fast
        for first in range(0, max_tries, 16):
            tries = min(16, max_tries - first)
            r = rng.uniform(lo, hi, size=tries)
            c = rng.uniform(low, high, size=(tries, 3))
            c[:, 2] = -5.0 + c[:, 2] * r
            gap_spawn = np.sqrt(((start[None] - c[:, None]) ** 2).sum(-1)).min(axis=1) - r
            gap_other = (
                np.sqrt(((placed[None, :k, :3] - c[:, None]) ** 2).sum(-1)) - placed[None, :k, 3] - r[:, None]
            ).min(axis=1, initial=np.inf)
            ok = np.flatnonzero((gap_spawn >= spawn_margin) & (gap_other >= 1.0))
            if ok.size:
                break
        else:
            raise ScenarioError(
                f"random_field: could not place obstacle {k} clear of the others and of the spawns in "
                f"{max_tries} tries; use fewer or smaller obstacles or a longer corridor"
            )
        r, c = float(r[ok[0]]), c[ok[0]]
        placed[k, :3], placed[k, 3] = c, r
        v = np.zeros(3)
        if rng.uniform() < moving_fraction:
            heading = rng.uniform(0, 2 * np.pi)
            v[:2] = rng.uniform(*speed_range) * np.array([np.cos(heading), np.sin(heading)])
        obstacles.append({"center": c, "radius": r, "velocity": v})
    raw = {
        "name": f"random_field_{shape}_{n_auvs}",
        "description": "random formation crossing a field of spheres",
        "duration": float(duration),
        "formation": {"topology": "complete", "slots": [{"position": p.tolist()} for p in slots]},
        "auv": [
            {"position": p.tolist(), "twist": [0.0, 0.0, 0.0, float(u), 0.0, 0.0]}
            for p, u in zip(start, velocity, strict=True)
        ],
        "obstacle": [
            {"center": o["center"].tolist(), "radius": o["radius"], "velocity": o["velocity"].tolist()}
            for o in obstacles
        ],
    }
    if controller:
        raw["controller"] = dict(controller)
    if vehicle:
        raw["vehicle"] = dict(vehicle)
    if disturbance:
        raw["disturbance"] = dict(disturbance)
    return raw
