"""Model files that carry their own metadata, and checkpoints a run resumes from exactly.

A model is SB3's zip with one more member, ``auv_env.json``: the training config, the timesteps
trained, the thread count and whether the run completed. SB3's loader reads only its own members, so
the file stays a plain SB3 model. A checkpoint is such a model plus ``NAME_STEPS.state.pkl``: what
SB3 does not save and an exact continuation needs (the environments with their generators and
controllers, the episode statistics, and NumPy's, Python's and torch's global generators, which PPO
draws from). Both files are written atomically, the state last: a checkpoint counts only once its
state exists, so a run killed mid-write resumes from the previous one.
"""

from __future__ import annotations

import glob
import io
import json
import pickle
import random
import re
import sys
import zipfile
from collections import deque
from pathlib import Path

import numpy as np
import torch

from auv_env.io import atomic_file, write_text

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "checkpointed_runs",
    "latest_checkpoint",
    "read_metadata",
    "restore_training_state",
    "save_model",
    "training_state",
]

METADATA = "auv_env.json"
_STEPS = re.compile(r"_(\d+)_steps\.state\.pkl$")


def save_model(model, path: str | Path, metadata: dict) -> Path:
    """``model`` (SB3) to ``path`` with ``metadata`` inside, atomically."""
    buffer = io.BytesIO()
    model.save(buffer)
    with zipfile.ZipFile(buffer, "a") as archive:
        archive.writestr(METADATA, json.dumps(metadata, indent=1))
    with atomic_file(path) as f:
        f.write(buffer.getvalue())
    return Path(path)


def write_summary(model_path: str | Path, metadata: dict) -> Path:
    """A human-readable copy of a model's flat metadata beside it, ``NAME.toml`` (the config and the
    residual spec stay inside the model)."""
    path = Path(model_path).with_suffix(".toml")
    flat = {k: v for k, v in metadata.items() if k not in ("config", "residual")}
    write_text(path, "".join(f"{k} = {_toml(v)}\n" for k, v in flat.items()))
    return path


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    return repr(value)


def read_metadata(path: str | Path) -> dict | None:
    """The metadata inside a model, else its ``.toml`` beside it (models from before 0.3), else ``None``."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            if METADATA in archive.namelist():
                return json.loads(archive.read(METADATA))
    except zipfile.BadZipFile as err:
        raise ValueError(f"{path} is not a model file (not a zip archive): {err}") from err
    beside = path.with_suffix(".toml")
    if beside.is_file():
        return tomllib.loads(beside.read_text())
    return None


def training_state(model, venv) -> dict:
    """What SB3's zip lacks for an exact continuation, taken between two rollouts."""
    return {
        "venv": pickle.dumps(venv.venv),  # VecMonitor itself holds unpicklable class attributes
        "monitor": {k: getattr(venv, k) for k in ("episode_returns", "episode_lengths", "episode_count")},
        "last_obs": model._last_obs,
        "last_episode_starts": model._last_episode_starts,
        "num_timesteps": model.num_timesteps,
        "n_updates": model._n_updates,
        "episode_num": model._episode_num,
        "ep_info_buffer": list(model.ep_info_buffer),
        # SB3 shuffles minibatches with NumPy's legacy global generator: it is state, like torch's
        "rng": {
            "numpy": np.random.get_state(),  # noqa: NPY002
            "python": random.getstate(),
            "torch": torch.get_rng_state(),
        },
    }


def restore_training_state(model, venv, state: dict) -> None:
    """Put a loaded ``model`` and a fresh ``venv`` (``VecMonitor``) back where :func:`training_state` was."""
    venv.venv = pickle.loads(state["venv"])
    for k, v in state["monitor"].items():
        setattr(venv, k, v)
    model.set_env(venv, force_reset=False)
    model._last_obs = state["last_obs"]
    model._last_episode_starts = state["last_episode_starts"]
    model.num_timesteps = state["num_timesteps"]
    model._n_updates = state["n_updates"]
    model._episode_num = state["episode_num"]
    model.ep_info_buffer = deque(state["ep_info_buffer"], maxlen=model._stats_window_size)
    np.random.set_state(state["rng"]["numpy"])  # noqa: NPY002
    random.setstate(state["rng"]["python"])
    torch.set_rng_state(state["rng"]["torch"])


def checkpoint_paths(directory: Path, name: str, steps: int) -> tuple[Path, Path]:
    stem = directory / f"{name}_{steps}_steps"
    return stem.with_suffix(".zip"), Path(f"{stem}.state.pkl")


def checkpointed_runs(directory: str | Path) -> list[str]:
    """Names of the runs with a complete checkpoint in ``directory``."""
    names = set()
    for state in Path(directory).glob("*_steps.state.pkl"):
        match = _STEPS.search(state.name)
        if match and Path(str(state)[: -len(".state.pkl")] + ".zip").is_file():
            names.add(state.name[: match.start()])
    return sorted(names)


def checkpoint_files(directory: str | Path, name: str) -> list[Path]:
    """Every checkpoint file of run ``name`` in ``directory`` (not those of a run ``name_other``)."""
    pattern = re.compile(rf"{re.escape(name)}_\d+_steps\.(zip|state\.pkl)")
    return sorted(p for p in Path(directory).glob(f"{glob.escape(name)}_*") if pattern.fullmatch(p.name))


def checkpoint_models(directory: str | Path, name: str) -> list[Path]:
    """Run ``name``'s checkpoint models in ``directory``, the earliest first."""
    pattern = re.compile(rf"{re.escape(name)}_(\d+)_steps\.zip")
    found = [(pattern.fullmatch(p.name), p) for p in Path(directory).glob(f"{glob.escape(name)}_*_steps.zip")]
    return [p for _, p in sorted((int(m.group(1)), p) for m, p in found if m)]


def latest_checkpoint(directory: str | Path, name: str) -> tuple[Path, Path] | None:
    """The (model, state) pair of run ``name``'s most advanced complete checkpoint in ``directory``."""
    found = []
    for state in Path(directory).glob(f"{glob.escape(name)}_*_steps.state.pkl"):
        match = _STEPS.search(state.name)
        model = Path(str(state)[: -len(".state.pkl")] + ".zip")
        if match and state.name[: match.start()] == name and model.is_file():
            found.append((int(match.group(1)), model, state))
    if not found:
        return None
    _, model, state = max(found)
    return model, state


def write_state(path: Path, state: dict) -> None:
    with atomic_file(path) as f:
        pickle.dump(state, f, protocol=pickle.HIGHEST_PROTOCOL)


def read_state(path: Path) -> dict:
    with open(path, "rb") as f:
        return pickle.load(f)
