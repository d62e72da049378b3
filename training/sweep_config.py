"""The sweep file: its TOML schema, checks and trials (``auv-env sweep --config FILE``; the keys are
:mod:`training.sweep`'s docstring), apart from the runner so that a sweep file is read and refused
without loading torch or Ray. Every error is a :class:`~auv_env.tables.TableError` naming the file and
the key, raised before Ray starts.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path

from auv_env.tables import (
    Check,
    TableError,
    check_keys,
    check_seeds,
    check_table,
    choice,
    integer,
    read_toml,
    text,
)
from training.distributed import absolute_scenario
from training.protocol import METRICS
from training.train_config import DEFAULTS as TRAINING_KEYS
from training.train_config import load_config

__all__ = ["RELATIVE", "Sweep", "Trial", "load_sweep"]

KEYS = ("name", "base", "seeds", "out", "set", "grid", "configs", "validation", "resources")
VALIDATION = {
    "scenarios": None,
    "seeds": None,
    "metric": "rms_formation_error",
    "select": "final",
    "baseline": "reference",
}
#: The scripted contenders a sweep may score its candidates against (``[validation] baseline``): the
#: relative error's denominator and the progress a candidate must keep. Under an acoustic channel the
#: ``predictor`` (the reference itself under exact exchange) is the one that flies the mission.
BASELINES = ("reference", "filtered", "predictor")
#: A metric of the sweep alone: per scenario, the trial's mean RMS formation error over the mean RMS of
#: the baseline (the reference unless [validation] baseline names another) on the same seeds; averaged
#: over the scenarios (scales differ 100x between them).
RELATIVE = "relative_rms_formation_error"
RESOURCES = {"cpus_per_trial": 1, "max_concurrent": 0, "max_failures": 1}
#: The checks of the top-level values, of ``[validation]`` and of ``[resources]``.
TOP = {
    "name": text("a non-empty name without '/'", lambda v: v != "" and "/" not in v),
    "base": text("a training config's path"),
    "out": text("a directory path"),
}
VALIDATION_CHECKS = {
    "scenarios": Check(
        "a non-empty list of scenarios",
        lambda v: isinstance(v, list) and bool(v) and all(isinstance(s, str) for s in v),
    ),
    "seeds": Check("a non-empty list of integers >= 0", lambda v: True),  # check_seeds says what is wrong
    "metric": choice(*METRICS, RELATIVE),
    "select": choice("final", "checkpoint"),
    "baseline": choice(*BASELINES),
}
RESOURCE_CHECKS = {"cpus_per_trial": integer(1), "max_concurrent": integer(0), "max_failures": integer(0)}
#: Keys a sweep sets itself in every trial's training config.
OWNED = ("name", "out", "seed")


@dataclass(frozen=True)
class Trial:
    """One training run of a sweep: configuration ``label`` (its overrides) with training ``seed``."""

    name: str
    label: str
    overrides: dict
    seed: int
    config: dict = field(repr=False)


@dataclass
class Sweep:
    """A validated sweep: its trials in table order, and how each is scored and scheduled."""

    name: str
    out: Path
    trials: list[Trial]
    keys: list[str]
    scenarios: list[str]
    validation_seeds: list[int]
    metric: str
    select: str
    cpus_per_trial: int
    max_concurrent: int
    max_failures: int
    baseline: str = "reference"

    def identity(self) -> dict:
        """What makes two sweeps the same (resources may change between a run and its resume)."""
        validation = {
            "scenarios": self.scenarios,
            "seeds": self.validation_seeds,
            "metric": self.metric,
            "select": self.select,
        }
        if self.baseline != "reference":  # the sweeps run before the key existed stay the same
            validation["baseline"] = self.baseline
        return {
            "name": self.name,
            "trials": [{"name": t.name, "config": t.config} for t in self.trials],
            "validation": validation,
        }


def _flatten(table: dict, prefix: str = "") -> dict:
    """``{"ppo": {"learning_rate": x}}`` -> ``{"ppo.learning_rate": x}`` (TOML's dotted keys nest)."""
    flat = {}
    for key, value in table.items():
        if isinstance(value, dict) and not prefix:
            flat.update(_flatten(value, f"{key}."))
        else:
            flat[prefix + key] = value
    return flat


def _nest(flat: dict) -> dict:
    nested: dict = {}
    for key, value in flat.items():
        head, sep, tail = key.partition(".")
        if sep:
            nested.setdefault(head, {})[tail] = value
        else:
            nested[key] = value
    return nested


def _configurations(raw: dict) -> list[dict]:
    """The configurations' overrides (flat dotted keys), from ``[grid]`` or ``[[configs]]``."""
    if "grid" in raw and "configs" in raw:
        raise TableError("give either [grid] or [[configs]], not both", key="configs")
    if "configs" in raw:
        configs = raw["configs"]
        if not isinstance(configs, list) or not configs or not all(isinstance(c, dict) for c in configs):
            raise TableError(
                f"configs: expected a non-empty list of tables [[configs]], got {configs!r}", key="configs"
            )
        return [_flatten(c) for c in configs]
    if "grid" not in raw:
        return [{}]  # one configuration, the base: a seed-only sweep
    grid = raw["grid"]
    if not isinstance(grid, dict) or not grid:
        raise TableError(
            "[grid] is empty: give each key a list of values, e.g. beta = [0.2, 0.4]", key="grid"
        )
    grid = _flatten(grid)
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise TableError(
                f"grid.{key}: expected a non-empty list of values, got {values!r}", key=f"grid.{key}"
            )
    keys = list(grid)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*grid.values())]


