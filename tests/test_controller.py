"""The reference controller: information structure, the linear special case, options, bad input."""

import numpy as np
import pytest

import auv_env
from auv_env import lie
from auv_env.dynamics import body_acceleration
from auv_env.metrics import rollout_metrics
from auv_env.world.scenario import scenario_from_dict
from auv_env.world.state import initial_state
from baselines import ConsensusGyroPolicy
from baselines.gains import linearised_poles, tuned_gains
from baselines.gyroscopic import gyroscopic_rate, inter_agent_direction


def ring_scenario(n=6, obstacles=()):
    rng = np.random.default_rng(0)
    angles = 2 * np.pi * np.arange(n) / n
    slots = [{"position": [8 * np.cos(a), 8 * np.sin(a), 0.0], "rotvec": [0.0, 0.0, a]} for a in angles]
    auvs = [
        {
            "position": (np.array(s["position"]) + rng.normal(size=3)).tolist(),
            "rotvec": (rng.normal(size=3) * 0.3).tolist(),
            "twist": (rng.normal(size=6) * 0.2).tolist(),
        }
        for s in slots
    ]
    return scenario_from_dict(
        {
            "name": "ring",
            "formation": {"topology": "ring", "slots": slots},
            "auv": auvs,
            "obstacle": list(obstacles),
        }
    )


def test_a_command_depends_only_on_neighbours_and_nearby_obstacles():
    far = {"center": [0.0, 0.0, 40.0], "radius": 1.0}
    scn = ring_scenario(obstacles=[far])
    state = initial_state(scn)
    base = ConsensusGyroPolicy(scn)(state)
    # AUV 0 hears 1 and 5 on the ring; change AUV 3's state completely
    pose, twist = state.pose.copy(), state.twist.copy()
    pose[3] = lie.se3_exp(np.array([1.0, -2.0, 0.5, 30.0, -7.0, 4.0]))
    twist[3] = [3.0, -1.0, 2.0, 5.0, 5.0, -5.0]
    # and move the far obstacle (still out of range)
    centers = state.obstacle_center + [[10.0, -5.0, 3.0]]
    moved = ConsensusGyroPolicy(scn)(state._replace(pose=pose, twist=twist, obstacle_center=centers))
    for i in (0, 1, 5):  # not neighbours of 3: untouched to the last bit
        assert np.array_equal(moved[i], base[i])
    for i in (2, 3, 4):  # 3 itself and its neighbours do change
        assert not np.array_equal(moved[i], base[i])


def test_feedback_linearisation_gives_the_desired_acceleration_exactly():
    scn = ring_scenario()
    state = initial_state(scn)
    policy = ConsensusGyroPolicy(scn)
    wrench = policy(state)
    acc = body_acceleration(state.twist, wrench, scn.vehicle)
    # recompute the law of design section 6 directly with the public Lie functions
    slots = scn.formation.slots
    gt = state.pose @ lie.se3_inv(slots)
    xit = lie.Ad_apply(slots, state.twist)
    cfg = scn.controller
    for i in range(scn.n_auvs):
        w = np.zeros(6)
        for k in np.flatnonzero(scn.formation.weights[i]):
            g_ik = lie.se3_inv(gt[i]) @ gt[k]
            e = lie.Ad(g_ik) @ xit[k] - xit[i]
            w += scn.formation.weights[i, k] * (
                cfg.k1 * lie.se3_log(g_ik) + cfg.k2 * e + cfg.bracket_weight * lie.bracket(xit[i], -e)
            )
        assert np.allclose(acc[i], np.linalg.solve(lie.Ad(slots[i]), w), atol=1e-9)


def test_identity_attitudes_reduce_to_linear_consensus_with_conserved_mean_velocity():
    # isotropic mass and no damping: the sampled law is exactly linear consensus, the mean is conserved
    exact = auv_env.simulate(
        "formation",
        duration=20.0,
        overrides=["vehicle.mass=[5454.0, 5454.0, 5454.0]", "vehicle.damping=[0, 0, 0, 0, 0, 0]"],
    )
    v = np.einsum("tnij,tnj->tni", exact.pose[..., :3, :3], exact.twist[..., 3:])
    assert np.abs(v.mean(axis=1) - [2 / 3, 0, 0]).max() < 1e-12
    assert np.abs(exact.pose[:, :, :3, :3] - np.eye(3)).max() < 1e-15
    # the paper's vehicle: the wrench is held over each 0.1 s step while damping and the Munk moment
    # change, so the cancellation is exact only at the samples; the mean drifts by O(dt D / M)
    paper = auv_env.simulate("formation", duration=20.0)
    v = np.einsum("tnij,tnj->tni", paper.pose[..., :3, :3], paper.twist[..., 3:])
    assert np.abs(v.mean(axis=1) - [2 / 3, 0, 0]).max() < 1e-5


