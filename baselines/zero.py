"""Free drift: the zero wrench, for comparisons (``--policy none``)."""

from __future__ import annotations

import numpy as np

from auv_env.world.scenario import Scenario
from auv_env.world.state import FleetState

__all__ = ["ZeroPolicy"]


class ZeroPolicy:
    """Applies no wrench: the fleet drifts under its own dynamics."""

    name = "none"
    needs_nothing = True  # reads no state: it flies any scenario, a channel or a sonar included

    def __init__(self, scenario: Scenario) -> None:
        self.n = scenario.n_auvs
        self.diagnostics: dict[str, np.ndarray] = {}

    def reset(self, state: FleetState | None = None) -> None:
        self.diagnostics = {}

    def __call__(self, state: FleetState) -> np.ndarray:
        return np.zeros((self.n, 6))