def _label(overrides: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in overrides.items()) or "base"


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a sweep file; every trial's training config is validated here, before Ray
    starts, so a bad value is a :class:`~auv_env.tables.TableError` (a ``ValueError``) naming the file
    and the key, rather than a failed trial."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"sweep config {str(path)!r} does not exist (see training/configs/sweep.toml)")
    raw = read_toml(path)
    try:
        return _sweep(raw, path)
    except TableError as err:
        raise err.located(path) from None


def _sweep(raw: dict, path: Path) -> Sweep:
    check_keys(raw, KEYS)
    for key in ("name", "seeds", "out"):
        if key not in raw:
            raise TableError(f"missing {key!r}", key=key)
    check_table(raw, TOP, closed=False)
    seeds = check_seeds(raw["seeds"], "seeds")
    base = raw.get("base")
    if base is not None:
        base = path.parent / base
    fixed = _flatten(check_keys(raw.get("set", {}), TRAINING_KEYS, "set", what="training key"))
    configurations = _configurations(raw)
    for key in {k for c in configurations for k in c} | set(fixed):
        if key.partition(".")[0] in OWNED:
            raise TableError(f"{key}: the sweep sets each trial's {', '.join(OWNED)} itself", key=key)
    validation = {**VALIDATION, **check_table(raw.get("validation", {}), VALIDATION_CHECKS, "validation")}
    validation_seeds = check_seeds(validation["seeds"], "validation.seeds")
    resources = {**RESOURCES, **check_table(raw.get("resources", {}), RESOURCE_CHECKS, "resources")}

    out = Path(raw["out"]).resolve()
    trials = []
    width = len(str(len(configurations) - 1))
    for index, overrides in enumerate(configurations):
        for seed in seeds:
            trial = f"c{index:0{width}d}-seed{seed}"
            where = f"configuration {index} ({_label(overrides)})"
            try:
                config = load_config(
                    base, _nest({**fixed, **overrides, "name": "model", "seed": seed, "out": "-"})
                )
            except TableError as err:
                raise TableError(f"{where}: {err}", key=err.key) from None
            config["out"] = str(out / "trials" / trial)
            config["scenario"] = absolute_scenario(config["scenario"])
            trials.append(Trial(trial, _label(overrides), overrides, seed, config))
    keys = list(dict.fromkeys(k for c in configurations for k in c))
    return Sweep(
        name=raw["name"],
        out=out,
        trials=trials,
        keys=keys,
        scenarios=[absolute_scenario(s) for s in validation["scenarios"]],
        validation_seeds=validation_seeds,
        metric=validation["metric"],
        select=validation["select"],
        cpus_per_trial=int(resources["cpus_per_trial"]),
        max_concurrent=int(resources["max_concurrent"]),
        max_failures=int(resources["max_failures"]),
        baseline=validation["baseline"],
    )
