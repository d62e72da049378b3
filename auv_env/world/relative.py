"""Formation-frame relative states (design section 6), compiled: shared by the controller and the envs.

Transformed system: ``gt_i = g_i gbar_i^-1``, ``xit_i = Ad(gbar_i) xi_i``. Seen from ``i``, agent ``k`` is
at ``X_ik = log(gt_i^-1 gt_k)`` with relative twist ``e_ik = Ad(gt_ik) xit_k - xit_i``; the formation is
reached exactly when every ``X_ik`` and ``e_ik`` vanishes.

A fleet's relative poses are taken once per pair ``i < j`` (:func:`pair_states_into`): since
``gt_k^-1 gt_i = (gt_i^-1 gt_k)^-1``, ``X_ki = -X_ik`` and ``Ad(gt_ki) = Ad(gt_ik)^-1``, so the other
direction costs no logarithm, which is most of the arithmetic of an observation.
"""

from __future__ import annotations

import numpy as np

from auv_env.jit import element_kernel, noalloc_kernel
from auv_env.lie import kernels as lk

__all__ = [
    "heard_from_into",
    "heard_relative_into",
    "ordered_pair_into",
    "pair_states_into",
    "pair_table",
    "seen_from_into",
    "transformed_into",
    "viewer_t",
]


def pair_table(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(pair_i, pair_j, pair_index)`` of ``n`` agents: the pairs ``i < j`` in row order (``(P,)``
    each) and ``pair_index (n, n)`` holding the pair of ``{i, k}`` (-1 on the diagonal)."""
    pair_i, pair_j = np.triu_indices(n, k=1)
    pair_index = np.full((n, n), -1, dtype=np.int64)
    pair_index[pair_i, pair_j] = pair_index[pair_j, pair_i] = np.arange(len(pair_i))
    return pair_i.astype(np.int64), pair_j.astype(np.int64), pair_index


@element_kernel
def transformed_into(pose, twist, slot, slot_inv, gt_out, xit_out):
    """``gt = g gbar^-1`` and ``xit = Ad(gbar) xi`` for one agent."""
    lk.se3_compose_into(pose, slot_inv, gt_out)
    lk.Ad_apply_into(slot, twist, xit_out)


@noalloc_kernel  # called, not inlined: the metrics and the observation share one compiled copy
def pair_states_into(pose, twist, slots, slots_inv, pair_i, pair_j, gt, xit, rel, X):
    """The transformed system of a fleet and its relative poses, once per pair.

    ``pose (N, 4, 4)``, ``twist (N, 6)``, ``slots``/``slots_inv`` ``(N, 4, 4)``; ``pair_i, pair_j (P,)``
    list the pairs ``i < j``. Writes ``gt (N, 4, 4)``, ``xit (N, 6)``, ``rel[p] = gt_i^-1 gt_j (P, 4, 4)``
    and ``X[p] = log(rel[p]) (P, 6)``.
    """
    for a in range(pose.shape[0]):
        transformed_into(pose[a], twist[a], slots[a], slots_inv[a], gt[a], xit[a])
    for p in range(pair_i.shape[0]):  # in registers from the two poses to the log
        r = lk.se3_compose_t(lk.se3_inv_t(lk.load_pose(gt[pair_i[p]])), lk.load_pose(gt[pair_j[p]]))
        lk.store_pose(r, rel[p])
        lk.store6(lk.se3_log_t(r), X[p])


@element_kernel
def seen_from_into(i, k, pair_index, xit, rel, X, X_out, e_out):
    """``X_ik`` and ``e_ik = Ad(gt_i^-1 gt_k) xit_k - xit_i`` from :func:`pair_states_into`'s pairs;
    ``pair_index (N, N)`` holds the pair of ``{i, k}``."""
    p = pair_index[i, k]
    if i < k:
        for j in range(6):
            X_out[j] = X[p, j]
        lk.Ad_apply_into(rel[p], xit[k], e_out)
    else:  # rel[p] = gt_k^-1 gt_i, the inverse of the pose seen from i
        for j in range(6):
            X_out[j] = -X[p, j]
        lk.Ad_inv_apply_into(rel[p], xit[k], e_out)
    for j in range(6):
        e_out[j] -= xit[i, j]


@element_kernel
def viewer_t(pose, twist, slot, slot_inv):
    """What :func:`heard_from_into` needs of the viewing AUV ``i``, once for all its neighbours:
    ``(gt_i^-1, xit_i)`` as a 12-tuple pose and a 6-tuple twist."""
    gt_inv = lk.se3_inv_t(lk.se3_compose_t(lk.load_pose(pose), lk.load_pose(slot_inv)))
    return gt_inv, lk.Ad_apply_t(lk.load_pose(slot), lk.load6(twist))


@element_kernel
def heard_from_into(viewer, pose_k, twist_k, slot_k, slot_k_inv, X_out, e_out):
    """``X_ik`` and ``e_ik`` as AUV ``i`` (``viewer``, from :func:`viewer_t`) sees them from what it
    knows of ``k`` (a packet: not the pair's shared truth, so nothing is taken once per pair). The same
    formulas as :func:`pair_states_into` and :func:`seen_from_into`, for one ordered pair."""
    gt_i_inv, xit_i = viewer
    gt_k = lk.se3_compose_t(lk.load_pose(pose_k), lk.load_pose(slot_k_inv))
    rel = lk.se3_compose_t(gt_i_inv, gt_k)
    lk.store6(lk.se3_log_t(rel), X_out)
    e = lk.Ad_apply_t(rel, lk.Ad_apply_t(lk.load_pose(slot_k), lk.load6(twist_k)))
    for j in range(6):
        e_out[j] = e[j] - xit_i[j]


@element_kernel
def heard_relative_into(
    pose_i, twist_i, pose_k, twist_k, slot_i, slot_i_inv, slot_k, slot_k_inv, X_out, e_out
):
    """:func:`heard_from_into` for one ordered pair, the viewer taken from its own state (a caller
    with several neighbours per viewer takes :func:`viewer_t` once instead)."""
    heard_from_into(
        viewer_t(pose_i, twist_i, slot_i, slot_i_inv), pose_k, twist_k, slot_k, slot_k_inv, X_out, e_out
    )


@element_kernel
def ordered_pair_into(i, k, gt, xit, rel_out, X_out, e_out):
    """``rel = gt_i^-1 gt_k``, ``X_ik = log(rel)`` and ``e_ik`` for one ordered pair, from the
    transformed system (:func:`transformed_into`'s ``gt``, ``xit``): for an AUV that observes only
    some of the others, where taking every pair once would cost ``N^2`` logarithms."""
    r = lk.se3_compose_t(lk.se3_inv_t(lk.load_pose(gt[i])), lk.load_pose(gt[k]))
    lk.store_pose(r, rel_out)
    lk.store6(lk.se3_log_t(r), X_out)
    e = lk.Ad_apply_t(r, lk.load6(xit[k]))
    for j in range(6):
        e_out[j] = e[j] - xit[i, j]
