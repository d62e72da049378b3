"""The environments' settings, one signature for the batched fleet, the ParallelEnv and the Gymnasium env.

:meth:`EnvSettings.from_arguments` is the only place the keyword arguments are spelled (scenario,
episode length, observation and reward settings, action scale): the envs take ``**settings`` and hand
them over, so a new setting is added here once. Each bad value is a clear ``ValueError`` naming the
argument; an unknown one a ``TypeError`` listing the known ones.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass

import gymnasium
import numpy as np

from auv_env.checks import is_integer, is_real
from auv_env.env.core import (
    FORMATION_CAP,
    PROGRESS_WEIGHT,
    VELOCITY_CAP,
    ObservationContext,
    fleet_action_scale,
    reward_weights,
)
from auv_env.world.registry import GENERATED, GeneratedScenario, is_generated, load_scenario
from auv_env.world.scenario import MAX_STEPS, Scenario

__all__ = ["MAX_WEIGHT", "SETTING_NAMES", "TERMINATE", "EnvSettings", "episode_steps"]

#: ``terminate``: a failure (a collision, a divergence) ends the whole episode, as in the paper's
#: scenarios and every published table, or only its own agent (design section 20).
TERMINATE = ("fleet", "agent")

#: Largest reward weight, cap or sensing range: beyond it a reward overflows to -inf over an episode.
MAX_WEIGHT = 1e6


def _bounded(name: str, value) -> float:
    if not (is_real(value) and 0 <= value <= MAX_WEIGHT):
        raise ValueError(f"{name} must be a finite number in [0, {MAX_WEIGHT:g}], got {value!r}")
    return float(value)


def episode_steps(scenario: Scenario, max_cycles=None, duration=None) -> int:
    """Control steps in an episode: ``max_cycles``, else ``duration`` (s), else the scenario's duration.

    ``max_cycles`` is an integer >= 1; a duration is a positive whole number of control steps; both
    given must agree. The one check behind ``simulate`` and the envs.
    """
    steps = None
    if max_cycles is not None:
        if not is_integer(max_cycles) or max_cycles < 1:
            raise ValueError(f"max_cycles must be an integer >= 1, got {max_cycles!r}")
        steps = int(max_cycles)
    if duration is None and steps is not None:
        return steps
    seconds = scenario.duration if duration is None else duration
    if not (is_real(seconds) and seconds > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {seconds!r}")
    if seconds / scenario.control_dt > MAX_STEPS:
        raise ValueError(
            f"duration {seconds} s is {seconds / scenario.control_dt:.3g} control steps of "
            f"{scenario.control_dt} s; at most {MAX_STEPS:,} are supported"
        )
    n = round(seconds / scenario.control_dt)
    if n < 1 or abs(n * scenario.control_dt - seconds) > 1e-9 * max(1.0, seconds):
        raise ValueError(
            f"duration {seconds} s is not a whole number of control steps of {scenario.control_dt} s"
        )
    if steps is not None and steps != n:
        raise ValueError(
            f"max_cycles={steps} and duration={seconds} s ({n} steps of {scenario.control_dt} s) "
            "conflict; give one of them"
        )
    return n


@dataclass(frozen=True, eq=False)
class EnvSettings:
    """Validated settings of ``auv_formation_v3`` (see the ParallelEnv for the arguments).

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
    action_scales: np.ndarray  # (N, 6), each AUV's (its vehicle's)
    shield: bool = False
    neighbour_ages: bool = False  # the observation's neighbour_age block (design section 18)
    terminate: str = "fleet"  # a failure ends the episode ("fleet") or its agent alone ("agent")
    max_neighbours: int | None = None  # neighbour slots: None, one per topology neighbour; k, the k nearest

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
        progress_weight=PROGRESS_WEIGHT,
        random_field=None,
        shield=False,
        neighbour_ages=None,
        terminate="fleet",
        max_neighbours=None,
    ) -> EnvSettings:
        """Validated settings; the arguments are the ParallelEnv's (its docstring describes them)."""
        if not isinstance(shield, bool):
            raise TypeError(f"shield must be True or False, got {shield!r}")
        if terminate not in TERMINATE:
            raise ValueError(
                f"terminate must be one of {list(TERMINATE)} (a failure ends the episode, or its agent "
                f"alone), got {terminate!r}"
            )
        if neighbour_ages is not None and not isinstance(neighbour_ages, bool):
            raise TypeError(f"neighbour_ages must be True, False or None, got {neighbour_ages!r}")
        if not is_integer(n_obstacle_observations) or n_obstacle_observations < 0:
            raise ValueError(
                f"n_obstacle_observations must be an integer >= 0, got {n_obstacle_observations!r}"
            )
        if max_neighbours is not None and (not is_integer(max_neighbours) or max_neighbours < 1):
            raise ValueError(
                f"max_neighbours must be None (every topology neighbour) or an integer >= 1, got "
                f"{max_neighbours!r}"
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
            "progress": _bounded("progress_weight", progress_weight),
        }
        if max_neighbours is not None and scn.informed:
            raise ValueError(
                "max_neighbours: the nearest neighbours are taken from the true or perceived state, which "
                "a scenario with a [communication] channel or a [sonar] does not give its AUVs; leave it None"
            )
        return cls(
            scenario=scn,
            family=family,
            random_field=arguments,
            max_cycles=episode_steps(scn, max_cycles, duration),
            n_obstacle_observations=int(n_obstacle_observations),
            sensing_range=_bounded("sensing_range", sensing_range),
            weights=weights,
            action_scales=fleet_action_scale(scn, action_scale),
            shield=shield,
            # by default under a channel only; True gives exact exchange the same layout (ages 0), so
            # one policy serves both
            neighbour_ages=scn.communication is not None if neighbour_ages is None else neighbour_ages,
            terminate=terminate,
            max_neighbours=None if max_neighbours is None else int(max_neighbours),
        )

    @classmethod
    def of(cls, scenario, settings: dict, owner: str) -> EnvSettings:
        """:meth:`from_arguments` of ``settings``, the keyword arguments an env was given, with an
        unknown one a ``TypeError`` that names ``owner`` and lists :data:`SETTING_NAMES`."""
        unknown = sorted(set(settings) - set(SETTING_NAMES))
        if unknown:
            raise TypeError(
                f"{owner} got unknown setting(s) {unknown}; the settings are {list(SETTING_NAMES)}"
            )
        return cls.from_arguments(scenario, **settings)

    @property
    def reward_weights(self) -> np.ndarray:
        """The weights as the reward kernel takes them."""
        return reward_weights(self.weights)

    def context(self, scenario: Scenario | None = None) -> ObservationContext:
        """What observing ``scenario`` (this one by default) needs, precomputed."""
        return ObservationContext.from_scenario(
            self.scenario if scenario is None else scenario, self.n_obstacle_observations, self.sensing_range,
            self.neighbour_ages, self.max_neighbours,
        )  # fmt: skip

    def agent_spaces(self) -> tuple[gymnasium.spaces.Box, gymnasium.spaces.Box]:
        """Each AUV's observation and action spaces."""
        size = self.context().layout.size
        return (
            gymnasium.spaces.Box(-np.inf, np.inf, (size,), np.float32),
            gymnasium.spaces.Box(-1.0, 1.0, (6,), np.float32),
        )


#: The settings every env takes as keyword arguments (those of :meth:`EnvSettings.from_arguments`).
SETTING_NAMES = tuple(
    name
    for name, p in inspect.signature(EnvSettings.from_arguments).parameters.items()
    if p.kind is inspect.Parameter.KEYWORD_ONLY
)
