"""Fleets of more than one vehicle (design section 19): the shipped BlueROV2 Heavy, [vehicles.NAME]
tables, the per-AUV physics of the one step, per-AUV action scales, and the reference on a mixed fleet."""

import copy

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

import auv_env
from auv_env.dynamics import VehicleParams, rkmk4_step
from auv_env.dynamics.catalogue import (
    BLUEROV2_HEAVY_THRUSTER_DIRECTIONS,
    BLUEROV2_HEAVY_THRUSTER_POSITIONS,
    T200_REVERSE_THRUST,
    axis_limits,
    bluerov2_heavy,
)
from auv_env.env.batched import BatchedFleet
from auv_env.env.core import PARALLEL_EPISODES
from auv_env.metrics import rollout_metrics
from auv_env.world.scenario import MixedFleetError, ScenarioError, scenario_from_dict
from auv_env.world.state import FleetState
from baselines.consensus_gyro import ConsensusGyroPolicy

MIXED = "multi_obstacle_mixed"


def _raw(name=MIXED):
    return copy.deepcopy(auv_env.load_scenario(name).raw)


# ---- the shipped vehicle ---------------------------------------------------------------------------
def test_bluerov2_heavy_limits_are_its_thrusters_allocation_rounded_down():
    derived = axis_limits(
        BLUEROV2_HEAVY_THRUSTER_POSITIONS, BLUEROV2_HEAVY_THRUSTER_DIRECTIONS, T200_REVERSE_THRUST
    )
    shipped = bluerov2_heavy().saturation
    assert (shipped <= derived).all() and (derived - shipped < 0.1).all()
    # the four horizontal thrusters at 45 degrees: sqrt(2) 2 f on surge; the four vertical: 4 f on heave
    np.testing.assert_allclose(derived[3:], [2 * np.sqrt(2) * 40.2, 2 * np.sqrt(2) * 40.2, 4 * 40.2])


def test_bluerov2_heavy_is_rigid_plus_added_mass_and_its_controller_knows_its_drag():
    v = bluerov2_heavy()
    np.testing.assert_allclose(np.diag(v.mass), [13.5 + 6.36, 13.5 + 7.12, 13.5 + 18.68])
    np.testing.assert_allclose(np.diag(v.inertia), [0.26 + 0.189, 0.23 + 0.135, 0.37 + 0.222])
    scn = auv_env.load_scenario(MIXED)
    models = scn.controller_models
    np.testing.assert_array_equal(models[1].damping_quadratic, v.damping_quadratic)  # its published model
    np.testing.assert_array_equal(models[0].damping_quadratic, np.zeros(6))  # the paper's linear one
    assert models[1].max_force is None  # a model, not the plant: the limits stay the vehicle's


# ---- the scenario schema ---------------------------------------------------------------------------
def test_vehicles_tables_and_names_give_each_auv_its_vehicle():
    raw = _raw()
    raw["vehicles"] = {"small": {"inertia": [1.0, 2.0, 2.0], "mass": [50.0, 60.0, 60.0]}}
    raw["auv"][2]["vehicle"] = "small"
    scn = scenario_from_dict(raw)
    assert scn.vehicle_names == ("vehicle", "bluerov2_heavy", "small")
    assert scn.kinds == ("vehicle", "bluerov2_heavy", "small") and scn.kind_index.tolist() == [0, 1, 2]
    np.testing.assert_array_equal(np.diag(scn.vehicles[2].mass), [50.0, 60.0, 60.0])
    np.testing.assert_array_equal(scn.vehicles[0].inertia, VehicleParams.paper().inertia)
    assert scn.mixed
    with pytest.raises(MixedFleetError, match="mixes vehicles"):
        scn.vehicle  # noqa: B018
    # one vehicle for every AUV: the fleet's vehicle, whichever table it came from
    for auv in raw["auv"]:
        auv["vehicle"] = "bluerov2_heavy"
    same = scenario_from_dict(raw)
    assert not same.mixed and same.vehicle is same.vehicles[2]
    np.testing.assert_array_equal(same.vehicle.saturation, bluerov2_heavy().saturation)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda r: r["auv"][1].update(vehicle="remus100"), "unknown vehicle 'remus100'"),
        (lambda r: r["auv"][1].update(vehicle=3), r"auv\[1\].vehicle: expected a vehicle's name"),
        (lambda r: r.update(vehicles={"bad name": {}}), "letters, digits and underscores"),
        (lambda r: r.update(vehicles=[1]), r"vehicles: expected tables \[vehicles.NAME\]"),
        (lambda r: r.update(vehicles={"x": {"mass": [1.0, 2.0]}}), r"vehicles.x.mass"),
        (lambda r: r.update(vehicles={"x": {"mss": 1.0}}), r"mss"),
        (lambda r: r.update(vehicles={"x": {"quadratic_damping_modelled": 1}}), "true or false"),
        (lambda r: r.update(physics_dt=0.1), "bluerov2_heavy vehicle's damping decays"),
    ],
    ids=[
        "unknown",
        "not-a-name",
        "bad-table-name",
        "not-tables",
        "bad-shape",
        "unknown-key",
        "flag",
        "stiff",
    ],
)
def test_bad_vehicle_tables_are_named_errors(change, message):
    raw = _raw()
    change(raw)
    with pytest.raises(ScenarioError, match=message):
        scenario_from_dict(raw)


