"""The acoustic channel and the sonar (design section 18): timing to the step, loss statistics, the same
packets in the env and the batch, the sonar's cone, and the controller on each AUV's own view."""

import math

import numpy as np
import pytest

import auv_env
from auv_env.env.batched import BatchedFleet
from auv_env.env.observation import unpack_observation
from auv_env.world.acoustic import Communication, quantise
from auv_env.world.knowledge import FleetViews
from auv_env.world.scenario import ScenarioError, scenario_from_dict
from auv_env.world.sonar import Sonar, sonar_into
from baselines import ConsensusGyroPolicy, ControllerMemory


def pair(distance: float, communication: dict, duration: float = 20.0, **tables) -> auv_env.Scenario:
    """Two AUVs at rest ``distance`` m apart along x, talking over ``communication``."""
    return scenario_from_dict(
        {
            "name": "pair",
            "duration": duration,
            "control_dt": 0.1,
            "physics_dt": 0.1,
            "formation": {
                "topology": "complete",
                "slots": [{"position": [0, 0, 0]}, {"position": [-distance, 0, 0]}],
            },
            "auv": [{"position": [0.0, 0.0, -5.0]}, {"position": [-distance, 0.0, -5.0]}],
            "communication": communication,
            **tables,
        }
    )


def run(fleet: BatchedFleet, steps: int, record):
    """Step ``fleet`` with zero actions, calling ``record(k)`` after reset (k = 0) and each step."""
    out = [record(0)]
    for k in range(1, steps + 1):
        fleet.step(np.zeros((fleet.n_episodes, fleet.n_auvs, 6)))
        out.append(record(k))
    return out


# ---- the table -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "table, key",
    [
        ({"cycle": 0}, "communication.cycle"),
        ({"loss_near": 1.5}, "communication.loss_near"),
        ({"max_range": -1}, "communication.max_range"),
        ({"cycle": 1.0, "slot": 0.6}, "communication.slot"),  # two slots of 0.6 s in a 1 s cycle
        ({"bit_rate": 100.0}, "communication.slot"),  # a 28-byte packet takes 2.24 s: over a 2 s slot
        ({"cycle": 0.12, "max_range": 50.0}, "communication.cycle"),  # under a step plus 0.033 s of flight
        ({"max_packet_bytes": 20}, "communication.max_packet_bytes"),
        ({"near_range": 300.0}, "communication.near_range"),
        ({"bits": 1}, "communication.bits"),
        ({"cycles": 4.0}, "communication.cycles"),
    ],
)
def test_a_bad_communication_table_names_its_key(table, key):
    with pytest.raises(ScenarioError) as err:
        pair(10.0, table)
    assert err.value.key == key, str(err.value)


def test_the_loss_curve_is_the_documented_one():
    ch = Communication(max_range=200.0, near_range=20.0, loss_near=0.1, loss_far=0.5)
    p = ch.loss([0.0, 20.0, 110.0, 200.0, 200.001])
    assert p == pytest.approx([0.1, 0.1, 0.3, 0.5, 1.0])
    assert (Communication(max_range=0.0).loss([0.0, 1.0, 100.0]) == 1.0).all()  # nothing ever delivered


def test_quantisation_is_within_half_a_quantum_and_saturates():
    ch = Communication(bits=12).arrays(2)
    rng = np.random.default_rng(0)
    rotvec = rng.normal(size=(200, 3))
    rotvec *= (np.pi - 1e-6) * rng.uniform(size=(200, 1)) / np.linalg.norm(rotvec, axis=1, keepdims=True)
    pose = auv_env.lie.se3_from_rotvec(rotvec, rng.uniform(-50, 50, size=(200, 3)))
    twist = rng.uniform(-1, 1, size=(200, 6))
    q_pose, q_twist = quantise(pose, twist, ch)
    assert np.abs(q_pose[:, :3, 3] - pose[:, :3, 3]).max() <= ch.quanta[0] / 2 + 1e-12
    assert np.abs(q_twist[:, 3:] - twist[:, 3:]).max() <= ch.quanta[3] / 2 + 1e-12
    turn = auv_env.lie.so3_log(np.einsum("nji,njk->nik", pose[:, :3, :3], q_pose[:, :3, :3]))
    assert np.linalg.norm(turn, axis=1).max() < 2 * ch.quanta[1]  # angles near pi included
    assert np.allclose(np.einsum("nji,njk->nik", q_pose[:, :3, :3], q_pose[:, :3, :3]), np.eye(3), atol=1e-12)
    far, fast = quantise(
        auv_env.lie.se3_from_rotvec(np.zeros((1, 3)), [[5000.0, 0, 0]]), np.full((1, 6), 50.0), ch
    )
    assert far[0, 0, 3] == ch.spans[0] and fast[0, 0] == ch.spans[2] and fast[0, 3] == ch.spans[3]


