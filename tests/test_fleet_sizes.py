"""Fleet size as data (design section 21): random fields that draw their size, padding that never
leaks, ``max_neighbours`` (the nearest, nearest first, one layout for every fleet) and the state's
presence flags."""

import copy

import numba
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import auv_env
from auv_env.env.batched import BatchedFleet
from auv_env.env.observation import (
    nearest_in_complete_graph_into,
    nearest_neighbours_into,
    present_by_x_into,
    unpack_observation,
)
from auv_env.world.obstacles import fleet_safety_into, fleet_safety_swept_into
from auv_env.world.random_field import FieldDraw, FieldSampler, random_field, random_field_raw
from auv_env.world.scenario import ScenarioError, scenario_from_dict

RANGE = {"n_auvs": [3, 6]}


def _actions(steps, episodes, n, seed=0):
    return np.random.default_rng(seed).uniform(-0.3, 0.3, (steps, episodes, n, 6))


# ---- the draws -----------------------------------------------------------------------------------
def test_size_draws_are_reproducible_by_seed_and_cover_the_range():
    sampler = FieldSampler(n_auvs=[3, 8])
    rngs = numba.typed.List([np.random.default_rng(s) for s in range(40)])
    first = sampler.draw_many(rngs, np.arange(40))
    again = sampler.draw_many(numba.typed.List([np.random.default_rng(s) for s in range(40)]), np.arange(40))
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert set(first.size.tolist()) == set(range(3, 9))
    assert random_field(11, **RANGE).raw == random_field(11, **RANGE).raw


def test_a_fixed_size_draws_no_size_so_the_published_fields_stand():
    assert random_field_raw(5, n_auvs=[4, 4]) == random_field_raw(5, n_auvs=4)
    assert "event" not in random_field_raw(5, n_auvs=4)


def test_a_drawn_field_is_the_largest_fleet_with_the_others_lost_from_the_start():
    for seed in range(6):
        scn = random_field(seed, n_auvs=[3, 6])
        sampler = FieldSampler(n_auvs=[3, 6])
        size = int(sampler(np.random.default_rng(seed)).size)
        assert scn.n_auvs == 6
        assert [(e.t, e.auv, e.kind) for e in scn.events] == [(0.0, i, "lost") for i in range(size, 6)]
        # the first slots of the largest wedge are the smaller wedge
        small = FieldSampler(n_auvs=size)
        np.testing.assert_array_equal(sampler.slots[:size], small.slots)
        # the fleet's cruise is its own: the padded AUVs start at rest
        np.testing.assert_allclose(scn.initial_twist[:size, 3].mean(), sampler.cruise_speed)
        assert np.all(scn.initial_twist[size:] == 0)


@pytest.mark.parametrize(
    "n_auvs, shape, message",
    [
        ([5, 3], "wedge", r"2 <= lo <= hi"),
        ([1, 4], "wedge", r"2 <= lo <= hi"),
        ("4", "wedge", r"an integer >= 2 or a range"),
        ([3, 4.5], "wedge", r"an integer >= 2 or a range"),
        ([3, 4, 5], "wedge", r"an integer >= 2 or a range"),
        ([3, 6], "circle", r"'circle' changes with the size"),
    ],
)
def test_bad_sizes_are_named_errors(n_auvs, shape, message):
    with pytest.raises(ScenarioError, match=message):
        FieldSampler(n_auvs=n_auvs, shape=shape)
    with pytest.raises(ScenarioError, match=message):
        BatchedFleet("random_field", 2, random_field={"n_auvs": n_auvs, "shape": shape})


def test_a_grid_of_a_size_range_keeps_the_largest_fleets_rows():
    slots = FieldSampler(n_auvs=[3, 9], shape="grid").slots
    np.testing.assert_array_equal(slots[:5, :2], [[0, 0], [0, 10], [0, 20], [-10, 0], [-10, 10]])


