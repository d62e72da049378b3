"""Formation-frame relative states (design section 6), compiled: shared by the controller and the envs.

Transformed system: ``gt_i = g_i gbar_i^-1``, ``xit_i = Ad(gbar_i) xi_i``. Seen from ``i``, agent ``k`` is
at ``X_ik = log(gt_i^-1 gt_k)`` with relative twist ``e_ik = Ad(gt_ik) xit_k - xit_i``; the formation is
reached exactly when every ``X_ik`` and ``e_ik`` vanishes.
"""

from __future__ import annotations

from auv_env.jit import element_kernel
from auv_env.lie import kernels as lk

__all__ = ["relative_state_into", "transformed_into"]


@element_kernel
def transformed_into(pose, twist, slot, slot_inv, gt_out, xit_out):
    """``gt = g gbar^-1`` and ``xit = Ad(gbar) xi`` for one agent."""
    lk.se3_compose_into(pose, slot_inv, gt_out)
    lk.Ad_apply_into(slot, twist, xit_out)


@element_kernel
def relative_state_into(gt_i_inv, xit_i, gt_k, xit_k, rel_pose, X_out, e_out):
    """``X_ik = log(gt_i^-1 gt_k)`` and ``e_ik = Ad(gt_ik) xit_k - xit_i``; ``rel_pose`` is scratch (4x4)."""
    lk.se3_compose_into(gt_i_inv, gt_k, rel_pose)
    lk.se3_log_into(rel_pose, X_out)
    lk.Ad_apply_into(rel_pose, xit_k, e_out)
    for j in range(6):
        e_out[j] -= xit_i[j]
