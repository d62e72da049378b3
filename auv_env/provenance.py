"""How an output set was made, and whether a directory holds another run's.

Every output directory of ``auv-env simulate`` records, under ``"provenance"`` in ``metrics.json`` and
as the JSON string ``provenance`` in ``rollout.npz``: the command line, the run's inputs (scenario as
given and as drawn, seed, ``--set`` overrides, policy, duration), the files of the set, the package
version, and the git commit of the checkout the package runs from (with ``dirty`` when its tracked
files differ from it), when there is one. No clock time: the same command on the same code writes the
same bytes.

``metrics.json`` is written last, so a directory whose ``metrics.json`` lists a file holds that file
from the same run. :func:`check_output_dir` refuses, before any work, a directory that holds a
different run's set (or files of an unfinished one) unless the caller overwrites it.
"""

from __future__ import annotations

import json
import platform
import shlex
import subprocess
from pathlib import Path

__all__ = ["OutputDirError", "check_output_dir", "git_state", "previous_outputs", "provenance"]

#: The inputs that make two runs the same run (a re-run of the same inputs may replace its own set).
IDENTITY = ("scenario_source", "scenario", "seed", "overrides", "policy", "duration")


class OutputDirError(ValueError):
    """An output directory that holds another run's files."""


def git_state(path: str | Path | None = None) -> dict:
    """``{"commit": sha, "dirty": bool}`` of the git checkout whose top is ``path`` (by default the
    directory holding this package), or ``{}`` when there is none (an installed wheel) or no git."""
    root = Path(path) if path is not None else Path(__file__).resolve().parent.parent

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    # the checkout must be this package's own: an installed copy inside another repository (a venv in
    # a user's project) is not
    top = git("rev-parse", "--show-toplevel")
    if top is None or Path(top).resolve() != root.resolve():
        return {}
    commit, status = git("rev-parse", "HEAD"), git("status", "--porcelain", "--untracked-files=no")
    if commit is None or status is None:
        return {}
    return {"commit": commit, "dirty": bool(status)}


def provenance(argv: list[str] | None, **inputs) -> dict:
    """The record of one run: ``command`` (``auv-env`` and ``argv``, or ``None`` from Python), the
    ``inputs`` (keyword arguments: see :data:`IDENTITY`), the package version, Python, and git."""
    from auv_env import __version__

    return {
        "command": None if argv is None else shlex.join(["auv-env", *argv]),
        **inputs,
        "auv_env_version": __version__,
        "python": platform.python_version(),
        **{f"git_{k}": v for k, v in git_state().items()},
    }


def _read_metrics(out: Path) -> dict | None:
    path = out / "metrics.json"
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise OutputDirError(
            f"{path} cannot be read ({err}); give another --out or pass --overwrite"
        ) from None
    return data if isinstance(data, dict) else {}


def previous_outputs(out: str | Path) -> list[str]:
    """The files the set in ``out`` lists as its own (none if it lists none)."""
    data = _read_metrics(Path(out)) or {}
    files = (data.get("provenance") or {}).get("outputs") or []
    return [f for f in files if isinstance(f, str) and "/" not in f and f not in ("", ".", "..")]


def _same(key: str, a, b) -> bool:
    if key == "overrides" and isinstance(a, list) and isinstance(b, list):
        return _effective(a) == _effective(b)  # the same settings in another order are the same run
    return a == b


def _effective(overrides: list) -> dict:
    """``KEY=VALUE`` items as the settings they make: the last of a key wins."""
    out = {}
    for item in overrides:
        key, _, value = str(item).partition("=")
        out[key.strip()] = value.strip()
    return dict(sorted(out.items()))


def check_output_dir(out: str | Path, record: dict, ours: tuple[str, ...], *, overwrite: bool) -> None:
    """Refuse ``out`` if it holds another run's set, or files named as the set's (``ours``) without a
    ``metrics.json`` that says whose they are. A re-run of the same inputs (:data:`IDENTITY`) may
    replace its own set; ``overwrite`` allows any."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputDirError(f"--out {out} is a file, not a directory")
    if overwrite or not out.exists():
        return
    data = _read_metrics(out)
    if data is None:
        mine = sorted(p.name for p in out.iterdir() if p.name in ours)
        if mine:
            raise OutputDirError(
                f"{out} holds {', '.join(mine)} but no metrics.json (an unfinished or older run); give "
                "another --out or pass --overwrite"
            )
        return
    before = data.get("provenance")
    if not isinstance(before, dict):
        raise OutputDirError(
            f"{out} holds a run made before outputs recorded how they were made; give another --out or "
            "pass --overwrite"
        )
    differ = [k for k in IDENTITY if not _same(k, before.get(k), record.get(k))]
    if differ:
        said = "; ".join(f"{k}: {before.get(k)!r} there, {record.get(k)!r} now" for k in differ)
        raise OutputDirError(f"{out} holds another run ({said}); give another --out or pass --overwrite")
