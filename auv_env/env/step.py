"""The batched env's step as one compiled call.

A step of :class:`~auv_env.env.batched.BatchedFleet` is, per episode: clip the actions and scale them
to a wrench, saturate it at the vehicle's limits, integrate (RKMK4), keep the last finite state of an
episode that blew up, move the obstacles and the clock, perceive (sensing noise), observe, then the
episode's ending and rewards. Each of those is the element or range kernel the generic calls use
(:func:`auv_env.sim.saturated`, :func:`auv_env.dynamics.rigid_body._advance_range`,
:func:`auv_env.world.disturbance.perceive_vehicle_into`, :func:`auv_env.env.core.observe_range`,
:func:`~auv_env.env.core.episode_ending_into`, :func:`~auv_env.env.core.episode_rewards_into`), so the
numbers are those of ``advance`` + ``observe`` + ``episode_endings`` + ``rewards`` bit for bit (tested);
one call instead of a dozen saves the Python and NumPy between them. Chunks of episodes run on all
cores in two passes: the dynamics (whose state inputs it checks), then the rest.

The random draws (sensing noise, a Gauss-Markov current's step) stay with the env, which draws them
from each episode's generator before the call.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from auv_env.dynamics.rigid_body import STATUS_BAD_INPUT, STATUS_OK, _advance_range
from auv_env.env.core import (
    PARALLEL_EPISODES,
    ObservationBuffers,
    episode_ending_into,
    episode_rewards_into,
    observe_range,
    observe_scratch,
)
from auv_env.jit import FIRST, kernel, noalloc_kernel, parallel_kernel
from auv_env.sim import saturated
from auv_env.threads import acquire_parallel, release_parallel
from auv_env.world.disturbance import perceive_vehicle_into

__all__ = ["StepInputs", "StepOutputs", "StepSettings", "actions_finite", "step_batch"]


class StepSettings(NamedTuple):
    """What a batch's steps share: the vehicle, the clocks, the noise, the episode limits, the reward.
    Flat (numbers and arrays), as ``numba.prange`` loops take it."""

    scale: np.ndarray  # (6,) wrench of a unit action (N m, N), (tau, u) order
    saturation: np.ndarray  # (6,) the vehicle's wrench limits, inf where it has none
    inertia: np.ndarray  # (6, 6) generalised inertia
    inertia_inv: np.ndarray  # (6, 6) its inverse
    damping: np.ndarray  # (6, 6) linear damping
    damping_quadratic: np.ndarray  # (6,) quadratic damping
    diagonal: bool  # inertia and damping diagonal (RKMK4's fast path)
    physics_dt: float  # s, one RKMK4 step
    substeps: int  # RKMK4 steps per control step
    control_dt: float  # s
    noisy: bool  # whether the AUVs perceive their state with noise
    noise_scales: np.ndarray  # (3,) position (m), angular rate (rad/s), velocity (m/s) noise
    max_cycles: int  # control steps before an episode is truncated
    max_angular_rate: float  # rad/s, beyond which an episode has diverged
    max_speed: float  # m/s, likewise
    reward_weights: np.ndarray  # (6,) from auv_env.env.core.reward_weights


class StepInputs(NamedTuple):
    """What one step reads: arrays over episodes ``E``, AUVs ``N`` and obstacles ``K``."""

    actions: np.ndarray  # (E, N, 6) normalised actions, float32 or float64, not yet clipped
    t: np.ndarray  # (E,) s
    pose: np.ndarray  # (E, N, 4, 4) body-to-inertial poses
    twist: np.ndarray  # (E, N, 6) body twists (Omega, v)
    current: np.ndarray  # (E, N, 3) inertial water velocity held over the step (m/s)
    centers: np.ndarray  # (E, K, 3) obstacle centres (m)
    velocities: np.ndarray  # (E, K, 3) their velocities (m/s)
    radii: np.ndarray  # (E, K) m
    sensing: np.ndarray  # (E, N, 9) the sensing noise's standard normals (read only when noisy)


class StepOutputs(NamedTuple):
    """What one step writes: the next state and the step's flags and rewards."""

    action: np.ndarray  # (E, N, 6) float64, the actions clipped to [-1, 1]
    wrench: np.ndarray  # (E, N, 6) the body wrench applied (N m, N)
    t: np.ndarray  # (E,) s
    pose: np.ndarray  # (E, N, 4, 4)
    twist: np.ndarray  # (E, N, 6)
    centers: np.ndarray  # (E, K, 3)
    status: np.ndarray  # (E, N) int8, RKMK4's status per vehicle
    finite: np.ndarray  # (E, N) bool, the vehicle's step stayed finite
    perceived_pose: np.ndarray  # (E, N, 4, 4), written when noisy
    perceived_twist: np.ndarray  # (E, N, 6), likewise
    steps: np.ndarray  # (E,) int64, the episodes' step counts, incremented in place
    collided: np.ndarray  # (E,) bool
    diverged: np.ndarray  # (E,) bool
    terminated: np.ndarray  # (E,) bool
    truncated: np.ndarray  # (E,) bool
    ended: np.ndarray  # (E,) bool, terminated or truncated
    terms: np.ndarray  # (E, N, 5) reward terms (auv_env.env.core.REWARD_TERMS)
    reward: np.ndarray  # (E, N)

    @classmethod
    def empty(cls, n_episodes: int, n_auvs: int, n_obstacles: int, perceived_pose, perceived_twist, steps):
        """Fresh outputs, with the env's own perceived-state and step-count arrays (written in place)."""
        e, n = n_episodes, n_auvs
        flags = [np.empty(e, dtype=np.bool_) for _ in range(5)]
        return cls(
            np.empty((e, n, 6)),
            np.empty((e, n, 6)),
            np.empty(e),
            np.empty((e, n, 4, 4)),
            np.empty((e, n, 6)),
            np.empty((e, n_obstacles, 3)),
            np.empty((e, n), dtype=np.int8),
            np.empty((e, n), dtype=np.bool_),
            perceived_pose,
            perceived_twist,
            steps,
            *flags,
            np.empty((e, n, 5)),
            np.empty((e, n)),
        )


