"""One safety definition (safety spheres) everywhere, and the action scale per axis."""

import numpy as np
import pytest

import auv_env
from auv_env.env.core import DEFAULT_ACCELERATION_SCALE, DEFAULT_ANGULAR_ACCELERATION_SCALE
from auv_env.metrics import rollout_metrics
from auv_env.world.obstacles import auv_gaps
from auv_env.world.scenario import ScenarioError

R_S = 0.3  # the paper's safety radius, every built-in's


def two_auvs_at(distance: float) -> list[str]:
    return [
        "auv.0.position=[1, 1, -5]",
        f"auv.1.position=[{1 + distance}, 1, -5]",
        "auv.2.position=[0, 5, -5]",
    ]


def test_gaps_are_between_safety_spheres():
    x = np.array([[0.0, 0.0, 0.0], [0.7, 0.0, 0.0], [0.0, 3.0, 0.0]])
    g = auv_gaps(x, R_S)
    assert g[0, 1] == pytest.approx(0.7 - 2 * R_S) and g[1, 0] == g[0, 1]
    assert np.isinf(np.diag(g)).all()
    assert auv_gaps(np.stack([x, x]), R_S).shape == (2, 3, 3)
    with pytest.raises(ValueError, match="positions"):
        auv_gaps(np.zeros((3, 2)), R_S)


@pytest.mark.parametrize("distance, collides", [(0.59, True), (0.61, False)])
def test_env_metrics_and_spawn_check_agree_on_auv_collisions(distance, collides):
    start = two_auvs_at(0.7)  # a valid spawn, then drive AUV 1 towards AUV 0 until the given distance
    env = auv_env.parallel_env(auv_env.load_scenario("formation", start))
    env.reset(seed=0)
    state = env.fleet_state()
    pose = state.pose.copy()
    pose[1, 0, 3] = pose[0, 0, 3] + distance
    env.batch.pose[0], env.batch.twist[0] = pose, 0.0  # place them exactly, at rest
    _, _, terms, _, infos = env.step({a: np.zeros(6, dtype=np.float32) for a in env.possible_agents})
    assert infos["auv_0"]["collision"] is collides and infos["auv_1"]["collision"] is collides
    assert all(terms.values()) is collides
    if collides:
        with pytest.raises(ScenarioError, match="safety spheres"):
            auv_env.load_scenario("formation", two_auvs_at(distance))
    else:
        auv_env.load_scenario("formation", two_auvs_at(distance))


def test_metrics_count_auv_collisions_beside_obstacle_ones():
    scn = auv_env.load_scenario("formation", two_auvs_at(0.65))
    rollout = auv_env.simulate(scn, "none", duration=1.0)
    rollout.pose[1:, 1, :3, 3] = rollout.pose[1:, 0, :3, 3] + [0.5, 0, 0]  # within 2 r_s from t = 0.1 s
    m = rollout_metrics(rollout)
    assert m["auv_collisions"] == 2 and m["obstacle_collisions"] == 0 and m["collisions"] == 2
    assert m["min_auv_gap"] == pytest.approx(0.5 - 2 * R_S)


def test_the_inter_agent_avoidance_reacts_to_the_same_gap():
    from baselines import ConsensusGyroPolicy

    scn = auv_env.load_scenario("formation", ["controller.inter_agent_avoidance=true"])
    policy = ConsensusGyroPolicy(scn)
    x = np.array([[0.0, 0.0, -5.0], [1.0, 0.2, -5.0], [0.0, 30.0, -5.0]])
    pose = np.broadcast_to(np.eye(4), (3, 4, 4)).copy()
    pose[:, :3, 3] = x
    twist = np.zeros((3, 6))
    twist[:, 3] = [1.0, 0.0, 0.0]
    rates = policy._inter_agent_rates(pose, twist)
    gap = auv_gaps(x, R_S)[0, 1]
    assert rates[0] != 0 and abs(rates[0]) == pytest.approx(np.pi * scn.controller.v_max / gap)
    assert rates[2] == 0  # nobody within detection range of the gap


def limits(**axes) -> list[str]:
    return [f"vehicle.{k}={v}" for k, v in axes.items()]


def test_partial_limits_scale_their_axes_and_the_default_the_others():
    scn = auv_env.load_scenario("formation", limits(max_force=[8000, 5000, 5000]))
    scale = auv_env.parallel_env(scn).action_scale
    np.testing.assert_array_equal(scale[3:], [8000, 5000, 5000])
    np.testing.assert_allclose(scale[:3], DEFAULT_ANGULAR_ACCELERATION_SCALE * np.diag(scn.vehicle.inertia))
    scn = auv_env.load_scenario("formation", limits(max_torque=[1000, 4000, 4000]))
    scale = auv_env.parallel_env(scn).action_scale
    np.testing.assert_array_equal(scale[:3], [1000, 4000, 4000])
    np.testing.assert_allclose(scale[3:], DEFAULT_ACCELERATION_SCALE * np.diag(scn.vehicle.mass))


def test_a_user_scale_fills_the_unlimited_axes_and_must_not_contradict_a_limit():
    scn = auv_env.load_scenario("formation", limits(max_force=[8000, 5000, 5000]))
    ok = [10.0, 20.0, 30.0, 8000.0, 5000.0, 5000.0]
    np.testing.assert_array_equal(auv_env.parallel_env(scn, action_scale=ok).action_scale, ok)
    with pytest.raises(ValueError, match=r"max_force\[0\]"):
        auv_env.parallel_env(scn, action_scale=[10.0, 20.0, 30.0, 9000.0, 5000.0, 5000.0])
    with pytest.raises(ValueError, match="conflicts"):
        auv_env.parallel_env("multi_obstacle_disturbed", action_scale=1000.0)
    np.testing.assert_array_equal(auv_env.parallel_env("formation", action_scale=7.0).action_scale, [7.0] * 6)


@pytest.mark.parametrize("bad", [[1, 2, 3], [[1] * 6], "1", [0, 1, 1, 1, 1, 1], [np.nan] * 6])
def test_bad_action_scales_are_named(bad):
    with pytest.raises(ValueError, match="action_scale"):
        auv_env.parallel_env("formation", action_scale=bad)
