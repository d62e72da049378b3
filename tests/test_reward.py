"""auv_formation_v3's reward: its optimum is the task, so no gaming policy beats the paper's controller."""

import numpy as np
import pytest

import auv_env
from auv_env.env.batched import BatchedFleet
from auv_env.env.core import PROGRESS_CAP, REWARD_TERMS
from baselines.gaming import ALL_GAMING, GAMING_POLICIES, episode_return

#: The traps (auv-env claims) are built to defeat controllers, the reference included: see below.
TRAPS = ("trap_sphere", "trap_concave", "trap_graze", "trap_crossing")
#: Under an acoustic channel the reference itself brakes to a stop (design section 18): braking it
#: further is no worse, so the ranking below cannot hold there; test_the_channels_stall_is_charged does.
ACOUSTIC = tuple(name for name in auv_env.builtin_scenarios() if name.endswith("_acoustic"))
#: Under the disturbed scenarios' noise, current and model error the paper's law loses a fleet with
#: BlueROV2s (design section 19: 4 of 10 seeds collide, RMS error about 50 m): a braked reference
#: scores above it there, and the ranking cannot hold; the mixed random fields in that water alike
#: (seed 0: the reference braking at 0.05/s returned -1407 against its own -1740).
UNFLOWN = ("multi_obstacle_mixed_disturbed", "random_field_mixed_disturbed")
SCENARIOS = sorted(set(auv_env.builtin_scenarios()) - set(TRAPS) - set(ACOUSTIC) - set(UNFLOWN))


def test_every_registered_scenario_is_ranked():
    # the paper's three, their disturbed variants, and the generated families
    assert {"formation", "multi_obstacle_disturbed", "random_field", "random_field_disturbed"} <= set(
        SCENARIOS
    )


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_reference_has_the_highest_return(scenario, seed):
    # a scheduled loss ends a fleet's episode: with one, the agents leave alone
    kwargs = {"terminate": "agent"} if auv_env.load_scenario(scenario).events else {}
    reference = episode_return(scenario, "reference", seed, **kwargs)
    assert not reference["terminated"]
    for name in ALL_GAMING:
        gamed = episode_return(scenario, name, seed, **kwargs)
        assert gamed["return"] < reference["return"], (name, gamed, reference)


@pytest.mark.parametrize("scenario", ACOUSTIC)
def test_the_channels_stall_is_charged(scenario):
    """The reference under the shipped modem stops its fleet (stale neighbours pull each AUV back): the
    return charges it, far below the same reference's under exact exchange."""
    assert len(ACOUSTIC) == 4
    exact = scenario.removesuffix("_acoustic")
    stalled, flown = (episode_return(name, "reference", 0)["return"] for name in (scenario, exact))
    assert stalled < flown - 800, (stalled, flown)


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
    return (
        w["formation"] * w["formation_cap"] + w["velocity"] * w["velocity_cap"] + w["control"]
        + w["progress"] * PROGRESS_CAP
    )  # fmt: skip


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


def _fleet_velocity(env) -> np.ndarray:
    state = env.fleet_state()
    return np.einsum("nij,nj->ni", state.pose[:, :3, :3], state.twist[:, 3:]).mean(axis=0)


def test_the_progress_term_charges_the_fleets_velocity_error_from_its_initial_velocity():
    """-w_p min(|vbar - c| / |c|, 2), the same for every agent: 0 at reset, where vbar = c; the fleet's
    own velocity after each step gives the value the info reports."""
    env = auv_env.parallel_env("formation", max_cycles=200, progress_weight=2.5)
    _, infos = env.reset(seed=0)
    cruise = _fleet_velocity(env)
    assert np.linalg.norm(cruise) > 0.1
    assert all(infos[a]["reward_progress"] == 0.0 for a in env.possible_agents)
    brake = np.zeros(6)
    brake[3] = -0.003  # 0.09 m/s^2 astern: the fleet slows, stops (8 s), then backs away
    seen = set()
    while env.agents:
        _, rewards, _, _, infos = env.step({a: brake for a in env.agents})
        v = _fleet_velocity(env)
        error = min(np.linalg.norm(v - cruise) / np.linalg.norm(cruise), PROGRESS_CAP)
        values = {infos[a]["reward_progress"] for a in env.possible_agents}
        assert len(values) == 1
        assert values.pop() == pytest.approx(-2.5 * error, rel=1e-9, abs=1e-12)
        seen.add(error)
        for a in env.possible_agents:
            assert rewards[a] == pytest.approx(sum(infos[a][k] for k in REWARD_TERMS), rel=1e-12)
    # from slowing down, through standing still, to the cap (backing away at cruise speed)
    assert min(seen) < 0.5 and any(0.9 < s < 1.1 for s in seen) and max(seen) == PROGRESS_CAP


def _fleet_flying(velocities) -> tuple[np.ndarray, np.ndarray]:
    """Poses ``(1, N, 4, 4)`` and body twists ``(1, N, 6)`` of AUVs with inertial ``velocities (N, 3)``,
    each in its own attitude (so the body frame matters)."""
    from scipy.spatial.transform import Rotation

    velocities = np.asarray(velocities, dtype=np.float64)
    n = len(velocities)
    rotations = Rotation.random(n, random_state=1).as_matrix()
    pose = np.broadcast_to(np.eye(4), (1, n, 4, 4)).copy()
    pose[0, :, :3, :3] = rotations
    twist = np.zeros((1, n, 6))
    twist[0, :, 3:] = np.einsum("nji,nj->ni", rotations, velocities)  # R^T v: the body velocity
    return pose, twist