@kernel
def actions_finite(actions):
    """Whether every entry of ``actions`` is finite; :func:`step_batch` takes finite actions only."""
    for x in actions.flat:
        if not np.isfinite(x):
            return False
    return True


@noalloc_kernel
def _dynamics_range(lo, hi, inp, cfg, out):
    """Episodes ``lo <= e < hi``: the wrenches (the clipped action, scaled, saturated) and RKMK4;
    returns RKMK4's worst status. No reference counts (:mod:`auv_env.jit`)."""
    n = inp.pose.shape[1]
    for e in range(lo, hi):
        for i in range(n):
            for j in range(6):
                a = min(max(np.float64(inp.actions[e, i, j]), -1.0), 1.0)
                out.action[e, i, j] = a
                out.wrench[e, i, j] = saturated(a * cfg.scale[j], cfg.saturation[j])
    vehicles = inp.pose.shape[0] * n
    return _advance_range(
        inp.pose.reshape((vehicles, 4, 4)), inp.twist.reshape((vehicles, 6)),
        out.wrench.reshape((vehicles, 6)), inp.current.reshape((vehicles, 3)), cfg.inertia, cfg.inertia_inv,
        cfg.damping, cfg.damping_quadratic, cfg.diagonal, cfg.physics_dt, cfg.substeps,
        out.pose.reshape((vehicles, 4, 4)), out.twist.reshape((vehicles, 6)), out.status.reshape(vehicles),
        lo * n, hi * n,
    )  # fmt: skip