# ---- padding never leaks -------------------------------------------------------------------------
@pytest.mark.parametrize("max_neighbours", [None, 2])
def test_padded_auvs_never_fly_and_never_reach_an_observation_or_a_reward(max_neighbours):
    fleet = BatchedFleet("random_field", 12, random_field=RANGE, max_neighbours=max_neighbours)
    obs = fleet.reset(seeds=3)
    pads = ~fleet.present
    assert pads.any() and (~pads).any(axis=1).all()
    np.testing.assert_array_equal(fleet.gone, pads)
    start = fleet.pose.copy()
    layout = fleet.layout
    for actions in _actions(15, 12, 6, seed=1):
        assert np.all(obs[pads] == 0)
        parts = unpack_observation(obs, layout)
        for e in range(12):
            size = int((~pads[e]).sum())
            seen = parts["neighbour_present"][e][~pads[e]].sum(axis=1)
            expected = size - 1 if max_neighbours is None else min(max_neighbours, size - 1)
            np.testing.assert_array_equal(seen, expected)
        result = fleet.step(actions)
        if result.terminated.any() or result.truncated.any():
            break  # a restart draws new sizes
        assert np.all(result.reward[pads] == 0) and np.all(result.terms[pads] == 0)
        np.testing.assert_array_equal(fleet.pose[pads], start[pads])  # held: never flown
        np.testing.assert_array_equal(result.present, ~pads)
        obs = result.obs