def test_default_gains_are_a_critically_damped_double_pole_on_the_papers_graph():
    scn = auv_env.load_scenario("formation")
    poles = linearised_poles(scn.controller.k1, scn.controller.k2, scn.formation.weights)
    assert np.allclose(poles, -1.5)
    assert np.allclose(
        tuned_gains(scn.formation.weights, scn.control_dt), (scn.controller.k1, scn.controller.k2)
    )


def test_gyroscopic_rate_cases():
    # heading at the obstacle, velocity leaning left of d -> turn left (w > 0), magnitude pi V / |d|
    assert np.isclose(gyroscopic_rate([1.0, 0.0], [1.0, 0.1], 1.5, 2.0), np.pi * 2.0)
    assert np.isclose(gyroscopic_rate([1.0, 0.0], [1.0, -0.1], 1.5, 2.0), -np.pi * 2.0)
    assert gyroscopic_rate([1.0, 0.0], [1.0, 0.0], 1.5, 2.0) > 0  # det = 0 turns left
    assert gyroscopic_rate([1.0, 0.0], [-1.0, 0.3], 1.5, 2.0) == 0  # moving away
    assert gyroscopic_rate([2.0, 0.0], [1.0, 0.0], 1.5, 2.0) == 0  # beyond detection
    assert gyroscopic_rate([0.0, 0.0], [0.0, 0.0], 1.5, 2.0) == 0  # no motion, no effect


def test_inter_agent_direction_cases():
    # head-on along x, agent 1 heading slightly left of agent 2: it turns further left (+1, counter-
    # clockwise), away from 2's path; mirrored, it turns right
    assert inter_agent_direction(1.0, 0.0, 1.0, 0.1, -1.0, 0.0) == 1.0
    assert inter_agent_direction(1.0, 0.0, 1.0, -0.1, -1.0, 0.0) == -1.0
    assert inter_agent_direction(1.0, 0.0, -1.0, 0.0, 1.0, 0.0) == 0.0  # moving apart
    assert inter_agent_direction(1.0, 0.0, 1.0, 0.2, 1.0, -0.2) == 1.0


def test_inter_agent_avoidance_keeps_two_crossing_auvs_apart():
    raw = {
        "name": "cross",
        "duration": 20.0,
        "formation": {"slots": [{"position": [0, 0, 0]}, {"position": [0, 0, 1.0]}]},
        "auv": [
            {"position": [-6, 0.05, 0], "twist": [0, 0, 0, 1, 0, 0]},
            {"position": [6, 0, 0], "rotvec": [0, 0, np.pi - 1e-3], "twist": [0, 0, 0, 1, 0, 0]},
        ],
        "controller": {"k1": 1e-4, "k2": 1e-4, "virtual_twin": False},
    }

    def min_gap(on):
        scn = scenario_from_dict({**raw, "controller": {**raw["controller"], "inter_agent_avoidance": on}})
        r = auv_env.simulate(scn)
        return np.linalg.norm(r.pose[:, 0, :3, 3] - r.pose[:, 1, :3, 3], axis=-1).min()

    assert min_gap(False) < 0.2  # nearly a head-on collision without it
    assert min_gap(True) > 2 * 0.3  # safety spheres never touch with it


def test_hysteresis_reduces_chattering_and_relative_velocity_runs():
    plain = auv_env.simulate("multi_obstacle")
    banded = auv_env.simulate(
        "multi_obstacle", overrides=["controller.hysteresis=0.3", "controller.hysteresis_angle=0.2"]
    )
    switches = lambda r: np.abs(np.diff(r.avoiding.astype(int), axis=0)).sum()  # noqa: E731
    assert switches(banded) < 0.6 * switches(plain)
    own = auv_env.simulate("moving_obstacle")
    relative = auv_env.simulate("moving_obstacle", overrides=["controller.obstacle_velocity=relative"])
    assert relative.avoiding.any()
    assert not np.array_equal(relative.pose, own.pose)  # the option changes what the law steers by
    assert rollout_metrics(relative)["min_clearance"] > 0.3  # and it still clears the moving sphere


