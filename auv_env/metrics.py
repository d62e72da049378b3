"""Metrics of design section 10, shared by the envs, the reports and the benchmarks.

Array functions take any leading time/batch axes; :func:`rollout_metrics` turns a
:class:`~auv_env.sim.Rollout` into the dictionary written as ``metrics.json``. AUV indices are 0-based
(the paper's AUV ``k`` is index ``k - 1``).
"""

from __future__ import annotations

import math

import numpy as np

from auv_env import lie
from auv_env.jit import element_kernel, kernel, noalloc_kernel
from auv_env.lie import kernels as lk
from auv_env.world.obstacles import auv_gaps
from auv_env.world.obstacles import clearance as _clearance
from auv_env.world.relative import pair_states_into, pair_table

__all__ = [
    "nearest_pair_errors_into",
    "SETTLING_TIME",
    "departures",
    "chattering",
    "charged_errors",
    "clearances",
    "control_effort",
    "episode_metrics",
    "formation_error",
    "inertial_velocity",
    "pairs",
    "rms_formation_error",
    "rollout_metrics",
    "time_to_formation",
    "velocity_consensus_error",
]

#: Seconds after which the paper's formations have formed (its figures): errors "after formation" and
#: the evaluation's RMS error count from here on.
SETTLING_TIME = 10.0

#: Formation-error tolerance (sum over pairs of the log norm) for "time to formation".
FORMATION_TOLERANCE = 0.05


def pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays ``(i, j)`` of the pairs ``i < j`` (:func:`~auv_env.world.relative.pair_table`'s)."""
    return pair_table(n)[:2]


@noalloc_kernel  # called, not inlined: one compiled copy for the metrics and the envs
def pair_errors_into(pose, twist, slots, slots_inv, pair_i, pair_j, rel, X, present, out):
    """``out = (formation error, its position part in m, velocity-consensus error)`` for one instant,
    from the pairs' relative states ``rel``, ``X`` of :func:`~auv_env.world.relative.pair_states_into`,
    over the pairs of AUVs both ``present (N,)`` (the fleet that remains: design section 20).

    Formation: ``sum |log(gbar_ij^-1 g_i^-1 g_j)|`` over the pairs ``i < j``, with ``gbar_ij = gbar_i^-1
    gbar_j``; velocity: ``sum |xi_j - Ad(g_ij^-1) xi_i|`` (design section 10). The formation term
    needs no logarithm of its own: ``gbar_ij^-1 g_i^-1 g_j = gbar_j^-1 (gt_i^-1 gt_j) gbar_j``, so its
    log is ``Ad(gbar_j^-1) X_ij``.
    """
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    for p in range(pair_i.shape[0]):
        i = pair_i[p]
        j = pair_j[p]
        if not (present[i] and present[j]):
            continue
        _add_pair_errors(pose, twist, slots, slots_inv, i, j, lk.load_pose(rel[p]), lk.load6(X[p]), out)


@noalloc_kernel  # called, not inlined: one copy for both callers' three call sites
def _add_pair_errors(pose, twist, slots, slots_inv, i, j, r, X, out):
    """Add pair ``i < j``'s three terms of :func:`pair_errors_into` to ``out``, from its relative pose
    ``r = gt_i^-1 gt_j`` and ``X = log(r)`` (in registers)."""
    slot = lk.load_pose(slots[j])
    log = lk.Ad_inv_apply_t(slot, X)
    s = 0.0
    for k in range(6):
        s += log[k] * log[k]
    out[0] += math.sqrt(s)
    # the position of gbar_j^-1 rel gbar_j: the translation columns of the two products alone
    t0 = r[0] * slot[9] + r[1] * slot[10] + r[2] * slot[11] + r[9]
    t1 = r[3] * slot[9] + r[4] * slot[10] + r[5] * slot[11] + r[10]
    t2 = r[6] * slot[9] + r[7] * slot[10] + r[8] * slot[11] + r[11]
    inv = lk.load_pose(slots_inv[j])
    e0 = inv[0] * t0 + inv[1] * t1 + inv[2] * t2 + inv[9]
    e1 = inv[3] * t0 + inv[4] * t1 + inv[5] * t2 + inv[10]
    e2 = inv[6] * t0 + inv[7] * t1 + inv[8] * t2 + inv[11]
    out[1] += math.sqrt(e0**2 + e1**2 + e2**2)
    g_ij = lk.se3_compose_t(lk.se3_inv_t(lk.load_pose(pose[i])), lk.load_pose(pose[j]))
    moved = lk.Ad_inv_apply_t(g_ij, lk.load6(twist[i]))
    s = 0.0
    for k in range(6):
        s += (twist[j, k] - moved[k]) ** 2
    out[2] += math.sqrt(s)


@noalloc_kernel  # called, not inlined, as pair_errors_into
def nearest_pair_errors_into(pose, twist, slots, slots_inv, chosen, rel, X, out):
    """:func:`pair_errors_into` over the pairs some AUV observes (``chosen (N, k)``: each AUV's
    nearest neighbours, -1 pads; ``rel``, ``X (N, k, ...)``: ``gt_i^-1 gt_k`` and its log for each),
    each pair once: the fleet's errors at a cost that grows with ``N k``, not ``N^2`` (design section
    21). When every AUV observes every other, the pairs are every pair."""
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    n, k = chosen.shape
    for i in range(n):
        for s in range(k):
            j = chosen[i, s]
            if j < 0:
                continue
            if i < j:
                _add_pair_errors(
                    pose, twist, slots, slots_inv, i, j, lk.load_pose(rel[i, s]), lk.load6(X[i, s]), out
                )
                continue
            seen_back = False  # counted from j's side?
            for q in range(k):
                seen_back |= chosen[j, q] == i
            if not seen_back:  # gt_j^-1 gt_i is the inverse of what i holds, its log the negative
                r = lk.se3_inv_t(lk.load_pose(rel[i, s]))
                x = lk.load6(X[i, s])
                _add_pair_errors(
                    pose, twist, slots, slots_inv, j, i, r, (-x[0], -x[1], -x[2], -x[3], -x[4], -x[5]), out
                )


@element_kernel
def fleet_errors_into(pose, twist, slots, slots_inv, pair_i, pair_j, present, out, work):
    """:func:`pair_errors_into` from the poses ``(N, 4, 4)`` and twists ``(N, 6)`` alone; ``slots`` and
    ``slots_inv (N, 4, 4)`` are the formation's ``gbar_i`` and their inverses; ``work`` from
    :func:`fleet_errors_work`."""
    gt, xit, rel, X = work
    pair_states_into(pose, twist, slots, slots_inv, pair_i, pair_j, gt, xit, rel, X)
    pair_errors_into(pose, twist, slots, slots_inv, pair_i, pair_j, rel, X, present, out)


@kernel
def fleet_errors_work(n_auvs):
    """Scratch of :func:`fleet_errors_into` for ``n_auvs`` AUVs: the pair states (allocated once per
    batch, not per instant)."""
    n_pairs = n_auvs * (n_auvs - 1) // 2
    return (
        np.empty((n_auvs, 4, 4)),
        np.empty((n_auvs, 6)),
        np.empty((n_pairs, 4, 4)),
        np.empty((n_pairs, 6)),
    )


@kernel
def _fleet_errors_loop(pose, twist, slots, slots_inv, pair_i, pair_j, present, out):
    work = fleet_errors_work(pose.shape[1])
    for s in range(pose.shape[0]):
        fleet_errors_into(pose[s], twist[s], slots, slots_inv, pair_i, pair_j, present[s], out[s], work)


def pair_slots_inverse(slots) -> np.ndarray:
    """``gbar_ij^-1 = gbar_j^-1 gbar_i`` for the pairs ``i < j``: ``(P, 4, 4)``."""
    slots = np.asarray(slots, dtype=np.float64)
    i, j = pairs(slots.shape[0])
    return np.ascontiguousarray(lie.se3_inv(slots[j]) @ slots[i])


def _fleet_errors(pose, twist, slots, present=None) -> np.ndarray:
    """``(..., 3)``: :func:`fleet_errors_into` over any leading axes; ``present (..., N)`` bool, the
    AUVs still in the fleet (all by default)."""
    pose = np.asarray(pose, dtype=np.float64)
    n = pose.shape[-3]
    if present is None:
        present = np.ones(pose.shape[:-2], dtype=np.bool_)
    present = np.ascontiguousarray(np.broadcast_to(present, pose.shape[:-2]).reshape(-1, n), dtype=np.bool_)
    twist = np.zeros(pose.shape[:-2] + (6,)) if twist is None else np.asarray(twist, dtype=np.float64)
    i, j = pairs(n)
    # a writable copy: a read-only array (a scenario's) is another signature, compiled again
    slots = np.tile(np.eye(4), (n, 1, 1)) if slots is None else np.array(slots, dtype=np.float64)
    flat_pose = np.ascontiguousarray(pose.reshape(-1, n, 4, 4))
    flat_twist = np.ascontiguousarray(twist.reshape(-1, n, 6))
    out = np.empty((flat_pose.shape[0], 3))
    slots_inv = np.ascontiguousarray(lie.se3_inv(slots))
    _fleet_errors_loop(flat_pose, flat_twist, slots, slots_inv, i, j, present, out)
    return out.reshape(pose.shape[:-3] + (3,))


def formation_error(pose, slots, present=None) -> tuple[np.ndarray, np.ndarray]:
    """``(sum_{i<j} |log(gbar_ij^-1 g_i^-1 g_j)|, the same for the position part in m)``, shape ``(...)``,
    over the pairs of AUVs ``present (..., N)`` (all by default)."""
    e = _fleet_errors(pose, None, slots, present)
    return e[..., 0], e[..., 1]


def velocity_consensus_error(pose, twist) -> np.ndarray:
    """``sum_{i<j} |xi_j - Ad(g_ij^-1) xi_i|``, shape ``(...)``: zero when the fleet moves as one body."""
    return _fleet_errors(pose, twist, None)[..., 2]


def inertial_velocity(pose, twist) -> np.ndarray:
    """``R v``: each AUV's translational velocity in the inertial frame, ``(..., N, 3)``."""
    return np.einsum("...ij,...j->...i", np.asarray(pose)[..., :3, :3], np.asarray(twist)[..., 3:])


def clearances(pose, obstacle_center, obstacle_radius) -> np.ndarray:
    """3D clearance ``(T, N, K)`` of each AUV to each obstacle's surface over a rollout."""
    pose = np.asarray(pose)
    centers = np.asarray(obstacle_center)
    if centers.shape[-2] == 0:
        return np.full(pose.shape[:-2] + (0,), np.inf)
    return np.stack(
        [_clearance(pose[s, :, :3, 3], centers[s], obstacle_radius) for s in range(pose.shape[0])]
    )


def time_to_formation(t, error, tolerance: float = FORMATION_TOLERANCE) -> float:
    """First time after which ``error`` stays below ``tolerance``; ``nan`` if it never settles."""
    t = np.asarray(t)
    above = np.flatnonzero(np.asarray(error) >= tolerance)
    if above.size == 0:
        return float(t[0])
    if above[-1] == len(t) - 1:
        return float("nan")
    return float(t[above[-1] + 1])


def control_effort(t, wrench, max_torque=None, max_force=None) -> dict:
    """Integrals of ``|u|^2`` and ``|tau|^2`` (wrench held over each step), peaks, saturated fraction;
    the limits are ``(3,)`` or one row per AUV ``(N, 3)`` (N m, N)."""
    t = np.asarray(t)
    w = np.asarray(wrench)[:-1]
    dt = np.diff(t)
    force2 = (w[..., 3:] ** 2).sum(-1)
    torque2 = (w[..., :3] ** 2).sum(-1)
    out = {
        "force_squared_integral": float((force2 * dt[:, None]).sum()),
        "torque_squared_integral": float((torque2 * dt[:, None]).sum()),
        "peak_force": float(np.sqrt(force2.max(initial=0.0))),
        "peak_torque": float(np.sqrt(torque2.max(initial=0.0))),
    }
    saturated = np.zeros(w.shape[:-1], dtype=bool)
    if max_torque is not None:
        saturated |= (np.abs(w[..., :3]) >= np.asarray(max_torque) * (1 - 1e-12)).any(-1)
    if max_force is not None:
        saturated |= (np.abs(w[..., 3:]) >= np.asarray(max_force) * (1 - 1e-12)).any(-1)
    out["saturated_fraction"] = float(saturated.mean()) if saturated.size else 0.0
    return out


def charged_errors(t, error, dt: float, horizon: float) -> tuple[np.ndarray, np.ndarray]:
    """``(t, error)`` sampled every ``dt`` up to ``horizon`` (s): an episode that ended early (a collision,
    a divergence) keeps its last error for every sample it did not fly. A failure is charged, never
    dropped: it cannot score better than holding the error it ended with."""
    t = np.asarray(t, dtype=np.float64)
    error = np.asarray(error, dtype=np.float64)
    missing = int(round((horizon - t[-1]) / dt))
    if missing <= 0:
        return t, error
    tail = t[-1] + dt * np.arange(1, missing + 1)
    return np.concatenate([t, tail]), np.concatenate([error, np.full(missing, error[-1])])


def rms_formation_error(t, error) -> float:
    """RMS of the formation error over the samples from :data:`SETTLING_TIME` on (``nan`` if none)."""
    late = np.asarray(t) >= SETTLING_TIME - 1e-9
    return float(np.sqrt(np.mean(np.asarray(error)[late] ** 2))) if late.any() else float("nan")


def episode_metrics(t, error, force, clearance, collided: bool, dt: float, horizon: float) -> dict:
    """The evaluation's per-episode figures, failures charged (:func:`charged_errors`).

    Args:
        t: ``(T,)`` sample times (s) from the reset on, one per control step.
        error: ``(T,)`` formation error (:func:`formation_error`) at those times.
        force: ``(T - 1, N, 3)`` the force each AUV applied over each step (N).
        clearance: ``(T,)`` the fleet's smallest 3D clearance to an obstacle (m).
        collided: whether an AUV collided. dt: control step (s). horizon: the episode's duration (s).

    Returns ``rms_formation_error`` (:func:`rms_formation_error` of the charged series),
    ``time_to_formation`` (:func:`time_to_formation` of it at :data:`FORMATION_TOLERANCE`, the horizon
    when it never settles), ``effort`` (the force's squared integral summed over the AUVs, kN^2 s, as
    :func:`control_effort`: what was flown), ``min_clearance``, ``collisions`` (1 or 0) and ``failed``
    (1 if the episode ended before the horizon).
    """
    t = np.asarray(t, dtype=np.float64)
    failed = t[-1] < horizon - dt / 2
    t_full, e_full = charged_errors(t, error, dt, horizon)
    settled = time_to_formation(t_full, e_full)
    force = np.asarray(force, dtype=np.float64)
    wrench = np.zeros((len(t),) + force.shape[1:-1] + (6,))  # the last sample's wrench is never applied
    wrench[:-1, ..., 3:] = force
    return {
        "rms_formation_error": rms_formation_error(t_full, e_full),
        "time_to_formation": float(horizon) if math.isnan(settled) else settled,
        "effort": control_effort(t, wrench)["force_squared_integral"] / 1e6,
        "min_clearance": float(np.min(clearance)),
        "collisions": float(bool(collided)),
        "failed": float(failed),
    }


def chattering(active) -> np.ndarray:
    """On/off switches of each AUV's gyroscopic term: ``(T, N) bool -> (N,) int``."""
    a = np.asarray(active, dtype=np.int8)
    return np.abs(np.diff(a, axis=0)).sum(axis=0)


def rollout_metrics(rollout) -> dict:
    """The metrics of design section 10 for a rollout, JSON-ready; over the AUVs present at each sample
    when some leave (design section 20), with how the fleet re-formed after each departure."""
    scn = rollout.scenario
    n = scn.n_auvs
    present = getattr(rollout, "present", None)
    here = np.ones(rollout.t.shape + (n,), dtype=bool) if present is None else np.asarray(present, bool)
    err, err_m = formation_error(rollout.pose, scn.formation.slots, here)
    vel_err = _fleet_errors(rollout.pose, rollout.twist, None, here)[..., 2]
    clr = clearances(rollout.pose, rollout.obstacle_center, rollout.obstacle_radius)
    clr = np.where(here[..., None], clr, np.inf)  # an AUV that has left touches nothing
    v = inertial_velocity(rollout.pose, rollout.twist)
    i, j = pairs(n)
    x = rollout.pose[..., :3, 3]
    dist = np.linalg.norm(x[:, i] - x[:, j], axis=-1)
    in_episode = rollout.twin_active | rollout.avoiding
    first = np.flatnonzero(in_episode.any(axis=1))
    r_s = scn.controller.safety_radius
    gap = auv_gaps(x, r_s)  # (T, N, N) between safety spheres; see auv_env.world.obstacles
    gap = np.where(here[:, :, None] & here[:, None, :], gap, np.inf)
    hit_obstacle = (clr < r_s).any(axis=(0, 2))  # per AUV, at any sample
    hit_auv = (gap < 0).any(axis=(0, 2))
    collided = hit_obstacle | hit_auv
    out = {
        "scenario": scn.name,
        "policy": rollout.policy,
        "duration": float(rollout.t[-1]),
        "n_auvs": n,
        "formation_error_final": float(err[-1]),
        "formation_error_final_m": float(err_m[-1]),
        "formation_error_max_after_formation": float(err[rollout.t >= SETTLING_TIME].max(initial=0.0)),
        "time_to_formation": time_to_formation(rollout.t, err),
        "formation_tolerance": FORMATION_TOLERANCE,
        "velocity_consensus_error_final": float(vel_err[-1]),
        "pairwise_distance_final": {f"{a}-{b}": float(d) for a, b, d in zip(i, j, dist[-1], strict=True)},
        "desired_pairwise_distance": {
            f"{a}-{b}": float(np.linalg.norm(scn.formation.slots[a, :3, 3] - scn.formation.slots[b, :3, 3]))
            for a, b in zip(i, j, strict=True)
        },
        "mean_velocity_initial": v[0].mean(axis=0).tolist(),
        # the sample before the first avoidance; the initial one when avoidance starts at once
        "velocity_before_first_avoidance": (v[max(first[0] - 1, 0)] if first.size else v[-1]).tolist(),
        "first_avoidance_time": float(rollout.t[first[0]]) if first.size else None,
        "velocity_final": v[-1].tolist(),
        "min_clearance": float(clr.min(initial=np.inf)),
        "min_clearance_per_auv": clr.min(axis=(0, 2), initial=np.inf).tolist(),
        "safety_radius": r_s,
        "min_auv_gap": float(gap.min(initial=np.inf)),
        "collisions": int(collided.sum()),
        "obstacle_collisions": int(hit_obstacle.sum()),
        "auv_collisions": int(hit_auv.sum()),
        "avoiding_auvs": np.flatnonzero(rollout.avoiding.any(axis=0)).tolist(),
        "chattering_switches": chattering(rollout.avoiding).tolist(),
        "avoidance_episodes": {
            str(a): _episodes(rollout.t, in_episode[:, a]) for a in range(n) if in_episode[:, a].any()
        },
        # each AUV at its own vehicle's limits (inf where it has none: never saturated)
        "control_effort": control_effort(
            rollout.t, rollout.wrench, scn.saturations[:, :3], scn.saturations[:, 3:]
        ),
        "departures": departures(rollout.t, rollout.pose, scn.formation.slots, here),
    }
    return out


def departures(t, pose, slots, present) -> list[dict]:
    """How the fleet re-formed after each AUV left (design section 20), one entry per departure in
    time order: ``auv``; ``t`` (s), the first sample without it; ``level``, the remaining AUVs' formation
    error (over their pairs) at the sample before, floored at :data:`FORMATION_TOLERANCE`;
    ``peak_excess``, how far above that level their error rose afterwards; ``reformation_time`` (s),
    from the departure to the first sample at or below the level after it rose above it (0 if it never
    did, ``None`` if it never came back)."""
    t = np.asarray(t)
    present = np.asarray(present, dtype=bool)
    out = []
    for s, i in zip(*np.nonzero(present[:-1] & ~present[1:]), strict=True):
        s = int(s) + 1  # the first sample without it
        remaining = present[s]
        error = formation_error(pose[s - 1 :], slots, remaining)[0]  # from the sample before, on
        level = max(float(error[0]), FORMATION_TOLERANCE)
        after = error[1:]
        above = np.flatnonzero(after > level)
        if not above.size:
            back = 0.0
        else:
            below = np.flatnonzero(after[above[0] :] <= level)
            back = float(t[s + above[0] + below[0]] - t[s]) if below.size else None
        out.append(
            {
                "auv": int(i),
                "t": float(t[s]),
                "level": level,
                "peak_excess": float(max(after.max(initial=level) - level, 0.0)),
                "reformation_time": back,
            }
        )
    return out


def _episodes(t, flag) -> list[list[float]]:
    """``[start, end]`` times of the runs where ``flag`` is set."""
    f = np.concatenate([[0], np.asarray(flag, dtype=np.int8), [0]])
    starts = np.flatnonzero(np.diff(f) == 1)
    ends = np.flatnonzero(np.diff(f) == -1) - 1
    return [[float(t[s]), float(t[e])] for s, e in zip(starts, ends, strict=True)]
