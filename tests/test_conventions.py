"""The ecosystems' conventions: PettingZoo's module and max_cycles, info keys, deprecations, TorchRL."""

import functools
import types
import warnings

import gymnasium
import numpy as np
import pytest
from pettingzoo.test import max_cycles_test
from pettingzoo.utils.deprecated_module import DeprecatedEnv

import auv_env
from auv_env.env.batched import BatchedFleet
from auv_env.env.parallel import INFO_KEYS
from auv_env.envs import auv_formation_v3


def zero(env):
    return {a: np.zeros(6, dtype=np.float32) for a in env.agents}


def test_pettingzoo_max_cycles_test():
    # The checker resets unseeded and acts at random, and assumes every agent lives max_cycles steps. On
    # the default random_field, random full thrust hits a sphere within 3 steps in about 3% of draws
    # (spawns are 1.5 m from a surface), and on the formation scenario AUVs 2 and 3 (safety spheres
    # 0.81 m apart) collide within 4 steps at the default 30 m/s^2 in 13 of 300 seeded draws. So the
    # checker runs on the obstacle-free formation scenario with 1% of the default action scale: at
    # most 0.3 m/s^2, 2.4 cm in its 4 steps, so no draw can end an episode early.
    scale = 0.01 * auv_formation_v3.parallel_env(scenario="formation").action_scale
    module = types.SimpleNamespace(
        parallel_env=functools.partial(
            auv_formation_v3.parallel_env, scenario="formation", action_scale=scale
        ),
        env=functools.partial(auv_formation_v3.env, scenario="formation", action_scale=scale),
    )
    max_cycles_test(module)


def test_the_module_has_env_parallel_env_and_raw_env():
    from pettingzoo import AECEnv, ParallelEnv

    assert isinstance(auv_formation_v3.parallel_env(), ParallelEnv)
    assert isinstance(auv_formation_v3.raw_env(), AECEnv)
    wrapped = auv_formation_v3.env(scenario="formation", max_cycles=2)
    wrapped.reset(seed=0)
    assert wrapped.unwrapped.metadata["name"] == "auv_formation_v3"


@pytest.mark.parametrize("old", [0, 1, 2])
def test_removed_versions_raise_an_error_naming_v3(old):
    import auv_env.envs

    module = getattr(auv_env.envs, f"auv_formation_v{old}")  # what `from auv_env.envs import ...` does
    for make in (module.env, module.parallel_env, module.raw_env):
        with pytest.raises(DeprecatedEnv, match="auv_formation_v3"):
            make()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        with pytest.raises(gymnasium.error.DeprecatedEnv, match="AUVFormation-v3"):
            gymnasium.make(f"auv_env/AUVFormation-v{old}")


@pytest.mark.parametrize("scenario", ["multi_obstacle", "formation_disturbed", "random_field"])
def test_reset_and_step_infos_have_the_same_keys(scenario):
    env = auv_env.parallel_env(scenario, max_cycles=2)
    _, infos = env.reset(seed=0)
    for a in env.possible_agents:
        assert tuple(infos[a]) == INFO_KEYS
    while env.agents:
        _, _, _, _, infos = env.step(zero(env))
        for a in env.possible_agents:
            assert tuple(infos[a]) == INFO_KEYS
    genv = gymnasium.make("auv_env/AUVFormation-v3", scenario=scenario, max_cycles=1)
    _, info = genv.reset(seed=0)
    _, _, _, _, step_info = genv.step(np.zeros(genv.action_space.shape, dtype=np.float32))
    assert set(info) == set(step_info)


def test_time_limit_truncated_is_set_on_the_truncating_step_only():
    env = auv_env.parallel_env("multi_obstacle", max_cycles=3)
    env.reset(seed=0)
    flags = []
    while env.agents:
        _, _, terms, truncs, infos = env.step(zero(env))
        flags.append([infos[a]["TimeLimit.truncated"] for a in env.possible_agents])
        assert not any(terms.values())
    assert flags == [[False] * 3, [False] * 3, [True] * 3] and all(truncs.values())
    # a terminated episode is not truncated
    env = auv_env.parallel_env("formation")
    env.reset(seed=0)
    surge = {a: np.array([0, 0, 0, 1, 0, 0], dtype=np.float32) for a in env.possible_agents}
    while env.agents:
        _, _, terms, truncs, infos = env.step(surge)
    assert all(terms.values()) and not any(truncs.values()) and not infos["auv_0"]["TimeLimit.truncated"]


def test_max_cycles_and_duration_set_the_episode_length():
    assert auv_env.parallel_env("multi_obstacle").max_cycles == 500
    assert auv_env.parallel_env("multi_obstacle", max_cycles=25).max_cycles == 25
    assert auv_env.parallel_env("multi_obstacle", duration=2.5).max_cycles == 25
    assert auv_env.parallel_env("multi_obstacle", duration=2.5, max_cycles=25).max_cycles == 25


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(max_cycles=0), "max_cycles must be an integer >= 1"),
        (dict(max_cycles=-3), "max_cycles must be an integer >= 1"),
        (dict(max_cycles=2.5), "max_cycles must be an integer >= 1"),
        (dict(max_cycles=True), "max_cycles must be an integer >= 1"),
        (dict(max_cycles="25"), "max_cycles must be an integer >= 1"),
        (dict(duration=0.25), "not a whole number of control steps"),
        (dict(duration=float("nan")), "duration must be a positive number"),
        (dict(duration=2.0, max_cycles=25), "conflict"),
    ],
)
def test_bad_episode_lengths_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        auv_env.parallel_env("multi_obstacle", **kwargs)
    with pytest.raises(ValueError, match=message):
        BatchedFleet("multi_obstacle", 2, **kwargs)


def test_render_takes_a_positional_mode():
    env = auv_env.parallel_env("multi_obstacle", render_mode="rgb_array", max_cycles=2)
    env.reset(seed=0)
    frame = env.render("rgb_array")  # RLlib's ParallelPettingZooEnv passes the mode
    assert frame.ndim == 3 and frame.dtype == np.uint8
    with pytest.warns(UserWarning, match="ignored"):
        other = env.render("human")
    assert other.shape == frame.shape


def test_torchrl_pettingzoo_wrapper_checks_specs_and_rolls_out():
    torchrl = pytest.importorskip("torchrl")
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    del torchrl
    env = PettingZooWrapper(
        env=auv_env.parallel_env("multi_obstacle_disturbed", max_cycles=10), return_state=True, use_mask=False
    )
    check_env_specs(env)
    rollout = env.rollout(25, break_when_any_done=False)  # crosses two time limits and their resets
    assert rollout["next", "auv", "reward"].shape == (25, 3, 1)
    assert rollout["next", "auv", "truncated"].sum() == 2 * 3


def test_the_env_and_simulate_agree_on_a_scenario_duration_that_is_not_whole_steps():
    odd = auv_env.load_scenario("formation", ["duration=0.25"])  # 2.5 control steps of 0.1 s
    with pytest.raises(ValueError, match="not a whole number of control steps"):
        auv_env.parallel_env(odd)
    with pytest.raises(ValueError, match="not a whole number of control steps"):
        auv_env.simulate(odd)
    assert auv_env.parallel_env(odd, max_cycles=3).max_cycles == 3  # an explicit length replaces it
