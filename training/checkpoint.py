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

import io
import json
import pickle
import random
import zipfile
from collections import deque
from pathlib import Path

import numpy as np
import torch

from auv_env.io import atomic_file, write_text
from training.model_file import METADATA, ModelFileError, read_metadata

__all__ = [
    "read_metadata",
    "restore_training_state",
    "save_model",
    "training_state",
]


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
    path = Path(model_path)
    path = path.parent / f"{path.name.removesuffix('.zip')}.toml"
    flat = {k: v for k, v in metadata.items() if k not in ("config", "residual")}
    write_text(path, "".join(f"{k} = {_toml(v)}\n" for k, v in flat.items()))
    return path


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    return repr(value)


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


def write_state(path: Path, state: dict) -> None:
    with atomic_file(path) as f:
        pickle.dump(state, f, protocol=pickle.HIGHEST_PROTOCOL)


def read_state(path: Path) -> dict:
    """A checkpoint's training state; one that cannot be unpickled is a :class:`ModelFileError`."""
    try:
        with open(path, "rb") as f:
            state = pickle.load(f)
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, IndexError, ValueError) as err:
        raise ModelFileError(
            path, f"the checkpoint's training state cannot be read ({type(err).__name__})"
        ) from None
    if not isinstance(state, dict):
        raise ModelFileError(
            path, f"the checkpoint's training state is a {type(state).__name__}, not a table"
        )
    return state