# ---- timing, to the step -------------------------------------------------------------------------
@pytest.mark.parametrize(
    "sound_speed, bit_rate, usable_step",
    [
        (100.0, 0.0, 1),  # 5 m at 100 m/s: 0.05 s, usable at the next step (t = 0.1)
        (50.0, 0.0, 1),  # 0.1 s exactly: usable at t = 0.1 (at or after its arrival)
        (49.0, 0.0, 2),  # 0.102 s: one step later
        (20.0, 0.0, 3),  # 0.25 s
        (1e6, 2300.0, 1),  # 28 bytes at 2300 bit/s: 0.097 s on air
        (1e6, 2000.0, 2),  # 0.112 s on air
    ],
)
def test_a_packet_is_usable_at_the_first_control_step_after_its_arrival(sound_speed, bit_rate, usable_step):
    comm = {
        "cycle": 2.0,
        "sound_speed": sound_speed,
        "bit_rate": bit_rate,
        "max_range": 10.0,
        "near_range": 5.0,
    }
    comm |= {"loss_near": 0.0, "loss_far": 0.0, "launch_known": False}
    fleet = BatchedFleet(pair(5.0, comm), 1, autoreset=False)
    fleet.reset(seeds=0)
    # AUV 0's slots start at 0, 2, 4 s; AUV 1's at 1, 3, 5 s: AUV 1 first hears of AUV 0 at usable_step
    stamps = run(fleet, 25, lambda k: fleet.knowledge.stamp[0, 1, 0].copy())
    heard = [k for k, s in enumerate(stamps) if not math.isnan(s)]
    assert heard[0] == usable_step and stamps[usable_step] == 0.0
    # AUV 1's packet of t = 1.0 s (step 10) reaches AUV 0 the same number of steps later, stamped 1.0
    fleet.reset(seeds=0)
    stamps = run(fleet, 25, lambda k: fleet.knowledge.stamp[0, 0, 1].copy())
    heard = [k for k, s in enumerate(stamps) if not math.isnan(s)]
    assert heard[0] == 10 + usable_step and stamps[heard[0]] == pytest.approx(1.0)
    # ages in the observation: seconds since the held stamp
    obs = unpack_observation(fleet._last_obs[0], fleet.layout)
    assert obs["neighbour_age"][1, 0] == pytest.approx(
        fleet.t[0] - 2.0, abs=1e-6
    )  # AUV 1 holds AUV 0's 2.0 s


def test_loss_rates_match_the_curve_within_binomial_error():
    """10^5 packets at a range in the curve's linear part: 1000 episodes, two senders, 50 cycles each."""
    r = 110.0  # p = 0.3
    comm = {"cycle": 0.4, "sound_speed": 1500.0, "max_range": 200.0, "near_range": 20.0}
    comm |= {"loss_near": 0.1, "loss_far": 0.5, "launch_known": False}
    fleet = BatchedFleet(pair(r, comm, duration=20.0), 1000, autoreset=False)
    fleet.reset(seeds=list(range(1000)))
    delivered = 0
    for _ in range(200):  # 20 s: every AUV sends 50 packets, each held from the step after it is sent
        before = fleet.knowledge.stamp.copy()
        fleet.step(np.zeros((1000, 2, 6)))
        after = fleet.knowledge.stamp
        delivered += int((~(np.isnan(before) & np.isnan(after)) & (before != after)).sum())
    sent = 2 * 1000 * 50
    p = Communication(**{k: v for k, v in comm.items()}).loss(r)
    rate = 1 - delivered / sent
    sigma = math.sqrt(p * (1 - p) / sent)
    assert abs(rate - p) < 4 * sigma, (rate, p, sigma)


@pytest.mark.parametrize("predict", [None, "model"])
def test_the_env_and_the_batch_draw_the_same_packets(predict):
    scn = auv_env.load_scenario("multi_obstacle_acoustic")
    seeds = [3, 4, 5]
    fleet = BatchedFleet(scn, 3)
    fleet.reset(seeds=seeds)
    envs = [auv_env.parallel_env(scn) for _ in seeds]
    for env, s in zip(envs, seeds, strict=True):
        env.reset(seed=s)
    policy = ConsensusGyroPolicy(scn, predict=predict)
    memory = ControllerMemory.initial(3, 3)
    singles = [ControllerMemory.initial(3, 1) for _ in seeds]
    for _ in range(80):
        views = fleet.perceived_views()
        wrench, memory = policy.act_batch(fleet.perceived_states(), memory, views)
        fleet.step_wrench(wrench)
        for e, env in enumerate(envs):
            one = env.perceived_views()
            assert np.array_equal(one.neighbour_stamp[0], views.neighbour_stamp[e], equal_nan=True)
            assert np.array_equal(one.neighbour_pose[0], views.neighbour_pose[e])
            state = env.perceived_state()
            batch = type(state)(np.array([state.t]), *(np.asarray(a)[None] for a in state[1:]))
            w, singles[e] = policy.act_batch(batch, singles[e], one)
            assert np.allclose(w[0], wrench[e], rtol=0, atol=1e-9)
            env.batch.step_wrench(w)


