"""The paper's point agent (sec. 4.1): energy never increases; it reaches its target past the obstacle."""

import numpy as np
import pytest

from baselines.point_agent import Disc, simulate_point_agent


@pytest.mark.parametrize("offset", [0.05, -0.05, 0.0, 0.4])
def test_reaches_the_target_past_a_convex_obstacle_without_touching_it(offset):
    r = simulate_point_agent([0.0, offset], [0.0, 0.0], [10.0, 0.0], Disc((5.0, 0.0), 1.0), duration=30.0)
    assert np.linalg.norm(r.q[-1] - [10.0, 0.0]) < 1e-3
    assert r.clearance.min() > 0.0
    # the energy never increases (tolerance: 1e-10 of the initial energy, the splitting's O(dt^3) per step)
    assert np.diff(r.energy).max() <= 1e-10 * r.energy[0]
    assert r.energy[-1] < 1e-6 * r.energy[0]


def test_without_the_gyroscope_the_agent_would_hit_the_obstacle():
    # with no detection range the law is pure potential + dissipation, straight through the disc
    r = simulate_point_agent(
        [0.0, 0.0], [0.0, 0.0], [10.0, 0.0], Disc((5.0, 0.0), 1.0), detection_range=0.0, duration=30.0
    )
    assert r.clearance.min() < 0.0
