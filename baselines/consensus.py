"""The paper's consensus formation law on SE(3) (eq. 24-34, signs restored; design section 6).

Transformed ("formation-frame") system: ``gt_i = g_i gbar_i^-1``, ``xit_i = Ad(gbar_i) xi_i``. For each
neighbour ``k`` of ``i``:

    gt_ik = gt_i^-1 gt_k,   X_ik = log(gt_ik),   e_ik = Ad(gt_ik) xit_k - xit_i   (once per pair:
                                                           X_ki = -X_ik, Ad(gt_ki) = Ad(gt_ik)^-1)
    w_i   = sum_k abar_ik (k1 X_ik + k2 e_ik + c_b [xit_i, -e_ik])      transformed acceleration
    a_i   = Ad(gbar_i^-1) w_i                                            body acceleration
    phi_i = I a_i - ad(xi_i)^T I xi_i + D(xi_i) xi_i                      feedback-linearising wrench

An agent reads only the neighbours with ``abar_ik > 0``: the law is decentralised in information.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from auv_env.dynamics.rigid_body import inverse_dynamics_into
from auv_env.jit import element_kernel, noalloc_kernel
from auv_env.lie import kernels as lk
from auv_env.world.relative import (
    heard_from_into,
    heard_relative_into,
    pair_states_into,
    pair_table,
    seen_from_into,
    viewer_t,
)

__all__ = [
    "ConsensusGains",
    "ConsensusOutputs",
    "FormationArrays",
    "ModelArrays",
    "consensus_batch",
    "consensus_heard_batch",
    "consensus_work",
]


@element_kernel
def _accumulate_pair(X, e, xit_i, weight, k1, k2, c_b, bracket, w_out):
    """``w += abar_ik (k1 X_ik + k2 e_ik + c_b [xit_i, -e_ik])``; negates ``e`` in place."""
    for j in range(6):
        e[j] = -e[j]
    lk.bracket_into(xit_i, e, bracket)  # [xit_i, -e_ik]
    for j in range(6):
        w_out[j] += weight * (k1 * X[j] - k2 * e[j] + c_b * bracket[j])


class FormationArrays(NamedTuple):
    """The formation as the law reads it: ``slots (N, 4, 4)`` (``gbar_i``), their inverses, the
    normalised adjacency ``weights (W, N, N)`` (``abar_ik``: one for every episode, ``W = 1``, or one
    per episode over the AUVs each has left, ``W = E``: design section 20), and the pairs ``i < j``
    (``pair_i``, ``pair_j (P,)``, numbered by ``pair_index (N, N)``) whose relative states are taken
    once each."""

    slots: np.ndarray
    slots_inv: np.ndarray
    weights: np.ndarray
    pair_i: np.ndarray
    pair_j: np.ndarray
    pair_index: np.ndarray


class ConsensusGains(NamedTuple):
    """``k1`` (1/s^2), ``k2`` (1/s) and the bracket term's weight ``c_b`` (design section 6)."""

    k1: float
    k2: float
    bracket_weight: float


class ModelArrays(NamedTuple):
    """Each AUV's vehicle model the law inverts: generalised inertia ``(N, 6, 6)``, linear damping
    ``(N, 6, 6)`` and quadratic damping ``(N, 6)`` (body frame, twist order ``(Omega, v)``)."""

    inertia: np.ndarray
    damping: np.ndarray
    damping_quadratic: np.ndarray

    @classmethod
    def of(cls, models) -> ModelArrays:
        """The arrays of one :class:`~auv_env.dynamics.VehicleParams` per AUV, in AUV order."""
        return cls(
            np.array([m.generalised_inertia for m in models]), np.array([m.damping for m in models]),
            np.array([m.damping_quadratic for m in models]),
        )  # fmt: skip


class ConsensusOutputs(NamedTuple):
    """``wrench (E, N, 6)`` of the real AUVs and ``twin_wrench (E, N, 6)`` of their twins (written
    only where a twin is active), body ``(tau, u)`` in N m and N."""

    wrench: np.ndarray
    twin_wrench: np.ndarray