@noalloc_kernel
def _outcome_range(lo, hi, work, inp, cfg, ctx, out, obs):
    """Episodes ``lo <= e < hi`` after :func:`_dynamics_range`: the last finite state of an episode
    that blew up, the clock, the obstacles, the step count, perception, observation, ending, rewards
    (``work`` from :func:`observe_scratch`)."""
    n = inp.pose.shape[1]
    dt = cfg.control_dt
    for e in range(lo, hi):
        blew_up = False
        for i in range(n):
            out.finite[e, i] = out.status[e, i] == STATUS_OK
            blew_up |= not out.finite[e, i]
        if blew_up:  # as in the ParallelEnv, an episode that blew up keeps its last finite state
            for i in range(n):
                for r in range(4):
                    for c in range(4):
                        out.pose[e, i, r, c] = inp.pose[e, i, r, c]
                for j in range(6):
                    out.twist[e, i, j] = inp.twist[e, i, j]
        out.t[e] = (np.rint(inp.t[e] / dt) + 1.0) * dt  # whole control steps (advance's np.round)
        for k in range(inp.centers.shape[1]):
            for c in range(3):
                out.centers[e, k, c] = inp.centers[e, k, c] + dt * inp.velocities[e, k, c]
        out.steps[e] += 1
        if cfg.noisy:
            for i in range(n):
                perceive_vehicle_into(
                    out.pose[e, i], out.twist[e, i], inp.sensing[e, i], cfg.noise_scales,
                    out.perceived_pose[e, i], out.perceived_twist[e, i],
                )  # fmt: skip
    observe_range(
        lo, hi, work, out.pose, out.twist, out.perceived_pose, out.perceived_twist, cfg.noisy, out.centers,
        inp.velocities, inp.radii, ctx, obs,
    )  # fmt: skip
    for e in range(lo, hi):
        episode_ending_into(
            e, obs.collision, out.finite, out.twist, cfg.max_angular_rate, cfg.max_speed, out.collided,
            out.diverged,
        )  # fmt: skip
        terminated = out.collided[e] or out.diverged[e]
        out.terminated[e] = terminated
        out.truncated[e] = not terminated and out.steps[e] >= cfg.max_cycles
        out.ended[e] = terminated or out.truncated[e]
        episode_rewards_into(
            e, obs.formation_term, obs.velocity_term, obs.collision, out.action, out.terminated,
            np.float64(cfg.max_cycles - out.steps[e]), cfg.reward_weights, out.terms, out.reward,
        )  # fmt: skip


@kernel
def _step_serial(inp, cfg, ctx, out, obs):
    n = np.int64(inp.pose.shape[0])
    worst = _dynamics_range(FIRST, n, inp, cfg, out)
    if worst == STATUS_BAD_INPUT:  # the state given was not finite: the env's arrays stay untouched
        return worst
    _outcome_range(FIRST, n, observe_scratch(out.pose, inp.centers, obs.obs), inp, cfg, ctx, out, obs)
    return worst


@parallel_kernel
def _step_parallel(chunks, inp, cfg, ctx, out, obs):
    n = inp.pose.shape[0]
    status = np.zeros(chunks, dtype=np.int64)
    for c in numba.prange(chunks):
        status[c] = _dynamics_range(c * n // chunks, (c + 1) * n // chunks, inp, cfg, out)
    worst = status.max()
    if worst == STATUS_BAD_INPUT:
        return worst
    for c in numba.prange(chunks):  # one scratch per chunk of episodes
        work = observe_scratch(out.pose, inp.centers, obs.obs)
        _outcome_range(c * n // chunks, (c + 1) * n // chunks, work, inp, cfg, ctx, out, obs)
    return worst


def step_batch(inp: StepInputs, cfg: StepSettings, ctx, out: StepOutputs, obs: ObservationBuffers) -> int:
    """One step of every episode of ``inp`` into ``out`` and ``obs`` (``ctx``: the scenario's
    :attr:`~auv_env.env.core.ObservationContext.arrays`), on all cores for a batch of at least
    :data:`~auv_env.env.core.PARALLEL_EPISODES` episodes when :func:`~auv_env.threads.acquire_parallel`
    allows (the same numbers either way).

    The actions must be finite (:func:`actions_finite`; the caller refuses them before its random draws).
    Returns ``STATUS_BAD_INPUT`` when the state given is not finite (then ``steps`` and the perceived
    state are untouched), else RKMK4's worst status
    (:data:`~auv_env.dynamics.rigid_body.STATUS_OK`, or ``STATUS_OVERFLOW``: those episodes kept their
    last finite state).
    """
    parallel = inp.pose.shape[0] >= PARALLEL_EPISODES and acquire_parallel()
    try:
        if parallel:
            return int(_step_parallel(4 * numba.get_num_threads(), inp, cfg, ctx, out, obs))
        return int(_step_serial(inp, cfg, ctx, out, obs))
    finally:
        if parallel:
            release_parallel()