def test_vertical_plane_avoids_over_or_under():
    horizontal = auv_env.simulate("multi_obstacle")
    r = auv_env.simulate("multi_obstacle", overrides=["controller.avoidance_plane=vertical"])
    assert np.abs(horizontal.pose[:, :, 2, 3] - (-5.0)).max() < 1e-6  # b1-b2 avoidance stays at depth
    z = r.pose[:, :, 2, 3]
    assert np.abs(z - (-5.0)).max() > 0.1  # the avoiding AUVs leave the z = -5 plane
    assert rollout_metrics(r)["min_clearance"] > 0.3 and rollout_metrics(r)["collisions"] == 0


def test_policy_rejects_wrong_shapes():
    scn = auv_env.load_scenario("formation")
    policy = ConsensusGyroPolicy(scn)
    state = initial_state(scn)
    fresh = ConsensusGyroPolicy(scn)(state)
    with pytest.raises(ValueError, match=r"expected poses \(3, 4, 4\)"):
        policy(state._replace(pose=state.pose[:2]))
    assert np.array_equal(policy(state), fresh)  # the rejected call changed nothing


def test_the_gyroscopic_gain_is_bounded_and_has_a_direction_on_the_obstacle():
    v_max, r_s = 2.0, 0.3
    bound = np.pi * v_max / r_s
    assert np.isclose(gyroscopic_rate([1e-9, 0.0], [1.0, 0.1], 1.5, v_max, min_distance=r_s), bound)
    assert np.isclose(gyroscopic_rate([1.0, 0.0], [1.0, 0.1], 1.5, v_max, min_distance=r_s), np.pi * v_max)
    # on the obstacle (d = 0) a moving agent still turns (left, the det = 0 case), at the bounded rate
    assert np.isclose(gyroscopic_rate([0.0, 0.0], [1.0, 0.0], 1.5, v_max, min_distance=r_s), bound)
    assert gyroscopic_rate([0.0, 0.0], [0.0, 0.0], 1.5, v_max, min_distance=r_s) == 0  # no motion, no turn


def test_inside_a_section_circle_the_turn_keeps_its_direction():
    # an AUV heading +x past a sphere's left side: just outside, then (a collision) just inside the circle
    scn = scenario_from_dict(
        {
            "name": "probe",
            "duration": 1.0,
            "formation": {"slots": [{"position": [0, 0, 0]}, {"position": [0, -10, 0]}]},
            "auv": [{"position": [-20, -10, -5]}, {"position": [-20, -20, -5]}],
            "obstacle": [{"center": [5.0, 0.0, -5.0], "radius": 2.0}],
            "controller": {"virtual_twin": False},
        }
    )
    policy = ConsensusGyroPolicy(scn)
    base = initial_state(scn)
    rates = []
    for x in (3.05, 3.2):  # the circle's edge is at x = 5 - sqrt(4 - 0.25) = 3.06 on the line y = 0.5
        pose = base.pose.copy()
        pose[0, :3, 3] = [x, 0.5, -5.0]
        twist = base.twist.copy()
        twist[0, 3] = 1.0
        _, memory = policy.act(base._replace(pose=pose, twist=twist), policy.memory)
        rates.append(memory.gyro_rate[0])
    outside, inside = rates
    assert outside != 0 and inside != 0 and np.sign(inside) == np.sign(outside)
    assert abs(inside) <= np.pi * scn.controller.v_max / scn.controller.safety_radius + 1e-9


def test_the_inter_agent_rate_is_bounded_when_safety_spheres_touch():
    scn = auv_env.load_scenario("formation", ["controller.inter_agent_avoidance=true"])
    policy = ConsensusGyroPolicy(scn)
    state = initial_state(scn)
    pose = state.pose.copy()
    pose[1, :3, 3] = pose[0, :3, 3] + [0.6 + 1e-9, 0.0, 0.0]  # safety spheres all but touching
    twist = state.twist.copy()
    twist[:, 3] = [1.0, -1.0, 0.0]
    rates = policy._inter_agent_rates(pose, twist)
    assert np.abs(rates).max() <= np.pi * scn.controller.v_max / scn.controller.safety_radius + 1e-9
    assert np.abs(rates[:2]).max() > 0