@pytest.mark.parametrize(
    "name, fleet_velocity, error",
    [
        ("cruising on", [1.0, 0.0, 0.0], 0.0),
        ("standing still", [0.0, 0.0, 0.0], 1.0),
        ("speeding at twice the cruise", [2.0, 0.0, 0.0], 1.0),  # v2 charged nothing
        ("turned 60 degrees at cruise speed", [0.5, np.sqrt(0.75), 0.0], 1.0),  # v2: 0.5
        ("diving at cruise speed, keeping the cruise", [1.0, 0.0, -1.0], 1.0),  # v2: nothing
        ("turned 60 degrees, sped up to keep the cruise", [1.0, np.sqrt(3.0), 0.0], np.sqrt(3.0)),  # v2: 0
        ("backing away at three times the cruise", [-3.0, 0.0, 0.0], PROGRESS_CAP),
    ],
)
def test_the_cruise_error_is_the_whole_velocity_error(name, fleet_velocity, error):
    """Speed, heading and depth alike: a fleet that speeds up is not free to turn or dive (v2 charged only
    the shortfall along the cruise, and a residual trained on it took its fleet under the spheres)."""
    from auv_env.env.core import cruise_error

    cruise = np.array([[0.6, 0.0, 0.0]])
    spread = np.array([[0.1, -0.2, 0.05], [-0.1, 0.1, 0.0], [0.0, 0.1, -0.05]])  # the fleet mean is kept
    pose, twist = _fleet_flying(0.6 * np.asarray(fleet_velocity) + spread)
    present = np.ones((1, 3), dtype=bool)
    assert cruise_error(0, pose, twist, cruise, present) == pytest.approx(error, abs=1e-12), name


def test_no_progress_is_charged_while_the_fleet_keeps_its_cruise_or_to_a_fleet_that_starts_at_rest():
    """The paper's controller in open water keeps its fleet's mean velocity (the consensus moves the AUVs'
    velocities towards their mean, not the mean); a fleet that started at rest is never charged."""
    from baselines import ConsensusGyroPolicy

    env = auv_env.parallel_env("formation", max_cycles=50, progress_weight=1.0)
    env.reset(seed=0)
    reference = ConsensusGyroPolicy(env.scenario)
    worst = 0.0
    while env.agents:
        action = np.clip(reference(env.perceived_state()) / env.action_scale, -1.0, 1.0)
        _, _, _, _, infos = env.step({a: action[i] for i, a in enumerate(env.possible_agents)})
        worst = max(worst, -infos["auv_0"]["reward_progress"])
    assert 0.0 <= worst < 0.02
    fleet = BatchedFleet("formation", 2)
    fleet.reset(seeds=[0, 1])
    fleet.cruise[:] = 0.0  # as for a fleet that started at rest
    result = fleet.step(-np.ones((2, fleet.n_auvs, 6)))
    assert (result.terms[..., REWARD_TERMS.index("reward_progress")] == 0.0).all()


def test_each_episode_keeps_the_cruise_it_was_reset_with():
    """The cruise is each episode's initial mean velocity, latched at reset: it stays while the fleet
    slows down, and an episode restarted by the batch (a new field) gets its new one."""
    fleet = BatchedFleet("random_field", 3, max_cycles=30, random_field={"cruise_speed": 1.0})
    fleet.reset(seeds=[0, 1, 2])

    def mean_velocity():
        return np.einsum("enij,enj->ei", fleet.pose[:, :, :3, :3], fleet.twist[:, :, 3:]) / fleet.n_auvs

    np.testing.assert_allclose(fleet.cruise, mean_velocity(), rtol=1e-12)
    np.testing.assert_allclose(fleet.cruise, [[1.0, 0.0, 0.0]] * 3, atol=1e-12)
    astern = np.zeros((3, fleet.n_auvs, 6))
    astern[..., 3] = -0.01
    for _ in range(29):
        result = fleet.step(astern)
    assert (mean_velocity()[:, 0] < 0.5).all()  # slowed down; the cruise it is charged against stays
    np.testing.assert_allclose(fleet.cruise, [[1.0, 0.0, 0.0]] * 3, atol=1e-12)
    assert (result.terms[..., REWARD_TERMS.index("reward_progress")] < -1.5).all()
    fleet.step(astern)  # the time limit: every episode draws a new field, at its cruise again
    np.testing.assert_allclose(fleet.cruise, mean_velocity(), rtol=1e-12)


def test_v1s_reward_paid_for_braking_and_v3s_does_not():
    """The bug the progress term closes: with it off (v1's reward), the paper's controller plus a brake
    outscores the controller; with the default weight it does not."""
    policies = ("reference", "reference, braking 0.2/s")
    v1 = [episode_return("multi_obstacle", p, 0, progress_weight=0.0)["return"] for p in policies]
    assert v1[1] > v1[0] + 100  # -267 against -526 when measured
    v3 = [episode_return("multi_obstacle", p, 0)["return"] for p in policies]
    assert v3[1] < v3[0]


def test_the_training_default_is_the_envs_and_old_runs_were_trained_without_it():
    from auv_env.env.core import PROGRESS_WEIGHT
    from training.train import _with_defaults
    from training.train_config import DEFAULTS, V1_PROGRESS_WEIGHT

    assert DEFAULTS["progress_weight"] == PROGRESS_WEIGHT
    assert _with_defaults({"name": "old"})["progress_weight"] == V1_PROGRESS_WEIGHT == 0.0
    assert _with_defaults({"progress_weight": 3.0})["progress_weight"] == 3.0