def test_a_padded_episode_scores_what_the_fleet_of_its_size_does():
    fleet = BatchedFleet("random_field", 1, random_field={"n_auvs": [3, 6]})
    fleet.reset(seeds=4)
    size = int(fleet.present[0].sum())
    assert size < 6
    raw = copy.deepcopy(fleet.episode_scenario(0).raw)
    raw["auv"] = raw["auv"][:size]
    raw["formation"]["slots"] = raw["formation"]["slots"][:size]
    del raw["event"]
    alone = BatchedFleet(scenario_from_dict(raw), 1)
    alone.reset(seeds=4)
    np.testing.assert_array_equal(alone.pose[0], fleet.pose[0, :size])
    for actions in _actions(10, 1, 6, seed=2):
        padded = fleet.step(actions)
        exact = alone.step(actions[:, :size])
        np.testing.assert_allclose(padded.reward[0, :size], exact.reward[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(padded.errors, exact.errors, rtol=1e-12)
        np.testing.assert_array_equal(fleet.pose[0, :size], alone.pose[0])
        mine = unpack_observation(padded.obs[0, :size], fleet.layout)
        theirs = unpack_observation(exact.obs[0], alone.layout)
        np.testing.assert_array_equal(mine["neighbour_X"][:, : size - 1], theirs["neighbour_X"])
        np.testing.assert_array_equal(mine["neighbour_present"][:, size - 1 :], 0)
        np.testing.assert_allclose(mine["slot_error"], theirs["slot_error"], rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(mine["obstacle_d"], theirs["obstacle_d"])


# ---- max_neighbours ------------------------------------------------------------------------------
def test_nearest_neighbours_are_the_nearest_present_nearest_first():
    rng = np.random.default_rng(0)
    for trial in range(50):
        n = int(rng.integers(2, 12))
        pose = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
        pose[:, :3, 3] = rng.integers(-3, 4, (n, 3)).astype(float)  # integer grid: ties
        present = rng.uniform(size=n) < 0.8
        neighbours = np.array([[k for k in range(n) if k != i] for i in range(n)], dtype=np.int64)
        slots = int(rng.integers(1, 5))
        chosen = np.empty((n, slots), dtype=np.int64)
        nearest_neighbours_into(pose, neighbours, present, chosen, np.empty(slots))
        for i in range(n):
            if not present[i]:
                assert np.all(chosen[i] == -1)
                continue
            others = [k for k in range(n) if k != i and present[k]]
            d2 = [np.sum((pose[k, :3, 3] - pose[i, :3, 3]) ** 2) for k in others]
            order = [others[j] for j in np.argsort(d2, kind="stable")][:slots]
            assert chosen[i].tolist() == order + [-1] * (slots - len(order)), (trial, i)


def test_max_neighbours_of_every_neighbour_scores_as_every_neighbour_does():
    actions = _actions(20, 4, 5, seed=3)
    results = []
    for k in (None, 4, 9):
        fleet = BatchedFleet("random_field", 4, random_field={"n_auvs": 5, "shape": "line"}, max_neighbours=k)
        fleet.reset(seeds=3)
        for a in actions:
            r = fleet.step(a)
        results.append((r, fleet.layout))
    (every, _), (four, layout4), (nine, layout9) = results
    for other in (four, nine):
        np.testing.assert_allclose(other.reward, every.reward, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(other.errors, every.errors, rtol=1e-12)
    assert layout4.n_neighbours == 4 and layout9.n_neighbours == 9
    assert np.all(unpack_observation(nine.obs, layout9)["neighbour_present"][..., 4:] == 0)


def test_max_neighbours_slots_are_nearest_first_and_fix_the_layout_for_every_size():
    sizes = {}
    for n_auvs in (3, 8, [3, 8]):
        env = auv_env.parallel_env("random_field", random_field={"n_auvs": n_auvs}, max_neighbours=3)
        sizes[str(n_auvs)] = env.observation_space("auv_0").shape
    assert len(set(sizes.values())) == 1, sizes
    # slot s of AUV i holds the s-th nearest: what the every-neighbour layout holds at that index
    field = {"n_auvs": 7, "shape": "grid"}
    near = BatchedFleet("random_field", 3, random_field=field, max_neighbours=3)
    every = BatchedFleet("random_field", 3, random_field=field)
    near.reset(seeds=8)
    every.reset(seeds=8)
    for a in _actions(5, 3, 7, seed=4):
        mine, all_of_them = near.step(a).obs, every.step(a).obs
    mine = unpack_observation(mine, near.layout)["neighbour_X"]
    theirs = unpack_observation(all_of_them, every.layout)["neighbour_X"]
    positions = near.pose[:, :, :3, 3]
    for e in range(3):
        for i in range(7):
            gaps = np.linalg.norm(positions[e] - positions[e, i], axis=1)
            gaps[i] = np.inf
            order = np.argsort(gaps, kind="stable")[:3]
            index_slots = [k if k < i else k - 1 for k in order]  # the every-neighbour slot of k
            np.testing.assert_allclose(mine[e, i], theirs[e, i, index_slots], rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("bad", [0, -1, 1.5, "3", True])
def test_bad_max_neighbours_are_named_errors(bad):
    with pytest.raises(ValueError, match="max_neighbours must be None"):
        auv_env.parallel_env("multi_obstacle", max_neighbours=bad)


def test_max_neighbours_is_refused_where_the_auvs_do_not_know_the_others_positions():
    with pytest.raises(ValueError, match=r"max_neighbours: .*\[communication\]"):
        auv_env.parallel_env("multi_obstacle_acoustic", max_neighbours=2)


# ---- the ParallelEnv -----------------------------------------------------------------------------
def test_possible_agents_are_the_largest_fleet_and_agents_those_drawn():
    env = auv_env.parallel_env("random_field", random_field=RANGE, max_neighbours=3)
    seen = set()
    for seed in range(12):
        env.reset(seed=seed)
        assert env.possible_agents == [f"auv_{i}" for i in range(6)]
        size = 6 - len(env.scenario.events)
        assert env.agents == env.possible_agents[:size]
        seen.add(size)
        state = env.state()
        assert state.shape == env.state_space.shape
        np.testing.assert_array_equal(state[-6:], [1.0] * size + [0.0] * (6 - size))
        pads = env.fleet_state().pose[size:]
        assert pads.size == 0 or np.any(pads != 0)  # the batch holds them; the state zeroes them
        vector = state[:-6]
        assert np.all(vector[1 + 16 * size : 1 + 16 * 6] == 0)
    assert len(seen) > 1
    parallel_api_test(
        auv_env.parallel_env("random_field", random_field=RANGE, max_neighbours=3), num_cycles=40
    )


def test_an_auv_lost_from_the_start_never_ends_a_fleet_episode():
    raw = copy.deepcopy(auv_env.load_scenario("formation").raw)
    raw["event"] = [{"t": 0.0, "auv": 2, "kind": "lost"}]
    fleet = BatchedFleet(scenario_from_dict(raw), 2, max_cycles=4)
    fleet.reset(seeds=0)
    np.testing.assert_array_equal(fleet.gone, [[False, False, True]] * 2)
    for step in range(10):  # across the in-step restart at the time limit
        r = fleet.step(np.zeros((2, 3, 6)))
        assert not r.terminated.any()
        assert r.truncated.all() == ((step + 1) % 4 == 0)
        np.testing.assert_array_equal(fleet.gone, [[False, False, True]] * 2)


def test_a_field_draw_carries_its_size():
    draw = FieldSampler(n_auvs=[2, 5])(np.random.default_rng(1))
    assert isinstance(draw, FieldDraw) and 2 <= int(draw.size) <= 5
    assert draw.start.shape == (5, 3)


def test_the_sweep_of_a_complete_graph_chooses_what_the_scan_does():
    rng = np.random.default_rng(1)
    for trial in range(200):
        n = int(rng.integers(2, 40))
        pose = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
        spread = rng.choice([1, 3, 50])
        pose[:, :3, 3] = rng.integers(-spread, spread + 1, (n, 3)).astype(float)  # ties and coincidences
        present = rng.uniform(size=n) < 0.85
        neighbours = np.array([[k for k in range(n) if k != i] for i in range(n)], dtype=np.int64)
        slots = int(rng.integers(1, 8))
        scan, sweep = (np.empty((n, slots), dtype=np.int64) for _ in range(2))
        nearest_neighbours_into(pose, neighbours, present, scan, np.empty(slots))
        xs, order = np.empty((n, 3)), np.empty(n, dtype=np.int64)
        m = present_by_x_into(pose, present, xs, order)
        assert m == present.sum() and np.all(np.diff(xs[order[:m], 0]) >= 0)
        assert sorted(order[:m].tolist()) == np.flatnonzero(present).tolist()
        nearest_in_complete_graph_into(sweep, np.empty(slots), xs, order, m)
        np.testing.assert_array_equal(sweep, scan, err_msg=f"trial {trial}")


def test_the_swept_safety_finds_every_collision_the_pairs_do():
    rng = np.random.default_rng(2)
    r_s = 0.5
    for trial in range(300):
        n = int(rng.integers(2, 30))
        pose = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
        pose[:, :3, 3] = rng.uniform(-3, 3, (n, 3)) * rng.choice([0.3, 1, 4])
        if trial % 3 == 0:  # pairs exactly at the touching distance, along x
            pose[1, :3, 3] = pose[0, :3, 3] + [2 * r_s, 0, 0]
        present = rng.uniform(size=n) < 0.85
        k = 3
        centre_distance = rng.uniform(0, 5, (n, k))
        radii = rng.uniform(0.5, 2, k)
        want_clear, want_hit = np.empty(n), np.empty(n, dtype=np.bool_)
        fleet_safety_into(pose, centre_distance, radii, r_s, present, want_clear, want_hit)
        xs, order = np.empty((n, 3)), np.empty(n, dtype=np.int64)
        m = present_by_x_into(pose, present, xs, order)
        clear, hit = np.empty(n), np.empty(n, dtype=np.bool_)
        fleet_safety_swept_into(centre_distance, radii, r_s, present, xs, order, m, clear, hit)
        np.testing.assert_array_equal(clear, want_clear)
        np.testing.assert_array_equal(hit, want_hit, err_msg=f"trial {trial}")