# ---- a channel that delivers nothing -------------------------------------------------------------
@pytest.mark.parametrize("launch_known", [True, False])
@pytest.mark.parametrize("predict", [None, "twist", "model"])
def test_a_channel_that_drops_everything_leaves_each_auv_on_its_own(launch_known, predict):
    raw = auv_env.load_scenario("multi_obstacle_acoustic").raw
    raw["communication"] |= {"max_range": 0.0, "launch_known": launch_known}
    scn = scenario_from_dict(raw)
    fleet = BatchedFleet(scn, 2, autoreset=False, terminate_on_failure=False)
    fleet.reset(seeds=[0, 1])
    policy = ConsensusGyroPolicy(scn, predict=predict)
    memory = ControllerMemory.initial(3, 2)
    for _ in range(200):
        wrench, memory = policy.act_batch(fleet.perceived_states(), memory, fleet.perceived_views())
        assert np.isfinite(wrench).all()
        result = fleet.step_wrench(wrench)
        assert np.isfinite(result.obs).all() and np.isfinite(fleet.pose).all()
    views = fleet.perceived_views()
    off = ~np.eye(3, dtype=bool)
    if launch_known:  # the launch states, never replaced
        assert (views.neighbour_stamp[:, off] == 0.0).all()
    else:  # never heard of: absent from the observation, with age 0
        assert np.isnan(views.neighbour_stamp[:, off]).all()
        parts = unpack_observation(result.obs, fleet.layout)
        assert (parts["neighbour_present"] == 0).all() and (parts["neighbour_age"] == 0).all()
        assert (parts["neighbour_X"] == 0).all()


# ---- the controller on each AUV's own view -------------------------------------------------------
def test_an_omniscient_sonar_gives_the_reference_its_shared_state_numbers():
    """Each AUV's own view with every sphere seen exactly is the shared truth: the per-AUV consensus,
    the twins its packets carry and the sections from its own estimates give the reference's wrenches."""
    base = auv_env.load_scenario("multi_obstacle")
    raw = dict(base.raw)
    raw["sonar"] = {"half_angle": 180.0, "range": 1e5, "range_noise": 0.0, "bearing_noise": 0.0}
    scn = scenario_from_dict(raw)
    plain, seen = BatchedFleet(base, 1, autoreset=False), BatchedFleet(scn, 1, autoreset=False)
    plain.reset(seeds=0), seen.reset(seeds=0)
    p1, p2 = ConsensusGyroPolicy(base), ConsensusGyroPolicy(scn)
    m1, m2 = ControllerMemory.initial(3, 1), ControllerMemory.initial(3, 1)
    twins = 0
    for _ in range(400):
        w1, m1 = p1.act_batch(plain.perceived_states(), m1)
        w2, m2 = p2.act_batch(seen.perceived_states(), m2, seen.perceived_views())
        assert np.allclose(w1, w2, rtol=1e-9, atol=1e-6)
        twins += int(m1.twin_active.sum())
        plain.step_wrench(w1), seen.step_wrench(w1)
    assert twins > 50  # the twins were flown, and their packets substituted


def test_the_policy_refuses_to_act_on_the_shared_state_where_auvs_know_only_their_own():
    scn = auv_env.load_scenario("formation_acoustic")
    fleet = BatchedFleet(scn, 1)
    fleet.reset(seeds=0)
    policy = ConsensusGyroPolicy(scn)
    memory = ControllerMemory.initial(3, 1)
    with pytest.raises(ValueError, match="perceived_views"):
        policy.act_batch(fleet.perceived_states(), memory)
    with pytest.raises(ValueError, match="views of"):
        two = BatchedFleet(scn, 2)
        two.reset(seeds=[0, 1])
        policy.act_batch(fleet.perceived_states(), memory, two.perceived_views())
    with pytest.raises(ValueError, match="shared state"):
        auv_env.simulate(scn, "apf", duration=1.0)


