"""The compiled random-field draw: the same fields, bit for bit, as the vectorised NumPy draw it replaced
(kept here as the oracle), the same generator state afterwards, and the batched reset's initial state."""

import numba
import numpy as np
import pytest

from auv_env.world.random_field import FieldSampler, formation_shape, initial_state_of, random_field_raw
from auv_env.world.scenario import ScenarioError, scenario_from_dict
from auv_env.world.state import initial_state


def numpy_draw(rng, *, n_auvs=3, shape="wedge", spacing=10.0, n_obstacles=5, radius_range=(1.0, 2.5),
               speed_range=(0.0, 0.3), moving_fraction=0.3, cruise_speed=2.0 / 3.0, corridor=40.0,
               spawn_margin=1.5, max_tries=200):  # fmt: skip
    """The field draw as it was written in NumPy before it was compiled (commit c972bb9)."""
    lo, hi = radius_range
    slots = formation_shape(shape, int(n_auvs), spacing)
    centre = slots.mean(axis=0)
    start = slots - centre + rng.normal(scale=0.15 * spacing, size=slots.shape) * [1, 1, 0.1]
    start[:, 2] += -5.0
    for i in range(1, n_auvs):
        while np.linalg.norm(start[:i] - start[i], axis=1).min() < 1.0:
            start[i] += rng.normal(size=3) * [1, 1, 0]
    velocity = cruise_speed + rng.normal(scale=0.3, size=n_auvs)
    velocity -= velocity.mean() - cruise_speed
    half_width = np.abs(slots[:, 1] - centre[1]).max() + spacing
    placed = np.empty((n_obstacles, 4))
    low = np.array([10.0, -half_width, -0.6])
    high = np.array([10.0 + corridor, half_width, 0.6])
    velocities = np.zeros((n_obstacles, 3))
    for k in range(n_obstacles):
        for first in range(0, max_tries, 16):
            tries = min(16, max_tries - first)
            r = rng.uniform(lo, hi, size=tries)
            c = rng.uniform(low, high, size=(tries, 3))
            c[:, 2] = -5.0 + c[:, 2] * r
            gap_spawn = np.sqrt(((start[None] - c[:, None]) ** 2).sum(-1)).min(axis=1) - r
            gap_other = (
                np.sqrt(((placed[None, :k, :3] - c[:, None]) ** 2).sum(-1)) - placed[None, :k, 3] - r[:, None]
            ).min(axis=1, initial=np.inf)
            ok = np.flatnonzero((gap_spawn >= spawn_margin) & (gap_other >= 1.0))
            if ok.size:
                break
        else:
            return None
        placed[k, :3], placed[k, 3] = c[ok[0]], float(r[ok[0]])
        if rng.uniform() < moving_fraction:
            heading = rng.uniform(0, 2 * np.pi)
            velocities[k, :2] = rng.uniform(*speed_range) * np.array([np.cos(heading), np.sin(heading)])
    return start, velocity, placed[:, :3], placed[:, 3], velocities


PARAMETERS = [
    {},
    {"n_auvs": 3, "shape": "grid"},
    {"n_auvs": 9, "shape": "circle", "n_obstacles": 12},
    {"n_auvs": 10, "shape": "line", "spacing": 0.5},  # crowded starts: the re-draw loop runs
    {"n_auvs": 12, "shape": "column", "n_obstacles": 25, "moving_fraction": 0.9, "speed_range": (0.1, 0.5)},
    {"n_obstacles": 0},
    {"n_obstacles": 30, "corridor": 30.0, "max_tries": 37},  # blocks of 16 tries and a short last one
]


@pytest.mark.parametrize("kwargs", PARAMETERS, ids=range(len(PARAMETERS)))
def test_compiled_draw_equals_the_numpy_draw_bit_for_bit(kwargs):
    sampler = FieldSampler(**kwargs)
    for seed in range(40):
        rng_a, rng_b = np.random.default_rng(seed), np.random.default_rng(seed)
        expected = numpy_draw(rng_a, **kwargs)
        if expected is None:
            with pytest.raises(ScenarioError, match="could not place obstacle"):
                sampler(rng_b)
            continue
        draw = sampler(rng_b)
        for got, want in zip(
            (draw.start, draw.surge, draw.centers, draw.radii, draw.velocities), expected, strict=True
        ):
            assert got.shape == want.shape and np.array_equal(got, want)
        assert rng_a.random() == rng_b.random()  # the generators consumed exactly the same draws


def test_the_initial_state_of_a_draw_is_the_scenarios():
    for seed in range(10):
        raw = random_field_raw(seed, n_auvs=5, shape="wedge", disturbance={"current": [0.1, 0.0, 0.0]})
        draw = FieldSampler(n_auvs=5, shape="wedge")(np.random.default_rng(seed))
        state = initial_state_of(draw, current=[0.1, 0.0, 0.0])
        want = initial_state(scenario_from_dict(raw))
        for got, expected in zip(state, want, strict=True):
            assert np.array_equal(got, expected)


def test_sampler_of_ignores_the_scenario_tables_and_validates_once():
    sampler = FieldSampler.of({"n_auvs": 4, "duration": 5.0, "vehicle": {}, "disturbance": {}})
    assert sampler.n_auvs == 4
    for bad in ({"n_auvs": 1}, {"n_obstacles": -1}, {"radius_range": (2.0, 1.0)}, {"max_tries": 0}):
        with pytest.raises(ScenarioError):
            FieldSampler(**bad)
    with pytest.raises(
        ScenarioError, match=r"unknown argument\(s\) \['colour'\]; expected any of \['n_auvs'"
    ):
        FieldSampler.of({"colour": "blue"})


def test_draw_many_equals_one_draw_per_generator_in_turn():
    sampler = FieldSampler(n_auvs=4, shape="wedge", n_obstacles=6, moving_fraction=0.5)
    rngs = [np.random.default_rng(s) for s in range(10)]
    twins = [np.random.default_rng(s) for s in range(10)]
    episodes = np.array([3, 7, 0, 3])  # one generator twice: its second field continues its stream
    many = sampler.draw_many(numba.typed.List(rngs), episodes)
    for j, e in enumerate(episodes):
        one = sampler(twins[e])
        for got, want in zip(many, one, strict=True):
            assert np.array_equal(got[j], want)
    assert [r.random() for r in rngs] == [r.random() for r in twins]
    with pytest.raises(ScenarioError, match="could not place obstacle"):
        FieldSampler(n_obstacles=200, corridor=5.0, max_tries=20).draw_many(numba.typed.List(rngs), episodes)