def consensus_work(n: int) -> tuple:
    """Scratch of :func:`consensus_batch` for ``N = n`` AUVs, allocated once by its caller and reused:
    the representatives' poses and twists, their transformed system and pair states, the same for one
    AUV and its twin (a system of two), and vectors for the law."""
    n_pairs = n * (n - 1) // 2
    return (
        (np.empty((n, 4, 4)), np.empty((n, 6)), np.empty((n, 4, 4)), np.empty((n, 6))),
        (np.empty((n_pairs, 4, 4)), np.empty((n_pairs, 6))),
        (np.empty((2, 4, 4)), np.empty((2, 6)), np.empty((2, 4, 4)), np.empty((2, 4, 4))),
        (np.empty((2, 4, 4)), np.empty((2, 6)), np.empty((1, 4, 4)), np.empty((1, 6))),
        pair_table(2),
        np.empty((5, 6)),
    )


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
    slots, slots_inv, all_weights, pair_i, pair_j, pair_index = formation
    weights = all_weights[0] if all_weights.shape[0] == 1 else all_weights[e]
    k1, k2, c_b = gains
    inertia, damping, damping_quad = model
    n = pose.shape[1]
    (rep_pose, rep_twist, gt, xit), (rel, X_pairs), duo, duo_states, duo_pairs, vecs = work
    duo_pose, duo_twist, duo_slots, duo_slots_inv = duo
    duo_gt, duo_xit, duo_rel, duo_X = duo_states
    duo_i, duo_j, duo_index = duo_pairs  # the pair (0, 1)
    for a in range(n):  # the representatives: the twin if active, else the real AUV
        twin = twin_active[e, a]
        for r in range(4):
            for c in range(4):
                rep_pose[a, r, c] = twin_pose[e, a, r, c] if twin else pose[e, a, r, c]
        for j in range(6):
            rep_twist[a, j] = twin_twist[e, a, j] if twin else twist[e, a, j]
    pair_states_into(rep_pose, rep_twist, slots, slots_inv, pair_i, pair_j, gt, xit, rel, X_pairs)
    tables = (pair_index, xit, rel, X_pairs)
    X = vecs[0]
    err = vecs[1]
    bracket = vecs[2]
    w = vecs[3]
    acc = vecs[4]
    for a in range(n):
        # role 0: the real AUV; role 1: its twin, if any (the consensus law over the neighbours'
        # representatives, no avoidance). One loop body, so each formula is compiled once.
        for role in range(2):
            if role == 1 and not twin_active[e, a]:
                break
            for j in range(6):
                w[j] = 0.0
            tracking = role == 0 and twin_active[e, a]
            if tracking:  # the real AUV tracks its twin alone: a system of two
                for r in range(4):
                    for c in range(4):
                        duo_pose[0, r, c] = pose[e, a, r, c]
                        duo_pose[1, r, c] = twin_pose[e, a, r, c]
                        duo_slots[0, r, c] = duo_slots[1, r, c] = slots[a, r, c]
                        duo_slots_inv[0, r, c] = duo_slots_inv[1, r, c] = slots_inv[a, r, c]
                for j in range(6):
                    duo_twist[0, j] = twist[e, a, j]
                    duo_twist[1, j] = twin_twist[e, a, j]
                pair_states_into(
                    duo_pose, duo_twist, duo_slots, duo_slots_inv, duo_i, duo_j, duo_gt, duo_xit, duo_rel,
                    duo_X,
                )  # fmt: skip
            # one site for both cases (each inlined copy costs compile time): the AUV against its twin,
            # agent 1 of the system of two, or against every neighbour's representative
            index, reps, rels, logs = (duo_index, duo_xit, duo_rel, duo_X) if tracking else tables
            me = 0 if tracking else a
            for k in range(1 if tracking else n):
                other = 1 if tracking else k
                weight = 1.0 if tracking else weights[a, k]
                if weight > 0.0:
                    seen_from_into(me, other, index, reps, rels, logs, X, err)
                    _accumulate_pair(X, err, reps[me], weight, k1, k2, c_b, bracket, w)
            lk.Ad_inv_apply_into(slots[a], w, acc)
            if role == 0:
                for j in range(6):
                    acc[j] += extra[e, a, j]
            xi = twist[e, a] if role == 0 else twin_twist[e, a]
            wrench = out.wrench[e, a] if role == 0 else out.twin_wrench[e, a]
            inverse_dynamics_into(xi, acc, inertia[a], damping[a], damping_quad[a], wrench)


