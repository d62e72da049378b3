"""Outputs that are either complete or not there: write to a temporary file beside, then rename.

A run killed while writing, or a full disk, leaves the previous file (or none), never a truncated one:
``os.replace`` within one directory is atomic on POSIX and Windows. The temporary file is flushed to
disk before the rename, so a power cut cannot leave the new name pointing at empty blocks either.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

__all__ = [
    "DirectoryLock",
    "atomic_file",
    "atomic_path",
    "check_writable",
    "output_set",
    "write_json",
    "write_text",
]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: Permissions of a new file as open() would make it (tempfile's are 0600, private to the owner).
_FILE_MODE = 0o666 & ~_umask()


@contextmanager
def atomic_file(path: str | Path, mode: str = "wb") -> Iterator[IO]:
    """``with atomic_file(path) as f: ...`` writes ``f`` to ``path`` only if the block completes."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.fchmod(fd, _FILE_MODE)
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8", "newline": ""})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as err:
        Path(tmp).unlink(missing_ok=True)
        if err.filename is None:  # a write's error (a full disk) names no file: name the one written
            raise OSError(err.errno, err.strerror or str(err), str(path)) from err
        raise
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """``with atomic_path(path) as tmp: write(tmp)`` for writers that take a file name (ffmpeg): ``tmp``
    sits beside ``path`` with its suffix and replaces it only if the block completes."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.fchmod(fd, _FILE_MODE)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def check_writable(directory: str | Path) -> Path:
    """Refuse, before any work, a ``directory`` no file can be made in: one that exists read-only (a
    read-only mount, which ``os.access`` does not see for root), or whose nearest existing parent is.
    Tried by making a file there and removing it; nothing is created otherwise."""
    directory = Path(directory)
    folder = directory
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise NotADirectoryError(20, f"{folder} is not a directory", str(directory))
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".write-test.", suffix=".tmp")
    except OSError as err:
        raise OSError(err.errno, f"cannot write there ({err.strerror})", str(directory)) from None
    os.close(fd)
    os.unlink(probe)
    return directory


@contextmanager
def output_set(out: str | Path, replaced=(), *, last: str, kind: str = "set") -> Iterator[Path]:
    """``with output_set(out, old_names, last="metrics.json") as stage: write files into stage``
    writes a set of files into ``out`` as one. The files are staged in a hidden directory inside
    ``out`` and moved into place only once every one is written: ``last`` (the file that vouches for
    the set) is removed first and moved in after the others, and the files of the replaced set
    (``replaced``) that the new one lacks are removed. A write that fails (a full disk), or a kill
    before the move-in, leaves the previous set whole; a kill during the move-in (renames only) leaves
    the set without ``last``. The error names the file as it would be in ``out``. Hold ``out``'s
    :class:`DirectoryLock` around it: the stages other runs of ``kind`` left (killed) are removed."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob(f".{kind}-*.tmp"):
        if stale.is_dir():
            shutil.rmtree(stale, ignore_errors=True)
    stage = Path(tempfile.mkdtemp(dir=out, prefix=f".{kind}-", suffix=".tmp"))
    try:
        try:
            yield stage
        except OSError as err:
            inside = err.filename is not None and Path(err.filename).parent == stage
            if inside:
                name = Path(err.filename).name
                if name.startswith(".") and name.endswith(".tmp"):  # atomic_file's temporary
                    name = name[1:].rsplit(".", 2)[0]
                raise OSError(err.errno, err.strerror or str(err), str(out / name)) from err
            raise
        names = sorted(p.name for p in stage.iterdir())
        (out / last).unlink(missing_ok=True)
        for name in [n for n in names if n != last] + [n for n in names if n == last]:
            os.replace(stage / name, out / name)
        for name in sorted(set(replaced) - set(names)):
            if (out / name).is_file():
                (out / name).unlink()
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    with atomic_file(path, "w") as f:
        f.write(text)
    return Path(path)


def write_json(path: str | Path, data) -> Path:
    """Strict JSON (``NaN`` and infinities as ``null``: other readers reject them), written atomically."""
    return write_text(path, json.dumps(_strict(data), indent=2, allow_nan=False) + "\n")


def _strict(value):
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):  # NumPy scalars and arrays
        value = value.tolist()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    return value


class DirectoryLock:
    """``with DirectoryLock(path, what, name): ...`` holds ``path/.NAME.lock`` so that a second run
    writing the same files (the same ``name`` in the same directory) fails at once, with the holder's
    pid, instead of mixing its files with the first's; runs of other names share the directory. The
    lock is the OS's (``fcntl.flock``): it goes with the process, even one that is killed."""

    def __init__(self, path: str | Path, what: str = "run", name: str = "run") -> None:
        self.path = Path(path)
        self.what = what
        self.name = name
        self._file = None

    def __enter__(self) -> DirectoryLock:
        import fcntl

        self.path.mkdir(parents=True, exist_ok=True)
        f = open(self.path / f".{self.name}.lock", "a+")  # noqa: SIM115 - held until __exit__
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "unknown"
            f.close()
            raise RuntimeError(
                f"{self.path / self.name} is in use by another {self.what} (pid {holder}); wait for it to "
                "finish, or choose another output directory or name"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        self._file = f
        return self

    def __exit__(self, *exc) -> None:
        if self._file is not None:
            self._file.close()  # releases the lock
            self._file = None
