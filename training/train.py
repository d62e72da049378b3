"""Training: PPO with one policy shared by all AUVs, residual on the reference policy or plain.

``auv-env train --config training/configs/residual.toml`` reads a TOML file:

    name = "residual"            # run name: the model is written to OUT/NAME.zip
    mode = "residual"            # or "plain" (no base policy)
    scenario = "random_field"    # any registered scenario (auv-env scenarios) or a TOML path
    n_episodes = 16              # parallel episodes (x N AUVs environments)
    total_timesteps = 1_000_000  # AUV-environment steps
    seed = 0
    beta = 0.5                   # residual scale
    out = "runs/train"           # models, checkpoints, TensorBoard logs
    checkpoint_every = 200_000   # timesteps between checkpoints (0: none)
    [random_field]               # generator arguments, with a generated scenario (random_field...)
    [ppo]                        # PPO arguments: learning_rate, n_steps, batch_size, n_epochs, gamma, ...
    [policy]                     # net_arch = [64, 64], log_std_init = -2.5

The residual policy starts exactly at the reference: its action head is zero at initialisation and
its log-std low, so the first rollouts fly the paper's controller with small exploration around it.
"""

from __future__ import annotations

import copy
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["DEFAULTS", "load_config", "make_model", "make_venv", "train"]

DEFAULTS = {
    "name": "residual",
    "mode": "residual",
    "scenario": "random_field",
    "n_episodes": 16,
    "total_timesteps": 1_000_000,
    "seed": 0,
    "beta": 0.5,
    "out": "runs/train",
    "checkpoint_every": 200_000,
    "random_field": {},
    "ppo": {
        "learning_rate": 3e-4,
        "n_steps": 128,
        "batch_size": 1024,
        "n_epochs": 5,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "clip_range": 0.2,
        "ent_coef": 0.0,
    },
    "policy": {"net_arch": [64, 64], "log_std_init": -2.5},
}


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> dict:
    """Defaults, updated by a TOML file and a dictionary; unknown keys are a ``ValueError``."""
    config = copy.deepcopy(DEFAULTS)
    updates = []
    if path is not None:
        updates.append(tomllib.loads(Path(path).read_text()))
    if overrides:
        updates.append(overrides)
    for update in updates:
        unknown = sorted(set(update) - set(DEFAULTS))
        if unknown:
            raise ValueError(f"unknown training key(s) {unknown}; expected {sorted(DEFAULTS)}")
        for key, value in update.items():
            if isinstance(DEFAULTS[key], dict):
                config[key] = {**config[key], **value}
            else:
                config[key] = value
    if config["mode"] not in ("residual", "plain"):
        raise ValueError(f"mode must be 'residual' or 'plain', got {config['mode']!r}")
    return config


def make_venv(config: dict):
    """The training VecEnv of a config (wrapped in ``VecMonitor`` for episode statistics)."""
    from stable_baselines3.common.vec_env import VecMonitor

    from auv_env.world.registry import is_generated
    from training.residual import ResidualVecEnv

    generated = is_generated(config["scenario"])
    if config["random_field"] and not generated:
        raise ValueError(
            f"[random_field] arguments need a generated scenario, not {config['scenario']!r} "
            "(random_field or random_field_disturbed)"
        )
    kwargs = {"random_field": config["random_field"]} if generated else {}
    venv = ResidualVecEnv(
        config["scenario"],
        config["n_episodes"],
        beta=config["beta"],
        plain=config["mode"] == "plain",
        **kwargs,
    )
    venv.seed(config["seed"])
    return VecMonitor(venv)


def make_model(config: dict, venv, tensorboard_log: str | None = None):
    """PPO with the residual's zero-initialised action head (``mode = "residual"``)."""
    from stable_baselines3 import PPO

    policy_kwargs = {
        "net_arch": list(config["policy"]["net_arch"]),
        "log_std_init": float(config["policy"]["log_std_init"]),
    }
    model = PPO(
        "MlpPolicy",
        venv,
        seed=config["seed"],
        policy_kwargs=policy_kwargs,
        tensorboard_log=tensorboard_log,
        verbose=0,
        **config["ppo"],
    )
    if config["mode"] == "residual":
        import torch

        with torch.no_grad():  # start exactly at the reference policy: residual mean 0
            model.policy.action_net.weight.zero_()
            model.policy.action_net.bias.zero_()
    return model


def _progress_bar(total: int):
    """A tqdm bar over timesteps as an SB3 callback (SB3's own needs ``rich``)."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm import tqdm

    class ProgressBar(BaseCallback):
        def _on_training_start(self):
            self.bar = tqdm(total=total, unit="step", desc="train", mininterval=1.0)

        def _on_step(self):
            self.bar.update(self.num_timesteps - self.bar.n)
            return True

        def _on_training_end(self):
            self.bar.close()

    return ProgressBar()


def train(config: dict, progress: bool = True) -> Path:
    """Train as configured; returns the path of the saved model (``OUT/NAME.zip``).

    Runs on one thread unless ``AUV_ENV_THREADS`` says otherwise (:mod:`auv_env.threads`); PPO's
    weights depend on the thread count, so the model's ``.toml`` records it."""
    from auv_env.threads import for_training

    with for_training() as threads:
        return _train(config, progress, threads)


def _train(config: dict, progress: bool, threads: int) -> Path:
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback

    out = Path(config["out"])
    out.mkdir(parents=True, exist_ok=True)
    venv = make_venv(config)
    model = make_model(config, venv, tensorboard_log=str(out / "tensorboard"))
    callbacks = []
    if progress:
        callbacks.append(_progress_bar(int(config["total_timesteps"])))
    if config["checkpoint_every"]:
        every = max(1, int(config["checkpoint_every"]) // venv.num_envs)
        callbacks.append(CheckpointCallback(every, str(out / "checkpoints"), name_prefix=config["name"]))
    model.learn(int(config["total_timesteps"]), callback=CallbackList(callbacks), tb_log_name=config["name"])
    path = out / f"{config['name']}.zip"
    model.save(path)
    meta = {k: config[k] for k in ("mode", "scenario", "beta", "n_episodes", "total_timesteps", "seed")}
    meta["threads"] = threads
    (out / f"{config['name']}.toml").write_text(
        "".join(f"{k} = {v!r}\n".replace("'", '"') for k, v in meta.items())
    )
    return path
