"""The per-agent observation of ``auv_formation_v3``: layout, compiled builder, and an unpacker.

Layout of agent ``i``'s ``float32`` vector, with ``D`` neighbour slots (the largest number of neighbours
any AUV has in the topology) and ``M`` obstacle slots; every quantity is in AUV ``i``'s body frame or its
formation frame, SI units, twists ``(Omega, v)``:

| slice | size | content |
|---|---|---|
| ``own_twist`` | 6 | ``xi_i``, body twist |
| ``neighbours`` | 13 D | per neighbour ``k`` (in index order): ``X_ik`` (6), ``e_ik`` (6), present (1) |
| ``obstacles`` | 5 M | nearest spheres in sensing range: ``d`` (2), relative velocity (2), present (1) |
| ``slot_error`` | 6 | ``sum_k abar_ik X_ik``, the formation-frame error the consensus law acts on |
| ``neighbour_age`` | D | under a ``[communication]`` channel: seconds since each neighbour's held state |

With ``max_neighbours = D`` (design section 21) the ``D`` slots hold each AUV's ``D`` nearest
neighbours present (by the distance between the AUVs' positions), nearest first, whatever the fleet's
size: one layout for every fleet. The slot error and the reward's formation and velocity terms then
run over them, with the formation weights renormalised over them.

``d`` is the in-plane vector to the sphere's section (the controller's avoidance plane, body
coordinates); the relative velocity is the AUV's velocity minus the obstacle's, in that plane.
``X_ik`` and ``e_ik`` are design section 6's relative pose and twist in the transformed system (zero
when ``i`` and ``k`` sit in their slots with equal velocities). Absent slots are zero, ``present = 0``.

Under a channel or a sonar (design section 18) the observation is AUV ``i``'s own view: each
``X_ik``, ``e_ik`` from its own state and the newest packet it holds from ``k`` (a neighbour never heard
from is absent, age 0), and only the spheres its sonar sees, where it sees them.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from auv_env.jit import element_kernel, kernel, noalloc_kernel
from auv_env.lie import kernels as lk
from auv_env.world.obstacles import NO_SECTION, distance3, relative_velocity_component, section_into
from auv_env.world.relative import (
    heard_from_into,
    ordered_pair_into,
    pair_states_into,
    seen_from_into,
    transformed_into,
    viewer_t,
)

__all__ = [
    "ObservationLayout",
    "present_weights_into",
    "build_heard_observations",
    "build_nearest_observations",
    "build_observations",
    "nearest_in_complete_graph_into",
    "present_by_x_into",
    "nearest_neighbours_into",
    "nearest_work",
    "observation_work",
    "relative_states",
    "unpack_observation",
]

NEIGHBOUR_SIZE = 13
OBSTACLE_SIZE = 5


class ObservationLayout(NamedTuple):
    """Sizes and offsets of the observation vector (see the module docstring)."""

    n_neighbours: int
    n_obstacles: int
    ages: bool = False  # a neighbour_age block (under a channel)

    @property
    def size(self) -> int:
        ages = self.n_neighbours if self.ages else 0
        return 6 + NEIGHBOUR_SIZE * self.n_neighbours + OBSTACLE_SIZE * self.n_obstacles + 6 + ages

    @property
    def ages_start(self) -> int:
        return self.slot_error_start + 6

    @property
    def neighbours_start(self) -> int:
        return 6

    @property
    def obstacles_start(self) -> int:
        return 6 + NEIGHBOUR_SIZE * self.n_neighbours

    @property
    def slot_error_start(self) -> int:
        return self.obstacles_start + OBSTACLE_SIZE * self.n_obstacles


def unpack_observation(obs, layout: ObservationLayout) -> dict[str, np.ndarray]:
    """Split an observation ``(..., size)`` into its named parts (views with trailing shapes)."""
    if isinstance(obs, dict):
        raise TypeError(
            "unpack_observation takes one observation array (..., size), not the env's dict of them: "
            "pass obs[agent], or np.stack(list(obs.values()))"
        )
    obs = np.asarray(obs)
    if obs.dtype.kind not in "iuf" or obs.ndim < 1:
        raise TypeError(f"an observation is an array of numbers (..., {layout.size}), got {obs!r:.80}")
    if obs.shape[-1] != layout.size:
        raise ValueError(f"an observation of this layout has {layout.size} entries, got {obs.shape[-1]}")
    batch = obs.shape[:-1]
    nb = obs[..., layout.neighbours_start : layout.obstacles_start].reshape(batch + (layout.n_neighbours, 13))
    ob = obs[..., layout.obstacles_start : layout.slot_error_start].reshape(batch + (layout.n_obstacles, 5))
    parts = {
        "own_twist": obs[..., 0:6],
        "neighbour_X": nb[..., 0:6],
        "neighbour_e": nb[..., 6:12],
        "neighbour_present": nb[..., 12],
        "obstacle_d": ob[..., 0:2],
        "obstacle_relative_velocity": ob[..., 2:4],
        "obstacle_present": ob[..., 4],
        "slot_error": obs[..., layout.slot_error_start : layout.ages_start],
    }
    if layout.ages:
        parts["neighbour_age"] = obs[..., layout.ages_start :]
    return parts


@kernel
def observation_work(n_auvs, n_obstacles):
    """Scratch arrays for :func:`build_observations` with ``n_auvs`` AUVs and ``n_obstacles`` spheres.

    Allocated once per batch (per thread) rather than per call: the allocations cost as much as the
    arithmetic of a 3-AUV observation.
    """
    n_pairs = n_auvs * (n_auvs - 1) // 2
    return (
        np.empty((n_auvs, 4, 4)),  # gt: transformed poses
        np.empty((n_auvs, 6)),  # xit: transformed twists
        np.empty((n_pairs, 4, 4)),  # rel: gt_i^-1 gt_j per pair i < j
        np.empty((n_pairs, 6)),  # X: its log
        np.empty((3, 6)),  # X_ik, e_ik, slot error
        np.empty((2, 3)),  # d in world coordinates, d in the plane
        np.empty(n_obstacles),  # in-plane distances
        np.empty((n_obstacles, 2)),  # in-plane vectors
        np.empty((n_auvs, n_obstacles)),  # 3D distances from each AUV to each sphere's centre (m)
    )


@element_kernel
def present_weights_into(weights, present, out):
    """``out (N, N)``: the formation weights ``abar`` over the AUVs still ``present (N,)``, each present
    AUV's row renormalised over its present neighbours (``abar_ik / sum_present abar_ik'``: the
    consensus over the fleet that remains), the rows of the absent and of an AUV left alone zero."""
    n = weights.shape[0]
    for i in range(n):
        total = 0.0
        for k in range(n):
            out[i, k] = weights[i, k] if (present[i] and present[k]) else 0.0
            total += out[i, k]
        if total > 0.0:
            for k in range(n):
                out[i, k] /= total


@element_kernel
def relative_states(pose, twist, slots, slots_inv, pair_i, pair_j, work, present):
    """Fill ``work``'s transformed system and per-pair relative states (:func:`pair_states_into`);
    :func:`build_observations` and the fleet metrics read them. With an AUV not ``present (N,)``,
    only the pairs of two present AUVs are taken (the others are read by nothing): a fleet of 3 in a
    batch padded to 8 takes 3 logarithms, not 28."""
    gt, xit, rel, X = work[0], work[1], work[2], work[3]
    everyone = True
    for i in range(present.shape[0]):
        everyone &= present[i]
    if everyone:
        pair_states_into(pose, twist, slots, slots_inv, pair_i, pair_j, gt, xit, rel, X)
        return
    _present_pair_states_into(pose, twist, slots, slots_inv, pair_i, pair_j, gt, xit, rel, X, present)


@noalloc_kernel  # called, not inlined: one compiled copy for relative_states' call sites
def _present_pair_states_into(pose, twist, slots, slots_inv, pair_i, pair_j, gt, xit, rel, X, present):
    """:func:`pair_states_into` over the pairs of two ``present`` AUVs only (its arithmetic)."""
    for a in range(pose.shape[0]):
        transformed_into(pose[a], twist[a], slots[a], slots_inv[a], gt[a], xit[a])
    for p in range(pair_i.shape[0]):
        if present[pair_i[p]] and present[pair_j[p]]:
            r = lk.se3_compose_t(lk.se3_inv_t(lk.load_pose(gt[pair_i[p]])), lk.load_pose(gt[pair_j[p]]))
            lk.store_pose(r, rel[p])
            lk.store6(lk.se3_log_t(r), X[p])


@element_kernel
def _obstacle_slots_into(
    row, pose, twist, centers, velocities, radii, axes, sensing_range, n_obstacle_slots, obs_start,
    centre_distance, dist, d_all, d_world, d_plane, seen, sonar, sections=True,
):  # fmt: skip
    """One AUV's obstacle slots in ``row``: the nearest sections within sensing range of ``pose``,
    nearest first; ``centre_distance (K,)`` gets its 3D distance to each centre. With ``sonar`` only the
    spheres with ``seen[k]`` count (``centers`` then being where this AUV's sonar puts them). Without
    ``sections`` only the distances (a pass whose observation nobody reads)."""
    R = pose[0:3, 0:3]
    x = pose[0:3, 3]
    k_count = centers.shape[0]
    for k in range(k_count):
        centre_distance[k] = distance3(x, centers[k])
    if not sections:
        return
    for k in range(k_count):
        # out of range by the 3D clearance, which the in-plane distance is never below
        if (sonar and not seen[k]) or centre_distance[k] - radii[k] > sensing_range:
            dist[k] = math.inf
            continue
        dk, status = section_into(R, x, centers[k], radii[k], axes, d_world, d_plane)
        dist[k] = dk if (status != NO_SECTION and dk <= sensing_range) else math.inf
        d_all[k, 0] = d_plane[0]
        d_all[k, 1] = d_plane[1]
    for m in range(n_obstacle_slots):
        best = -1
        best_d = math.inf
        for k in range(k_count):
            if dist[k] < best_d:
                best = k
                best_d = dist[k]
        if best < 0:
            break
        dist[best] = math.inf
        base = obs_start + 5 * m
        row[base] = d_all[best, 0]
        row[base + 1] = d_all[best, 1]
        for c in range(2):
            row[base + 2 + c] = relative_velocity_component(pose, twist, velocities[best], axes[c])
        row[base + 4] = 1.0


@noalloc_kernel  # called, not inlined: compiled once, not into each observing kernel
def build_heard_observations(
    e, t, pose, twist, know, slots, slots_inv, weights, neighbours, velocities, radii, axes, sensing_range,
    n_obstacle_slots, sonar, ages, out, work, present, obstacles=True,
):  # fmt: skip
    """Fill ``out (N, size)`` with each AUV's own view (design section 18): ``pose``, ``twist (N, ...)``
    what the AUVs perceive of themselves, ``know`` the batch's
    :class:`~auv_env.world.knowledge.Knowledge` (episode ``e``, time ``t``). ``work`` as for
    :func:`build_observations` (its relative-state arrays are not read); ``present (N,)`` as there.

    Without ``obstacles`` the rows already hold :func:`build_observations`' of the same ``pose`` and
    ``twist``, whose obstacle slots are each AUV's own (exact obstacles, no sensing noise): only the
    neighbour slots and the tail are written (the obstacle sections, a third of the work, not twice)."""
    n = pose.shape[0]
    n_slots = neighbours.shape[1]
    _, _, _, _, vecs, points, dist, d_all, centre_distance = work
    X = vecs[0]
    err = vecs[1]
    slot_err = vecs[2]
    obs_start = 6 + 13 * n_slots
    tail = obs_start + 5 * n_obstacle_slots
    for i in range(n):
        row = out[i]
        if obstacles:
            row[:] = 0.0
        if not present[i]:
            continue
        if not obstacles:  # the neighbour slots and the tail are this view's, not the shared truth's
            for m in range(6, obs_start):
                row[m] = 0.0
            for m in range(tail, row.shape[0]):
                row[m] = 0.0
        for j in range(6):
            row[j] = twist[i, j]
            slot_err[j] = 0.0
        viewer = viewer_t(pose[i], twist[i], slots[i], slots_inv[i])  # once for its neighbours
        for s in range(n_slots):
            k = neighbours[i, s]
            if k < 0 or not present[k] or math.isnan(know.stamp[e, i, k]):
                continue
            heard_from_into(viewer, know.pose[e, i, k], know.twist[e, i, k], slots[k], slots_inv[k], X, err)
            base = 6 + 13 * s
            for j in range(6):
                row[base + j] = X[j]
                row[base + 6 + j] = err[j]
                slot_err[j] += weights[i, k] * X[j]
            row[base + 12] = 1.0
            if ages:
                row[tail + 6 + s] = t - know.stamp[e, i, k]
        if obstacles:
            _obstacle_slots_into(
                row, pose[i], twist[i], know.obstacle_center[e, i], velocities, radii, axes, sensing_range,
                n_obstacle_slots, obs_start, centre_distance[i], dist, d_all, points[0], points[1, 0:2],
                know.obstacle_seen[e, i], sonar,
            )  # fmt: skip
        for j in range(6):
            row[tail + j] = slot_err[j]


@element_kernel
def _row_started(
    i, row, pose, twist, centers, present, formation_term, velocity_term, centre_distance, slot_err
):
    """AUV ``i``'s observation ``row`` zeroed with its own twist in, its reward terms and ``slot_err``
    zeroed; returns False for one not ``present``, whose row stays zero (its centre distances taken
    all the same, which the safety reads)."""
    row[:] = 0.0
    formation_term[i] = 0.0
    velocity_term[i] = 0.0
    if not present[i]:
        for k in range(centers.shape[0]):
            centre_distance[i, k] = distance3(pose[i, 0:3, 3], centers[k])
        return False
    for j in range(6):
        row[j] = twist[i, j]
        slot_err[j] = 0.0
    return True


@element_kernel
def build_observations(
    pose,
    twist,
    weights,
    neighbours,
    pair_index,
    centers,
    velocities,
    radii,
    axes,
    sensing_range,
    n_obstacle_slots,
    out,
    formation_term,
    velocity_term,
    work,
    present,
    sections=True,
):
    """Fill ``out (N, size)`` (float32) and the per-agent reward inputs; without ``sections`` the
    obstacle slots stay empty (a pass for the reward and the safety alone: its observation is unread).
    ``present (N,)`` bool: the AUVs still in the fleet (design section 20); an absent AUV's
    row and terms are zero and it is no one's neighbour (``weights`` then renormalised over the present:
    :func:`present_weights_into`).

    ``neighbours (N, D)`` lists each agent's neighbours (-1 pads); ``pair_index (N, N)`` numbers the
    pairs. ``formation_term[i]`` gets ``sum_k abar_ik |X_ik|`` and ``velocity_term[i]``
    ``sum_k abar_ik |e_ik|``. ``work`` comes from :func:`observation_work` ``(N, K)``, filled by
    :func:`relative_states` for this ``pose`` and ``twist``; its last array gets each AUV's distance to
    each sphere's centre, which :func:`~auv_env.world.obstacles.fleet_safety_into` then reads.
    """
    n = pose.shape[0]
    n_slots = neighbours.shape[1]
    _, xit, rel, X_pairs, vecs, points, dist, d_all, centre_distance = work
    X = vecs[0]
    e = vecs[1]
    slot_err = vecs[2]
    d_world = points[0]
    d_plane = points[1, 0:2]
    obs_start = 6 + 13 * n_slots
    for i in range(n):
        row = out[i]
        if not _row_started(i, row, pose, twist, centers, present, formation_term, velocity_term,
                            centre_distance, slot_err):  # fmt: skip
            continue
        f_term = 0.0
        v_term = 0.0
        for s in range(n_slots):
            k = neighbours[i, s]
            if k < 0 or not present[k]:
                continue
            seen_from_into(i, k, pair_index, xit, rel, X_pairs, X, e)
            base = 6 + 13 * s
            nx = 0.0
            ne = 0.0
            for j in range(6):
                row[base + j] = X[j]
                row[base + 6 + j] = e[j]
                slot_err[j] += weights[i, k] * X[j]
                nx += X[j] * X[j]
                ne += e[j] * e[j]
            row[base + 12] = 1.0
            f_term += weights[i, k] * math.sqrt(nx)
            v_term += weights[i, k] * math.sqrt(ne)
        formation_term[i] = f_term
        velocity_term[i] = v_term
        _obstacle_slots_into(
            row, pose[i], twist[i], centers, velocities, radii, axes, sensing_range, n_obstacle_slots,
            obs_start, centre_distance[i], dist, d_all, d_world, d_plane, radii, False, sections,
        )  # fmt: skip
        tail = obs_start + 5 * n_obstacle_slots
        for j in range(6):
            row[tail + j] = slot_err[j]


@kernel
def nearest_work(n_auvs, width, n_slots):
    """Scratch for :func:`build_nearest_observations`: ``n_auvs`` AUVs of at most ``width`` topology
    neighbours each, ``n_slots`` observed."""
    return (
        np.empty((n_auvs, n_slots), dtype=np.int64),  # chosen: each AUV's nearest, -1 pads
        np.empty(n_slots),  # squared distances of one AUV's nearest so far
        np.empty((n_auvs, n_slots, 4, 4)),  # rel: gt_i^-1 gt_k per chosen pair
        np.empty((n_auvs, n_slots, 6)),  # X: its log
        np.empty((n_auvs, 3)),  # positions, and the present sorted by x (present_by_x_into)
        np.empty(n_auvs, dtype=np.int64),
    )


@element_kernel
def _keep_if_nearer(i, k, d2, chosen, dist):
    """Insert ``k`` at squared distance ``d2`` into AUV ``i``'s sorted ``chosen`` (``dist`` theirs) if
    it comes before the last kept in the order (distance, index): the result is the same whatever
    order the candidates come in."""
    last = chosen.shape[1] - 1
    if not (d2 < dist[last] or (d2 == dist[last] and k < chosen[i, last])):
        return
    s = last
    while s > 0 and (d2 < dist[s - 1] or (d2 == dist[s - 1] and k < chosen[i, s - 1])):
        dist[s] = dist[s - 1]
        chosen[i, s] = chosen[i, s - 1]
        s -= 1
    dist[s] = d2
    chosen[i, s] = k


@element_kernel
def nearest_neighbours_into(pose, neighbours, present, chosen, dist):
    """``chosen (N, D)``: each present AUV's ``D`` nearest present neighbours of ``neighbours (N, W)``
    (-1 pads both), by the distance between positions, nearest first, ties to the lower index. One
    pass over the candidates, each kept in order among the few so far (``dist (D,)``)."""
    n, width = neighbours.shape
    for i in range(n):
        for s in range(chosen.shape[1]):
            chosen[i, s] = -1
            dist[s] = math.inf
        if not present[i]:
            continue
        for q in range(width):
            k = neighbours[i, q]
            if k >= 0 and present[k]:
                d2 = (pose[k, 0, 3] - pose[i, 0, 3]) ** 2 + (pose[k, 1, 3] - pose[i, 1, 3]) ** 2
                _keep_if_nearer(i, k, d2 + (pose[k, 2, 3] - pose[i, 2, 3]) ** 2, chosen, dist)


@element_kernel
def _complete(neighbours):
    """Whether the neighbour lists ``(N, W)`` are a complete graph's: every AUV lists ``N - 1``."""
    n, width = neighbours.shape
    if width != n - 1:
        return False
    for i in range(n):
        if neighbours[i, width - 1] < 0:
            return False
    return True