def test_the_predictor_propagates_a_held_state_along_its_own_twist():
    scn = auv_env.load_scenario("formation_acoustic")
    fleet = BatchedFleet(scn, 1, autoreset=False)
    fleet.reset(seeds=0)
    for _ in range(25):
        fleet.step(np.zeros((1, 3, 6)))
    views = fleet.perceived_views()
    held, predicted = (ConsensusGyroPolicy(scn, predict=p) for p in (None, "twist"))
    memory = ControllerMemory.initial(3, 1)
    own = fleet.perceived_states()
    args = (views, memory[6:10], memory[10:13], own.pose, own.twist, memory[13:])
    pose_h, _, known, _ = held._representatives(*args)
    pose_p, twist_p, _, _ = predicted._representatives(*args)
    age = views.age[0]
    assert np.array_equal(pose_h[0], views.neighbour_pose[0])  # the zero-order hold
    for i, k in [(0, 1), (1, 2), (2, 0)]:
        assert known[0, i, k] and age[i, k] > 0
        expected = views.neighbour_pose[0, i, k] @ auv_env.lie.se3_exp(
            age[i, k] * views.neighbour_twist[0, i, k]
        )
        assert np.allclose(pose_p[0, i, k], expected, atol=1e-12)
        assert np.array_equal(twist_p[0, i, k], views.neighbour_twist[0, i, k])


def test_the_relative_predictor_cancels_what_the_fleet_did_together():
    """Packets from a rigid formation flying a formation twist, and a fleet that has since moved
    together in a way no packet says (it turned and sped up): the receiver feels that motion itself,
    so the relative prediction puts each neighbour exactly where it now is; the twist prediction does
    not."""
    scn = auv_env.load_scenario("formation_acoustic")
    relative, twist_only = (ConsensusGyroPolicy(scn, predict=p) for p in ("relative", "twist"))
    slots = np.array(scn.formation.slots)
    then = auv_env.lie.se3_from_rotvec(np.array([[0.0, 0.0, 0.3]]), [[1.0, 2.0, -5.0]])[0]
    xi_f = np.array([0.0, 0.0, 0.02, 0.6, 0.0, 0.0])  # the formation frame's twist in the packets
    twist_then = np.stack([auv_env.lie.Ad(np.linalg.inv(s)) @ xi_f for s in slots])  # each AUV's body twist
    pose_then = np.stack([then @ s for s in slots])
    moved = auv_env.lie.se3_exp(np.array([0.01, -0.02, 0.15, 2.0, 0.4, -0.1]))  # what the fleet really did
    pose_now = np.stack([then @ moved @ s for s in slots])
    twist_now = twist_then + 0.05
    views = FleetViews(
        np.array([3.0]), np.tile(pose_then[None, None], (1, 3, 1, 1, 1)),
        np.tile(twist_then[None, None], (1, 3, 1, 1)), np.ones((1, 3, 3)), np.zeros((1, 3), bool),
        np.zeros((1, 3, 0, 3)), np.zeros((1, 3, 0), bool),
    )  # fmt: skip
    memory = ControllerMemory.initial(3, 1)
    own = relative._remember_own(np.array([1.0]), pose_then[None], twist_then[None], memory[10:13])
    now = (pose_now[None], twist_now[None], memory[13:])
    pose, twist, known, _ = relative._representatives(views, memory[6:10], own, *now)
    plain, _, _, _ = twist_only._representatives(views, memory[6:10], own, *now)
    assert known[0].all()
    for i, k in [(0, 1), (0, 2), (1, 2), (2, 0)]:
        assert np.allclose(pose[0, i, k], pose_now[k], atol=1e-9)
        assert not np.allclose(plain[0, i, k], pose_now[k], atol=1e-3)
        assert np.allclose(twist[0, i, k], twist_now[k], atol=1e-12)  # the common change of twist


def _silent(name: str):
    """``name`` with the acoustic scenarios' modem, launch states known and nothing ever delivered."""
    raw = auv_env.load_scenario(name).raw
    comm = dict(auv_env.load_scenario("multi_obstacle_acoustic").raw["communication"])
    raw["communication"] = comm | {"max_range": 0.0, "launch_known": True}
    return scenario_from_dict(raw)


@pytest.mark.parametrize("name", ["formation", "multi_obstacle", "multi_obstacle_mixed"])
def test_the_model_predictor_flies_unheard_neighbours_exactly_as_the_law_does(name):
    """Without noise, disturbance or packets after the launch, every AUV's model of the others is the
    fleet itself: every AUV flies the same law on the same estimates, on the controller's exact model
    of each vehicle (a BlueROV2 as a BlueROV2), and an avoiding AUV's neighbours see its twin, which
    flies the law without avoidance. So the estimates stay on what the neighbours are (the AUV, or
    its twin), to round-off, until a twin retires: its AUV rejoins it within the retirement
    tolerance, and the estimates carry that offset from then on. The twist prediction of the launch
    states is metres off by then."""
    scn = _silent(name)
    fleet = BatchedFleet(scn, 1, autoreset=False, terminate_on_failure=False)
    fleet.reset(seeds=0)
    policy = ConsensusGyroPolicy(scn, predict="model")
    memory = ControllerMemory.initial(3, 1)
    off = ~np.eye(3, dtype=bool)
    launch = fleet.perceived_views()
    flown = 0
    for _ in range(300):
        wrench, after = policy.act_batch(fleet.perceived_states(), memory, fleet.perceived_views())
        if (memory.twin_active & ~after.twin_active).any():
            break  # a twin retired
        memory = after
        fleet.step_wrench(wrench)
        flown += int(memory.twin_active.sum())
        seen = np.where(memory.twin_active[0][:, None, None], memory.twin_pose[0], fleet.pose[0])
        truth = np.broadcast_to(seen[None], (3, 3, 4, 4))
        assert np.abs(memory.estimate_pose[0][off] - truth[off]).max() < 1e-9
    assert flown > 0 or name == "formation"
    t = fleet.perceived_views().t[0]
    launched = launch.neighbour_pose[0] @ auv_env.lie.se3_exp(t * launch.neighbour_twist[0])
    assert np.abs(launched[off][:, :3, 3] - truth[off][:, :3, 3]).max() > 1.0


