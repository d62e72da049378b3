"""Finite inputs whose results would not be, shared arrays, and a step that fails half-way."""

from __future__ import annotations

import pickle
import re

import numpy as np
import pytest

import auv_env
from auv_env import lie
from auv_env.env.batched import BatchedFleet
from auv_env.world.random_field import FieldSampler
from auv_env.world.scenario import ScenarioError, _read_raw, load_scenario_file, scenario_from_dict


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("auv.0.rotvec", "[1e300,0,0]", r"auv\[0\].rotvec\[0\]: expected a magnitude of at most"),
        ("auv.0.position", "[1e39,0,-5]", r"auv\[0\].position\[0\]"),
        ("auv.0.twist", "[0,0,0,1e300,0,0]", r"auv\[0\].twist\[3\]"),
        ("formation.slots.1.position", "[1e300,0,0]", r"formation.slots\[1\].position\[0\]"),
        ("vehicle.damping", "[1e300,1,1,1,1,1]", "too stiff"),
        ("vehicle.inertia", "[1e-300,1,1]", "too stiff"),
        ("physics_dt", "1e-9", "physics steps per control step"),
        ("physics_dt", "1e-308", "physics steps per control step"),
        ("control_dt", "1e308", "must not exceed the duration"),
        ("duration", "1e308", "control steps"),
        ("controller.k1", "99999999999999999999", "controller.k1: expected a finite number > 0"),
        ("controller.k1", "1e300", "at most"),
        ("controller.avoidance_plane", "[1,2]", "controller.avoidance_plane: expected one of"),
        ("disturbance.current", "[true,0,0]", "disturbance.current: expected a list of 3 finite numbers"),
        ("disturbance.current", "[1e300,0,0]", "disturbance.current: expected magnitudes of at most"),
        ("disturbance.position_noise", "1e300", "disturbance.position_noise"),
        ("name.x.y", "1", r"--set name.x.y: name is 'formation', not a table"),
    ],
)
def test_the_loader_rejects_finite_values_whose_results_are_not(key, value, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenario_file("formation", [f"{key}={value}"])


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("obstacle.0.velocity", "[1e308,0,0]"),
        ("obstacle.0.radius", "1e300"),
        ("obstacle.0.center", "[0,1e300,0]"),
    ],
)
def test_obstacles_take_bounded_values(key, value):
    with pytest.raises(ScenarioError, match=r"obstacle\[0\]"):
        load_scenario_file("moving_obstacle", [f"{key}={value}"])


def test_the_bounds_leave_every_builtin_scenario_valid():
    for name in ("formation", "moving_obstacle", "multi_obstacle", "multi_obstacle_disturbed"):
        assert load_scenario_file(name).n_auvs == 3
    assert load_scenario_file("formation", ["physics_dt=0.001"]).substeps == 100


def test_duplicate_slots_are_rejected():
    with pytest.raises(ScenarioError, match=r"formation.slots\[1\].position: 0 m from slot 0"):
        load_scenario_file("formation", ["formation.slots.1.position=[0,0,0]"])


def _with_adjacency(adjacency):
    raw = _read_raw("formation")
    del raw["formation"]["topology"]
    n = len(adjacency)
    raw["auv"] = [{"position": [-5.0 * i, 0.0, -5.0]} for i in range(n)]
    raw["formation"]["slots"] = [{"position": [-5.0 * i, 0.0, 0.0]} for i in range(n)]
    raw["formation"]["adjacency"] = adjacency
    return scenario_from_dict(raw)


def test_an_adjacency_without_a_directed_spanning_tree_is_rejected():
    # AUV i hears k when a[i][k] > 0. A chain 2 -> 1 -> 0 with 2 hearing 1 back: rooted at {1, 2}.
    assert _with_adjacency([[0, 1, 0], [0, 0, 1], [0, 1, 0]]).n_auvs == 3
    # {0, 1} and {2, 3} each hear only each other, 4 hears both: connected, but no AUV's information
    # reaches every other one, so the two pairs never agree.
    two_leaders = [[0, 1, 0, 0, 0], [1, 0, 0, 0, 0], [0, 0, 0, 1, 0], [0, 0, 1, 0, 0], [1, 0, 1, 0, 0]]
    with pytest.raises(ScenarioError, match="no directed spanning tree"):
        _with_adjacency(two_leaders)
    two_leaders[2][0] = 1  # 2 now hears 0 as well: rooted at {0, 1}
    assert _with_adjacency(two_leaders).n_auvs == 5


def test_a_builtin_name_beats_a_local_directory_of_that_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "formation").mkdir()
    assert auv_env.load_scenario("formation").name == "formation"
    (tmp_path / "mine.toml").write_text("not = [toml")  # a path still means the file
    with pytest.raises(ScenarioError, match="mine.toml: not valid TOML"):
        auv_env.load_scenario("mine.toml")


def test_random_field_rejects_degenerate_parameters():
    for kwargs, match in [
        ({"spacing": 0}, "spacing"),
        ({"spacing": float("nan")}, "spacing"),
        ({"corridor": -1}, "corridor"),
        ({"moving_fraction": 2}, "moving_fraction"),
        ({"spawn_margin": -1}, "spawn_margin"),
        ({"cruise_speed": float("inf")}, "cruise_speed"),
        ({"radius_range": (1, float("inf"))}, "radius_range"),
    ]:
        with pytest.raises(ScenarioError, match=match):
            FieldSampler(**kwargs)


# ---- lie ------------------------------------------------------------------------------------------


