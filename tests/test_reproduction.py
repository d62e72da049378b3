"""The paper reproduced: one test per claim of design section 9, each tolerance stated where it is used.

AUV numbers in the claims are the paper's (1-based); array indices are 0-based.
"""

import numpy as np
import pytest

import auv_env
from auv_env.metrics import clearances, inertial_velocity

SCENARIOS = ("formation", "multi_obstacle", "moving_obstacle")


@pytest.fixture(scope="module")
def rollouts():
    return {name: auv_env.simulate(name) for name in SCENARIOS}


def at(rollout, t):
    return int(np.argmin(np.abs(rollout.t - t)))


@pytest.mark.parametrize("name", SCENARIOS)
def test_pairwise_distances_within_1_percent_at_50_s(rollouts, name):
    r = rollouts[name]
    x = r.pose[at(r, 50.0), :, :3, 3]
    d = [np.linalg.norm(x[0] - x[1]), np.linalg.norm(x[0] - x[2]), np.linalg.norm(x[1] - x[2])]
    assert np.allclose(d, [14.142, 14.142, 20.0], rtol=0.01)  # tolerance: 1%


@pytest.mark.parametrize("name", SCENARIOS)
def test_consensus_velocity_within_2_percent_before_avoidance_and_at_50_s(rollouts, name):
    r = rollouts[name]
    v = inertial_velocity(r.pose, r.twist)
    target = np.array([2 / 3, 0, 0])
    episodes = (r.twin_active | r.avoiding).any(axis=1)
    before = np.flatnonzero(episodes)[0] - 1 if episodes.any() else at(r, 50.0)
    assert r.t[before] > 5.0  # the formation had time to form
    for s in (before, at(r, 50.0)):
        # tolerance: 2% of |(2/3, 0, 0)| on every component of every AUV's inertial velocity
        assert np.abs(v[s] - target).max() <= 0.02 * (2 / 3), (r.t[s], v[s])


@pytest.mark.parametrize("name", ("multi_obstacle", "moving_obstacle"))
def test_no_clearance_below_the_safety_radius_ever(rollouts, name):
    r = rollouts[name]
    clr = clearances(r.pose, r.obstacle_center, r.obstacle_radius)
    assert clr.min() > r.scenario.controller.safety_radius  # tolerance: none (strict)


def test_multi_obstacle_avoiders_are_auv3_for_obstacles_1_2_and_auv2_for_obstacle_3(rollouts):
    r = rollouts["multi_obstacle"]
    from baselines import ConsensusGyroPolicy

    # replay the controller to see which obstacle drives each avoidance
    policy = ConsensusGyroPolicy(r.scenario)
    acting = set()
    for s in range(len(r.t) - 1):
        state = auv_env.FleetState(
            r.t[s],
            r.pose[s],
            r.twist[s],
            r.obstacle_center[s],
            r.scenario.obstacles.velocities,
            r.obstacle_radius,
        )
        policy(state)
        for i in np.flatnonzero(policy.diagnostics["avoiding"]):
            acting.add((int(i) + 1, int(policy.diagnostics["obstacle"][i]) + 1))
    assert acting == {(3, 1), (3, 2), (2, 3)}  # (AUV, obstacle), the paper's numbering; exactly these
    assert not r.avoiding[:, 0].any()  # AUV 1 never avoids


def test_moving_obstacle_auv1_avoids_near_19_s_and_auv3_near_34_s(rollouts):
    r = rollouts["moving_obstacle"]
    in_episode = r.twin_active | r.avoiding  # an avoidance episode: from detection until rejoining
    assert in_episode[at(r, 19.0), 0] and in_episode[at(r, 34.0), 2]
    assert not in_episode[:, 1].any() and not r.avoiding[:, 1].any()  # AUV 2 never avoids
    # the gyroscopic turns themselves happen inside those episodes
    assert r.avoiding[:, 0].any() and r.avoiding[:, 2].any()
    assert not r.avoiding[(r.t > 26) & (r.t < 29), :].any()


@pytest.mark.parametrize("name", ("multi_obstacle", "moving_obstacle"))
def test_with_the_twin_the_others_keep_their_mutual_distance_within_1_percent(rollouts, name):
    r = rollouts[name]
    x = r.pose[..., :3, 3]
    desired = {(0, 1): 14.142, (0, 2): 14.142, (1, 2): 20.0}
    in_episode = r.twin_active
    checked = 0
    for s in np.flatnonzero(in_episode.sum(axis=1) == 1):
        avoider = int(np.flatnonzero(in_episode[s])[0])
        a, b = [i for i in range(3) if i != avoider]
        d = np.linalg.norm(x[s, a] - x[s, b])
        assert abs(d - desired[(a, b)]) <= 0.01 * desired[(a, b)], (r.t[s], avoider, d)  # tolerance: 1%
        checked += 1
    assert checked > 50


def test_without_the_twin_one_avoidance_steers_the_whole_formation(rollouts):
    window = {}
    for twin, r in (
        ("on", rollouts["multi_obstacle"]),
        ("off", auv_env.simulate("multi_obstacle", overrides=["controller.virtual_twin=false"])),
    ):
        v = inertial_velocity(r.pose, r.twist)
        during = (r.t > 8) & (r.t < 20)  # AUV 3 avoids obstacle 1 here
        window[twin] = (np.abs(v[during, 0] - [2 / 3, 0, 0]).max(), np.abs(v[-1] - [2 / 3, 0, 0]).max())
    # with the twin AUV 1 is undisturbed (0.2%) and the consensus velocity unchanged (2%) ...
    assert window["on"][0] < 0.002 * 2 / 3 and window["on"][1] < 0.02 * 2 / 3
    # ... without it AUV 1 is dragged along (> 10%) and the formation leaves with another velocity (> 2%)
    assert window["off"][0] > 0.1 * 2 / 3 and window["off"][1] > 0.02 * 2 / 3
