"""The batched env's step as one compiled call.

A step of :class:`~auv_env.env.batched.BatchedFleet` is, per episode: clip the actions and scale them
to a wrench, saturate it at the vehicle's limits, integrate (RKMK4), keep the last finite state of an
episode that blew up, move the obstacles and the clock, perceive (sensing noise), observe, then the
episode's ending and rewards; then the episodes that ended have their final rows copied and, for one
scenario (no random field), restart. Each of those is the element or range kernel the generic calls use
(:func:`auv_env.dynamics.saturated`, :func:`auv_env.dynamics.rigid_body._advance_range`,
:func:`auv_env.world.disturbance.perceive_vehicle_into`, :func:`auv_env.env.core.observe_range`,
:func:`~auv_env.env.core.episode_ending_into`, :func:`~auv_env.env.core.episode_rewards_into`): the
numbers are those of ``rkmk4_step`` + ``observe`` + ``rewards`` bit for bit (tested against them); one
call instead of a dozen saves the Python and NumPy between them. Chunks of episodes run on all
cores in two passes: the dynamics (whose state inputs it checks), then the rest; the few ended
episodes take one thread.

Between the passes the call draws the step's standard normals (a Gauss-Markov current's, then the
sensing noise's, then a channel's ``N (N - 1)`` loss draws and a sonar's ``3 N K``) from each episode's
generator, chunks of episodes on every thread (in episode order on one thread when one generator serves
several episodes): the numbers and generator states of one :func:`draw_normals` call. Actions that
are not finite are refused in the first pass, before anything the env owns changes and before any
draw; the current's step itself stays with the env
(:meth:`~auv_env.world.disturbance.Disturbance.next_current`, one copy of its formula).
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from auv_env.dynamics.limits import saturated
from auv_env.dynamics.rigid_body import STATUS_BAD_INPUT, STATUS_OK, _advance_range
from auv_env.env.core import (
    PARALLEL_EPISODES,
    REWARD_TERMS,
    ObservationBuffers,
    episode_ending_into,
    episode_rewards_into,
    observe_range,
    observe_scratch,
)
from auv_env.jit import FIRST, element_kernel, kernel, noalloc_kernel, parallel_kernel
from auv_env.threads import acquire_parallel, release_parallel
from auv_env.world.disturbance import Disturbance, perceive_vehicle_into
from auv_env.world.events import EVENT_SLACK, LOST
from auv_env.world.knowledge import inform_episode

__all__ = [
    "STATUS_BAD_ACTIONS",
    "StepInputs",
    "StepOutputs",
    "StepSettings",
    "draw_normals",
    "restart_episodes",
    "step_batch",
]

#: :func:`step_batch`'s status for actions that are not finite (above RKMK4's statuses: it wins).
STATUS_BAD_ACTIONS = STATUS_BAD_INPUT + 1
_SENSING_DRAWS = Disturbance.SENSING_DRAWS  # standard normals per AUV for its sensing noise


class StepSettings(NamedTuple):
    """What a batch's steps share: the vehicles, the clocks, the noise, the episode limits, the reward.
    Flat (numbers and arrays), as ``numba.prange`` loops take it. The vehicle tables have one row per
    vehicle kind ``V`` (one for a fleet of one vehicle), indexed by :attr:`StepInputs.kind`."""

    scale: np.ndarray  # (V, 6) wrench of a unit action (N m, N), (tau, u) order
    saturation: np.ndarray  # (V, 6) the vehicle's wrench limits, inf where it has none
    inertia: np.ndarray  # (V, 6, 6) generalised inertia
    inertia_inv: np.ndarray  # (V, 6, 6) its inverse
    damping: np.ndarray  # (V, 6, 6) linear damping
    damping_quadratic: np.ndarray  # (V, 6) quadratic damping
    diagonal: np.ndarray  # (V,) bool, inertia and damping diagonal (RKMK4's fast path)
    physics_dt: float  # s, one RKMK4 step
    substeps: int  # RKMK4 steps per control step
    control_dt: float  # s
    noisy: bool  # whether the AUVs perceive their state with noise
    noise_scales: np.ndarray  # (3,) position (m), angular rate (rad/s), velocity (m/s) noise
    current_draws: int  # standard normals per episode for a Gauss-Markov current's step (0: none)
    max_cycles: int  # control steps before an episode is truncated
    max_angular_rate: float  # rad/s, beyond which an episode has diverged
    max_speed: float  # m/s, likewise
    reward_weights: np.ndarray  # (7,) from auv_env.env.core.reward_weights
    wrench_actions: bool  # actions are body wrenches (N m, N): saturated, neither clipped nor scaled
    terminate: bool  # a collision or a divergence ends the episode (else only the time limit does)
    terminate_agent: bool  # ... for the failing agent alone, the others going on (terminate="agent")
    event_t: np.ndarray  # (M,) s, the scenario's M scheduled failures (auv_env.world.events), in time order
    event_auv: np.ndarray  # (M,) int64
    event_kind: np.ndarray  # (M,) int64, LOST or THRUST_LOSS
    event_axis: np.ndarray  # (M,) int64, the wrench axis a thrust loss zeroes (-1 for LOST)
    restart: bool  # one initial state (no random field), auto-reset: ended episodes restart in the step
    restart_observed: bool  # ... and, without sensing noise, get their first observation there too
    initial_pose: np.ndarray  # (N, 4, 4) the initial state a restart copies
    initial_twist: np.ndarray  # (N, 6)
    initial_centers: np.ndarray  # (K, 3)
    initial_velocities: np.ndarray  # (K, 3)
    initial_radii: np.ndarray  # (K,)
    initial_obs: np.ndarray  # (N, size) float32, its observation (read only when restart_observed)
    initial_gone: np.ndarray  # (N,) bool, the AUVs lost from the start (an event at t = 0)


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
    cruise: np.ndarray  # (E, 3) the fleets' initial mean inertial velocities (m/s), the progress term's
    kind: np.ndarray  # (E, N) int64, each AUV's vehicle: a row of StepSettings' vehicle tables


class StepOutputs(NamedTuple):
    """What one step writes: the next state, the step's flags and rewards, the ended episodes.

    The ended episodes' final rows (``final_*``, first ``n_done`` rows, ``n_done`` from
    :func:`step_batch`) are copied there before they restart: the perceived state when ``noisy``, else
    the true one, and their last observation. They are scratch, like the wrench: the env copies the
    ``n_done`` rows out (a few rows, where a fresh ``(E, ...)`` array per step would stay alive with
    every step's result a caller keeps)."""

    action: np.ndarray  # (E, N, 6) float64, the actions clipped to [-1, 1] (wrench actions: the applied
    # wrench divided by the scale, clipped likewise)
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
    gone: np.ndarray  # (E, N) bool, the AUVs that have left (a failure or a loss), updated in place
    collided: np.ndarray  # (E,) bool
    diverged: np.ndarray  # (E,) bool, a step overflowed or an AUV left the envelope
    terminated: np.ndarray  # (E,) bool
    truncated: np.ndarray  # (E,) bool
    ended: np.ndarray  # (E,) bool, terminated or truncated
    present: np.ndarray  # (E, N) bool, the AUVs in the fleet during the step (design section 20)
    leaving: np.ndarray  # (E, N) bool, the agents that end at this step (all of an ended episode's)
    failed: np.ndarray  # (E, N) bool, the AUVs that collided or diverged at this step
    charged: np.ndarray  # (E, N) bool, the AUVs the termination term charges
    terms: np.ndarray  # (E, N, 6) reward terms (auv_env.env.core.REWARD_TERMS)
    reward: np.ndarray  # (E, N)
    done: np.ndarray  # (E,) int64, the ended episodes in increasing order (first n_done entries)
    draws: np.ndarray  # (E, current_draws [+ 9 N if noisy] [+ channel and sonar draws]) standard normals
    final_t: np.ndarray  # (E,) s
    final_pose: np.ndarray  # (E, N, 4, 4)
    final_twist: np.ndarray  # (E, N, 6)
    final_centers: np.ndarray  # (E, K, 3)
    final_velocities: np.ndarray  # (E, K, 3)
    final_radii: np.ndarray  # (E, K)
    final_obs: np.ndarray  # (E, N, size) float32
    # a mixed fleet's vehicles, or those still in fleets some AUVs left, gathered kind by kind for RKMK4:
    kind_pose: np.ndarray  # (E N, 4, 4)
    kind_twist: np.ndarray  # (E N, 6)
    kind_wrench: np.ndarray  # (E N, 6)
    kind_current: np.ndarray  # (E N, 3)
    kind_status: np.ndarray  # (E N,) int8
    kind_origin: np.ndarray  # (E N,) int64, where each row came from: e N + i

    @classmethod
    def empty(
        cls, n_episodes: int, n_auvs: int, n_obstacles: int, size: int, n_draws: int, perceived_pose,
        perceived_twist, steps, gone,
    ) -> StepOutputs:  # fmt: skip
        """Outputs for ``n_episodes`` episodes of ``n_auvs`` AUVs and ``n_obstacles`` spheres, observations
        of ``size``, ``n_draws`` standard normals per episode and step, with the env's own perceived-state
        step-count and departure arrays (written in place)."""
        e, n = n_episodes, n_auvs
        scratch = {
            "action": np.empty((e, n, 6)),
            "wrench": np.empty((e, n, 6)),
            "status": np.empty((e, n), dtype=np.int8),
            "finite": np.empty((e, n), dtype=np.bool_),
            "collided": np.empty(e, dtype=np.bool_),
            "ended": np.empty(e, dtype=np.bool_),
            "failed": np.empty((e, n), dtype=np.bool_),
            "charged": np.empty((e, n), dtype=np.bool_),
            "done": np.empty(e, dtype=np.int64),
            "draws": np.empty((e, n_draws)),
            "final_t": np.empty(e),
            "final_pose": np.empty((e, n, 4, 4)),
            "final_twist": np.empty((e, n, 6)),
            "final_centers": np.empty((e, n_obstacles, 3)),
            "final_velocities": np.empty((e, n_obstacles, 3)),
            "final_radii": np.empty((e, n_obstacles)),
            "final_obs": np.empty((e, n, size), dtype=np.float32),
            **kind_work(e * n),  # a mixed fleet's, or one whose AUVs leave (0.3 kB per AUV)
        }
        return cls(
            **scratch, **_handed_over(e, n, n_obstacles, size), perceived_pose=perceived_pose,
            perceived_twist=perceived_twist, steps=steps, gone=gone,
        )  # fmt: skip

    def renewed(self, perceived_pose, perceived_twist, steps, gone) -> StepOutputs:
        """Outputs for the next step: fresh arrays for what a step hands over (the state, the flags and
        the rewards: a caller may keep them), the same scratch for the rest (the wrench, the statuses,
        the ended episodes' list and final rows); the env's arrays as in :meth:`empty`."""
        e, n, k, size = *self.pose.shape[:2], self.centers.shape[1], self.final_obs.shape[2]
        return self._replace(
            **_handed_over(e, n, k, size), perceived_pose=perceived_pose, perceived_twist=perceived_twist,
            steps=steps, gone=gone,
        )  # fmt: skip


def kind_work(m: int) -> dict[str, np.ndarray]:
    """The ``kind_*`` scratch of :class:`StepOutputs` for ``m`` vehicles gathered by kind."""
    return {
        "kind_pose": np.empty((m, 4, 4)), "kind_twist": np.empty((m, 6)), "kind_wrench": np.empty((m, 6)),
        "kind_current": np.empty((m, 3)), "kind_status": np.empty(m, dtype=np.int8),
        "kind_origin": np.empty(m, dtype=np.int64),
    }  # fmt: skip


def _handed_over(e: int, n: int, k: int, size: int) -> dict[str, np.ndarray]:
    """The fields of :class:`StepOutputs` a step hands over, uninitialised."""
    return {
        "t": np.empty(e),
        "pose": np.empty((e, n, 4, 4)),
        "twist": np.empty((e, n, 6)),
        "centers": np.empty((e, k, 3)),
        "diverged": np.empty(e, dtype=np.bool_),
        "terminated": np.empty(e, dtype=np.bool_),
        "truncated": np.empty(e, dtype=np.bool_),
        "terms": np.empty((e, n, len(REWARD_TERMS))),
        "reward": np.empty((e, n)),
        "present": np.empty((e, n), dtype=np.bool_),
        "leaving": np.empty((e, n), dtype=np.bool_),
    }


@kernel
def draw_normals(generators, episodes, out):
    """``out[j] = generators[episodes[j]].standard_normal(out.shape[1])``, episode after episode: the
    numbers and the generators' states NumPy's per-episode calls give, in one compiled call."""
    for j in range(episodes.shape[0]):
        rng = generators[episodes[j]]
        for k in range(out.shape[1]):
            out[j, k] = rng.standard_normal()


@kernel
def _draw_range(lo, hi, generators, draws):
    """``draws[e]`` from episode ``e``'s generator for ``lo <= e < hi`` (each generator is its
    episode's alone, so chunks of episodes draw on different threads the numbers one thread would)."""
    for e in range(lo, hi):
        rng = generators[e]
        for k in range(draws.shape[1]):
            draws[e, k] = rng.standard_normal()


@noalloc_kernel
def _dynamics_range(lo, hi, inp, cfg, out):
    """Episodes ``lo <= e < hi``: the wrenches (the clipped action, scaled, saturated; or the wrench
    action, saturated) and RKMK4; returns RKMK4's worst status, or ``STATUS_BAD_ACTIONS`` (then it
    integrates nothing). No reference counts (:mod:`auv_env.jit`)."""
    n = inp.pose.shape[1]
    finite = True
    for e in range(lo, hi):
        for i in range(n):
            v = inp.kind[e, i]
            for j in range(6):
                finite &= np.isfinite(inp.actions[e, i, j])  # no early exit: the loop stays simple
                if cfg.wrench_actions:
                    w = saturated(np.float64(inp.actions[e, i, j]), cfg.saturation[v, j])
                    out.wrench[e, i, j] = w
                    # the control reward charges the applied wrench as an action: bounded as one is
                    out.action[e, i, j] = min(max(w / cfg.scale[v, j], -1.0), 1.0)
                else:
                    a = min(max(np.float64(inp.actions[e, i, j]), -1.0), 1.0)
                    out.action[e, i, j] = a
                    out.wrench[e, i, j] = saturated(a * cfg.scale[v, j], cfg.saturation[v, j])
    if not finite:
        return STATUS_BAD_ACTIONS
    if cfg.event_t.shape[0] or cfg.terminate_agent:
        _failures_in_effect(lo, hi, inp, cfg, out)
    if cfg.inertia.shape[0] > 1 or _any_gone(lo, hi, out.gone):
        return _dynamics_by_kind(lo, hi, inp, cfg, out)
    vehicles = inp.pose.shape[0] * n
    return _advance_range(
        inp.pose.reshape((vehicles, 4, 4)), inp.twist.reshape((vehicles, 6)),
        out.wrench.reshape((vehicles, 6)), inp.current.reshape((vehicles, 3)), cfg.inertia[0],
        cfg.inertia_inv[0], cfg.damping[0], cfg.damping_quadratic[0], cfg.diagonal[0], cfg.physics_dt,
        cfg.substeps, out.pose.reshape((vehicles, 4, 4)), out.twist.reshape((vehicles, 6)),
        out.status.reshape(vehicles), lo * n, hi * n,
    )  # fmt: skip


@element_kernel
def _any_gone(lo, hi, gone):
    """Whether an AUV of episodes ``lo <= e < hi`` has left (or was never in a fleet smaller than ``N``)."""
    for e in range(lo, hi):
        for i in range(gone.shape[1]):
            if gone[e, i]:
                return True
    return False


@element_kernel
def _in_effect(cfg, v, t):
    """Whether event ``v`` is in effect in a step that starts at ``t``: from the first control step
    that starts at or after its time (to within a thousandth of a step: the clock's rounding)."""
    return cfg.event_t[v] <= t + EVENT_SLACK * cfg.control_dt


@noalloc_kernel
def _failures_in_effect(lo, hi, inp, cfg, out):
    """Episodes ``lo <= e < hi``: no wrench for an AUV that has left or is lost, none on an axis whose
    thrust is lost."""
    n = inp.pose.shape[1]
    for e in range(lo, hi):
        for i in range(n):
            if out.gone[e, i]:
                for j in range(6):
                    out.wrench[e, i, j] = 0.0
                    out.action[e, i, j] = 0.0
        for v in range(cfg.event_t.shape[0]):
            if _in_effect(cfg, v, inp.t[e]):
                i = cfg.event_auv[v]
                first, last = (
                    (0, 6) if cfg.event_kind[v] == LOST else (cfg.event_axis[v], cfg.event_axis[v] + 1)
                )
                for j in range(first, last):
                    out.wrench[e, i, j] = 0.0
                    out.action[e, i, j] = 0.0


@noalloc_kernel
def _dynamics_by_kind(lo, hi, inp, cfg, out):
    """RKMK4 for episodes ``lo <= e < hi`` of a mixed fleet, or of one where AUVs have left: the
    vehicles still in their fleets gathered kind by kind into ``out``'s ``kind_*`` rows ``lo N ..``
    (each kind's parameters for a run of lanes), stepped there, scattered back. The numbers are each
    vehicle's alone (RKMK4's lanes are independent). An AUV that has left is not flown: its state is
    held where it left (nothing reads it), so a fleet of 3 padded to 8 costs about what a fleet of 3
    does."""
    pose, twist, wrench, current = out.kind_pose, out.kind_twist, out.kind_wrench, out.kind_current
    status, origin = out.kind_status, out.kind_origin
    n = inp.pose.shape[1]
    row = lo * n
    worst = STATUS_OK
    for v in range(cfg.inertia.shape[0]):
        first = row
        for e in range(lo, hi):
            for i in range(n):
                if inp.kind[e, i] != v or out.gone[e, i]:
                    continue
                origin[row] = e * n + i
                for r in range(4):
                    for c in range(4):
                        pose[row, r, c] = inp.pose[e, i, r, c]
                for j in range(6):
                    twist[row, j] = inp.twist[e, i, j]
                    wrench[row, j] = out.wrench[e, i, j]
                for j in range(3):
                    current[row, j] = inp.current[e, i, j]
                row += 1
        if row > first:
            worst = max(worst, _advance_range(
                pose, twist, wrench, current, cfg.inertia[v], cfg.inertia_inv[v], cfg.damping[v],
                cfg.damping_quadratic[v], cfg.diagonal[v], cfg.physics_dt, cfg.substeps, pose, twist, status,
                np.int64(first), np.int64(row),
            ))  # fmt: skip
    for e in range(lo, hi):
        for i in range(n):
            if out.gone[e, i]:  # held, as an input that blew up keeps its last finite state
                out.status[e, i] = STATUS_OK
                for a in range(4):
                    for c in range(4):
                        out.pose[e, i, a, c] = inp.pose[e, i, a, c]
                for j in range(6):
                    out.twist[e, i, j] = inp.twist[e, i, j]
    for r in range(lo * n, row):
        e, i = origin[r] // n, origin[r] % n
        out.status[e, i] = status[r]
        for a in range(4):
            for c in range(4):
                out.pose[e, i, a, c] = pose[r, a, c]
        for j in range(6):
            out.twist[e, i, j] = twist[r, j]
    return worst


@noalloc_kernel
def _outcome_range(lo, hi, work, inp, cfg, ctx, info, know, out, obs):
    """Episodes ``lo <= e < hi`` after :func:`_dynamics_range`: the last finite state of an episode
    that blew up, the clock, the obstacles, the step count, perception, what each AUV knows (a channel
    or a sonar: ``info``, ``know``), observation, ending, rewards (``work`` from
    :func:`observe_scratch`)."""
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
                first = cfg.current_draws + _SENSING_DRAWS * i  # after the current's draws
                perceive_vehicle_into(
                    out.pose[e, i], out.twist[e, i], out.draws[e, first : first + _SENSING_DRAWS],
                    cfg.noise_scales, out.perceived_pose[e, i], out.perceived_twist[e, i],
                )  # fmt: skip
        if info.informed:
            inform_episode(
                e, out.t[e], dt, out.pose[e], out.perceived_pose[e] if cfg.noisy else out.pose[e],
                out.perceived_twist[e] if cfg.noisy else out.twist[e], out.centers[e], inp.radii[e],
                out.draws[e], info, know, work[4],
            )  # fmt: skip
        for i in range(n):  # in the fleet during this step: not gone, not lost by an event in effect
            out.present[e, i] = not out.gone[e, i]
        for v in range(cfg.event_t.shape[0]):
            if cfg.event_kind[v] == LOST and _in_effect(cfg, v, inp.t[e]):
                out.present[e, cfg.event_auv[v]] = False
    observe_range(
        lo, hi, work, out.pose, out.twist, out.perceived_pose, out.perceived_twist, cfg.noisy, out.centers,
        inp.velocities, inp.radii, ctx, out.t, know, out.present, obs,
    )  # fmt: skip
    for e in range(lo, hi):
        episode_ending_into(
            e, obs.collision, out.finite, out.twist, cfg.max_angular_rate, cfg.max_speed, out.present,
            out.collided, out.diverged, out.failed,
        )  # fmt: skip
        _departures(e, cfg, out)
        episode_rewards_into(
            e, obs.formation_term, obs.velocity_term, obs.collision, out.action, out.pose, out.twist,
            inp.cruise, out.charged, np.float64(cfg.max_cycles - out.steps[e]), cfg.reward_weights,
            out.present, out.terms, out.reward,
        )  # fmt: skip


@element_kernel
def _departures(e, cfg, out):
    """Who leaves episode ``e`` at this step, and whether it ends (design section 20). An AUV lost by
    an event leaves at the step the loss takes effect. With ``cfg.terminate`` a failure (a collision or
    a divergence) ends the episode (``"fleet"``), or, with ``cfg.terminate_agent``, that agent alone,
    the episode ending when none is left; a loss ends the episode under ``"fleet"`` as a failure does.
    The termination term charges the AUVs that failed (every present one of a fleet that ended)."""
    n = out.present.shape[1]
    lost = False
    for i in range(n):
        out.leaving[e, i] = not out.gone[e, i] and not out.present[e, i]  # lost at this step
        lost |= out.leaving[e, i]
        out.gone[e, i] |= out.leaving[e, i]
    if cfg.terminate and cfg.terminate_agent:
        remaining = 0
        for i in range(n):
            out.charged[e, i] = out.present[e, i] and out.failed[e, i]
            out.leaving[e, i] |= out.charged[e, i]
            out.gone[e, i] |= out.charged[e, i]
            remaining += 0 if out.gone[e, i] else 1
        terminated = remaining == 0
    else:
        failure = cfg.terminate and (out.collided[e] or out.diverged[e])
        terminated = failure or (cfg.terminate and lost)
        for i in range(n):  # a loss is no one's failure: it ends the episode uncharged
            out.charged[e, i] = failure and out.present[e, i]
    out.terminated[e] = terminated
    out.truncated[e] = not terminated and out.steps[e] >= cfg.max_cycles
    out.ended[e] = terminated or out.truncated[e]
    if out.ended[e]:
        for i in range(n):
            out.leaving[e, i] |= not out.gone[e, i]


@element_kernel
def _rows(a):
    """``a (E, ...)`` (C-contiguous) as ``(E, row size)``: one reshape per array, not one per row."""
    return a.reshape((a.shape[0], a.size // a.shape[0]))


@element_kernel
def _copy_row(src, e, dst, j):
    """``dst[j] = src[e]`` for rows of equal size (a loop: array assignment checks for overlap, which
    allocates)."""
    for m in range(src.shape[1]):
        dst[j, m] = src[e, m]


@noalloc_kernel
def restart_episodes(episodes, initial, t, steps, pose, twist, centers, velocities, radii):
    """Episodes ``episodes`` back at their initial states, the clock and the step count at 0.

    ``initial``: ``(pose, twist, centers, velocities, radii)``, rows ``(D, ...)`` with row ``j`` for
    ``episodes[j]`` (drawn fields), or one row for all of them (one scenario); the batch's arrays are
    ``(E, ...)``. The one restart of both :meth:`BatchedFleet.reset <auv_env.env.batched.BatchedFleet.reset>`
    and the step; the current is the env's."""
    dst = (_rows(pose), _rows(twist), _rows(centers), _rows(velocities), _rows(radii))
    src = (_rows(initial[0]), _rows(initial[1]), _rows(initial[2]), _rows(initial[3]), _rows(initial[4]))
    shared = src[0].shape[0] == 1
    for j in range(episodes.shape[0]):
        e = episodes[j]
        row = 0 if shared else j
        t[e] = 0.0
        steps[e] = 0
        _copy_row(src[0], row, dst[0], e)
        _copy_row(src[1], row, dst[1], e)
        _copy_row(src[2], row, dst[2], e)
        _copy_row(src[3], row, dst[3], e)
        _copy_row(src[4], row, dst[4], e)


@noalloc_kernel
def _ended_episodes(inp, cfg, out, obs):
    """After :func:`_outcome_range` for every episode: list the ended episodes, copy their final rows,
    and restart them when ``cfg.restart``; returns how many ended."""
    seen_pose = _rows(out.perceived_pose if cfg.noisy else out.pose)
    seen_twist = _rows(out.perceived_twist if cfg.noisy else out.twist)
    centers, velocities, radii = _rows(out.centers), _rows(inp.velocities), _rows(inp.radii)
    observation = _rows(obs.obs)
    final_pose, final_twist, final_obs = _rows(out.final_pose), _rows(out.final_twist), _rows(out.final_obs)
    final_centers, final_velocities = _rows(out.final_centers), _rows(out.final_velocities)
    final_radii = _rows(out.final_radii)
    count = 0
    for e in range(out.ended.shape[0]):
        if not out.ended[e]:
            continue
        out.done[count] = e
        out.final_t[count] = out.t[e]
        _copy_row(seen_pose, e, final_pose, count)
        _copy_row(seen_twist, e, final_twist, count)
        _copy_row(centers, e, final_centers, count)
        _copy_row(velocities, e, final_velocities, count)
        _copy_row(radii, e, final_radii, count)
        _copy_row(observation, e, final_obs, count)
        count += 1
    for j in range(count):  # every AUV back in the fleet (but those lost from the start)
        for i in range(out.gone.shape[1]):
            out.gone[out.done[j], i] = cfg.initial_gone[i]
    if cfg.restart:
        done = out.done[:count]
        initial = (
            cfg.initial_pose[None], cfg.initial_twist[None], cfg.initial_centers[None],
            cfg.initial_velocities[None], cfg.initial_radii[None],
        )  # fmt: skip
        restart_episodes(
            done, initial, out.t, out.steps, out.pose, out.twist, out.centers, inp.velocities, inp.radii
        )
        if cfg.restart_observed:
            first = _rows(cfg.initial_obs[None])
            for j in range(count):
                _copy_row(first, 0, observation, done[j])
    return count


@kernel
def _draw(generators, out):
    """The step's standard normals, every episode in order (between the passes)."""
    if out.draws.shape[1]:
        _draw_range(0, out.draws.shape[0], generators, out.draws)


@kernel
def _step_serial(inp, generators, cfg, ctx, info, know, out, obs):
    n = np.int64(inp.pose.shape[0])
    worst = _dynamics_range(FIRST, n, inp, cfg, out)
    if worst >= STATUS_BAD_INPUT:  # bad actions or a state not finite: nothing changed, nothing drawn
        return worst, 0
    _draw(generators, out)
    work = observe_scratch(out.pose, inp.centers, obs.obs, ctx)
    _outcome_range(FIRST, n, work, inp, cfg, ctx, info, know, out, obs)
    return worst, _ended_episodes(inp, cfg, out, obs)


@parallel_kernel
def _step_parallel(chunks, inp, generators, shared_generators, cfg, ctx, info, know, out, obs):
    n = inp.pose.shape[0]
    status = np.zeros(chunks, dtype=np.int64)
    for c in numba.prange(chunks):
        status[c] = _dynamics_range(c * n // chunks, (c + 1) * n // chunks, inp, cfg, out)
    worst = status.max()
    if worst >= STATUS_BAD_INPUT:
        return worst, 0
    if shared_generators:  # a generator of several episodes: drawn from in episode order, on one thread
        _draw(generators, out)
    elif out.draws.shape[1]:  # the step's standard normals, between the passes
        for c in numba.prange(chunks):
            _draw_range(c * n // chunks, (c + 1) * n // chunks, generators, out.draws)
    for c in numba.prange(chunks):  # one scratch per chunk of episodes
        work = observe_scratch(out.pose, inp.centers, obs.obs, ctx)
        _outcome_range(c * n // chunks, (c + 1) * n // chunks, work, inp, cfg, ctx, info, know, out, obs)
    return worst, _ended_episodes(inp, cfg, out, obs)  # a few rows: one thread


def step_batch(
    inp: StepInputs,
    generators,
    cfg: StepSettings,
    ctx,
    info,
    know,
    out: StepOutputs,
    obs: ObservationBuffers,
    shared_generators: bool = False,
) -> tuple[int, int]:
    """One step of every episode of ``inp`` into ``out`` and ``obs`` (``generators``: the episodes'
    ``numba.typed.List`` of NumPy generators, drawn from in place; ``ctx``: the scenario's
    :attr:`~auv_env.env.core.ObservationContext.arrays`; ``info``, ``know``: the channel's and sonar's
    :class:`~auv_env.world.knowledge.InformSettings` and the episodes'
    :class:`~auv_env.world.knowledge.Knowledge`, updated in place), on all cores for a batch of at least
    :data:`~auv_env.env.core.PARALLEL_EPISODES` episodes when :func:`~auv_env.threads.acquire_parallel`
    allows (the same numbers either way: each episode's draws come from its own generator, on any
    thread, unless ``shared_generators`` says that one generator serves several episodes, which then
    draw in episode order on one thread).

    Returns ``(status, n_done)``: ``STATUS_BAD_ACTIONS`` when an action is not finite, or
    ``STATUS_BAD_INPUT`` when the state given is not finite (then nothing the env owns has changed, its
    generators included), else RKMK4's worst status
    (:data:`~auv_env.dynamics.rigid_body.STATUS_OK`, or ``STATUS_OVERFLOW``: those episodes kept their
    last finite state); and how many episodes ended (``out.done[:n_done]``, their final rows in
    ``out.final_*``). With ``cfg.restart`` they have restarted (obstacle velocities and radii, which
    ``inp`` holds, included), except the current, which the env keeps.
    """
    parallel = inp.pose.shape[0] >= PARALLEL_EPISODES and acquire_parallel()
    try:
        if parallel:
            chunks = 4 * numba.get_num_threads()
            status, n_done = _step_parallel(
                chunks, inp, generators, shared_generators, cfg, ctx, info, know, out, obs
            )
        else:
            status, n_done = _step_serial(inp, generators, cfg, ctx, info, know, out, obs)
        return int(status), int(n_done)
    finally:
        if parallel:
            release_parallel()