@element_kernel
def present_by_x_into(pose, present, xs, order):
    """The present AUVs sorted by their inertial x: ``order[:m]`` (returns ``m``), ``xs (N, 3)`` every
    AUV's position. A Shell sort (Knuth's gaps ``3g + 1``), since compiled code here allocates nothing;
    ties keep no particular order (what reads it does not depend on one)."""
    n = pose.shape[0]
    m = 0
    for a in range(n):
        for c in range(3):
            xs[a, c] = pose[a, c, 3]
        if present[a]:
            order[m] = a
            m += 1
    gap = 1
    while gap < m // 3:
        gap = 3 * gap + 1
    while gap >= 1:
        for a in range(gap, m):
            held = order[a]
            b = a
            while b >= gap and xs[order[b - gap], 0] > xs[held, 0]:
                order[b] = order[b - gap]
                b -= gap
            order[b] = held
        gap //= 3
    return m


@element_kernel
def nearest_in_complete_graph_into(chosen, dist, xs, order, m):
    """:func:`nearest_neighbours_into` where every AUV neighbours every other, by a sweep along x over
    :func:`present_by_x_into`'s ``order[:m]``: each present AUV visits the others outward from itself
    in x and stops once the gap in x alone exceeds its farthest kept. The same result (the order
    (distance, index) decides, not the visit); a formation of ``N`` spread in the plane visits about
    ``sqrt(N)`` of them per AUV, not ``N - 1``. Absent AUVs' rows are -1."""
    for a in range(chosen.shape[0]):
        for s in range(chosen.shape[1]):
            chosen[a, s] = -1
    last = chosen.shape[1] - 1
    for r in range(m):
        i = order[r]
        for s in range(last + 1):
            dist[s] = math.inf
        lo = r - 1
        hi = r + 1
        while True:
            gap_lo = (xs[i, 0] - xs[order[lo], 0]) ** 2 if lo >= 0 else math.inf
            gap_hi = (xs[order[hi], 0] - xs[i, 0]) ** 2 if hi < m else math.inf
            if gap_lo <= gap_hi:
                k, gap_x = order[lo] if lo >= 0 else -1, gap_lo
                lo -= 1
            else:
                k, gap_x = order[hi], gap_hi
                hi += 1
            if k < 0 or gap_x > dist[last]:  # every one left is at least that far
                break
            d2 = gap_x + (xs[k, 1] - xs[i, 1]) ** 2 + (xs[k, 2] - xs[i, 2]) ** 2
            _keep_if_nearer(i, k, d2, chosen, dist)