@noalloc_kernel
def consensus_batch(
    pose, twist, twin_active, twin_pose, twin_twist, formation, gains, extra, model, work, out
):
    """The consensus law's wrenches (:func:`_consensus_episode`) for every episode, in one compiled
    call; ``work`` from :func:`consensus_work`, reused across calls (no reference counts or
    allocations: see :mod:`auv_env.jit`)."""
    for e in range(pose.shape[0]):
        _consensus_episode(
            pose, twist, twin_active, twin_pose, twin_twist, formation, gains, extra, model, e, work, out
        )


@element_kernel
def _consensus_heard_episode(
    pose, twist, twin_active, twin_pose, twin_twist, rep_pose, rep_twist, rep_known, formation, gains, extra,
    model, e, vecs, out,
):  # fmt: skip
    """:func:`_consensus_episode` when each AUV has its own view (design section 18): AUV ``a`` (and its
    twin) sees neighbour ``k`` as ``rep_pose[e, a, k]``, ``rep_twist[e, a, k]`` where ``rep_known[e, a,
    k]`` (its newest packet, the sender's twin substituted, predicted or held), and not at all
    otherwise: the law runs over the links that delivered, with their weights. ``vecs (6, 6)``."""
    slots, slots_inv = formation[0], formation[1]
    weights = formation[2][0] if formation[2].shape[0] == 1 else formation[2][e]
    k1, k2, c_b = gains
    inertia, damping, damping_quad = model
    n = pose.shape[1]
    X = vecs[0]
    err = vecs[1]
    bracket = vecs[2]
    w = vecs[3]
    acc = vecs[4]
    xit_own = vecs[5]
    for a in range(n):
        for role in range(2):  # the real AUV, then its twin (if any)
            if role == 1 and not twin_active[e, a]:
                break
            for j in range(6):
                w[j] = 0.0
            own_pose = pose[e, a] if role == 0 else twin_pose[e, a]
            own_twist = twist[e, a] if role == 0 else twin_twist[e, a]
            lk.Ad_apply_into(slots[a], own_twist, xit_own)
            if role == 0 and twin_active[e, a]:  # tracks its twin alone (onboard: no packet)
                heard_relative_into(
                    own_pose, own_twist, twin_pose[e, a], twin_twist[e, a], slots[a], slots_inv[a], slots[a],
                    slots_inv[a], X, err,
                )  # fmt: skip
                _accumulate_pair(X, err, xit_own, 1.0, k1, k2, c_b, bracket, w)
            else:
                viewer = viewer_t(own_pose, own_twist, slots[a], slots_inv[a])  # once for its neighbours
                for k in range(n):
                    if weights[a, k] > 0.0 and rep_known[e, a, k]:
                        heard_from_into(
                            viewer, rep_pose[e, a, k], rep_twist[e, a, k], slots[k], slots_inv[k], X, err
                        )
                        _accumulate_pair(X, err, xit_own, weights[a, k], k1, k2, c_b, bracket, w)
            lk.Ad_inv_apply_into(slots[a], w, acc)
            if role == 0:
                for j in range(6):
                    acc[j] += extra[e, a, j]
            wrench = out.wrench[e, a] if role == 0 else out.twin_wrench[e, a]
            inverse_dynamics_into(own_twist, acc, inertia[a], damping[a], damping_quad[a], wrench)


@noalloc_kernel
def consensus_heard_batch(
    pose, twist, twin_active, twin_pose, twin_twist, rep_pose, rep_twist, rep_known, formation, gains, extra,
    model, vecs, out,
):  # fmt: skip
    """:func:`_consensus_heard_episode` for every episode in one compiled call."""
    for e in range(pose.shape[0]):
        _consensus_heard_episode(
            pose, twist, twin_active, twin_pose, twin_twist, rep_pose, rep_twist, rep_known, formation, gains,
            extra, model, e, vecs, out,
        )  # fmt: skip
