"""The one reader of model files: every loader (evaluate, simulate's learned policies, resume, the
new-run guard, shipping) reads a model through here, so a bad file is one :class:`ModelFileError`
naming the file and the part that is wrong, never a message from zipfile, json or torch.

A model is SB3's zip (members ``data``, JSON, and ``policy.pth``, itself a torch zip archive) with
``auv_env.json`` beside them (:mod:`training.checkpoint`). A truncated model may still open as a zip:
zipfile then finds the end of the embedded ``policy.pth`` archive and lists *its* members, so the
members are checked by name, and their checksums, before anything is read.
"""

from __future__ import annotations

import io
import json
import sys
import zipfile
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["METADATA", "ModelFileError", "check_model_file", "load_model", "read_metadata"]

METADATA = "auv_env.json"
#: The members SB3's loader reads.
SB3_MEMBERS = ("data", "policy.pth")


class ModelFileError(ValueError):
    """A model file that cannot be read; ``path`` is the file, ``part`` the member (or ``None``)."""

    def __init__(self, path: str | Path, problem: str, part: str | None = None) -> None:
        self.path, self.part, self.problem = Path(path), part, problem
        where = f"{path}" if part is None else f"{path} (member {part})"
        super().__init__(f"{where}: {problem}")


def _one_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}".rstrip(": ")


def _archive(path: Path) -> zipfile.ZipFile:
    """``path`` opened as a model's zip, its members named as SB3's and their checksums checked."""
    if not path.is_file():
        raise ModelFileError(path, "no such model file")
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, zipfile.LargeZipFile) as err:
        raise ModelFileError(path, f"not a model file (not a zip archive: {err}; truncated?)") from None
    except OSError as err:
        raise ModelFileError(path, f"cannot be read: {err.strerror or err}") from None
    names = archive.namelist()
    missing = [m for m in SB3_MEMBERS if m not in names]
    if missing:
        archive.close()
        raise ModelFileError(
            path,
            f"truncated or not an SB3 model: its zip directory lacks {', '.join(missing)} "
            f"(it lists {len(names)} member(s){', e.g. ' + names[0] if names else ''})",
        )
    try:
        bad = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as err:  # a member cut short
        archive.close()
        raise ModelFileError(path, f"truncated or corrupt ({_one_line(err)})") from None
    if bad is not None:
        archive.close()
        raise ModelFileError(path, "corrupt: its checksum does not match", part=bad)
    return archive


def _json_member(path: Path, archive: zipfile.ZipFile, member: str) -> dict:
    try:
        value = json.loads(archive.read(member))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ModelFileError(path, f"not valid JSON ({err})", part=member) from None
    if not isinstance(value, dict):
        raise ModelFileError(path, f"expected a JSON object, got a {type(value).__name__}", part=member)
    return value


def read_metadata(path: str | Path) -> dict | None:
    """The metadata inside a model, else its ``.toml`` beside it (models from before 0.3), else
    ``None``; a file that is no readable model is a :class:`ModelFileError`."""
    path = Path(path)
    with _archive(path) as archive:
        if METADATA in archive.namelist():
            return _json_member(path, archive, METADATA)
    beside = path.parent / f"{path.name.removesuffix('.zip')}.toml"
    if not beside.is_file():
        return None
    try:
        return tomllib.loads(beside.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as err:
        raise ModelFileError(beside, f"the model's summary is not valid TOML ({_one_line(err)})") from None


def check_model_file(path: str | Path) -> dict | None:
    """:func:`read_metadata`, after checking every member SB3 reads: ``data`` is a JSON object and
    ``policy.pth`` a torch archive of weights."""
    import torch

    path = Path(path)
    with _archive(path) as archive:
        _json_member(path, archive, "data")
        try:
            torch.load(io.BytesIO(archive.read("policy.pth")), map_location="cpu", weights_only=True)
        except Exception as err:  # torch's errors are many kinds and many lines: one line, the file
            raise ModelFileError(
                path, f"not a torch archive of weights ({_one_line(err)})", part="policy.pth"
            ) from None
    return read_metadata(path)


def load_model(path: str | Path, **kwargs):
    """``PPO.load(path, **kwargs)`` after :func:`check_model_file`; what SB3 still refuses is a
    :class:`ModelFileError` naming the file."""
    from stable_baselines3 import PPO

    check_model_file(path)
    try:
        return PPO.load(path, **kwargs)
    except Exception as err:
        raise ModelFileError(path, f"SB3 cannot load it ({_one_line(err)})") from None