def test_lie_rejects_angles_past_float64_resolution_and_non_real_input():
    assert np.allclose(lie.so3_exp([2.0**50, 0, 0]) @ lie.so3_exp([2.0**50, 0, 0]).T, np.eye(3))
    with pytest.raises(ValueError, match="beyond 2\\^52 rad"):
        lie.so3_exp([1e155, 0, 0])
    with pytest.raises(ValueError, match="beyond 2\\^52 rad"):
        lie.se3_exp([0, 1e155, 0, 1, 0, 0])
    for bad in (np.array([1j, 0, 0]), ["1", "0", "0"], [True, False, False]):
        with pytest.raises(TypeError, match="must be real numbers"):
            lie.so3_exp(bad)
    far = np.eye(4)
    far[0, 3] = 1.5e308
    with pytest.raises(ValueError, match="se3_compose: the result overflowed"):
        lie.se3_compose(far, far)


# ---- arrays a caller owns ---------------------------------------------------------------------------


@pytest.mark.parametrize("scenario", ["formation", "formation_disturbed"])
def test_perceived_state_and_step_results_are_the_callers(scenario):
    env = auv_env.parallel_env(scenario)
    env.reset(seed=0)
    env.perceived_state().pose[0, 0, 3] += 1000
    assert env.fleet_state().pose[0, 0, 3] < 100
    fleet = BatchedFleet(scenario, 2)
    fleet.reset(seeds=0)
    fleet.perceived_state(0).pose[0, 0, 3] += 1000
    assert fleet.state(0).pose[0, 0, 3] < 100
    result = fleet.step(np.zeros((2, 3, 6)))
    kept = result.obs.copy()
    with pytest.raises(ValueError, match="read-only"):  # shared without a copy, so not writable
        result.obs[:] = 1e9
    fresh = fleet.reset(episodes=[0])
    assert np.array_equal(fresh[1], kept[1])
    fresh[:] = 1e9  # what reset returns is the caller's own
    assert np.array_equal(fleet.reset(episodes=[0])[1], kept[1]) and np.array_equal(result.obs, kept)


@pytest.mark.parametrize(
    ("call", "error", "match"),
    [
        (lambda b: b.reset(seeds=1.5), TypeError, "seeds must be a non-negative int or one per episode"),
        (lambda b: b.reset(seeds=True), TypeError, "seeds must be"),
        (lambda b: b.reset(episodes=[0, 0]), ValueError, "episodes must be distinct"),
        (lambda b: b.reset(episodes=[True]), TypeError, "episode indices"),
    ],
)
def test_batched_reset_rejects_bad_arguments_and_changes_nothing(call, error, match):
    fleet = BatchedFleet("formation_disturbed", 2)
    fleet.reset(seeds=0)
    before = pickle.dumps(fleet)
    with pytest.raises(error, match=match):
        call(fleet)
    assert pickle.dumps(fleet) == before


_FLEET_ARRAYS = ("t", "pose", "twist", "obstacle_center", "obstacle_velocity", "obstacle_radius", "current",
                 "steps", "perceived_pose", "perceived_twist", "_last_obs")  # fmt: skip


def _assert_unchanged(fleet, kept):
    for name in _FLEET_ARRAYS:
        assert np.array_equal(getattr(fleet, name), getattr(kept, name)), name
    assert [r.bit_generator.state for r in fleet._rngs] == [r.bit_generator.state for r in kept._rngs]


@pytest.mark.parametrize("scenario", ["random_field", "random_field_disturbed"])
def test_a_step_whose_auto_reset_fails_completes_and_the_next_one_changes_nothing(scenario):
    # a crowded corridor: about one draw in five cannot place its spheres
    fleet = BatchedFleet(
        scenario, 4, random_field={"n_obstacles": 12, "max_tries": 5, "corridor": 20.0}, max_cycles=2
    )
    seed = next(s for s in range(100) if _resets(fleet, s))
    assert seed >= 0
    actions = np.zeros((4, fleet.n_auvs, 6))
    for _ in range(100):
        result = fleet.step(actions)
        if result.reset_error is not None:
            break
    else:
        pytest.fail("no auto-reset failed in 100 steps")
    stuck = fleet._unrestarted_episodes.tolist()
    ended = np.flatnonzero(result.terminated | result.truncated).tolist()
    assert stuck and set(stuck) <= set(ended)  # the step stands: its episode ends are reported, once
    assert all(np.array_equal(result.obs[e], result.final_obs[e]) for e in stuck)
    kept = pickle.loads(pickle.dumps(fleet))
    with pytest.raises(ScenarioError, match=re.escape(f"episode(s) {stuck} ended and could not restart")):
        fleet.step(actions)
    _assert_unchanged(fleet, kept)
    # a reset that cannot draw changes nothing either; one that can restarts them
    for s in range(1000):
        kept = pickle.loads(pickle.dumps(fleet))
        try:
            fleet.reset(episodes=stuck, seeds=[s + 7919 * j for j in range(len(stuck))])
            break
        except ScenarioError:
            _assert_unchanged(fleet, kept)
    assert fleet.step(actions).obs.shape == (4, fleet.n_auvs, fleet.layout.size)


def _resets(fleet, seed) -> bool:
    try:
        fleet.reset(seeds=seed)
    except ScenarioError:
        return False
    return True


def test_reward_weights_are_bounded_and_numpy_seeds_work_in_gymnasium():
    import gymnasium as gym

    with pytest.raises(ValueError, match=r"formation_weight must be a finite number in \[0, 1e\+06\]"):
        auv_env.parallel_env("formation", formation_weight=1e308)
    env = gym.make("auv_env/AUVFormation-v3", scenario="formation")
    a, _ = env.reset(seed=np.int64(3))
    b, _ = env.reset(seed=3)
    assert np.array_equal(a, b)
