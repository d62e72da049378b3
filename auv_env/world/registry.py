"""One registry of named scenarios: the TOML files in ``auv_env/scenarios`` and the generated families.

A *generated* scenario (``random_field``, ``random_field_disturbed``) is a seeded family: every draw is a
new formation and obstacle field. The envs and the batched simulator draw a new one at every reset from
their own generator; :func:`load_scenario` draws one from a seed. Every place that takes a scenario name
(``auv-env scenarios``, ``simulate``, ``evaluate``, ``train``, ``parallel_env``, ``gymnasium.make``,
``BatchedFleet``) goes through this module, so a new family registered here works everywhere.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from auv_env.world import scenario as _files
from auv_env.world.random_field import random_field_raw
from auv_env.world.scenario import Scenario, ScenarioError, apply_overrides, scenario_from_dict

__all__ = ["GENERATED", "GeneratedScenario", "builtin_scenarios", "is_generated", "load_scenario"]


@dataclass(frozen=True)
class GeneratedScenario:
    """A seeded family of scenarios.

    Attributes:
        name: the registry name.
        description: one line for ``auv-env scenarios``.
        defaults: the generator's keyword arguments that define the family (a function, so that the
            TOML files it reads are read only when asked for).
        generator: ``generator(rng=..., **arguments) -> dict``, a TOML-shaped scenario dictionary.
    """

    name: str
    description: str
    defaults: Callable[[], dict]
    generator: Callable[..., dict] = random_field_raw

    def arguments(self, overrides: dict | None = None) -> dict:
        """The family's generator arguments with ``overrides`` (user keyword arguments) on top."""
        if overrides is not None and not isinstance(overrides, dict):
            raise TypeError(
                f"{self.name}: generator arguments must be a dict, got {type(overrides).__name__}"
            )
        return {**self.defaults(), **(overrides or {})}

    def draw(self, rng: np.random.Generator, arguments: dict, overrides=()) -> Scenario:
        """One scenario of the family from ``rng`` (which it advances), with ``KEY=VALUE`` overrides."""
        return scenario_from_dict(apply_overrides(self.generator(rng=rng, **arguments), overrides))


def _field_defaults() -> dict:
    return {"n_auvs": 3}


def _disturbed_defaults() -> dict:
    """Random fields flown by ``multi_obstacle_disturbed``'s vehicle in its water, with its sensors."""
    raw = _files.load_scenario_file("multi_obstacle_disturbed").raw
    return {"n_auvs": 3, "vehicle": raw["vehicle"], "disturbance": raw["disturbance"]}


#: A mixed family's fleet: the field's own vehicle leads, then BlueROV2 Heavies and it alternate.
MIXED_VEHICLES = ["vehicle", "bluerov2_heavy"]
#: ... integrated at 0.05 s: the BlueROV2's damping needs <= 0.087 s (design section 19) ...
MIXED_PHYSICS_DT = 0.05
#: ... at a pace a BlueROV2 holds (its top surge speed is 0.85 m/s; a start above it saturates its
#: thrusters from the first step, and a saturated light vehicle drags the consensus of a large fleet
#: into a spiral: the paper's fleet flew apart at 8 AUVs from random_field's 0.67 +- 0.3 m/s), in slots
#: 5 m apart (at random_field's 10 m the reference's 8-AUV mixed fleet spun up and flew apart even from
#: 0.5 m off its slots without a sphere in sight: the wedge's 35 m lever arm; docs/fleets.md).
MIXED_FIELD = {"cruise_speed": 0.4, "surge_sigma": 0.1, "spacing": 5.0}


def _mixed_defaults() -> dict:
    """Random fields flown by a fleet that alternates the paper's vehicle and the BlueROV2 Heavy."""
    return {
        **_field_defaults(),
        **MIXED_FIELD,
        "vehicles": list(MIXED_VEHICLES),
        "physics_dt": MIXED_PHYSICS_DT,
    }


def _mixed_disturbed_defaults() -> dict:
    """The mixed fleet in ``multi_obstacle_disturbed``'s water (its paper vehicle's drag and limits)."""
    return {**_disturbed_defaults(), **MIXED_FIELD, "vehicles": list(MIXED_VEHICLES),
            "physics_dt": MIXED_PHYSICS_DT}  # fmt: skip


def _acoustic_defaults() -> dict:
    """Random fields whose AUVs talk over ``multi_obstacle_acoustic``'s modem."""
    raw = _files.load_scenario_file("multi_obstacle_acoustic").raw
    return {"n_auvs": 3, "communication": raw["communication"]}


#: The generated families, by name.
GENERATED: dict[str, GeneratedScenario] = {
    "random_field": GeneratedScenario(
        "random_field",
        "random formation crossing a field of spheres, some moving",
        _field_defaults,
    ),
    "random_field_disturbed": GeneratedScenario(
        "random_field_disturbed",
        "random_field with multi_obstacle_disturbed's current, damping, limits, model error and noise",
        _disturbed_defaults,
    ),
    "random_field_mixed": GeneratedScenario(
        "random_field_mixed",
        "random_field flown by a mixed fleet: the paper's vehicle and BlueROV2 Heavies, alternating",
        _mixed_defaults,
    ),
    "random_field_mixed_disturbed": GeneratedScenario(
        "random_field_mixed_disturbed",
        "random_field_mixed in random_field_disturbed's water, with its sensors and model error",
        _mixed_disturbed_defaults,
    ),
    "random_field_acoustic": GeneratedScenario(
        "random_field_acoustic",
        "random_field with multi_obstacle_acoustic's modem: states exchanged over a lossy TDMA channel",
        _acoustic_defaults,
    ),
}


def is_generated(source) -> bool:
    """Whether ``source`` names a generated family."""
    return isinstance(source, str) and source in GENERATED


def builtin_scenarios() -> dict[str, str]:
    """Names of every registered scenario (files and generated families) and their descriptions."""
    return {**_files.scenario_files(), **{g.name: g.description for g in GENERATED.values()}}


def load_scenario(
    source: str | Path | Scenario, overrides=(), *, seed: int | None = None, rng=None
) -> Scenario:
    """A scenario by registry name or TOML path, or ``source`` itself, with ``KEY=VALUE`` overrides.

    A generated family is drawn from ``rng``, else from a fresh generator seeded with ``seed`` (0 by
    default): the draw an env makes after ``reset(seed=seed)``.
    """
    if is_generated(source):
        family = GENERATED[source]
        if rng is None:
            rng = np.random.default_rng(0 if seed is None else seed)
        return family.draw(rng, family.arguments(), overrides)
    if (
        isinstance(source, str)
        and source not in _files.scenario_files()
        and not (source.endswith(".toml") or Path(source).exists())
    ):
        raise ScenarioError(
            f"unknown scenario {source!r}; registered: {sorted(builtin_scenarios())}, or give a .toml path"
        )
    return _files.load_scenario_file(source, overrides)