def test_the_model_predictors_memory_makes_its_room_and_keeps_it_on_restart():
    scn = auv_env.load_scenario("formation_acoustic")
    fleet = BatchedFleet(scn, 2, autoreset=False)
    fleet.reset(seeds=[0, 1])
    policy = ConsensusGyroPolicy(scn, predict="model")
    memory = ControllerMemory.initial(3, 2)
    assert memory.estimate_stamp.shape == (2, 3, 0)
    for _ in range(3):
        wrench, memory = policy.act_batch(fleet.perceived_states(), memory, fleet.perceived_views())
        fleet.step_wrench(wrench)
    assert memory.estimate_stamp.shape == (2, 3, 3) and memory.estimate_pose.shape == (2, 3, 3, 4, 4)
    assert not np.isnan(memory.estimate_stamp[:, ~np.eye(3, dtype=bool)]).any()  # the launch states
    again = memory.restarted([1])
    assert again.estimate_stamp.shape == (2, 3, 3)
    assert np.isnan(again.estimate_stamp[1]).all()
    assert np.array_equal(again.estimate_pose[0], memory.estimate_pose[0])


# ---- the sonar -----------------------------------------------------------------------------------
def _seen(center, radius=1.0, half_angle=30.0, rng=50.0, noise=(0.0, 0.0)):
    sonar = Sonar(half_angle, rng, *noise).arrays()
    out = np.full(3, np.nan)
    hit = sonar_into(np.eye(4), np.asarray(center, dtype=np.float64), radius, np.zeros(3), sonar, out)
    return hit, out


def test_the_sonar_sees_a_sphere_inside_its_cone_and_range_only():
    edge = math.radians(30.0) + math.asin(1.0 / 10.0)  # the sphere's rim touches the cone
    inside = [10 * math.cos(edge - 1e-6), 10 * math.sin(edge - 1e-6), 0.0]
    outside = [10 * math.cos(edge + 1e-6), 10 * math.sin(edge + 1e-6), 0.0]
    assert _seen(inside)[0] and not _seen(outside)[0]
    assert not _seen([0.0, 0.0, 10.0])[0] and _seen([0.0, 0.0, 10.0], half_angle=85.0)[0]  # up: 90 deg off
    assert _seen([51.0 - 1e-9, 0.0, 0.0])[0] and not _seen([51.0 + 1e-9, 0.0, 0.0])[0]  # surface at 50 m
    assert _seen([-0.5, 0.0, 0.0])[0]  # inside the sphere: seen whatever the cone
    assert not _seen([-10.0, 0.0, 0.0])[0]  # behind
    hit, where = _seen([20.0, 3.0, -2.0])
    assert hit and np.allclose(where, [20.0, 3.0, -2.0], atol=1e-12)  # noise-free: the centre exactly
    # with noise: the measured centre moves by about the range and bearing noise
    sonar = Sonar(30.0, 50.0, 0.5, 2.0).arrays()
    out = np.empty(3)
    assert sonar_into(np.eye(4), np.array([20.0, 0.0, 0.0]), 1.0, np.array([1.0, 1.0, 0.0]), sonar, out)
    bearing = math.radians(2.0)
    assert np.allclose(out, [20.5 * math.cos(bearing), 20.5 * math.sin(bearing), 0.0], atol=1e-12)


def test_what_the_sonar_does_not_see_is_not_in_the_observation_nor_avoided():
    raw = auv_env.load_scenario("multi_obstacle").raw
    raw["sonar"] = {"half_angle": 20.0, "range": 8.0}
    scn = scenario_from_dict(raw)
    fleet = BatchedFleet(scn, 1, autoreset=False, terminate_on_failure=False)
    fleet.reset(seeds=0)
    policy = ConsensusGyroPolicy(scn)
    memory = ControllerMemory.initial(3, 1)
    counts, avoided = [], 0
    for _ in range(300):
        views = fleet.perceived_views()
        wrench, memory = policy.act_batch(fleet.perceived_states(), memory, views)
        result = fleet.step_wrench(wrench)
        present = unpack_observation(result.obs[0], fleet.layout)["obstacle_present"].sum(axis=1)
        seen = fleet.knowledge.obstacle_seen[0].sum(axis=1)
        assert (present <= seen).all()
        counts.append(seen.sum())
        avoiding = memory.gyro_rate[0] != 0  # from the views it acted on
        assert not (avoiding & (views.obstacle_seen[0].sum(axis=1) == 0)).any()  # only what the sonar sees
        avoided += int(avoiding.sum())
    assert min(counts) == 0 and max(counts) > 0 and avoided > 0


