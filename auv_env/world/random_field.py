"""A seeded family of random scenarios: a formation crossing a field of spheres.

``random_field(seed, n_auvs=..., shape=..., n_obstacles=...)`` places the formation near the origin at
depth 5 m, heading +x, and scatters spheres (some moving) in a corridor ahead of it. Spawns are valid
by construction: obstacles are re-drawn (a bounded number of times, then a clear error) until no AUV
starts within ``spawn_margin`` of a surface; AUVs never start within each other's safety radius.

``n_auvs=[lo, hi]`` draws the fleet's size per field (design section 21): the scenario then has ``hi``
AUVs, those beyond the drawn size lost at ``t = 0`` (``[[event]]`` tables), so that one observation and
action layout, and one policy, serve every size. Their slots are the first of the ``hi``-AUV shape,
which for a size range must be one whose first ``n`` slots are the ``n``-AUV shape (``wedge``, ``line``,
``column``; ``grid`` keeps the rows of the largest fleet).
"""

from __future__ import annotations

import inspect
import math
from typing import NamedTuple

import numba
import numpy as np

from auv_env.checks import is_integer, is_real
from auv_env.jit import element_kernel, kernel
from auv_env.world.obstacles import distance3
from auv_env.world.scenario import Scenario, ScenarioError, scenario_from_dict
from auv_env.world.state import FleetState

__all__ = [
    "FORMATION_SHAPES",
    "SCENARIO_ARGUMENTS",
    "FieldDraw",
    "FieldSampler",
    "formation_shape",
    "initial_state_of",
    "random_field",
    "random_field_raw",
]

FORMATION_SHAPES = ("wedge", "line", "column", "circle", "grid")
#: The shapes a size range takes: the first ``n`` slots of the largest fleet's are a formation of ``n``
#: (a circle's are an arc).
NESTED_SHAPES = ("wedge", "line", "column", "grid")
#: The generator's arguments that shape the scenario around a field, not the field's draw
#: (:meth:`FieldSampler.scenario_dict`'s keywords).
SCENARIO_ARGUMENTS = (
    "duration", "physics_dt", "controller", "vehicle", "vehicles", "disturbance", "communication", "sonar",
)  # fmt: skip
#: The name, in a random field's ``vehicles`` list, of the field's ``[vehicle]`` table.
OWN_VEHICLE = "vehicle"


