"""SE(3) beyond the paper's special case: rotated slots, large initial attitudes, spinning starts."""

import numpy as np
import pytest

from auv_env import lie
from auv_env.metrics import formation_error
from auv_env.sim import simulate
from auv_env.world.formation import adjacency_matrix, normalised_adjacency
from auv_env.world.scenario import scenario_from_dict
from baselines.gains import tuned_gains

DT = 0.025  # the long line graphs need k2 up to 20 (slow mode at -1/s), which a 25 ms hold samples well


def random_axis_angle(rng, max_angle):
    axis = rng.normal(size=3)
    return axis / np.linalg.norm(axis) * rng.uniform(0.0, max_angle)


def random_formation(n, topology, seed):
    """Slots with attitudes up to 90 deg; AUVs whose attitude errors relative to the formation are up to
    75 deg each, hence up to 150 deg between any two (the transformed attitudes ``R_i Rbar_i^T``),
    angular velocities of 0.2 rad/s per axis and random positions and velocities."""
    rng = np.random.default_rng(seed)
    slot_rot = [random_axis_angle(rng, np.pi / 2) for _ in range(n)]
    slots = [{"position": (rng.normal(size=3) * 8).tolist(), "rotvec": r.tolist()} for r in slot_rot]
    auvs = []
    for i in range(n):
        R = lie.so3_exp(random_axis_angle(rng, np.deg2rad(75))) @ lie.so3_exp(slot_rot[i])
        auvs.append(
            {
                "position": (rng.normal(size=3) * 8).tolist(),
                "rotvec": lie.so3_log(R).tolist(),
                "twist": np.concatenate([rng.normal(size=3) * 0.2, rng.normal(size=3)]).tolist(),
            }
        )
    k1, k2 = tuned_gains(normalised_adjacency(adjacency_matrix(topology, n)), DT)
    return scenario_from_dict(
        {
            "name": f"{topology}{n}",
            "duration": 60.0,
            "control_dt": DT,
            "physics_dt": DT,
            "formation": {"topology": topology, "slots": slots},
            "auv": auvs,
            "controller": {"k1": k1, "k2": k2},
        }
    )


@pytest.mark.parametrize("topology", ["complete", "ring", "line"])
@pytest.mark.parametrize("n", [3, 4, 5, 6, 7, 8])
def test_formation_converges_within_60_s(n, topology):
    for seed in range(2):
        scn = random_formation(n, topology, seed)
        start = lie.se3_log(
            lie.se3_inv(scn.initial_pose[0] @ lie.se3_inv(scn.formation.slots[0]))
            @ scn.initial_pose[1]
            @ lie.se3_inv(scn.formation.slots[1])
        )
        assert np.linalg.norm(start[:3]) > 0.1  # the start is far from the formation in attitude too
        r = simulate(scn)
        err, err_m = formation_error(r.pose[-1], scn.formation.slots)
        assert err < 1e-6, (n, topology, seed, err)
        assert np.isfinite(r.pose).all()


def test_known_limit_three_auvs_at_120_degrees_stay_there():
    """The log-map consensus has balanced equilibria: three attitudes 120 deg apart about one axis cancel
    each AUV's attitude terms. Such starts (pairwise > 150 deg) do not converge: a limit of the paper's
    law (its Theorem 1 is local for N > 2), kept visible here rather than hidden."""
    axis = np.array([0.0, 0.0, 1.0])
    auvs = [
        {"position": [10.0 * i, 0.0, 0.0], "rotvec": (axis * a).tolist()}
        for i, a in enumerate((0.0, 2 * np.pi / 3, -2 * np.pi / 3))
    ]
    slots = [{"position": [10.0 * i, 0.0, 0.0]} for i in range(3)]
    scn = scenario_from_dict(
        {"name": "balanced", "duration": 30.0, "formation": {"slots": slots}, "auv": auvs}
    )
    r = simulate(scn)
    R = r.pose[-1, :, :3, :3]
    angle = np.linalg.norm(lie.so3_log(R[0].T @ R[1]))
    assert abs(angle - 2 * np.pi / 3) < 1e-6
