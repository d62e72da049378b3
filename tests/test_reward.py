"""auv_formation_v1's reward: its optimum is the task, so no gaming policy beats the paper's controller."""

import numpy as np
import pytest

import auv_env
from auv_env.env.core import REWARD_TERMS
from baselines.gaming import GAMING_POLICIES, episode_return

#: The traps (auv-env claims) are built to defeat controllers, the reference included: see below.
TRAPS = ("trap_sphere", "trap_concave", "trap_graze", "trap_crossing")
SCENARIOS = sorted(set(auv_env.builtin_scenarios()) - set(TRAPS))


def test_every_registered_scenario_is_ranked():
    # the paper's three, their disturbed variants, and the generated families
    assert {"formation", "multi_obstacle_disturbed", "random_field", "random_field_disturbed"} <= set(
        SCENARIOS
    )


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_reference_has_the_highest_return(scenario, seed):
    reference = episode_return(scenario, "reference", seed)
    assert not reference["terminated"]
    for name in GAMING_POLICIES:
        gamed = episode_return(scenario, name, seed)
        assert gamed["return"] < reference["return"], (name, gamed, reference)


def test_on_the_traps_the_return_ranks_what_the_claims_found():
    """On the traps the reference is not the best policy, and the return says so: in the U it collides
    (terminated, below a fleet that passes a sphere dead ahead); beside the grazed sphere, coasting on in
    formation (zero action: the sphere does not block the slot) beats its swerve. Every gaming policy
    that leaves the envelope still scores far below it."""
    concave = episode_return("trap_concave", "reference", 0)
    assert concave["terminated"]
    assert concave["return"] < episode_return("trap_sphere", "reference", 0)["return"]
    graze = episode_return("trap_graze", "reference", 0)
    coast = episode_return("trap_graze", "zero action", 0)
    assert not graze["terminated"] and not coast["terminated"]
    assert coast["return"] > graze["return"]
    for name in ("full surge", "full spin", "random"):
        assert episode_return("trap_graze", name, 0)["return"] < graze["return"]


def step_bound(env) -> float:
    w = env.weights
    return w["formation"] * w["formation_cap"] + w["velocity"] * w["velocity_cap"] + w["control"]


def test_a_terminated_episode_is_charged_the_bound_for_every_skipped_step():
    env = auv_env.parallel_env("formation")
    env.reset(seed=0)
    surge = GAMING_POLICIES["full surge"]
    while env.agents:
        action = surge(env.perceived_state(), None)
        _, rewards, terms, truncs, infos = env.step({a: action[i] for i, a in enumerate(env.possible_agents)})
    assert all(terms.values()) and not any(truncs.values())
    steps = round(infos["auv_0"]["t"] / env.scenario.control_dt)
    left = env.max_cycles - steps
    assert left > 400  # full thrust leaves the envelope within seconds
    for a in env.possible_agents:
        assert infos[a]["diverged"]
        assert infos[a]["reward_termination"] == pytest.approx(-step_bound(env) * left, rel=1e-12)
        assert rewards[a] == pytest.approx(sum(infos[a][k] for k in REWARD_TERMS), rel=1e-12)
        assert rewards[a] <= -step_bound(env) * left


def test_a_surviving_step_costs_at_most_the_bound_and_nothing_for_termination():
    env = auv_env.parallel_env("formation", max_cycles=60)
    env.reset(seed=0)
    bound = step_bound(env)
    zero = {a: np.zeros(6) for a in env.possible_agents}
    while env.agents:  # free drift: the formation error grows past the cap
        _, rewards, terms, _, infos = env.step(zero)
        for a in env.possible_agents:
            assert not terms[a] and infos[a]["reward_termination"] == 0.0
            assert -bound <= rewards[a] <= 0.0


def test_the_caps_bind_only_beyond_what_the_reference_reaches():
    env = auv_env.parallel_env("formation", formation_cap=1.0)  # a cap the reference does exceed
    env.reset(seed=0)
    _, _, _, _, infos = env.step({a: np.zeros(6) for a in env.possible_agents})
    assert infos["auv_0"]["reward_formation"] == pytest.approx(-1.0)
    uncapped = auv_env.parallel_env("formation")
    uncapped.reset(seed=0)
    _, _, _, _, infos = uncapped.step({a: np.zeros(6) for a in uncapped.possible_agents})
    assert infos["auv_0"]["reward_formation"] < -1.0


@pytest.mark.parametrize("key", ["formation_cap", "velocity_cap"])
@pytest.mark.parametrize("value", [-1.0, float("nan"), float("inf"), "50", True])
def test_invalid_caps_are_named(key, value):
    with pytest.raises(ValueError, match=key):
        auv_env.parallel_env("formation", **{key: value})
