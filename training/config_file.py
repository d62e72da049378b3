"""Training configs as TOML: defaults, updated by a file and by ``--set`` overrides, every key checked.

Shared by ``auv-env train`` (:mod:`training.train`) and ``auv-env rllib`` (:mod:`training.rllib`): a
config is a dictionary of values and tables; a file or an override may set any key the defaults have,
a table key by key. Unknown keys and invalid values are ``ValueError`` s that name them.
"""

from __future__ import annotations

import copy
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["check_values", "read_config"]


def read_config(
    defaults: dict, path: str | Path | None, overrides: dict | None, what: str, example: str
) -> dict:
    """``defaults`` updated by the TOML file at ``path`` and then by ``overrides``. ``what`` names
    the kind of config in messages ("training", "RLlib"), ``example`` where to find one."""
    config = copy.deepcopy(defaults)
    updates = []
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"{what} config {str(path)!r} does not exist (see {example})")
        try:
            updates.append(tomllib.loads(path.read_text()))
        except tomllib.TOMLDecodeError as err:
            raise ValueError(f"{path}: not valid TOML: {err}") from err
    if overrides:
        updates.append(overrides)
    for update in updates:
        unknown = sorted(set(update) - set(defaults))
        if unknown:
            raise ValueError(f"unknown {what} key(s) {unknown}; expected {sorted(defaults)}")
        for key, value in update.items():
            if isinstance(defaults[key], dict):
                if not isinstance(value, dict):
                    raise ValueError(f"{key}: expected a table, e.g. {key} = {{...}}, got {value!r}")
                config[key] = {**config[key], **value}
            else:
                config[key] = value
    return config


def check_values(values: dict, checks: dict, prefix: str = "", unknown: str | None = None) -> None:
    """Each ``values[key]`` passes ``checks[key] = (expected, ok)``. Keys without a check are an error
    (``unknown`` completes its message) when ``unknown`` is given; else only checked keys are read."""
    if unknown is not None:
        for key in values:
            if key not in checks:
                raise ValueError(f"{prefix}{key}: {unknown}; expected one of {sorted(checks)}")
        items = values.items()
    else:
        items = ((key, values[key]) for key in checks)
    for key, value in items:
        expected, ok = checks[key]
        if not ok(value):
            raise ValueError(f"{prefix}{key}: expected {expected}, got {value!r}")
