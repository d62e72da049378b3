"""The paper's consensus formation law on SE(3) (eq. 24-34, signs restored; design section 6).

Transformed ("formation-frame") system: ``gt_i = g_i gbar_i^-1``, ``xit_i = Ad(gbar_i) xi_i``. For each
neighbour ``k`` of ``i``:

    gt_ik = gt_i^-1 gt_k,   X_ik = log(gt_ik),   e_ik = Ad(gt_ik) xit_k - xit_i
    w_i   = sum_k abar_ik (k1 X_ik + k2 e_ik + c_b [xit_i, -e_ik])      transformed acceleration
    a_i   = Ad(gbar_i^-1) w_i                                            body acceleration
    phi_i = I a_i - ad(xi_i)^T I xi_i + D(xi_i) xi_i                      feedback-linearising wrench

An agent reads only the neighbours with ``abar_ik > 0``: the law is decentralised in information.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from auv_env.dynamics.rigid_body import inverse_dynamics_into
from auv_env.jit import element_kernel, kernel, noalloc_kernel
from auv_env.lie import kernels as lk
from auv_env.world.relative import relative_state_into, transformed_into

__all__ = [
    "ConsensusGains",
    "ConsensusOutputs",
    "FormationArrays",
    "ModelArrays",
    "consensus_batch",
    "consensus_work",
]


@noalloc_kernel  # compiled once and called: inlined at its three call sites it tripled the compile time
def _accumulate_pair(gt_i_inv, xit_i, gt_k, xit_k, weight, k1, k2, c_b, rel_pose, X, e, bracket, w_out):
    relative_state_into(gt_i_inv, xit_i, gt_k, xit_k, rel_pose, X, e)
    for j in range(6):
        e[j] = -e[j]
    lk.bracket_into(xit_i, e, bracket)  # [xit_i, -e_ik]
    for j in range(6):
        w_out[j] += weight * (k1 * X[j] - k2 * e[j] + c_b * bracket[j])


@element_kernel
def _neighbour_sum(a, gt, xit, weights, k1, k2, c_b, gt_self_inv, rel_pose, X, e, bracket, w):
    """``w += sum_k abar_ak (k1 X_ak + k2 e_ak + c_b [xit_a, -e_ak])`` over the representatives."""
    lk.se3_inv_into(gt[a], gt_self_inv)
    for k in range(gt.shape[0]):
        if weights[a, k] > 0.0:
            _accumulate_pair(
                gt_self_inv, xit[a], gt[k], xit[k], weights[a, k], k1, k2, c_b, rel_pose, X, e, bracket, w
            )


class FormationArrays(NamedTuple):
    """The formation as the law reads it: ``slots (N, 4, 4)`` (``gbar_i``), their inverses, and the
    normalised adjacency ``weights (N, N)`` (``abar_ik``)."""

    slots: np.ndarray
    slots_inv: np.ndarray
    weights: np.ndarray


class ConsensusGains(NamedTuple):
    """``k1`` (1/s^2), ``k2`` (1/s) and the bracket term's weight ``c_b`` (design section 6)."""

    k1: float
    k2: float
    bracket_weight: float


class ModelArrays(NamedTuple):
    """The vehicle model the law inverts: generalised inertia ``(6, 6)``, linear damping ``(6, 6)`` and
    quadratic damping ``(6,)`` (body frame, twist order ``(Omega, v)``)."""

    inertia: np.ndarray
    damping: np.ndarray
    damping_quadratic: np.ndarray


class ConsensusOutputs(NamedTuple):
    """``wrench (E, N, 6)`` of the real AUVs and ``twin_wrench (E, N, 6)`` of their twins (written
    only where a twin is active), body ``(tau, u)`` in N m and N."""

    wrench: np.ndarray
    twin_wrench: np.ndarray


@kernel
def consensus_work(n):
    """Scratch of :func:`consensus_batch` for ``N = n`` AUVs: the representatives' transformed poses
    ``(N, 4, 4)`` and twists ``(N, 6)``, three 4x4 and six 6-vectors, the dynamics' ``(3, 6)``."""
    return np.empty((n, 4, 4)), np.empty((n, 6)), np.empty((3, 4, 4)), np.empty((6, 6)), np.empty((3, 6))