def formation_shape(shape: str, n: int, spacing: float, row: int | None = None) -> np.ndarray:
    """Slot positions ``(n, 3)`` (m) of a named shape, slot 0 at the origin, the fleet heading +x.

    ``wedge``: the paper's V (slot 0 ahead); ``line``: abreast along y; ``column``: in file along -x;
    ``circle``: on a circle of radius ``spacing`` behind slot 0; ``grid``: rows of ``row`` AUVs
    (``ceil(sqrt(n))`` by default).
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
        side = int(np.ceil(np.sqrt(n))) if row is None else row
        pos = np.stack([-spacing * (k // side), spacing * (k % side), 0 * k], axis=1)
    return pos.astype(float)


def _sizes(n_auvs) -> tuple[int, int]:
    """``(lo, hi)`` of ``n_auvs``, a size (``>= 2``) or a range ``[lo, hi]`` of them, else a
    :class:`ScenarioError` that says which."""
    if is_integer(n_auvs):
        pair = (n_auvs, n_auvs)
    elif isinstance(n_auvs, (list, tuple)) and len(n_auvs) == 2 and all(map(is_integer, n_auvs)):
        pair = tuple(n_auvs)
    else:
        raise ScenarioError(
            f"random_field: n_auvs must be an integer >= 2 or a range [lo, hi] of them, got {n_auvs!r}"
        )
    lo, hi = int(pair[0]), int(pair[1])
    if lo < 2 or hi < lo:
        raise ScenarioError(f"random_field: n_auvs must be >= 2 (a range: 2 <= lo <= hi), got {n_auvs!r}")
    return lo, hi


def random_field(seed=None, **kwargs) -> Scenario:
    """A random scenario; the same ``seed`` (or the same state of ``rng``) gives the same scenario.

    Keyword arguments are those of :func:`random_field_raw`.
    """
    return scenario_from_dict(random_field_raw(seed, **kwargs))


class FieldParameters(NamedTuple):
    """A :class:`FieldSampler`'s validated parameters, as the compiled draw reads them: the formation's
    ``slots (N, 3)`` and their ``centre``, ``spacing`` (m), ``cruise_speed`` (m/s), ``n_obstacles``,
    the radii's range (m), the corridor's ``low`` and ``high`` corners (m), ``spawn_margin`` (m),
    ``max_tries``, ``moving_fraction`` and the moving spheres' speed range (m/s); the fleet's sizes
    ``size_low <= n <= size_high`` (``size_high`` rows; equal for a fixed size, which draws no size)."""

    slots: np.ndarray
    centre: np.ndarray
    spacing: float
    cruise_speed: float
    n_obstacles: int
    radius_low: float
    radius_high: float
    low: np.ndarray
    high: np.ndarray
    spawn_margin: float
    max_tries: int
    moving_fraction: float
    speed_low: float
    speed_high: float
    size_low: int
    size_high: int
    surge_sigma: float
    start_spread: float


class FieldDraw(NamedTuple):
    """Random fields as arrays (inertial frame, m, m/s), with any leading axes (one per field drawn)."""

    start: np.ndarray  # (..., N, 3) AUV start positions (beyond the size: in their slots, at rest)
    surge: np.ndarray  # (..., N) initial surge speeds (0 beyond the size)
    centers: np.ndarray  # (..., K, 3) sphere centres
    radii: np.ndarray  # (..., K)
    velocities: np.ndarray  # (..., K, 3) sphere velocities (horizontal)
    size: np.ndarray  # (...,) int64, the AUVs in the fleet: the first ``size`` of the ``N``


@element_kernel
def _draw_field(rng, args, start, surge, centers, radii, heading, speed, size):
    """Draw one field from ``rng`` into ``start (N, 3)``, ``surge (N,)`` (before removing its mean),
    ``centers (K, 3)``, ``radii``, ``heading`` (nan for a fixed sphere), ``speed (K,)`` and ``size
    (1,)``, in the order the vectorised NumPy version drew (the same numbers bit for bit): a size range
    first draws the size, then the AUVs it has. Returns the number of spheres placed: fewer than ``K``
    when one found no room in ``max_tries`` tries. ``args`` is a :class:`FieldParameters`."""
    (
        slots,
        centre,
        spacing,
        cruise_speed,
        n_obstacles,
        radius_low,
        radius_high,
        low,
        high,
        spawn_margin,
        max_tries,
        moving_fraction,
        speed_low,
        speed_high,
        size_low,
        size_high,
        surge_sigma,
        start_spread,
    ) = args
    n = size_high
    if size_low < size_high:
        n = rng.integers(size_low, size_high + 1)
    size[0] = n
    for i in range(n, size_high):  # not in the fleet: in its slot, at rest (read by nothing)
        for j in range(3):
            start[i, j] = slots[i, j] - centre[j] + (-5.0 if j == 2 else 0.0)
        surge[i] = 0.0
    for i in range(n):
        for j in range(3):
            start[i, j] = (slots[i, j] - centre[j]) + rng.normal(0.0, start_spread * spacing) * (
                0.1 if j == 2 else 1.0
            )
    for i in range(n):
        start[i, 2] += -5.0
    for i in range(1, n):  # keep the starts apart (the safety radius is well below 1 m)
        while True:
            least = math.inf
            for a in range(i):
                least = min(least, distance3(start[a], start[i]))
            if least >= 1.0:
                break
            for j in range(3):
                start[i, j] += rng.normal(0.0, 1.0) * (0.0 if j == 2 else 1.0)
    for i in range(n):
        surge[i] = cruise_speed + rng.normal(0.0, surge_sigma)
    r = np.empty(16)
    c = np.empty((16, 3))
    for k in range(n_obstacles):
        found = -1
        for first in range(0, max_tries, 16):  # the NumPy version drew in blocks of 16 tries
            tries = min(16, max_tries - first)
            for t in range(tries):
                r[t] = rng.uniform(radius_low, radius_high)
            for t in range(tries):
                for j in range(3):
                    c[t, j] = rng.uniform(low[j], high[j])
            for t in range(tries):
                c[t, 2] = -5.0 + c[t, 2] * r[t]
            for t in range(tries):
                gap_spawn = math.inf
                for a in range(n):
                    gap_spawn = min(gap_spawn, distance3(start[a], c[t]))
                gap_spawn -= r[t]
                gap_other = math.inf
                for q in range(k):
                    gap_other = min(gap_other, distance3(centers[q], c[t]) - radii[q] - r[t])
                if gap_spawn >= spawn_margin and gap_other >= 1.0:
                    found = t
                    break
            if found >= 0:
                break
        if found < 0:
            return k
        radii[k] = r[found]
        for j in range(3):
            centers[k, j] = c[found, j]
        heading[k] = math.nan  # not moving
        speed[k] = 0.0
        if rng.uniform() < moving_fraction:
            heading[k] = rng.uniform(0.0, 2.0 * np.pi)
            speed[k] = rng.uniform(speed_low, speed_high)
    return n_obstacles


@kernel
def _draw_fields(rngs, episodes, args, start, surge, centers, radii, heading, speed, size):
    """Field ``j`` from ``rngs[episodes[j]]`` (a ``numba.typed.List`` of generators: one call for many
    fields, without converting a generator per call). Returns the spheres placed in the first field
    that failed, else ``K``."""
    for j in range(episodes.shape[0]):
        placed = _draw_field(
            rngs[episodes[j]],
            args,
            start[j],
            surge[j],
            centers[j],
            radii[j],
            heading[j],
            speed[j],
            size[j : j + 1],
        )
        if placed < centers.shape[1]:
            return placed
    return centers.shape[1]


class FieldSampler:
    """Draws random fields with fixed parameters (validated once); ``sampler(rng)`` is one field.

    Args:
        n_auvs: fleet size (>= 2), or ``[lo, hi]`` to draw it per field (then ``shape`` is one of
            :data:`NESTED_SHAPES`). shape: one of :data:`FORMATION_SHAPES`. spacing: slot spacing (m).
        n_obstacles: spheres in the corridor. radius_range: radii (m). speed_range: speeds (m/s) of the
            moving ones, a ``moving_fraction`` of all, in random horizontal directions.
        cruise_speed: the fleet's mean initial speed along +x (m/s). surge_sigma: the standard deviation
            (m/s) of each AUV's initial surge about it (the mean is removed). corridor: length (m) of
            the field. start_spread: the standard deviation of each AUV's start about its slot, a
            fraction of ``spacing`` (a tenth of it vertically).
        spawn_margin: least start clearance (m) to any surface.
        max_tries: draws per obstacle before giving up with :class:`ScenarioError`.

    The batched simulator keeps one sampler and draws all the fields of a step's resets with
    :meth:`draw_many`, one compiled call (the NumPy draw cost about 0.3 ms of small operations per field).
    """

    def __init__(
        self,
        *,
        n_auvs: int = 3,
        shape: str = "wedge",
        spacing: float = 10.0,
        n_obstacles: int = 5,
        radius_range: tuple[float, float] = (1.0, 2.5),
        speed_range: tuple[float, float] = (0.0, 0.3),
        moving_fraction: float = 0.3,
        cruise_speed: float = 2.0 / 3.0,
        surge_sigma: float = 0.3,
        start_spread: float = 0.15,
        corridor: float = 40.0,
        spawn_margin: float = 1.5,
        max_tries: int = 200,
    ) -> None:
        sizes = _sizes(n_auvs)
        if sizes[0] < sizes[1] and shape not in NESTED_SHAPES:
            raise ScenarioError(
                f"random_field: a size range n_auvs={list(sizes)} takes a shape whose first slots are a "
                f"smaller fleet's, one of {list(NESTED_SHAPES)}; {shape!r} changes with the size"
            )
        if not is_integer(n_obstacles) or n_obstacles < 0:
            raise ScenarioError(f"random_field: n_obstacles must be an integer >= 0, got {n_obstacles!r}")
        for name, value, low in (("spacing", spacing, 0.0), ("corridor", corridor, 0.0),
                                 ("cruise_speed", cruise_speed, None), ("surge_sigma", surge_sigma, None),
                                 ("start_spread", start_spread, None), ("spawn_margin", spawn_margin, None),
                                 ("moving_fraction", moving_fraction, None)):  # fmt: skip
            if not is_real(value) or value < 0 or (low is not None and value <= low):
                bound = "> 0" if low is not None else ">= 0"
                raise ScenarioError(f"random_field: {name} must be a finite number {bound}, got {value!r}")
        if moving_fraction > 1:
            raise ScenarioError(f"random_field: moving_fraction must be in [0, 1], got {moving_fraction!r}")
        for name, pair in (("radius_range", radius_range), ("speed_range", speed_range)):
            if len(pair) != 2 or not all(map(is_real, pair)):
                raise ScenarioError(
                    f"random_field: {name} must be two finite numbers (low, high), got {pair!r}"
                )
        lo, hi = radius_range
        if not (0 < lo <= hi):
            raise ScenarioError(f"random_field: radius_range must be 0 < low <= high, got {radius_range!r}")
        if not (0 <= speed_range[0] <= speed_range[1]):
            raise ScenarioError(f"random_field: speed_range must be 0 <= low <= high, got {speed_range!r}")
        if not is_integer(max_tries) or max_tries < 1:
            raise ScenarioError(f"random_field: max_tries must be an integer >= 1, got {max_tries!r}")
        self.shape = shape
        #: The fleet's sizes ``(lo, hi)`` (equal for a fixed size); a field has ``hi`` rows.
        self.sizes = sizes
        self.n_auvs = sizes[1]
        self.n_obstacles = int(n_obstacles)
        self.max_tries = int(max_tries)
        self.cruise_speed = float(cruise_speed)
        row = int(np.ceil(np.sqrt(self.n_auvs)))  # a grid keeps the largest fleet's rows
        self.slots = formation_shape(shape, self.n_auvs, spacing, row if shape == "grid" else None)
        centre = self.slots.mean(axis=0)
        half_width = np.abs(self.slots[:, 1] - centre[1]).max() + spacing
        self._args = FieldParameters(
            self.slots,
            centre,
            float(spacing),
            float(cruise_speed),
            int(n_obstacles),
            float(lo),
            float(hi),
            np.array([10.0, -half_width, -0.6]),
            np.array([10.0 + corridor, half_width, 0.6]),
            float(spawn_margin),
            int(max_tries),
            float(moving_fraction),
            float(speed_range[0]),
            float(speed_range[1]),
            sizes[0],
            sizes[1],
            float(surge_sigma),
            float(start_spread),
        )

    @property
    def varies(self) -> bool:
        """Whether the fleet's size is drawn per field."""
        return self.sizes[0] < self.sizes[1]

    @classmethod
    def of(cls, random_field_arguments: dict) -> FieldSampler:
        """The sampler of :func:`random_field_raw`'s keyword arguments (ignoring the scenario's own)."""
        scenario_only = (*SCENARIO_ARGUMENTS, "seed", "rng")
        draw = {k: v for k, v in random_field_arguments.items() if k not in scenario_only}
        return cls.checked(draw)

    @classmethod
    def checked(cls, draw: dict) -> FieldSampler:
        """``FieldSampler(**draw)``, with unknown keys a :class:`ScenarioError` listing the valid ones."""
        known = [p for p in inspect.signature(cls.__init__).parameters if p != "self"]
        unknown = sorted(set(draw) - set(known))
        if unknown:
            raise ScenarioError(
                f"random_field: unknown argument(s) {unknown}; expected any of {known} "
                f"(and {', '.join(SCENARIO_ARGUMENTS)})"
            )
        return cls(**draw)

    def __call__(self, rng: np.random.Generator) -> FieldDraw:
        """One field from ``rng`` (arrays without a leading axis): :meth:`draw_many`'s, the one draw."""
        draw = self.draw_many(numba.typed.List([rng]), np.zeros(1, dtype=np.int64))
        return FieldDraw(*(a[0] for a in draw))

    def draw_many(self, rngs, episodes: np.ndarray) -> FieldDraw:
        """Field ``j`` from ``rngs[episodes[j]]``, for all ``j`` in one compiled call: arrays with a
        leading axis ``len(episodes)``. ``rngs`` is a ``numba.typed.List`` of ``numpy`` generators."""
        out = self._outputs(len(episodes))
        self._check(_draw_fields(rngs, episodes, self._args, *out))
        return FieldDraw(*self._finish(out))

    def scenario_dict(
        self,
        field: FieldDraw,
        *,
        duration: float = 50.0,
        physics_dt: float | None = None,
        controller: dict | None = None,
        vehicle: dict | None = None,
        vehicles: list | None = None,
        disturbance: dict | None = None,
        communication: dict | None = None,
        sonar: dict | None = None,
    ) -> dict:
        """The TOML-shaped scenario of one drawn ``field`` (arrays without a leading axis), flown by
        ``vehicle`` under ``controller`` in ``disturbance``, talking over ``communication`` and seeing
        through ``sonar`` (tables of the scenario schema). ``vehicles`` mixes the fleet: AUV ``i`` flies
        ``vehicles[i % len(vehicles)]``, a shipped vehicle's name or ``"vehicle"`` (the ``[vehicle]``
        table); ``physics_dt`` is the integrator's step (s; default the control step), which a light
        vehicle's damping may need shorter."""
        raw = {
            "name": f"random_field_{self.shape}_{self.n_auvs}",
            "description": "random formation crossing a field of spheres",
            "duration": float(duration),
            "formation": {"topology": "complete", "slots": [{"position": p.tolist()} for p in self.slots]},
            "auv": [
                {"position": p.tolist(), "twist": [0.0, 0.0, 0.0, float(u), 0.0, 0.0]}
                | _vehicle_of(vehicles, i)
                for i, (p, u) in enumerate(zip(field.start, field.surge, strict=True))
            ],
            "obstacle": [
                {"center": c.tolist(), "radius": float(r), "velocity": v.tolist()}
                for c, r, v in zip(field.centers, field.radii, field.velocities, strict=True)
            ],
        }
        if self.varies:  # one layout for every size: the AUVs beyond this field's are lost from the start
            raw["name"] = f"random_field_{self.shape}_{self.sizes[0]}-{self.sizes[1]}"
            raw["event"] = [{"t": 0.0, "auv": i, "kind": "lost"} for i in range(int(field.size), self.n_auvs)]
        if physics_dt is not None:
            raw["physics_dt"] = physics_dt
        tables = {"controller": controller, "vehicle": vehicle, "disturbance": disturbance}
        tables |= {"communication": communication, "sonar": sonar}
        for name, table in tables.items():
            if table is not None and (table or name in ("communication", "sonar")):  # {}: the defaults
                raw[name] = dict(table)
        return raw

    def _outputs(self, m: int):
        n, k = self.n_auvs, self.n_obstacles
        return (
            np.empty((m, n, 3)),
            np.empty((m, n)),
            np.empty((m, k, 3)),
            np.empty((m, k)),
            np.empty((m, k)),
            np.empty((m, k)),
            np.empty(m, dtype=np.int64),
        )

    def _check(self, placed: int) -> None:
        if placed < self.n_obstacles:
            raise ScenarioError(
                f"random_field: could not place obstacle {placed} clear of the others and of the spawns in "
                f"{self.max_tries} tries; use fewer or smaller obstacles or a longer corridor"
            )

    def _finish(self, out):
        """Remove each fleet's mean surge noise and turn headings into velocities, with NumPy's
        reduction and trigonometry (vectorised they give the scalar results bit for bit)."""
        start, surge, centers, radii, heading, speed, size = out
        if self.varies:  # the mean over each fleet's own AUVs; those beyond it stay at rest
            here = np.arange(self.n_auvs) < size[:, None]
            mean = np.where(here, surge, 0.0).sum(axis=1, keepdims=True) / size[:, None]
            surge -= np.where(here, mean - self.cruise_speed, 0.0)
        else:
            surge -= surge.mean(axis=1, keepdims=True) - self.cruise_speed
        velocities = np.zeros(centers.shape)
        moving = ~np.isnan(heading)
        velocities[..., 0][moving] = speed[moving] * np.cos(heading[moving])
        velocities[..., 1][moving] = speed[moving] * np.sin(heading[moving])
        return start, surge, centers, radii, velocities, size


