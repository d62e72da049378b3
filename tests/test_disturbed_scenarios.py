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
