"""Agents that leave (design section 20): [[event]] tables, terminate="agent", the fleet that remains
(its observation, rewards, consensus and metrics), and the ecosystems' checkers with agents leaving."""

import copy

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import auv_env
from auv_env.env.batched import BatchedFleet
from auv_env.env.observation import unpack_observation
from auv_env.metrics import rollout_metrics
from auv_env.world.formation import present_weights
from auv_env.world.scenario import ScenarioError, scenario_from_dict
from auv_env.world.state import FleetState
from baselines.consensus_gyro import ConsensusGyroPolicy

LOSS = "multi_obstacle_loss"  # AUV index 1 lost at t = 8 s


def _with_events(events, name="multi_obstacle", **changes):
    raw = copy.deepcopy(auv_env.load_scenario(name).raw)
    raw["event"] = events
    raw.update(changes)
    return scenario_from_dict(raw)


def _reference_actions(env, policy):
    wrench = policy(env.perceived_state())
    return {
        a: np.clip(wrench[i] / env.action_scale, -1, 1)
        for i, a in enumerate(env.possible_agents)
        if a in env.agents
    }


# ---- the schema ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "events, message",
    [
        ([{"auv": 1, "kind": "lost"}], r"event\[0\].t: missing"),
        ([{"t": -1.0, "auv": 1, "kind": "lost"}], r"event\[0\].t: expected a time in \[0, 50\]"),
        ([{"t": 60.0, "auv": 1, "kind": "lost"}], r"event\[0\].t"),
        ([{"t": 1.0, "auv": 3, "kind": "lost"}], r"event\[0\].auv: expected an AUV index 0-2"),
        ([{"t": 1.0, "auv": True, "kind": "lost"}], r"event\[0\].auv"),
        ([{"t": 1.0, "auv": 1, "kind": "sunk"}], r"event\[0\].kind: expected one of"),
        ([{"t": 1.0, "auv": 1, "kind": "thrust_loss"}], r"event\[0\].axis: a thrust_loss needs an axis"),
        ([{"t": 1.0, "auv": 1, "kind": "lost", "axis": "surge"}], r"a lost AUV has no axis"),
        ([{"t": 1.0, "auv": 1, "kind": "lost", "when": 2}], r"when"),
        ([{"t": 1.0, "auv": 1, "kind": "lost"}, {"t": 2.0, "auv": 1, "kind": "lost"}], "lost once"),
        ([{"t": 1.0, "auv": a, "kind": "lost"} for a in range(3)], "at least one must remain"),
    ],
)
def test_bad_events_are_named_errors(events, message):
    with pytest.raises(ScenarioError, match=message):
        _with_events(events)


def test_terminate_is_validated():
    with pytest.raises(ValueError, match="terminate must be one of"):
        auv_env.parallel_env("multi_obstacle", terminate="auv")


# ---- a loss, in the step ---------------------------------------------------------------------------
def test_a_lost_auv_leaves_alone_and_the_others_fly_on():
    env = auv_env.parallel_env(LOSS, terminate="agent")
    policy = ConsensusGyroPolicy(env.scenario)
    env.reset(seed=0)
    steps = 0
    while env.agents == env.possible_agents:
        obs, rewards, terms, truncs, infos = env.step(_reference_actions(env, policy))
        steps += 1
    # the first step that starts at or after 8 s is the 81st (t = 8.0 -> 8.1)
    assert steps == 81 and env.agents == ["auv_0", "auv_2"]
    assert terms == {"auv_0": False, "auv_1": True, "auv_2": False}
    assert not any(truncs.values()) and set(obs) == set(rewards) == {"auv_0", "auv_1", "auv_2"}
    assert rewards["auv_1"] == 0.0  # a loss is no one's failure: nothing charged
    np.testing.assert_array_equal(obs["auv_1"], 0.0)
    layout = env.layout
    for agent in ("auv_0", "auv_2"):  # the lost AUV is no one's neighbour
        parts = unpack_observation(obs[agent], layout)
        assert parts["neighbour_present"].tolist() == [0.0, 1.0] if agent == "auv_0" else [1.0, 0.0]
    # the others go on to the time limit, acting alone
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step(_reference_actions(env, policy))
        steps += 1
    assert steps == env.max_cycles and set(obs) == {"auv_0", "auv_2"} and all(truncs.values())