@element_kernel
def _consensus_episode(
    pose, twist, twin_active, twin_pose, twin_twist, formation, gains, extra, model, e, work, out
):
    """Wrenches of episode ``e``'s real AUVs and of their virtual twins (design sections 6 and 8);
    every array has a leading episode axis: ``pose (E, N, 4, 4)``, ``twist (E, N, 6)``, the twins'
    ``(E, N, ...)``, ``extra (E, N, 6)``; ``out`` is :class:`ConsensusOutputs`, ``work`` from
    :func:`consensus_work`.

    Agent ``k`` is represented to its neighbours by its twin while ``twin_active[e, k]``. A real AUV
    with an active twin tracks the twin alone (weight 1, same slot); every other real AUV and every
    twin follows the consensus law over its neighbours' representatives. ``extra`` (the gyroscopic
    term) is added to the real AUVs' body accelerations only.
    """
    slots, slots_inv, weights = formation
    k1, k2, c_b = gains
    inertia, damping, damping_quad = model
    n = pose.shape[1]
    gt, xit, mats, vecs, dynamics_work = work  # gt, xit: representatives (twin if active, else real)
    for a in range(n):
        rep_pose = twin_pose[e, a] if twin_active[e, a] else pose[e, a]
        rep_twist = twin_twist[e, a] if twin_active[e, a] else twist[e, a]
        transformed_into(rep_pose, rep_twist, slots[a], slots_inv[a], gt[a], xit[a])
    gt_self = mats[0]
    gt_self_inv = mats[1]
    rel_pose = mats[2]
    xit_self = vecs[0]
    X = vecs[1]
    err = vecs[2]
    bracket = vecs[3]
    w = vecs[4]
    acc = vecs[5]
    for a in range(n):
        # role 0: the real AUV; role 1: its twin, if any (the consensus law over the neighbours'
        # representatives, no avoidance). One loop body, so each formula is compiled once.
        for role in range(2):
            if role == 1 and not twin_active[e, a]:
                break
            for j in range(6):
                w[j] = 0.0
            if role == 0 and twin_active[e, a]:  # the real AUV tracks its twin alone
                transformed_into(pose[e, a], twist[e, a], slots[a], slots_inv[a], gt_self, xit_self)
                lk.se3_inv_into(gt_self, gt_self_inv)
                _accumulate_pair(
                    gt_self_inv, xit_self, gt[a], xit[a], 1.0, k1, k2, c_b, rel_pose, X, err, bracket, w
                )
            else:
                _neighbour_sum(a, gt, xit, weights, k1, k2, c_b, gt_self_inv, rel_pose, X, err, bracket, w)
            lk.Ad_inv_apply_into(slots[a], w, acc)
            if role == 0:
                for j in range(6):
                    acc[j] += extra[e, a, j]
            xi = twist[e, a] if role == 0 else twin_twist[e, a]
            wrench = out.wrench[e, a] if role == 0 else out.twin_wrench[e, a]
            inverse_dynamics_into(xi, acc, inertia, damping, damping_quad, dynamics_work, wrench)


@noalloc_kernel
def _consensus_range(
    pose, twist, twin_active, twin_pose, twin_twist, formation, gains, extra, model, work, out
):
    for e in range(pose.shape[0]):
        _consensus_episode(
            pose, twist, twin_active, twin_pose, twin_twist, formation, gains, extra, model, e, work, out
        )


@kernel
def consensus_batch(pose, twist, twin_active, twin_pose, twin_twist, formation, gains, extra, model, out):
    """The consensus law's wrenches (:func:`_consensus_episode`) for every episode, in one compiled
    call with one scratch and no reference counts (see :mod:`auv_env.jit`)."""
    work = consensus_work(pose.shape[1])
    twins = (twin_active, twin_pose, twin_twist)
    _consensus_range(pose, twist, *twins, formation, gains, extra, model, work, out)
