"""What the env's step computes besides the physics: observations, fleet metrics, safety, episode
ends, rewards and the action scale.

Everything works on a leading axis of episodes ``E``. The compiled step (:mod:`auv_env.env.step`) is
built from the element and range kernels here; :func:`observe` and :func:`rewards` are the same
kernels over a whole batch, which the batch calls when episodes reset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numba
import numpy as np
from numba import types
from numba.extending import overload

from auv_env.dynamics import VehicleParams
from auv_env.env.observation import (
    ObservationLayout,
    build_heard_observations,
    build_nearest_observations,
    build_observations,
    nearest_work,
    observation_work,
    present_weights_into,
    relative_states,
)
from auv_env.jit import FIRST, element_kernel, kernel, noalloc_kernel, parallel_kernel
from auv_env.lie import se3_inv
from auv_env.metrics import nearest_pair_errors_into, pair_errors_into
from auv_env.threads import acquire_parallel, release_parallel
from auv_env.world.knowledge import Knowledge
from auv_env.world.obstacles import PLANES, fleet_safety_into, fleet_safety_swept_into
from auv_env.world.relative import pair_table
from auv_env.world.scenario import Scenario

__all__ = [
    "DEFAULT_ACCELERATION_SCALE",
    "FORMATION_CAP",
    "PROGRESS_CAP",
    "PROGRESS_WEIGHT",
    "REWARD_TERMS",
    "VELOCITY_CAP",
    "FleetObservation",
    "ObservationContext",
    "action_scale_for",
    "cruise_error",
    "fleet_action_scale",
    "fleet_cruise",
    "observe",
    "reward_weights",
    "rewards",
]

#: Default action scale when the vehicle has no limits: this many m/s^2 times diag M for the force
#: (the paper's controller peaks near 23 m/s^2 at t = 0, so it is never clipped) ...
DEFAULT_ACCELERATION_SCALE = 30.0
#: ... and this many rad/s^2 times diag J for the torque (random torques then stay within what RKMK4
#: at 0.1 s resolves; the paper's controller needs below 1e-3 rad/s^2 in its scenarios).
DEFAULT_ANGULAR_ACCELERATION_SCALE = 2.0
#: An episode whose AUV exceeds this speed (m/s) or angular rate (rad/s) has left any physical envelope
#: of a 5 t vehicle and ends as terminated, before the integration loses accuracy or overflows.
MAX_SPEED = 20.0
MAX_ANGULAR_RATE = 10.0
#: Names of the reward terms, in the order of :func:`rewards`' last axis.
REWARD_TERMS = (
    "reward_formation",
    "reward_velocity",
    "reward_collision",
    "reward_control",
    "reward_progress",
    "reward_termination",
)
#: Default caps of the per-step formation and velocity terms (per agent, before the weights). The
#: paper's controller stays below 17 and 10 in every built-in scenario, so the caps never bind on it;
#: they bound what one step can cost, which prices a terminated episode's remaining steps.
FORMATION_CAP = 50.0
VELOCITY_CAP = 20.0
#: The progress term's cap: the fleet's cruise error counts at most this (backing away at cruise
#: speed), so a step's cost stays bounded.
PROGRESS_CAP = 2.0
#: A fleet whose initial mean speed is below this (m/s) has no cruise to keep: its progress term is 0.
MIN_CRUISE = 1e-3
#: Default weight of the progress term: the smallest of 0.5, 1, 2, 3, 4 under which no braked reference
#: (:data:`baselines.gaming.BRAKING_RATES`) reaches the reference's return on validation seeds 5000-5002
#: of any registered scenario but the traps (``python -m benchmarks.progress_weight``,
#: docs/reward/progress_weight.md: 45 of 72 cases at 0, 1 at 2, none at 3). Without it, standing still
#: is the cheapest formation: v1's reward paid a fleet for braking before the obstacles.
PROGRESS_WEIGHT = 3.0


@dataclass(frozen=True, eq=False)
class ObservationContext:
    """What the observation needs from a scenario besides the state (formation, topology, plane)."""

    slots: np.ndarray
    slots_inv: np.ndarray
    weights: np.ndarray
    neighbours: np.ndarray
    pair_i: np.ndarray
    pair_j: np.ndarray
    pair_index: np.ndarray
    axes: np.ndarray
    safety_radius: float
    layout: ObservationLayout
    sensing_range: float
    informed: bool = False  # each AUV observes its own view (a channel or a sonar: design section 18)
    sonar: bool = False
    max_neighbours: int = 0  # > 0: the neighbour slots hold that many nearest (design section 21)

    @cached_property
    def arrays(self) -> ObservationArrays:
        """The context as the compiled observation takes it."""
        return ObservationArrays(
            self.slots, self.slots_inv, self.weights, self.neighbours, self.pair_i, self.pair_j,
            self.pair_index, self.axes, self.sensing_range, self.layout.n_obstacles, self.safety_radius,
            self.informed, self.sonar, self.layout.ages, self.max_neighbours or None,
        )  # fmt: skip

    @classmethod
    def from_scenario(
        cls, scn: Scenario, n_obstacle_observations: int, sensing_range: float, ages: bool | None = None,
        max_neighbours: int | None = None,
    ):  # fmt: skip
        """The context of ``scn``; ``ages``: whether the observation has a neighbour_age block (by
        default under a channel only; without one the ages are 0); ``max_neighbours``: the neighbour
        slots (``None``: one per topology neighbour, in index order; else that many nearest)."""
        f = scn.formation
        nbrs = [np.flatnonzero(f.adjacency[i] > 0) for i in range(scn.n_auvs)]
        width = max(len(k) for k in nbrs)
        neighbours = np.full((scn.n_auvs, width), -1, dtype=np.int64)
        for i, k in enumerate(nbrs):
            neighbours[i, : len(k)] = k
        pair_i, pair_j, pair_index = pair_table(scn.n_auvs)
        slots = np.array(f.slots, dtype=np.float64)  # writable: read-only is another compiled signature
        return cls(
            slots,
            se3_inv(slots),
            np.ascontiguousarray(f.weights),
            neighbours,
            pair_i,
            pair_j,
            pair_index,
            np.array(PLANES[scn.controller.avoidance_plane], dtype=np.int64),
            scn.controller.safety_radius,
            ObservationLayout(
                width if max_neighbours is None else int(max_neighbours),
                int(n_obstacle_observations),
                scn.communication is not None if ages is None else ages,
            ),
            float(sensing_range),
            scn.informed,
            scn.sonar is not None,
            0 if max_neighbours is None else int(max_neighbours),
        )


@dataclass
class FleetObservation:
    """Outputs of :func:`observe` for ``E`` episodes of ``N`` AUVs."""

    obs: np.ndarray  # (E, N, size) float32
    formation_term: np.ndarray  # (E, N): sum_k abar_ik |X_ik|
    velocity_term: np.ndarray  # (E, N): sum_k abar_ik |e_ik|
    errors: np.ndarray  # (E, 3): formation error, its position part (m), velocity-consensus error
    clearance: np.ndarray  # (E, N): least 3D clearance to any obstacle (inf without obstacles)
    collision: np.ndarray  # (E, N) bool


class ObservationArrays(NamedTuple):
    """An :class:`ObservationContext` as the compiled observation reads it: flat, since numba's
    parallel loops (``prange``) cannot take a tuple nested in a tuple (the context's ``layout``)."""

    slots: np.ndarray
    slots_inv: np.ndarray
    weights: np.ndarray
    neighbours: np.ndarray
    pair_i: np.ndarray
    pair_j: np.ndarray
    pair_index: np.ndarray
    axes: np.ndarray
    sensing_range: float
    n_obstacle_slots: int
    safety_radius: float
    informed: bool
    sonar: bool
    ages: bool
    #: ``None`` (every topology neighbour) or the neighbour slots of ``max_neighbours``: a type, not
    #: only a value, so that a batch without it compiles none of its code (:func:`_nearest_pass`)
    max_neighbours: int | None


class ObservationBuffers(NamedTuple):
    """Where the compiled observation writes, arrays ``(E, ...)``: the fields of
    :class:`FleetObservation`."""

    obs: np.ndarray
    formation_term: np.ndarray
    velocity_term: np.ndarray
    errors: np.ndarray
    clearance: np.ndarray
    collision: np.ndarray

    @classmethod
    def empty(cls, n_episodes: int, n_auvs: int, size: int) -> ObservationBuffers:
        """Uninitialised buffers for ``n_episodes`` episodes of ``n_auvs`` AUVs, observations of ``size``."""
        e, n = n_episodes, n_auvs
        return cls(
            np.empty((e, n, size), dtype=np.float32),
            np.empty((e, n)),
            np.empty((e, n)),
            np.empty((e, 3)),
            np.empty((e, n)),
            np.empty((e, n), dtype=np.bool_),
        )


@element_kernel
def _observe_one(
    e, work, pose, twist, seen_pose, seen_twist, noisy, centers, velocities, radii, ctx, t, know, present, out
):  # fmt: skip
    """Episode ``e``: the observation from what the AUVs perceive (``seen_*``, when ``noisy``; with
    ``ctx.informed`` each AUV's own view of the others and the obstacles, ``know`` at time ``t[e]``),
    the reward terms, metrics and safety from the true state, over the AUVs ``present[e]`` (the
    formation weights renormalised over them when some have left: design section 20)."""
    obs_work, spare_obs, spare_f, spare_v, _, masked, near = work
    here = present[e]
    if _nearest_pass(
        ctx.max_neighbours, e, obs_work, near, spare_obs, spare_f, spare_v, pose, twist, seen_pose,
        seen_twist, noisy, centers, velocities, radii, ctx, here, out,
    ):  # fmt: skip
        return
    weights = ctx.weights
    for i in range(here.shape[0]):
        if not here[i]:
            present_weights_into(ctx.weights, here, masked)
            weights = masked
            break
    # a channel without a sonar or noise: each AUV's obstacle slots are the true pass's, taken once
    shared_obstacles = ctx.informed and not ctx.sonar and not noisy
    if ctx.informed and not shared_obstacles:
        seen_pose_e = seen_pose[e] if noisy else pose[e]
        seen_twist_e = seen_twist[e] if noisy else twist[e]
        build_heard_observations(
            e, t[e], seen_pose_e, seen_twist_e, know, ctx.slots, ctx.slots_inv, weights, ctx.neighbours,
            velocities[e], radii[e], ctx.axes, ctx.sensing_range, ctx.n_obstacle_slots, ctx.sonar, ctx.ages,
            out.obs[e], obs_work, here, True,
        )  # fmt: skip
    elif noisy:  # the observation from the perceived state; its reward terms are not used
        seen_pose_e, seen_twist_e = seen_pose[e], seen_twist[e]
        relative_states(
            seen_pose_e, seen_twist_e, ctx.slots, ctx.slots_inv, ctx.pair_i, ctx.pair_j, obs_work, here
        )
        build_observations(
            seen_pose_e, seen_twist_e, weights, ctx.neighbours, ctx.pair_index, centers[e], velocities[e],
            radii[e], ctx.axes, ctx.sensing_range, ctx.n_obstacle_slots, out.obs[e], spare_f, spare_v,
            obs_work, here,
        )  # fmt: skip
    relative_states(pose[e], twist[e], ctx.slots, ctx.slots_inv, ctx.pair_i, ctx.pair_j, obs_work, here)
    # the true pass then only gives the reward and the safety
    seen_elsewhere = noisy or (ctx.informed and not shared_obstacles)
    build_observations(
        pose[e], twist[e], weights, ctx.neighbours, ctx.pair_index, centers[e], velocities[e], radii[e],
        ctx.axes, ctx.sensing_range, ctx.n_obstacle_slots, spare_obs if seen_elsewhere else out.obs[e],
        out.formation_term[e], out.velocity_term[e], obs_work, here, not seen_elsewhere,
    )  # fmt: skip
    if shared_obstacles:  # each AUV's own view of the others over the true pass's rows
        build_heard_observations(
            e, t[e], pose[e], twist[e], know, ctx.slots, ctx.slots_inv, weights, ctx.neighbours,
            velocities[e], radii[e], ctx.axes, ctx.sensing_range, ctx.n_obstacle_slots, ctx.sonar, ctx.ages,
            out.obs[e], obs_work, here, False,
        )  # fmt: skip
    pair_errors_into(
        pose[e], twist[e], ctx.slots, ctx.slots_inv, ctx.pair_i, ctx.pair_j, obs_work[2], obs_work[3], here,
        out.errors[e],
    )  # fmt: skip
    # the true pose's distances to the spheres: the last build_observations call above took them
    fleet_safety_into(
        pose[e], obs_work[8], radii[e], ctx.safety_radius, here, out.clearance[e], out.collision[e]
    )


def _nearest_pass(
    max_neighbours, e, obs_work, near, spare_obs, spare_f, spare_v, pose, twist, seen_pose, seen_twist,
    noisy, centers, velocities, radii, ctx, here, out,
):  # fmt: skip
    """:func:`_observe_nearest` when ``max_neighbours`` is an integer (returns True), nothing when it
    is ``None`` (returns False): chosen by its type when compiling, so a batch without
    ``max_neighbours`` compiles none of that path (it added a third to the main job's compile)."""
    raise NotImplementedError("compiled code only (numba overload)")


@overload(_nearest_pass, jit_options={"_nrt": False, "error_model": "numpy"})
def _nearest_pass_typed(
    max_neighbours, e, obs_work, near, spare_obs, spare_f, spare_v, pose, twist, seen_pose, seen_twist,
    noisy, centers, velocities, radii, ctx, here, out,
):  # fmt: skip
    if isinstance(max_neighbours, types.NoneType):

        def skipped(
            max_neighbours, e, obs_work, near, spare_obs, spare_f, spare_v, pose, twist, seen_pose,
            seen_twist, noisy, centers, velocities, radii, ctx, here, out,
        ):  # fmt: skip
            return False

        return skipped

    def nearest(
        max_neighbours, e, obs_work, near, spare_obs, spare_f, spare_v, pose, twist, seen_pose, seen_twist,
        noisy, centers, velocities, radii, ctx, here, out,
    ):  # fmt: skip
        _observe_nearest(
            e, obs_work, near, spare_obs, spare_f, spare_v, pose, twist, seen_pose, seen_twist, noisy,
            centers, velocities, radii, ctx, here, out,
        )  # fmt: skip
        return True

    return nearest


def _nearest_scratch(max_neighbours, n_auvs, width):
    """:func:`nearest_work` for ``max_neighbours`` slots, or ``None`` without (by its type, as
    :func:`_nearest_pass`)."""
    raise NotImplementedError("compiled code only (numba overload)")


@overload(_nearest_scratch)
def _nearest_scratch_typed(max_neighbours, n_auvs, width):
    if isinstance(max_neighbours, types.NoneType):
        return lambda max_neighbours, n_auvs, width: None
    return lambda max_neighbours, n_auvs, width: nearest_work(n_auvs, width, max_neighbours)


@element_kernel
def _observe_nearest(
    e, obs_work, near, spare_obs, spare_f, spare_v, pose, twist, seen_pose, seen_twist, noisy, centers,
    velocities, radii, ctx, here, out,
):  # fmt: skip
    """:func:`_observe_one` under ``max_neighbours`` (design section 21): each AUV observes and is
    scored on its nearest neighbours, and the fleet's errors run over the pairs observed, so the
    work grows with ``N max_neighbours``."""
    if noisy:  # the observation from the perceived state; its reward terms are not used
        build_nearest_observations(
            seen_pose[e], seen_twist[e], ctx.slots, ctx.slots_inv, ctx.weights, ctx.neighbours, centers[e],
            velocities[e], radii[e], ctx.axes, ctx.sensing_range, ctx.n_obstacle_slots, out.obs[e], spare_f,
            spare_v, obs_work, near, here,
        )  # fmt: skip
    build_nearest_observations(
        pose[e], twist[e], ctx.slots, ctx.slots_inv, ctx.weights, ctx.neighbours, centers[e], velocities[e],
        radii[e], ctx.axes, ctx.sensing_range, ctx.n_obstacle_slots, spare_obs if noisy else out.obs[e],
        out.formation_term[e], out.velocity_term[e], obs_work, near, here, not noisy,
    )  # fmt: skip
    nearest_pair_errors_into(
        pose[e], twist[e], ctx.slots, ctx.slots_inv, near[0], near[2], near[3], out.errors[e]
    )
    # the true pass left the present AUVs sorted by x in near: the pairs of safety spheres by a sweep
    m = 0
    for i in range(here.shape[0]):
        m += 1 if here[i] else 0
    fleet_safety_swept_into(
        obs_work[8], radii[e], ctx.safety_radius, here, near[4], near[5], m, out.clearance[e],
        out.collision[e],
    )  # fmt: skip


@kernel
def observe_scratch(pose, centers, obs, ctx):
    """One chunk's scratch for :func:`observe_range`."""
    n = pose.shape[1]
    return (
        observation_work(n, centers.shape[1]),
        np.empty(
            (n, obs.shape[2]), dtype=np.float32
        ),  # the unused observation of a noisy episode's true pass
        np.empty(n),  # the unused reward terms of its perceived pass
        np.empty(n),
        (np.empty(3), np.empty((4, 4)), np.empty(6)),  # a packet's quantisation (the step's knowledge)
        np.empty((n, n)),  # the formation weights over the AUVs that remain
        _nearest_scratch(ctx.max_neighbours, n, ctx.neighbours.shape[1]),  # under max_neighbours
    )


@noalloc_kernel
def observe_range(
    lo, hi, work, pose, twist, seen_pose, seen_twist, noisy, centers, velocities, radii, ctx, t, know,
    present, out,
):  # fmt: skip
    """Episodes ``lo <= e < hi`` with the scratch ``work`` (from :func:`observe_scratch`), without reference
    counts: they were more than half of the observation's time."""
    for e in range(lo, hi):
        _observe_one(
            e, work, pose, twist, seen_pose, seen_twist, noisy, centers, velocities, radii, ctx, t, know,
            present, out,
        )  # fmt: skip


@kernel
def _observe_serial(
    pose, twist, seen_pose, seen_twist, noisy, centers, velocities, radii, ctx, t, know, present, out
):  # fmt: skip
    work = observe_scratch(pose, centers, out.obs, ctx)
    n = pose.shape[0]
    seen = (seen_pose, seen_twist)
    observe_range(
        FIRST, n, work, pose, twist, *seen, noisy, centers, velocities, radii, ctx, t, know, present, out
    )


@parallel_kernel
def _observe_parallel(
    chunks, pose, twist, seen_pose, seen_twist, noisy, centers, velocities, radii, ctx, t, know, present, out
):  # fmt: skip
    n = pose.shape[0]
    for c in numba.prange(chunks):  # one scratch per chunk of episodes
        work = observe_scratch(pose, centers, out.obs, ctx)
        observe_range(
            c * n // chunks, (c + 1) * n // chunks, work, pose, twist, seen_pose, seen_twist, noisy, centers,
            velocities, radii, ctx, t, know, present, out,
        )  # fmt: skip


#: The knowledge tables of a batch without a channel or a sonar: never read.
_NO_KNOWLEDGE = Knowledge.empty(0, 0, 0)


#: Batches of at least this many episodes are observed on all cores.
PARALLEL_EPISODES = 16


def observe(
    ctx: ObservationContext,
    pose,
    twist,
    centers,
    velocities,
    radii,
    perceived_pose=None,
    perceived_twist=None,
    know=None,
    t=None,
    present=None,
) -> FleetObservation:
    """Observations, reward inputs, metrics and collisions of ``E`` episodes: arrays ``(E, N, ...)``,
    obstacle arrays ``(E, K, ...)``; ``present (E, N)`` bool, the AUVs still in each fleet (all by
    default: design section 20).

    With sensing noise, ``perceived_pose`` / ``perceived_twist`` are what the AUVs perceive: the
    observations come from them, while the rewards, the metrics and the collisions stay those of the
    true state (one compiled pass over the episodes computes both). With ``ctx.informed``, ``know`` is
    the episodes' :class:`~auv_env.world.knowledge.Knowledge` (rows in the order of ``pose``), updated
    for their times ``t (E,)``: each AUV observes its own view.
    """
    e, n = pose.shape[:2]
    if ctx.informed and know is None:
        raise ValueError("observe: a scenario with a channel or a sonar needs the AUVs' Knowledge (know=)")
    if know is None:
        know = _NO_KNOWLEDGE
    t = np.zeros(e) if t is None else np.ascontiguousarray(t, dtype=np.float64)
    present = np.ones((e, n), dtype=np.bool_) if present is None else np.ascontiguousarray(present, np.bool_)
    out = ObservationBuffers.empty(e, n, ctx.layout.size)
    noisy = perceived_pose is not None
    seen = (perceived_pose, perceived_twist) if noisy else (pose, twist)
    parallel = e >= PARALLEL_EPISODES and acquire_parallel()
    try:
        (_observe_parallel if parallel else _observe_serial)(
            *((4 * numba.get_num_threads(),) if parallel else ()),
            pose,
            twist,
            *seen,
            noisy,
            centers,
            velocities,
            radii,
            ctx.arrays,
            t,
            know,
            present,
            out,
        )
    finally:
        if parallel:
            release_parallel()
    return FleetObservation(*out)


@element_kernel
def episode_ending_into(
    e, collision, finite, twist, max_rate, max_speed, present, collided, diverged, failed
):  # fmt: skip
    """Why episode ``e`` ends, into ``collided[e]`` and ``diverged[e]``: an AUV collides (``collision
    (E, N)`` from the observation); or it diverged: its step overflowed (``finite (E, N)`` false), it is
    faster than ``max_speed`` or spins faster than ``max_rate`` (``twist (E, N, 6)`` after the step).
    An episode terminates when either holds (``terminate="fleet"``). ``failed[e, i]``: AUV ``i``
    collided or diverged, of the AUVs ``present (E, N)``, the only ones counted."""
    collided[e] = False
    diverged[e] = False
    for i in range(twist.shape[1]):
        failed[e, i] = False
        if not present[e, i]:
            continue
        rate = math.sqrt(twist[e, i, 0] ** 2 + twist[e, i, 1] ** 2 + twist[e, i, 2] ** 2)
        speed = math.sqrt(twist[e, i, 3] ** 2 + twist[e, i, 4] ** 2 + twist[e, i, 5] ** 2)
        if not (finite[e, i] and rate <= max_rate and speed <= max_speed):  # also catches NaN
            diverged[e] = True
            failed[e, i] = True
        if collision[e, i]:
            collided[e] = True
            failed[e, i] = True


@element_kernel
def cruise_error(e, pose, twist, cruise, present):
    """How far episode ``e``'s fleet strays from its cruise, in ``[0, PROGRESS_CAP]``: ``|vbar - c| /
    |c|``, with ``vbar`` the mean of the AUVs' inertial velocities ``R_i v_i`` (true state) and ``c =
    cruise[e]`` the fleet's initial mean velocity; 0 cruising on, 1 standing still (or turned 60
    degrees, or diving at cruise speed while keeping it), 2 backing away at cruise speed. The whole
    velocity, not only its part along ``c``: a fleet that speeds up must not be free to turn or dive.
    0 for a fleet that started at rest, below :data:`MIN_CRUISE` (no cruise to keep, and a tiny one
    would make the ratio swing on noise). The mean is over the AUVs ``present[e]`` (0 if none is)."""
    c2 = cruise[e, 0] ** 2 + cruise[e, 1] ** 2 + cruise[e, 2] ** 2
    if c2 < MIN_CRUISE * MIN_CRUISE:
        return 0.0
    n = 0
    for i in range(pose.shape[1]):
        n += 1 if present[e, i] else 0
    if n == 0:
        return 0.0
    error2 = 0.0
    for r in range(3):
        v = 0.0
        for i in range(pose.shape[1]):
            if present[e, i]:
                v += pose[e, i, r, 0] * twist[e, i, 3] + pose[e, i, r, 1] * twist[e, i, 4]
                v += pose[e, i, r, 2] * twist[e, i, 5]
        error2 += (v / n - cruise[e, r]) ** 2
    return min(math.sqrt(error2 / c2), PROGRESS_CAP)


@element_kernel
def episode_rewards_into(
    e, formation_term, velocity_term, collision, action, pose, twist, cruise, charged, steps_left, w,
    present, terms, reward,
):  # fmt: skip
    """Episode ``e`` of :func:`rewards` (``steps_left`` its own count), into ``terms[e]`` and
    ``reward[e]``; ``charged (E, N)``: the AUVs whose failure ends them at this step (every AUV of a
    terminated episode, or one agent that leaves: design section 20); an AUV not ``present`` scores 0."""
    step_bound = w[0] * w[4] + w[1] * w[5] + w[3] + w[6] * PROGRESS_CAP  # the most a surviving step costs
    progress = -w[6] * cruise_error(e, pose, twist, cruise, present)
    for i in range(formation_term.shape[1]):
        if not present[e, i]:
            for k in range(6):
                terms[e, i, k] = 0.0
            reward[e, i] = 0.0
            continue
        effort = 0.0
        for j in range(6):
            effort += action[e, i, j] * action[e, i, j]
        terms[e, i, 0] = -w[0] * min(formation_term[e, i], w[4])
        terms[e, i, 1] = -w[1] * min(velocity_term[e, i], w[5])
        terms[e, i, 2] = -w[2] if collision[e, i] else 0.0
        terms[e, i, 3] = -w[3] * effort / 6.0
        terms[e, i, 4] = progress
        terms[e, i, 5] = -step_bound * steps_left if charged[e, i] else 0.0
        total = 0.0
        for k in range(6):
            total += terms[e, i, k]
        reward[e, i] = total


@kernel
def _reward_kernel(
    formation_term, velocity_term, collision, action, pose, twist, cruise, charged, steps_left, w, present,
    terms, reward,
):  # fmt: skip
    for e in range(formation_term.shape[0]):
        episode_rewards_into(
            e, formation_term, velocity_term, collision, action, pose, twist, cruise, charged,
            steps_left[e], w, present, terms, reward,
        )  # fmt: skip


def reward_weights(weights: dict) -> np.ndarray:
    """The weights of :func:`rewards` as the array it takes: :data:`REWARD_TERMS`' weights
    (formation, velocity, collision, control), the formation and velocity caps, then the progress
    weight."""
    return np.array(
        [
            weights["formation"],
            weights["velocity"],
            weights["collision"],
            weights["control"],
            weights["formation_cap"],
            weights["velocity_cap"],
            weights["progress"],
        ]
    )


def fleet_cruise(pose: np.ndarray, twist: np.ndarray, present=None) -> np.ndarray:
    """``(E, 3)``: each episode's mean inertial AUV velocity ``mean_i R_i v_i`` (m/s) of poses ``(E, N,
    4, 4)`` and body twists ``(E, N, 6)``, over the AUVs ``present`` (``(E, N)`` or ``(N,)`` bool; all
    by default); at reset, the cruise the progress term holds the fleet to."""
    if present is None or np.all(present):  # the one expression of the published numbers
        return np.einsum("enij,enj->ei", pose[:, :, :3, :3], twist[:, :, 3:]) / pose.shape[1]
    velocity = np.einsum("enij,enj->eni", pose[:, :, :3, :3], twist[:, :, 3:])
    here = np.broadcast_to(present, pose.shape[:2])
    return (velocity * here[..., None]).sum(axis=1) / np.maximum(here.sum(axis=1), 1)[:, None]


def rewards(
    observation: FleetObservation, action: np.ndarray, weights: np.ndarray, terminated, steps_left, pose,
    twist, cruise, present=None,
):  # fmt: skip
    """``(reward (E, N), terms (E, N, 6))``: the reward terms in the order of :data:`REWARD_TERMS` and
    their sum, the reward.

    formation ``-w_f min(sum_k abar_ik |X_ik|, cap_f)``; velocity ``-w_v min(sum_k abar_ik |e_ik|,
    cap_v)``; collision ``-w_c`` if the AUV collides; control ``-w_u |action|^2 / 6`` with the clipped,
    normalised action ``(E, N, 6)``; progress ``-w_p s`` for the fleet's cruise error ``s``
    (:func:`cruise_error`, of the true ``pose (E, N, 4, 4)`` and ``twist (E, N, 6)`` and the
    episodes' ``cruise (E, 3)``), the same for every AUV; termination, on the step an episode terminates
    (``terminated (E,)``), ``-(w_f cap_f + w_v cap_v + w_u + w_p PROGRESS_CAP)`` for each of its
    ``steps_left (E,)`` steps to the time limit. Every surviving step costs at most that bound, so ending
    an episode early always costs at least what its remaining steps could have: no policy gains by ending
    it. ``weights`` comes from :func:`reward_weights`. ``terminated`` may also be ``(E, N)``: the agents
    that terminate alone (``terminate="agent"``); ``present (E, N)``: the AUVs still in the fleet (all
    by default), the others scoring 0 (design section 20).
    """
    shape = observation.formation_term.shape
    charged = np.broadcast_to(np.asarray(terminated, dtype=np.bool_).reshape(shape[0], -1), shape)
    present = np.ones(shape, dtype=np.bool_) if present is None else np.asarray(present, dtype=np.bool_)
    terms = np.empty(shape + (len(REWARD_TERMS),))
    reward = np.empty(shape)
    _reward_kernel(
        observation.formation_term,
        observation.velocity_term,
        observation.collision,
        action,
        np.ascontiguousarray(pose, dtype=np.float64),
        np.ascontiguousarray(twist, dtype=np.float64),
        np.ascontiguousarray(cruise, dtype=np.float64),
        np.ascontiguousarray(charged),
        np.ascontiguousarray(steps_left, dtype=np.float64),
        weights,
        np.ascontiguousarray(present),
        terms,
        reward,
    )
    return reward, terms


def action_scale_for(
    scn: Scenario | VehicleParams, action_scale=None, where: str = "[vehicle]"
) -> np.ndarray:
    """Wrench (N m, N) of a unit action on each axis ``(tau, u)`` for a vehicle (a scenario's, when
    every AUV flies it; :func:`fleet_action_scale` gives a mixed fleet's, per AUV).

    Per axis: the vehicle's limit (``max_torque``, ``max_force``) where it has one; elsewhere
    ``action_scale`` if given, else ``DEFAULT_ANGULAR_ACCELERATION_SCALE diag(J)`` for the torques and
    ``DEFAULT_ACCELERATION_SCALE diag(M)`` for the forces. An ``action_scale`` that differs from a limit
    on a limited axis is an error: the limit is what the vehicle can do.
    """
    v = scn if isinstance(scn, VehicleParams) else scn.vehicle
    nan3 = np.full(3, np.nan)
    limit = np.concatenate(
        [nan3 if v.max_torque is None else v.max_torque, nan3 if v.max_force is None else v.max_force]
    )
    limited = np.isfinite(limit)
    if action_scale is None:
        base = np.concatenate(
            [
                DEFAULT_ANGULAR_ACCELERATION_SCALE * np.diag(v.inertia),
                DEFAULT_ACCELERATION_SCALE * np.diag(v.mass),
            ]
        )
    else:
        base = np.asarray(action_scale, dtype=np.float64) if not isinstance(action_scale, str) else None
        if base is None or base.ndim > 1 or base.size not in (1, 6):
            raise ValueError(
                f"action_scale must be 6 (or 1) positive finite numbers, (tau, u) order, got {action_scale!r}"
            )
        base = np.broadcast_to(base.reshape(-1), (6,)).copy()
        if not (np.isfinite(base).all() and (base > 0).all()):
            raise ValueError(f"action_scale must be 6 (or 1) positive finite numbers, got {action_scale!r}")
        clash = limited & (base != limit)
        if clash.any():
            names = [f"{'max_torque' if j < 3 else 'max_force'}[{j % 3}]" for j in np.flatnonzero(clash)]
            raise ValueError(
                f"action_scale={base.tolist()} conflicts with the scenario's {where} limits on "
                f"{', '.join(names)} ({limit[clash].tolist()}): a limited axis is scaled by its limit; drop "
                "action_scale, or give those axes their limits"
            )
    return np.where(limited, limit, base)


def fleet_action_scale(scn: Scenario, action_scale=None) -> np.ndarray:
    """``(N, 6)``: each AUV's :func:`action_scale_for` its own vehicle (N m, N; ``(tau, u)`` order)."""
    per_kind = {
        name: action_scale_for(v, action_scale, "[vehicle]" if name == "vehicle" else f"[vehicles.{name}]")
        for name, v in zip(scn.kinds, scn.kind_vehicles, strict=True)
    }
    return np.array([per_kind[name] for name in scn.vehicle_names])
