"""One way to check a TOML table, shared by every config this package reads: scenario files and their
``[disturbance]`` (:mod:`auv_env.world`), training and RLlib configs and sweep files (:mod:`training`).

A table's schema is a dictionary ``key -> Check``; a :class:`Check` is what a value must be, said once
for the message (``"an integer >= 1"``) and once as a test. :func:`check_table` refuses an unknown key
and a value that fails its check with a :class:`TableError` (a ``ValueError``) whose message names the
key's full path and, when known, the file, says what was expected and what came in; it returns the
table as it was given (it never edits a table, so a refused table leaves every caller's state as it
was).

Why a small helper and not a schema library: pydantic (the obvious candidate) would turn these
dictionaries into models for errors that say about as much ("Input should be greater than 0"), adds a
compiled dependency and ~0.1 s to the import of the scenario loader (``auv_env`` imports it at
start-up), and keys with dotted paths into arrays of tables (``formation.slots[1].position``) would
still need code of our own.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, NamedTuple

from auv_env.checks import is_integer, is_real

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "Check",
    "TableError",
    "boolean",
    "check_keys",
    "check_seeds",
    "check_table",
    "choice",
    "integer",
    "number",
    "table",
    "text",
]


class TableError(ValueError):
    """An invalid key or value of a config table.

    Attributes:
        key: the key's full path (``ppo.n_steps``, ``disturbance.current``), or ``None`` for the table.
        source: the file the table came from (``None`` if not from a file, or not known).
    """

    def __init__(self, message: str, *, key: str | None = None, source: str | Path | None = None) -> None:
        self.key = key
        self.source = None if source is None else str(source)
        self.reason = message
        super().__init__(message if source is None else f"{source}: {message}")

    def located(self, source: str | Path | None) -> TableError:
        """The same error naming ``source`` (the file the bad value came from)."""
        if source is None or self.source is not None:
            return self
        return type(self)(self.reason, key=self.key, source=source)


class Check(NamedTuple):
    """What a value must be: ``expected`` completes "expected ..." in a message, ``ok(value)`` tests it."""

    expected: str
    ok: Callable[[Any], bool]


def _range(low, high, low_open: bool, high_open: bool) -> str:
    if low is not None and high is not None:
        return f" in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    if low is not None:
        return f" {'>' if low_open else '>='} {low:g}"
    if high is not None:
        return f" {'<' if high_open else '<='} {high:g}"
    return ""


def number(low=None, high=None, *, low_open: bool = False, high_open: bool = False, what="a number") -> Check:
    """A finite real (not a bool) within the bounds (closed unless ``*_open``)."""

    def ok(v) -> bool:
        if not is_real(v):
            return False
        above = low is None or (v > low if low_open else v >= low)
        below = high is None or (v < high if high_open else v <= high)
        return above and below

    return Check(what + _range(low, high, low_open, high_open), ok)


def integer(minimum: int | None = None, *, maximum: int | None = None, note: str = "") -> Check:
    """An integer (not a bool) of at least ``minimum`` (and at most ``maximum``); ``note`` is added to
    the message."""
    if minimum is not None and maximum is not None:
        expected = f"an integer in [{minimum}, {maximum}]"
    else:
        expected = "an integer" + ("" if minimum is None else f" >= {minimum}")
    expected += f" ({note})" if note else ""

    def ok(v) -> bool:
        return is_integer(v) and (minimum is None or v >= minimum) and (maximum is None or v <= maximum)

    return Check(expected, ok)


def choice(*values) -> Check:
    """One of ``values``."""
    shown = [repr(v) for v in values]
    expected = shown[0] if len(shown) == 1 else f"{', '.join(shown[:-1])} or {shown[-1]}"
    return Check(expected, lambda v: isinstance(v, type(values[0])) and v in values)


def boolean() -> Check:
    return Check("true or false", lambda v: isinstance(v, bool))


def text(expected: str, ok: Callable[[str], bool] = bool) -> Check:
    """A string passing ``ok`` (by default: non-empty)."""
    return Check(expected, lambda v: isinstance(v, str) and bool(ok(v)))


def table(expected: str = "a table") -> Check:
    return Check(expected, lambda v: isinstance(v, dict))


def _path(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def check_keys(
    values: Any,
    allowed: Iterable[str],
    where: str = "",
    *,
    source: str | Path | None = None,
    error: type[TableError] = TableError,
    what: str = "key",
    unknown: str | None = None,
) -> dict:
    """``values`` is a table whose keys are all ``allowed``; returns it. ``where`` is the table's path
    (``""`` at the top); ``what`` names its keys in the message ("unknown training key(s) ..."), or
    ``unknown`` says what the first unknown key is not ("ppo.epochs: not a PPO argument ...")."""
    allowed = list(allowed)
    if not isinstance(values, dict):
        raise error(
            f"{where}: expected a table, got {type(values).__name__}", key=where or None, source=source
        )
    extra = sorted(set(values) - set(allowed))
    if extra:
        key = _path(where, extra[0])
        if unknown is not None:
            message = f"{key}: {unknown}; expected one of {sorted(allowed)}"
        else:
            names = ", ".join(_path(where, k) for k in extra)
            message = f"unknown {what}(s) {names}; expected one of {', '.join(allowed)}"
        raise error(message, key=key, source=source)
    return values


def check_seeds(value: Any, key: str, *, source: str | Path | None = None) -> list[int]:
    """A non-empty list of distinct integers >= 0 (seeds), as a list of ints."""
    if not isinstance(value, list) or not value:
        raise TableError(
            f"{key}: expected a non-empty list of integers >= 0, got {value!r}", key=key, source=source
        )
    bad = [v for v in value if not (is_integer(v) and v >= 0)]
    if bad:
        raise TableError(
            f"{key}: expected integers >= 0, got {bad[0]!r} in {value!r}", key=key, source=source
        )
    if len(set(value)) < len(value):
        raise TableError(f"{key}: a seed is listed twice in {value!r}", key=key, source=source)
    return [int(v) for v in value]


def check_table(
    values: Any,
    checks: dict[str, Check],
    where: str = "",
    *,
    source: str | Path | None = None,
    error: type[TableError] = TableError,
    what: str = "key",
    unknown: str | None = None,
    closed: bool = True,
) -> dict:
    """Every value of ``values`` present in ``checks`` passes its check; with ``closed``, a key without
    a check is an error (:func:`check_keys`). Returns ``values``, untouched."""
    if closed:
        check_keys(values, checks, where, source=source, error=error, what=what, unknown=unknown)
    elif not isinstance(values, dict):
        raise error(
            f"{where}: expected a table, got {type(values).__name__}", key=where or None, source=source
        )
    for key, check in checks.items():
        if key in values and not check.ok(values[key]):
            path = _path(where, key)
            raise error(f"{path}: expected {check.expected}, got {values[key]!r}", key=path, source=source)
    return values


def parse_toml(text: str, source: str | Path | None = None, error: type[TableError] = TableError) -> dict:
    """``text`` parsed as TOML; bad TOML, or TOML nested past what the parser's recursion reaches, is
    one ``error`` naming ``source``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise error(f"not valid TOML: {err}", source=source) from None
    except RecursionError:
        raise error(
            "not valid TOML here: its arrays or tables are nested too deeply", source=source
        ) from None


def read_toml(path: str | Path, error: type[TableError] = TableError) -> dict:
    """The TOML file at ``path`` (UTF-8, as TOML requires); a file that is not UTF-8 or not valid TOML
    is one ``error`` naming the file."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        raise error(
            f"not UTF-8 text (byte {err.start}: {err.reason}); TOML files are UTF-8", source=path
        ) from None
    return parse_toml(text, path, error)