@element_kernel
def _slot_of(chosen, k, i):
    """The slot of ``i`` among ``k``'s chosen neighbours, or -1."""
    for q in range(chosen.shape[1]):
        if chosen[k, q] == i:
            return q
    return -1


@element_kernel
def _reversed_pair_into(i, k, rel_ki, X_ki, xit, rel_out, X_out, e_out):
    """``rel_ik``, ``X_ik`` and ``e_ik`` from the pair seen from ``k``: ``rel_ik = rel_ki^-1``,
    ``X_ik = -X_ki`` (the log of an inverse), ``e_ik = Ad(rel_ki)^-1 xit_k - xit_i``."""
    r = lk.load_pose(rel_ki)
    lk.store_pose(lk.se3_inv_t(r), rel_out)
    for j in range(6):
        X_out[j] = -X_ki[j]
    lk.Ad_inv_apply_into(rel_ki, xit[k], e_out)
    for j in range(6):
        e_out[j] -= xit[i, j]


@noalloc_kernel  # called, not inlined: compiled once, not into each observing kernel (its compile time)
def build_nearest_observations(
    pose, twist, slots, slots_inv, weights, neighbours, centers, velocities, radii, axes, sensing_range,
    n_obstacle_slots, out, formation_term, velocity_term, work, near, present, sections=True,
):  # fmt: skip
    """:func:`build_observations` with each AUV's neighbour slots its nearest present neighbours
    (``max_neighbours``, design section 21): ``near`` from :func:`nearest_work`, whose ``chosen``,
    ``rel`` and ``X`` it fills (:func:`~auv_env.metrics.nearest_pair_errors_into` reads them). The
    slot error and the reward terms run over the chosen, ``weights`` (the topology's) renormalised
    over them. Its cost grows with ``N D`` logarithms, not ``N^2``."""
    n = pose.shape[0]
    n_slots = near[0].shape[1]
    gt, xit, _, _, vecs, points, dist, d_all, centre_distance = work
    chosen, spare, rel, X_pairs, xs, order = near
    e = vecs[1]
    slot_err = vecs[2]
    obs_start = 6 + 13 * n_slots
    for a in range(n):
        transformed_into(pose[a], twist[a], slots[a], slots_inv[a], gt[a], xit[a])
    m = present_by_x_into(pose, present, xs, order)  # the safety's sweep reads it too
    if _complete(neighbours):
        nearest_in_complete_graph_into(chosen, spare, xs, order, m)
    else:
        nearest_neighbours_into(pose, neighbours, present, chosen, spare)
    for i in range(n):
        row = out[i]
        if not _row_started(i, row, pose, twist, centers, present, formation_term, velocity_term,
                            centre_distance, slot_err):  # fmt: skip
            continue
        total = 0.0
        for s in range(n_slots):
            if chosen[i, s] >= 0:
                total += weights[i, chosen[i, s]]
        f_term = 0.0
        v_term = 0.0
        for s in range(n_slots):
            k = chosen[i, s]
            if k < 0:
                break
            X = X_pairs[i, s]
            back = _slot_of(chosen, k, i) if k < i else -1
            if back >= 0:  # k took the pair first: its inverse, no logarithm of its own
                _reversed_pair_into(i, k, rel[k, back], X_pairs[k, back], xit, rel[i, s], X, e)
            else:
                ordered_pair_into(i, k, gt, xit, rel[i, s], X, e)
            w = weights[i, k] / total
            base = 6 + 13 * s
            nx = 0.0
            ne = 0.0
            for j in range(6):
                row[base + j] = X[j]
                row[base + 6 + j] = e[j]
                slot_err[j] += w * X[j]
                nx += X[j] * X[j]
                ne += e[j] * e[j]
            row[base + 12] = 1.0
            f_term += w * math.sqrt(nx)
            v_term += w * math.sqrt(ne)
        formation_term[i] = f_term
        velocity_term[i] = v_term
        _obstacle_slots_into(
            row, pose[i], twist[i], centers, velocities, radii, axes, sensing_range, n_obstacle_slots,
            obs_start, centre_distance[i], dist, d_all, points[0], points[1, 0:2], radii, False, sections,
        )  # fmt: skip
        tail = obs_start + 5 * n_obstacle_slots
        for j in range(6):
            row[tail + j] = slot_err[j]