def test_velocity_before_an_avoidance_that_starts_at_once_is_the_initial_one():
    scn = scenario_from_dict(
        {
            "name": "at_once",
            "duration": 2.0,
            "formation": {"slots": [{"position": [0, 0, 0]}, {"position": [0, -10, 0]}]},
            "auv": [{"position": [0.8, 0.2, -5], "twist": [0, 0, 0, 1, 0, 0]}, {"position": [0, -10, -5]}],
            "obstacle": [{"center": [3.0, 0.0, -5.0], "radius": 1.0}],
        }
    )
    rollout = auv_env.simulate(scn)
    assert rollout.avoiding[0].any()  # avoiding from the first sample
    m = rollout_metrics(rollout)
    assert m["first_avoidance_time"] == 0.0
    v0 = rollout_metrics(rollout)["mean_velocity_initial"]
    assert np.allclose(np.mean(m["velocity_before_first_avoidance"], axis=0), v0)


def test_how_the_avoidance_depends_on_the_control_step():
    # design section 7: the paper's law chatters at the detection edge (a sliding mode: about one switch
    # per step there, so the count grows like 1/dt); the hysteresis band removes it, and the count no
    # longer depends on the step. Every run stays collision-free.
    def run(scenario, dt, band):
        extra = ["controller.hysteresis=0.3", "controller.hysteresis_angle=0.2"] if band else []
        r = auv_env.simulate(scenario, overrides=[f"control_dt={dt}", f"physics_dt={dt}", *extra])
        m = rollout_metrics(r)
        assert m["collisions"] == 0 and m["min_clearance"] > 0.3
        return int(np.abs(np.diff(r.avoiding.astype(int), axis=0)).sum()), m["min_clearance"]

    paper = [run("multi_obstacle", dt, False)[0] for dt in (0.1, 0.02)]
    banded = [run("multi_obstacle", dt, True)[0] for dt in (0.1, 0.02)]
    assert paper[1] > 2.5 * paper[0]  # 110 -> 320 switches
    assert max(banded) < 1.3 * min(banded)  # 52 and 58
    # the moving obstacle's clearance converges as the step shrinks; 0.1 s is the coarse outlier
    clearance = [run("moving_obstacle", dt, False)[1] for dt in (0.1, 0.02, 0.01)]
    assert abs(clearance[1] - clearance[2]) < 0.01 < abs(clearance[0] - clearance[2])


def test_the_controller_batched_over_episodes_equals_it_episode_by_episode_bit_for_bit():
    """act_batch over E episodes (their own obstacles, noise and twins) gives every episode exactly the
    wrenches and memories that act gives it alone, step after step."""
    from auv_env.env.batched import BatchedFleet
    from baselines import ControllerMemory

    fleet = BatchedFleet("random_field_disturbed", 6)
    fleet.reset(seeds=11)
    policy = ConsensusGyroPolicy(fleet.scenario)
    batch = ControllerMemory.initial(fleet.n_auvs, fleet.n_episodes)
    alone = [ControllerMemory.initial(fleet.n_auvs) for _ in range(fleet.n_episodes)]
    twins_seen = 0
    for _ in range(150):
        wrench, batch = policy.act_batch(fleet.perceived_states(), batch)
        for e in range(fleet.n_episodes):
            one, alone[e] = policy.act(fleet.perceived_state(e), alone[e])
            np.testing.assert_array_equal(wrench[e], one)
            for got, want in zip(batch, alone[e], strict=True):
                np.testing.assert_array_equal(got[e], want)
        twins_seen += int(batch.twin_active.sum())
        step = fleet.step(np.clip(wrench / fleet.action_scale, -1, 1))
        ended = np.flatnonzero(step.terminated | step.truncated)
        batch = batch.restarted(ended)
        for e in ended:
            alone[e] = ControllerMemory.initial(fleet.n_auvs)
    assert twins_seen > 0  # the twins, their creation and retirement, were exercised


def test_a_batch_of_memories_restarts_only_the_given_episodes():
    from baselines import ControllerMemory

    memory = ControllerMemory.initial(3, 4)
    memory.twin_active[:] = True
    memory.gyro_rate[:] = 0.5
    restarted = memory.restarted(np.array([1, 3]))
    assert restarted.twin_active.tolist() == [[True] * 3, [False] * 3, [True] * 3, [False] * 3]
    assert restarted.gyro_rate[0].tolist() == [0.5] * 3 and restarted.gyro_rate[1].tolist() == [0.0] * 3
    assert memory.twin_active.all()  # the original is untouched