def test_a_lost_auv_gets_no_thrust_and_a_thrust_loss_zeroes_its_axis():
    scn = _with_events(
        [{"t": 0.5, "auv": 0, "kind": "lost"}, {"t": 0.3, "auv": 2, "kind": "thrust_loss", "axis": "sway"}]
    )
    fleet = BatchedFleet(scn, 2, terminate_on_failure=False)
    fleet.reset(seeds=0)
    wrench = np.full((2, 3, 6), 50.0)
    for s in range(8):
        fleet.step_wrench(wrench)
        applied = fleet._outputs.wrench
        t = 0.1 * s  # the step's start
        assert (applied[:, 0] == 0.0).all() == (t >= 0.5 - 1e-9)
        assert (applied[:, 2, 4] == 0.0).all() == (t >= 0.3 - 1e-9)
        assert (applied[:, 2, [0, 1, 2, 3, 5]] == 50.0).all()  # the other axes push on
        assert fleet.present[:, 0].tolist() == [t < 0.5 - 1e-9] * 2
        assert fleet.present[:, 2].all()


def test_under_terminate_fleet_a_loss_ends_the_episode_uncharged():
    env = auv_env.parallel_env(LOSS)
    policy = ConsensusGyroPolicy(env.scenario)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step(_reference_actions(env, policy))
        steps += 1
    assert steps == 81 and all(terms.values()) and not any(truncs.values())
    assert all(info["reward_termination"] == 0.0 for info in infos.values())


def test_a_collided_agent_leaves_charged_and_the_episode_ends_when_all_have():
    env = auv_env.parallel_env("multi_obstacle", terminate="agent")
    env.reset(seed=0)
    # AUVs 1 and 2 steer into each other; AUV 3, between them, steers out of the way to y = 10 m
    steps, left = 0, {}
    while env.agents:
        state = env.fleet_state()
        x, v = state.pose[:, :3, 3], state.twist[:, 3:]
        push = np.zeros((3, 6))
        push[0, 3:] = np.clip(0.02 * (x[1] - x[0]) - 0.02 * v[0], -1, 1)
        push[1, 3:] = np.clip(0.02 * (x[0] - x[1]) - 0.02 * v[1], -1, 1)
        push[2, 3:] = np.clip(0.01 * (np.array([0.0, 10.0, -5.0]) - x[2]) - 0.03 * v[2], -1, 1)
        obs, rewards, terms, truncs, infos = env.step(
            {a: push[i] for i, a in enumerate(env.possible_agents) if a in env.agents}
        )
        steps += 1
        for a, done in terms.items():
            if done:
                left[a] = (steps, rewards[a], infos[a]["reward_termination"], infos[a]["collision"])
    assert set(left) == {"auv_0", "auv_1"}  # the two that collided; AUV 3 reached the time limit
    assert left["auv_0"][0] == left["auv_1"][0] < 50  # at the same step, early
    for a in ("auv_0", "auv_1"):
        _, reward, termination, collided = left[a]
        assert collided and termination < 0 and reward < termination  # the penalty and the collision
    assert steps == env.max_cycles


def test_padding_never_leaks_into_the_remaining_fleets_observation_or_rewards():
    """After the loss the remaining AUVs' slot error and formation term are their own consensus over
    each other (weights renormalised), and the lost AUV's row, reward and terms are zero."""
    fleet = BatchedFleet(LOSS, 1, terminate="agent")
    fleet.reset(seeds=0)
    policy = ConsensusGyroPolicy(fleet.scenario)
    for _ in range(90):
        result = fleet.step_wrench(policy(fleet.perceived_state(0))[None])
    assert fleet.present[0].tolist() == [True, False, True]
    layout = fleet.layout
    np.testing.assert_array_equal(result.obs[0, 1], 0.0)
    np.testing.assert_array_equal(result.reward[0, 1], 0.0)
    np.testing.assert_array_equal(result.terms[0, 1], 0.0)
    weights = present_weights(fleet.scenario.formation.weights, fleet.present)[0]
    np.testing.assert_allclose(weights, [[0, 0, 1], [0, 0, 0], [1, 0, 0]])
    for i in (0, 2):
        parts = unpack_observation(result.obs[0, i], layout)
        heard = parts["neighbour_X"][parts["neighbour_present"] == 1.0]
        assert len(heard) == 1  # the other one that remains
        np.testing.assert_allclose(parts["slot_error"], heard[0], rtol=1e-5)  # weight 1


