"""The environments' shared arguments, validated once for the ParallelEnv and the batched fleet.

:class:`EnvSettings` turns the keyword arguments both take (scenario, episode length, observation and
reward settings, action scale) into validated values, each a clear ``ValueError`` naming the argument.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium
import numpy as np

from auv_env.checks import is_integer, is_real
from auv_env.env.core import FORMATION_CAP, VELOCITY_CAP, ObservationContext, action_scale_for, reward_weights
from auv_env.sim import episode_steps
from auv_env.world.registry import GENERATED, GeneratedScenario, is_generated, load_scenario
from auv_env.world.scenario import Scenario

__all__ = ["MAX_WEIGHT", "EnvSettings"]

#: Largest reward weight, cap or sensing range: beyond it a reward overflows to -inf over an episode.
MAX_WEIGHT = 1e6


def _bounded(name: str, value) -> float:
    if not (is_real(value) and 0 <= value <= MAX_WEIGHT):
        raise ValueError(f"{name} must be a finite number in [0, {MAX_WEIGHT:g}], got {value!r}")
    return float(value)


@dataclass(frozen=True, eq=False)
class EnvSettings:
    """Validated settings of ``auv_formation_v1`` (see the ParallelEnv for the arguments).

    ``scenario`` is the scenario itself, or for a generated family the draw of a generator seeded
    with 0 (it fixes the fleet size, obstacle count and layout); ``family`` and ``random_field`` are
    the family and its generator arguments (``None`` for a file scenario).
    """

    scenario: Scenario
    family: GeneratedScenario | None
    random_field: dict | None
    max_cycles: int
    n_obstacle_observations: int
    sensing_range: float
    weights: dict
    action_scale: np.ndarray

    @classmethod
    def from_arguments(
        cls,
        scenario="multi_obstacle",
        *,
        max_cycles=None,
        duration=None,
        n_obstacle_observations=3,
        sensing_range=10.0,
        action_scale=None,
        formation_weight=1.0,
        velocity_weight=0.5,
        collision_penalty=100.0,
        control_weight=0.01,
        formation_cap=FORMATION_CAP,
        velocity_cap=VELOCITY_CAP,
        random_field=None,
    ) -> EnvSettings:
        if not is_integer(n_obstacle_observations) or n_obstacle_observations < 0:
            raise ValueError(
                f"n_obstacle_observations must be an integer >= 0, got {n_obstacle_observations!r}"
            )
        family = GENERATED[scenario] if is_generated(scenario) else None
        if family is not None:
            arguments = family.arguments(random_field)
            scn = family.draw(np.random.default_rng(0), arguments)
        else:
            if random_field is not None:
                raise ValueError(
                    f"random_field=... is only used with a generated scenario ({sorted(GENERATED)})"
                )
            arguments = None
            scn = load_scenario(scenario)
        weights = {
            "formation": _bounded("formation_weight", formation_weight),
            "velocity": _bounded("velocity_weight", velocity_weight),
            "collision": _bounded("collision_penalty", collision_penalty),
            "control": _bounded("control_weight", control_weight),
            "formation_cap": _bounded("formation_cap", formation_cap),
            "velocity_cap": _bounded("velocity_cap", velocity_cap),
        }
        return cls(
            scenario=scn,
            family=family,
            random_field=arguments,
            max_cycles=episode_steps(scn, max_cycles, duration),
            n_obstacle_observations=int(n_obstacle_observations),
            sensing_range=_bounded("sensing_range", sensing_range),
            weights=weights,
            action_scale=action_scale_for(scn, action_scale),
        )

    @property
    def reward_weights(self) -> np.ndarray:
        """The weights as the reward kernel takes them."""
        return reward_weights(self.weights)

    def context(self, scenario: Scenario | None = None) -> ObservationContext:
        """What observing ``scenario`` (this one by default) needs, precomputed."""
        return ObservationContext.from_scenario(
            self.scenario if scenario is None else scenario, self.n_obstacle_observations, self.sensing_range
        )

    def agent_spaces(self) -> tuple[gymnasium.spaces.Box, gymnasium.spaces.Box]:
        """Each AUV's observation and action spaces."""
        size = self.context().layout.size
        return (
            gymnasium.spaces.Box(-np.inf, np.inf, (size,), np.float32),
            gymnasium.spaces.Box(-1.0, 1.0, (6,), np.float32),
        )
