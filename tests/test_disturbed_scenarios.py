"""The disturbed obstacle scenarios meet their obstacles whatever the seed (the current drifts the fleet)."""

import numpy as np
import pytest

import auv_env
from baselines import ConsensusGyroPolicy


def avoidances(name: str, seed: int) -> set[tuple[int, int]]:
    """The (AUV, obstacle) pairs, 0-based, whose gyroscopic term acted at some step."""
    scn = auv_env.load_scenario(name)
    policy = ConsensusGyroPolicy(scn)
    acting = set()

    class Watch:
        name = "consensus_gyro"

        def reset(self, state=None):
            policy.reset(state)

        def __call__(self, state):
            wrench = policy(state)
            d = policy.diagnostics
            acting.update((int(i), int(d["obstacle"][i])) for i in np.flatnonzero(d["avoiding"]))
            return wrench

    auv_env.simulate(scn, Watch(), seed=seed)
    return acting


@pytest.mark.parametrize("name", ["multi_obstacle_disturbed", "moving_obstacle_disturbed"])
def test_some_auv_avoids_on_every_seed(name):
    met = [avoidances(name, seed) for seed in range(30)]
    assert all(met), [s for s, m in enumerate(met) if not m]


def test_each_sphere_of_the_static_field_is_met_on_most_seeds():
    met = [avoidances("multi_obstacle_disturbed", seed) for seed in range(10)]
    for k in range(3):
        assert sum(any(o == k for _, o in m) for m in met) >= 8, k


def test_a_disturbance_is_frozen_and_knows_whether_it_has_a_current():
    """``has_current`` is computed once, so the current must not change under it: it is read-only."""
    import dataclasses

    from auv_env.world.disturbance import Disturbance

    still = Disturbance()
    assert not still.has_current
    with pytest.raises(ValueError, match="read-only"):
        still.current[0] = 1.0
    assert dataclasses.replace(still, current=np.array([0.0, 0.3, 0.0])).has_current
    assert Disturbance(current_sigma=0.05).has_current
    assert auv_env.load_scenario("multi_obstacle_disturbed").disturbance.has_current