def test_the_reference_over_the_remaining_fleet_is_the_law_of_that_fleet():
    """With AUV 2 gone, AUVs 1 and 3 get the wrenches a two-AUV fleet of their slots would give them."""
    scn = auv_env.load_scenario("formation")
    raw = copy.deepcopy(scn.raw)
    raw["auv"] = [raw["auv"][0], raw["auv"][2]]
    raw["formation"]["slots"] = [raw["formation"]["slots"][0], raw["formation"]["slots"][2]]
    pair = ConsensusGyroPolicy(scenario_from_dict(raw))
    three = ConsensusGyroPolicy(scn)
    rng = np.random.default_rng(1)
    for _ in range(4):
        pose = scn.initial_pose.copy()
        pose[:, :3, 3] += rng.normal(0, 2, (3, 3))
        twist = rng.normal(0, 0.3, (3, 6))
        none = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
        got = three(FleetState(0.0, pose, twist, *none, present=np.array([True, False, True])))
        want = pair(FleetState(0.0, pose[[0, 2]], twist[[0, 2]], *none))
        np.testing.assert_allclose(got[[0, 2]], want, rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(got[1], 0.0)


def test_the_metrics_say_how_the_fleet_re_formed():
    metrics = rollout_metrics(auv_env.simulate(LOSS, "reference"))
    (departure,) = metrics["departures"]
    assert departure["auv"] == 1 and departure["t"] == pytest.approx(8.1)
    # AUV 3 starts avoiding at 7.9 s: the remaining pair's error rises, and is back below in 10.3 s
    assert departure["reformation_time"] == pytest.approx(10.3) and departure["peak_excess"] > 1
    assert metrics["collisions"] == 0
    # without obstacles the remaining pair never rises above its pre-loss level
    (calm,) = rollout_metrics(auv_env.simulate("formation_loss", "reference"))["departures"]
    assert calm["reformation_time"] == 0.0 and calm["peak_excess"] == 0.0


# ---- the ecosystems' checkers, with agents that leave ----------------------------------------------
def test_pettingzoo_parallel_api_test_with_agents_that_leave():
    scn = _with_events([{"t": 0.5, "auv": 2, "kind": "lost"}], duration=3.0)
    parallel_api_test(auv_env.parallel_env(scn, terminate="agent"), num_cycles=40)


def test_supersuit_black_death_keeps_a_lost_agent_observing_zeros():
    supersuit = pytest.importorskip("supersuit")
    scn = _with_events([{"t": 0.5, "auv": 2, "kind": "lost"}], duration=3.0)
    env = supersuit.black_death_v3(auv_env.parallel_env(scn, terminate="agent"))
    obs, _ = env.reset(seed=0)
    for s in range(20):
        obs, rewards, terms, truncs, infos = env.step({a: np.zeros(6, dtype=np.float32) for a in env.agents})
        assert set(obs) == {"auv_0", "auv_1", "auv_2"}  # black death: every agent, always
        if s > 5:
            np.testing.assert_array_equal(obs["auv_2"], 0.0)
            assert rewards["auv_2"] == 0.0
    assert not terms["auv_0"] and not terms["auv_1"]


def test_torchrl_pettingzoo_wrapper_masks_the_agents_that_are_done():
    """With ``use_mask`` and ``done_on_any=False`` (an episode is done when all its agents are: a
    parallel env's default is any), the lost agent is masked out and the others go on."""
    torchrl_pz = pytest.importorskip("torchrl.envs.libs.pettingzoo")
    scn = _with_events([{"t": 0.5, "auv": 2, "kind": "lost"}], duration=3.0)
    env = torchrl_pz.PettingZooWrapper(
        env=auv_env.parallel_env(scn, terminate="agent"), use_mask=True, done_on_any=False,
        return_state=True, seed=0,
    )  # fmt: skip
    import torch

    def still(td):  # no thrust: a random one may make an AUV fail, which terminates it too
        return td.set(("auv", "action"), torch.zeros(env.full_action_spec["auv", "action"].shape))

    rollout = env.rollout(20, policy=still, break_when_any_done=False)
    mask = rollout["next", "auv", "mask"].numpy()  # (T, 3): whether each agent is still in
    assert mask[:5].all() and not mask[5:, 2].any() and mask[:, :2].all()  # lost from the step at 0.5 s
    assert not rollout["next", "done"].any()  # the episode goes on without it
    np.testing.assert_array_equal(rollout["next", "auv", "observation"][5:, 2].numpy(), 0.0)


def test_an_evaluation_flies_a_loss_scenario_with_agents_that_leave():
    """evaluate and the study build a loss scenario's env with terminate="agent": the loss ends its
    AUV, not the episode, which is flown to its end and not counted a failure."""
    from training.contenders import load_contender
    from training.episodes import run_episode

    metrics = run_episode(load_contender("reference"), "formation_loss", 0)
    assert metrics["failed"] == 0.0 and metrics["collisions"] == 0.0
    assert metrics["time_to_formation"] < 20.0  # the remaining pair formed (over its own pair)


def test_the_departures_study_flies_any_contender_and_names_models_short(tmp_path):
    from training.departures import label, run_departures

    meta = run_departures(tmp_path, (7600,), progress=False, contenders=("reference", "zero"))
    assert meta["contenders"] == ["reference", "zero"] and "--policy zero" in meta["command"]
    table = (tmp_path / "table.md").read_text()
    assert "| `multi_obstacle_loss` | zero |" in table and "| `formation_loss` | reference |" in table
    assert label("residual:training/models/residual_fleet/seed3.zip") == "residual:residual_fleet/seed3"