def test_a_sonar_table_names_its_bad_key():
    with pytest.raises(ScenarioError) as err:
        pair(10.0, {}, sonar={"half_angle": 200.0})
    assert err.value.key == "sonar.half_angle"


# ---- the ecosystems' checkers, the residual's env, one layout for every channel -------------------
def test_the_checkers_pass_under_a_channel_and_a_sonar():
    import gymnasium
    from gymnasium.utils.env_checker import check_env
    from pettingzoo.test import parallel_api_test, parallel_seed_test

    raw = auv_env.load_scenario("multi_obstacle_acoustic").raw
    raw["sonar"] = {"half_angle": 45.0, "range": 20.0}
    scn = scenario_from_dict(raw)
    parallel_api_test(auv_env.parallel_env(scn), num_cycles=60)
    parallel_seed_test(lambda: auv_env.parallel_env("random_field_acoustic"), num_cycles=20)
    env = gymnasium.make("auv_env/AUVFormation-v3", scenario="multi_obstacle_acoustic", max_cycles=30)
    check_env(env.unwrapped)
    obs, _ = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape


def test_neighbour_ages_give_exact_exchange_the_channels_layout():
    plain = auv_env.parallel_env("multi_obstacle")
    aged = auv_env.parallel_env("multi_obstacle", neighbour_ages=True)
    acoustic = auv_env.parallel_env("multi_obstacle_acoustic")
    sizes = {e.observation_space("auv_0").shape[0] for e in (aged, acoustic)}
    assert len(sizes) == 1 and plain.observation_space("auv_0").shape[0] == sizes.pop() - 2
    a, _ = aged.reset(seed=0)
    p, _ = plain.reset(seed=0)
    assert np.array_equal(a["auv_0"][:-2], p["auv_0"]) and (a["auv_0"][-2:] == 0).all()
    with pytest.raises(TypeError, match="neighbour_ages"):
        auv_env.parallel_env("multi_obstacle", neighbour_ages="yes")


def test_a_channels_rows_take_the_true_obstacle_slots_and_each_auvs_own_view_of_the_others():
    # without a sonar or noise, the step writes each AUV's obstacle slots once, in the true pass, and
    # its view of the others over them: the rows must be those of the full own-view pass
    from auv_env.env.observation import build_heard_observations, observation_work

    raw = auv_env.load_scenario("multi_obstacle_acoustic").raw
    raw["communication"] = raw["communication"] | {"launch_known": False}  # unheard for a while
    fleet = BatchedFleet(scenario_from_dict(raw), 2, terminate_on_failure=False, autoreset=False)
    fleet.reset(seeds=[0, 1])
    ctx, n = fleet._ctx.arrays, fleet.n_auvs
    work = observation_work(n, fleet.n_obstacles)
    obstacles_seen = unheard = 0
    for _ in range(300):
        unheard += np.isnan(fleet.knowledge.stamp[:, ~np.eye(n, dtype=bool)]).sum()
        result = fleet.step(np.full((2, n, 6), 0.2))
        for e in range(2):
            rows = np.full((n, fleet.layout.size), np.nan, dtype=np.float32)
            build_heard_observations(
                e, fleet.t[e], fleet.pose[e], fleet.twist[e], fleet.knowledge, ctx.slots, ctx.slots_inv,
                ctx.weights, ctx.neighbours, fleet.obstacle_velocity[e], fleet.obstacle_radius[e], ctx.axes,
                ctx.sensing_range, ctx.n_obstacle_slots, False, True, rows, work, fleet.present[e],
            )  # fmt: skip
            np.testing.assert_array_equal(result.obs[e], rows)
            obstacles_seen += unpack_observation(result.obs[e], fleet.layout)["obstacle_present"].sum()
    # the comparison covered obstacle slots, neighbours never heard and views that are not the launch's
    assert obstacles_seen > 0 and unheard > 0 and np.nanmax(fleet.perceived_views().age) > 0


