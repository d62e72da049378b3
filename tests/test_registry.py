"""One scenario registry: files and generated families work in every entry point."""

import numpy as np
import pytest

import auv_env
from auv_env.cli import main
from auv_env.env.batched import BatchedFleet
from auv_env.world.registry import GENERATED, is_generated, load_scenario
from auv_env.world.scenario import ScenarioError


def test_the_registry_lists_files_and_generated_families(capsys):
    names = auv_env.builtin_scenarios()
    assert {"multi_obstacle", "moving_obstacle_disturbed", "random_field", "random_field_disturbed"} <= set(
        names
    )
    assert main(["scenarios"]) == 0
    listed = capsys.readouterr().out
    for name in GENERATED:
        assert name in listed and "generated" in listed


@pytest.mark.parametrize("name", sorted(GENERATED))
def test_generated_scenarios_work_in_every_entry_point(name, tmp_path):
    env = auv_env.parallel_env(name)
    obs, _ = env.reset(seed=4)
    assert is_generated(name) and len(obs) == 3
    import gymnasium

    genv = gymnasium.make("auv_env/AUVFormation-v3", scenario=name, max_cycles=3)
    genv.reset(seed=4)
    fleet = BatchedFleet(name, 2, max_cycles=3)
    fleet.reset(seeds=4)
    # the env's draw after reset(seed) is load_scenario's draw from that seed
    drawn = load_scenario(name, seed=4)
    np.testing.assert_array_equal(env.scenario.obstacles.centers, drawn.obstacles.centers)
    np.testing.assert_array_equal(fleet.state(0).obstacle_center, drawn.obstacles.centers)
    assert main(["simulate", name, "--seed", "4", "--duration", "2", "--out", str(tmp_path), "--quiet"]) == 0
    assert (tmp_path / "metrics.json").exists()


def test_the_disturbed_family_carries_the_disturbances():
    scn = load_scenario("random_field_disturbed", seed=1)
    ref = load_scenario("multi_obstacle_disturbed")
    assert scn.disturbance.noisy and scn.raw["disturbance"] == ref.raw["disturbance"]
    np.testing.assert_array_equal(scn.vehicle.max_force, ref.vehicle.max_force)
    assert not load_scenario("random_field", seed=1).disturbance.noisy


def test_simulate_on_a_generated_scenario_is_the_env_episode_of_that_seed():
    from baselines import ConsensusGyroPolicy

    rollout = auv_env.simulate("random_field_disturbed", seed=7, duration=5.0)
    env = auv_env.parallel_env("random_field_disturbed", max_cycles=50)
    env.reset(seed=7)
    policy = ConsensusGyroPolicy(env.scenario)
    while env.agents:
        action = np.clip(policy(env.perceived_state()) / env.action_scale, -1, 1)
        env.step({a: action[i] for i, a in enumerate(env.possible_agents)})
    # the same field and the same noise; the env clips to its action scale = the vehicle's limits
    np.testing.assert_allclose(env.fleet_state().pose, rollout.pose[-1], atol=1e-9)


def test_unknown_names_list_every_registered_scenario():
    with pytest.raises(ScenarioError, match="random_field_disturbed"):
        load_scenario("no_such_scenario")
    with pytest.raises(ValueError, match="generated"):
        auv_env.parallel_env("multi_obstacle", random_field={"n_auvs": 4})


def test_training_takes_generator_arguments_only_for_a_generated_scenario():
    pytest.importorskip("stable_baselines3")
    from training.train import load_config, make_venv

    bad = load_config(None, {"scenario": "multi_obstacle", "random_field": {"n_auvs": 4}})
    with pytest.raises(ValueError, match="generated scenario"):
        make_venv(bad)
    ok = load_config(
        None, {"scenario": "random_field_disturbed", "random_field": {"n_auvs": 4}, "n_episodes": 2}
    )
    venv = make_venv(ok)
    assert venv.num_envs == 2 * 4 and venv.venv.fleet.scenario.disturbance.noisy
