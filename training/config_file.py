"""Training configs as TOML: defaults, updated by a file and by ``--set`` overrides, every key checked.

Shared by ``auv-env train`` (:mod:`training.train`) and ``auv-env rllib`` (:mod:`training.rllib`): a
config is a dictionary of values and tables; a file or an override may set any key the defaults have,
a table key by key. Keys and values are checked with :mod:`auv_env.tables` (the one idiom of every
config this package reads): an unknown key or an invalid value is a :class:`~auv_env.tables.TableError`
(a ``ValueError``) naming the key, and the file when the value came from one.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Callable
from pathlib import Path

from auv_env.tables import TableError, check_keys, read_toml

__all__ = ["load_config_file", "read_config"]


def read_config(
    defaults: dict, path: str | Path | None, overrides: dict | None, what: str, example: str
) -> dict:
    """``defaults`` updated by the TOML file at ``path`` and then by ``overrides`` (neither is
    edited). ``what`` names the kind of config in messages ("training", "RLlib"), ``example`` where to
    find one."""
    return _merge(defaults, _updates(path, overrides, what, example), what, path)


def load_config_file(
    defaults: dict,
    path: str | Path | None,
    overrides: dict | None,
    what: str,
    example: str,
    validate: Callable[[dict], None],
) -> dict:
    """:func:`read_config`, then ``validate(config)``; a :class:`TableError` it raises names the file
    when the bad key's value came from the file (and not from ``overrides``)."""
    file, given = _updates(path, overrides, what, example)
    config = _merge(defaults, (file, given), what, path)
    try:
        validate(config)
    except TableError as err:
        if path is not None and err.key is not None and _holds(file, err.key) and not _holds(given, err.key):
            raise err.located(path) from None
        raise
    return config


def _updates(path, overrides, what: str, example: str) -> tuple[dict, dict]:
    file: dict = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"{what} config {str(path)!r} does not exist (see {example})")
        file = read_toml(path)
    return file, dict(overrides or {})


def _merge(defaults: dict, updates: tuple[dict, dict], what: str, path=None) -> dict:
    config = copy.deepcopy(defaults)
    for update, source in zip(updates, (path, None), strict=True):
        check_keys(update, defaults, what=f"{what} key", source=source)
        for key, value in update.items():
            if isinstance(defaults[key], dict):
                if not isinstance(value, dict):
                    raise TableError(
                        f"{key}: expected a table, e.g. {key} = {{...}}, got {value!r}",
                        key=key,
                        source=source,
                    )
                config[key] = {**config[key], **copy.deepcopy(value)}
            else:
                config[key] = copy.deepcopy(value)
    return config


def _holds(table: dict, key: str) -> bool:
    """Whether ``table`` sets the key path ``key`` (``ppo.n_steps``, ``mix[0].scenario``)."""
    node = table
    for part in key.split("."):
        name = part.split("[")[0]
        if not isinstance(node, dict) or name not in node:
            return False
        node = node[name]
        for index in map(int, re.findall(r"\[(\d+)\]", part)):
            if not isinstance(node, list) or index >= len(node):
                return False
            node = node[index]
    return True