def test_a_homogeneous_fleet_keeps_every_published_number():
    """No [vehicles] table and no vehicle names: one kind, the [vehicle] table, and the old step."""
    scn = auv_env.load_scenario("multi_obstacle_disturbed")
    assert scn.kinds == ("vehicle",) and not scn.mixed
    fleet = BatchedFleet(scn, 2)
    assert fleet._step_settings.inertia.shape == (1, 6, 6)
    np.testing.assert_array_equal(fleet.action_scales, np.broadcast_to(fleet.action_scale, (3, 6)))


# ---- the one step ----------------------------------------------------------------------------------
@pytest.mark.parametrize("n_episodes", [3, PARALLEL_EPISODES + 4], ids=["serial", "parallel"])
def test_a_mixed_step_is_each_vehicle_stepped_alone_bit_for_bit(n_episodes):
    """Each AUV of a mixed batch (with a current, thrust limits and clipped actions) against
    ``rkmk4_step`` of its own vehicle alone, under its own action scale and limits."""
    scn = auv_env.load_scenario("multi_obstacle_mixed_disturbed")
    fleet = BatchedFleet(scn, n_episodes, max_cycles=1000)
    fleet.reset(seeds=11)
    scales, limits = fleet.action_scales, scn.saturations
    rng = np.random.default_rng(3)
    for _ in range(4):
        actions = rng.uniform(-1.5, 1.5, (n_episodes, 3, 6))
        wrench = np.clip(np.clip(actions, -1, 1) * scales, -limits, limits)
        current = np.repeat(fleet.current[:, None, :], 3, axis=1)
        want = [
            rkmk4_step(
                fleet.pose[:, i], fleet.twist[:, i], wrench[:, i], scn.vehicles[i], scn.physics_dt,
                current=current[:, i], substeps=scn.substeps,
            )
            for i in range(3)
        ]  # fmt: skip
        fleet.step(actions)
        for i in range(3):
            assert fleet.pose[:, i].tobytes() == want[i][0].tobytes()
            assert fleet.twist[:, i].tobytes() == want[i][1].tobytes()


def test_each_auv_is_scaled_and_saturated_at_its_own_vehicle():
    fleet = BatchedFleet(MIXED, 1)
    scn = fleet.scenario
    with pytest.raises(MixedFleetError):
        fleet.action_scale  # noqa: B018
    scales = fleet.action_scales
    np.testing.assert_array_equal(scales[1], bluerov2_heavy().saturation)  # fully limited: its limits
    assert (scales[0] > 1000).all()  # the paper's unlimited 5 t vehicle: the default scale
    fleet.reset(seeds=0)
    result = fleet.step_wrench(np.full((1, 3, 6), 1e4))
    applied = fleet._outputs.wrench[0]
    np.testing.assert_array_equal(applied[1], scn.saturations[1])
    np.testing.assert_array_equal(applied[0], np.full(6, 1e4))
    assert np.isfinite(result.reward).all()


def test_mixed_envs_pass_their_ecosystems_checkers():
    parallel_api_test(auv_env.parallel_env(MIXED, max_cycles=20), num_cycles=25)
    import gymnasium

    check_env(gymnasium.make("auv_env/AUVFormation-v3", scenario=MIXED, max_cycles=20).unwrapped)


# ---- the reference on a mixed fleet ----------------------------------------------------------------
def test_the_reference_inverts_each_auvs_own_model():
    """The consensus law asks the same body accelerations of every vehicle; each AUV's wrench is its
    own model's inverse dynamics of them: a mixed fleet's AUV ``i`` gets the wrench a fleet of all
    vehicle ``v_i`` would give it, in the same state."""
    raw = _raw("formation_mixed")
    mixed = scenario_from_dict(raw)
    alike = {}
    for name in ("vehicle", "bluerov2_heavy"):
        r = copy.deepcopy(raw)
        for auv in r["auv"]:
            auv["vehicle"] = name
        alike[name] = ConsensusGyroPolicy(scenario_from_dict(r))
    rng = np.random.default_rng(0)
    for _ in range(5):
        pose = mixed.initial_pose.copy()
        pose[:, :3, 3] += rng.normal(0, 2, (3, 3))
        twist = rng.normal(0, 0.3, (3, 6))
        state = FleetState(0.0, pose, twist, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
        got = ConsensusGyroPolicy(mixed)(state)
        for i, name in enumerate(mixed.vehicle_names):
            np.testing.assert_allclose(got[i], alike[name](state)[i], rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("name", ["formation_mixed", MIXED])
def test_the_reference_forms_a_mixed_fleet_and_avoids_without_collision(name):
    rollout = auv_env.simulate(name, "consensus_gyro")
    metrics = rollout_metrics(rollout)
    assert metrics["collisions"] == 0
    assert metrics["formation_error_final"] < 0.05  # within the formation tolerance at the end
    assert np.isfinite(metrics["time_to_formation"])
    if name == MIXED:
        assert set(metrics["avoiding_auvs"]) == {1, 2}  # AUV 3 the two spheres, AUV 2 the third


def test_the_shield_refuses_a_mixed_fleet_and_apf_flies_one():
    with pytest.raises(ValueError, match="mixes vehicles"):
        auv_env.parallel_env(MIXED, shield=True)
    metrics = rollout_metrics(auv_env.simulate(MIXED, "apf"))
    assert np.isfinite(metrics["formation_error_final"])