def test_one_generator_shared_by_every_episode_draws_as_on_one_thread(monkeypatch):
    # the step draws each episode's normals on any thread; a generator that serves several episodes
    # must still be drawn from in episode order, as the serial step does
    import numba

    import auv_env.env.step as step_module
    from auv_env.env.core import PARALLEL_EPISODES

    if numba.get_num_threads() < 2:
        pytest.skip("one thread: the step has no parallel draws to check")

    def flown(serial: bool):
        if serial:
            monkeypatch.setattr(step_module, "acquire_parallel", lambda: False)
        else:  # an explicit thread count: no governor choosing the serial kernels for a small batch
            monkeypatch.setenv("AUV_ENV_THREADS", str(numba.get_num_threads()))
        e = PARALLEL_EPISODES + 4
        fleet = BatchedFleet("multi_obstacle_acoustic", e, terminate_on_failure=False, autoreset=False)
        fleet.reset(generators=[np.random.default_rng(7)] * e)
        for _ in range(60):
            result = fleet.step(np.zeros((e, fleet.n_auvs, 6)))
        monkeypatch.undo()
        return fleet.knowledge.stamp.copy(), result.obs.copy()

    (stamp_p, obs_p), (stamp_s, obs_s) = flown(False), flown(True)
    np.testing.assert_array_equal(stamp_p, stamp_s)
    np.testing.assert_array_equal(obs_p, obs_s)
    assert np.isnan(stamp_s[:, ~np.eye(3, dtype=bool)]).sum() == 0  # packets came and went


def test_the_residual_env_bootstraps_from_the_final_views():
    """The residual's VecEnv under a channel: its base acts on each AUV's view, and an episode that
    ends hands its final views to the terminal observation's base (not the restarted episode's)."""
    from training.residual import ResidualSpec, ResidualVecEnv

    spec = ResidualSpec(beta=0.3, units="acceleration", base="predictor", history=2)
    venv = ResidualVecEnv("random_field_acoustic", 2, spec=spec, random_field={"n_auvs": 3, "duration": 2.0})
    venv.seed(0)
    obs = venv.reset()
    assert obs.shape == (6, venv.observation_space.shape[0]) and np.isfinite(obs).all()
    ended = 0
    for _ in range(25):  # 20 steps per episode: both end once
        venv.step_async(np.zeros((6, 6), dtype=np.float32))
        obs, rewards, dones, infos = venv.step_wait()
        assert np.isfinite(obs).all() and np.isfinite(rewards).all()
        last = venv.inner.last_step
        if len(last.final_perceived):
            ended += len(last.final_perceived)
            views = last.final_views
            assert views is not None and len(views.t) == len(last.final_perceived)
            assert np.allclose(views.t, 2.0)  # the final time, not the restart's 0
            assert all("terminal_observation" in infos[r] for r in np.flatnonzero(dones))
    assert ended >= 2


def test_an_episode_restarted_inside_the_step_forgets_what_it_knew():
    """A fixed scenario's episodes restart in the compiled step; under a channel their knowledge is
    relaunched with the restart: no stamp from the episode before, ages from the new clock."""
    fleet = BatchedFleet("formation_acoustic", 2, max_cycles=25)
    fleet.reset(seeds=[0, 1])
    off = ~np.eye(3, dtype=bool)
    restarted = 0
    for _ in range(40):
        result = fleet.step(np.zeros((2, 3, 6)))
        stamps = fleet.knowledge.stamp[:, off]
        assert (stamps <= fleet.t[:, None] + 1e-9).all()  # nothing held from the future: the old episode
        ages = unpack_observation(result.obs, fleet.layout)["neighbour_age"]
        for e in range(2):
            held = fleet.knowledge.stamp[e]
            expected = [[fleet.t[e] - held[i, k] for k in range(3) if k != i] for i in range(3)]
            assert np.allclose(ages[e], expected, atol=1e-5)
        restarted += len(result.final_obs)
    assert restarted == 2 and np.allclose(fleet.t, 1.5)


def test_the_shield_and_inter_agent_avoidance_are_refused_where_auvs_know_only_their_own():
    with pytest.raises(ValueError, match="shield"):
        BatchedFleet("multi_obstacle_acoustic", 1, shield=True)
    raw = auv_env.load_scenario("multi_obstacle_acoustic").raw
    raw["controller"] = {"inter_agent_avoidance": True}
    scn = scenario_from_dict(raw)
    fleet = BatchedFleet(scn, 1)
    fleet.reset(seeds=0)
    with pytest.raises(ValueError, match="inter_agent_avoidance"):
        ConsensusGyroPolicy(scn).act_batch(
            fleet.perceived_states(), ControllerMemory.initial(3, 1), fleet.perceived_views()
        )