def initial_state_of(draw: FieldDraw, current=None) -> FleetState:
    """The initial state of drawn fields (any leading axes) in water moving at ``current`` (inertial,
    m/s; still by default): bit for bit ``initial_state(scenario_from_dict(raw))`` of a field's
    :func:`random_field_raw` dictionary. The batched simulator resets episodes with it; the draw is valid
    by construction, so building and validating a scenario would only cost time."""
    batch = draw.surge.shape
    pose = np.broadcast_to(np.eye(4), batch + (4, 4)).copy()  # the attitude exp(0) = I exactly
    pose[..., :3, 3] = draw.start
    twist = np.zeros(batch + (6,))
    twist[..., 3] = draw.surge
    current = np.zeros(3) if current is None else np.array(current, dtype=np.float64)
    return FleetState(0.0, pose, twist, draw.centers, draw.velocities, draw.radii, current)


def random_field_raw(
    seed=None,
    *,
    duration: float = 50.0,
    physics_dt: float | None = None,
    controller: dict | None = None,
    vehicle: dict | None = None,
    vehicles: list | None = None,
    disturbance: dict | None = None,
    communication: dict | None = None,
    sonar: dict | None = None,
    rng: np.random.Generator | None = None,
    **draw,
) -> dict:
    """The TOML-shaped dictionary of a random scenario (see :func:`random_field`).

    Args:
        seed: seed of a fresh ``numpy`` generator (ignored when ``rng`` is given).
        duration: episode length (s).
        physics_dt: the integrator's step (s); default the control step.
        controller, vehicle, disturbance, communication, sonar: tables of the scenario schema
            (``[communication]`` and ``[sonar]``: ``{}`` for their defaults, ``None`` for none).
        vehicles: a mixed fleet: AUV ``i`` flies ``vehicles[i % len(vehicles)]``, a shipped vehicle's
            name (``"bluerov2_heavy"``, ``"paper"``) or ``"vehicle"`` for the ``vehicle`` table; the
            assignment is by slot, fixed for the family (every draw of a batch flies the same vehicles).
        draw: the field's parameters, those of :class:`FieldSampler` (``n_auvs``, ``shape``,
            ``n_obstacles``, ...).
    """
    sampler = FieldSampler.checked(draw)
    _check_vehicles(vehicles)
    field = sampler(np.random.default_rng(seed) if rng is None else rng)
    return sampler.scenario_dict(
        field,
        duration=duration,
        physics_dt=physics_dt,
        controller=controller,
        vehicle=vehicle,
        vehicles=vehicles,
        disturbance=disturbance,
        communication=communication,
        sonar=sonar,
    )


def _check_vehicles(vehicles) -> None:
    """A ``vehicles`` list is a non-empty list of names (each checked when the scenario is read)."""
    if vehicles is None:
        return
    if not (isinstance(vehicles, (list, tuple)) and vehicles and all(isinstance(v, str) for v in vehicles)):
        raise ScenarioError(
            f"random_field: vehicles must be a non-empty list of vehicle names (a shipped vehicle or "
            f"{OWN_VEHICLE!r} for the [vehicle] table), got {vehicles!r}"
        )


def _vehicle_of(vehicles, i: int) -> dict:
    """AUV ``i``'s ``vehicle`` key in a mixed field (none for the ``[vehicle]`` table)."""
    if not vehicles:
        return {}
    name = vehicles[i % len(vehicles)]
    return {} if name == OWN_VEHICLE else {"vehicle": name}
