"""Where a training run's files are: the one map from a run's output directory and name to its files.

A run ``NAME`` in ``OUT`` writes ``OUT/NAME.zip`` (the model), ``OUT/NAME.toml`` (its readable
summary), ``OUT/checkpoints/NAME_STEPS_steps.zip`` with ``.state.pkl`` beside (the checkpoints),
``OUT/tensorboard/NAME_1/`` (the logs) and ``OUT/.NAME.lock``. Every path is the name with a suffix
appended, never ``Path.with_suffix`` (which would cut ``residual_beta0.3_3072_steps`` at its dot).

A name must round-trip: ``--resume OUT/NAME`` must find the run again. So a name is refused when it
ends in a suffix of the run's own files (``x.zip`` would be resumed as ``x``) or is the name of one of
its directories (``--resume OUT/checkpoints`` means that directory). This module loads neither torch
nor SB3: a config's name is checked before they load.
"""

from __future__ import annotations

import glob
import re
from dataclasses import dataclass
from pathlib import Path

__all__ = ["RESERVED_NAMES", "RunFiles", "checkpointed_runs", "is_run_name", "run_name_rule"]

#: The directories a run writes into beside its model: a run of one of these names cannot be resumed.
RESERVED_NAMES = ("checkpoints", "tensorboard")
#: Suffixes of a run's own files: a name ending in one would be read back without it.
_FILE_SUFFIXES = (".zip", ".toml", ".pkl", ".lock", ".tmp")
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
_STEPS = re.compile(r"_(\d+)_steps\.state\.pkl$")
#: tempfile.mkstemp's random part (auv_env.io.atomic_file writes ``.FILE.XXXXXXXX.tmp``)
_TEMP = r"\.[a-z0-9_]{8}\.tmp"

run_name_rule = (
    "a non-empty file name of letters, digits, - _ and . that does not end in "
    f"{', '.join(_FILE_SUFFIXES)} and is not {' or '.join(RESERVED_NAMES)}"
)


def is_run_name(name) -> bool:
    """Whether ``name`` is a run name whose files can be found again from it (see the module)."""
    return (
        isinstance(name, str)
        and _NAME.fullmatch(name) is not None
        and not name.lower().endswith(_FILE_SUFFIXES)
        and name not in RESERVED_NAMES
    )


@dataclass(frozen=True)
class RunFiles:
    """The files of run ``name`` in directory ``out``."""

    out: Path
    name: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "out", Path(self.out))
        if not is_run_name(self.name):
            raise ValueError(f"name: expected {run_name_rule}, got {self.name!r}")

    @property
    def model(self) -> Path:
        return self.out / f"{self.name}.zip"

    @property
    def summary(self) -> Path:
        return self.out / f"{self.name}.toml"

    @property
    def checkpoints(self) -> Path:
        return self.out / "checkpoints"

    @property
    def tensorboard(self) -> Path:
        return self.out / "tensorboard"

    @property
    def target(self) -> Path:
        """What ``auv-env train --resume`` takes to name this run: ``OUT/NAME``."""
        return self.out / self.name

    def checkpoint(self, steps: int) -> tuple[Path, Path]:
        """The (model, state) pair of the checkpoint at ``steps`` timesteps."""
        stem = f"{self.name}_{int(steps)}_steps"
        return self.checkpoints / f"{stem}.zip", self.checkpoints / f"{stem}.state.pkl"

    def checkpoint_files(self) -> list[Path]:
        """Every checkpoint file of this run (not those of a run ``name_other``), complete or not."""
        pattern = re.compile(rf"{re.escape(self.name)}_\d+_steps\.(zip|state\.pkl)")
        found = self.checkpoints.glob(f"{glob.escape(self.name)}_*")
        return sorted(p for p in found if pattern.fullmatch(p.name))

    def checkpoint_models(self) -> list[Path]:
        """This run's checkpoint models, the earliest first."""
        pattern = re.compile(rf"{re.escape(self.name)}_(\d+)_steps\.zip")
        found = [(pattern.fullmatch(p.name), p) for p in self.checkpoints.glob(f"{glob.escape(self.name)}_*")]
        return [p for _, p in sorted((int(m.group(1)), p) for m, p in found if m)]

    def latest_checkpoint(self) -> tuple[Path, Path] | None:
        """The (model, state) pair of the most advanced complete checkpoint (its state written last)."""
        pattern = re.compile(rf"{re.escape(self.name)}_(\d+)_steps\.state\.pkl")
        found = []
        for state in self.checkpoints.glob(f"{glob.escape(self.name)}_*_steps.state.pkl"):
            match = pattern.fullmatch(state.name)
            if match:
                model, _ = self.checkpoint(int(match.group(1)))
                if model.is_file():
                    found.append((int(match.group(1)), model, state))
        if not found:
            return None
        _, model, state = max(found)
        return model, state

    def temporaries(self) -> list[Path]:
        """The temporary files a write of this run's model, summary or checkpoints leaves when killed
        (``.NAME.zip.XXXXXXXX.tmp``): under the run's lock no one else writes them, so they are stale."""
        name = re.escape(self.name)
        top = re.compile(rf"\.{name}\.(zip|toml){_TEMP}")
        inner = re.compile(rf"\.{name}_\d+_steps\.(zip|state\.pkl){_TEMP}")
        found = [p for p in self.out.glob(".*.tmp") if top.fullmatch(p.name)]
        found += [p for p in self.checkpoints.glob(".*.tmp") if inner.fullmatch(p.name)]
        return sorted(found)


def checkpointed_runs(directory: str | Path) -> list[str]:
    """Names of the runs with a complete checkpoint in ``directory`` (an ``OUT/checkpoints``)."""
    names = set()
    for state in Path(directory).glob("*_steps.state.pkl"):
        match = _STEPS.search(state.name)
        if match and Path(str(state)[: -len(".state.pkl")] + ".zip").is_file():
            names.add(state.name[: match.start()])
    return sorted(names)