@pytest.mark.slow  # trains a model end to end (about a minute)
def test_a_model_trained_with_neighbour_ages_flies_every_channel_in_simulate_and_evaluate(tmp_path):
    """A residual trained with ``neighbour_ages = true`` carries the setting: simulate and the
    evaluations build its env with it, so one model flies exact exchange and the modem alike."""
    from auv_env.cli import main
    from training.contenders import load_contender
    from training.episodes import run_episode

    out = tmp_path / "train"
    sets = ["total_timesteps=256", "n_episodes=2", f'out="{out}"', "checkpoint_every=0", "calibrate=0",
            "ppo={n_steps = 32, batch_size = 64}", "mix=[]"]  # fmt: skip
    argv = ["train", "--config", "training/configs/residual_acoustic.toml", "--quiet"]
    assert main(argv + [x for s in sets for x in ("--set", s)]) == 0
    spec = f"residual:{out / 'residual_acoustic.zip'}"
    assert load_contender(spec).env_settings == {"neighbour_ages": True}
    for scenario in ("multi_obstacle", "multi_obstacle_acoustic"):
        rollout = auv_env.simulate(scenario, spec, duration=1.0)
        assert np.isfinite(rollout.pose).all() and len(rollout.t) == 11
        metrics = run_episode(load_contender(spec), scenario, 7400)
        assert np.isfinite(metrics["rms_formation_error"])


def test_the_residual_targets_judge_the_median_training_seed_against_the_predictor_and_the_reference():
    from training.acoustic import RESIDUAL, SHIPPED, _residual_targets

    def row(name, channel, contender, error, effort=10.0, collisions=0.0, k=""):
        return {"scenario": name, "channel": channel, "contender": contender, "training_seed": k,
                "rms_formation_error": error, "effort": effort, "collisions": collisions}  # fmt: skip

    rows = []
    for name in SHIPPED:
        rows += [row(name, "shipped", "predictor", 1.0), row(name, "exact", "reference", 2.0)]
        # under the channel: 0.5x, 0.6x, 0.9x (median 0.6x: met unless the effort says otherwise)
        effort = 11.0 if name == "multi_obstacle_acoustic" else 9.0
        for k, ratio in enumerate((0.5, 0.6, 0.9)):
            rows.append(row(name, "shipped", RESIDUAL, ratio, effort, k=k))
        # under exact exchange: within +3% but on random fields, 1.1x
        harm = 1.1 if name == "random_field_acoustic" else 1.01
        rows += [row(name, "exact", RESIDUAL, 2.0 * harm, k=k) for k in range(3)]
    text = _residual_targets(rows, 3)
    verdicts = {
        tuple(cells[1:3]): cells[-2]
        for line in text.splitlines()
        if line.startswith("| ") and (cells := [c.strip() for c in line.split("|")])[1] in SHIPPED
    }
    assert verdicts[("formation_acoustic", "shipped")] == "met"
    assert verdicts[("multi_obstacle_acoustic", "shipped")] == "missed"  # more effort than the predictor
    assert verdicts[("formation_acoustic", "exact")] == "met"
    assert verdicts[("random_field_acoustic", "exact")] == "missed"
    assert "0.50x, 0, 0.90x; 0.60x, 0, 0.90x; 0.90x, 0, 0.90x | 0.60x, 0, 0.90x" in text
    assert _residual_targets(rows, 0) == ""


def test_the_shipped_acoustic_residual_observes_ages_on_the_predictor_and_flies_deterministically():
    from pathlib import Path

    from training.contenders import load_contender
    from training.episodes import run_episode
    from training.shipping import shipped_models

    root = Path(__file__).resolve().parent.parent
    models = shipped_models(root / "training" / "models" / "residual_acoustic")
    assert len(models) == 5 and all(p.stat().st_size < 1_000_000 for p in models)
    residual = load_contender(f"residual:{models[0]}")
    assert residual.spec.base == "predictor" and residual.spec.neutral
    a = run_episode(residual, "formation_acoustic", 7400)
    assert a == run_episode(residual, "formation_acoustic", 7400) and a["collisions"] == 0.0
    predictor = run_episode(load_contender("predictor"), "formation_acoustic", 7400)
    assert a["rms_formation_error"] != predictor["rms_formation_error"]  # the residual acts


@pytest.mark.slow
def test_the_acoustic_study_of_one_seed_writes_every_table_with_the_residual(tmp_path):
    import json
    from pathlib import Path

    from auv_env.cli import main

    models = Path(__file__).resolve().parent.parent / "training" / "models" / "residual_acoustic"
    args = ["study", "acoustic", "--out", str(tmp_path), "--seeds", "1", "--models", str(models), "--quiet"]
    assert main(args) == 0
    targets = (tmp_path / "targets.md").read_text()
    assert "## The acoustic residual" in targets
    assert targets.count("| met |") + targets.count("| missed |") == 8  # 4 scenarios, 2 channels
    meta = json.loads((tmp_path / "acoustic.json").read_text())
    assert meta["command"].endswith(f"--models {models}") and len(meta["models"]) == 5
    assert {p.name for p in tmp_path.iterdir()} >= {"episodes.csv", "shipped.csv", "table.md", "acoustic.png"}
