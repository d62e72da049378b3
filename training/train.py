"""Training: PPO with one policy shared by all AUVs, residual on the reference policy or plain (the SB3
runner; the config's schema and checks are :mod:`training.train_config`).

``auv-env train --config training/configs/residual.toml`` trains from a TOML file, whose keys
:mod:`training.train_config` lists and checks.

The residual policy starts exactly at the reference: its action head is zero at initialisation and
its log-std low, so the first rollouts fly the paper's controller with small exploration around it.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import VecMonitor
from torch.nn import functional
from tqdm import tqdm

from auv_env.io import DirectoryLock
from auv_env.threads import for_training
from auv_env.world.registry import is_generated
from training.checkpoint import (
    checkpoint_files,
    checkpoint_paths,
    checkpointed_runs,
    latest_checkpoint,
    read_metadata,
    read_state,
    restore_training_state,
    save_model,
    training_state,
    write_state,
    write_summary,
)
from training.mixed import MixedVecEnv
from training.policies import LayerNormPolicy
from training.residual import ResidualSpec, ResidualVecEnv
from training.train_config import DEFAULTS, load_config, validate

__all__ = ["DEFAULTS", "Interrupted", "load_config", "make_model", "make_venv", "train"]


def make_venv(config: dict, *, calibrate: bool = True):
    """The training VecEnv of a config (wrapped in ``VecMonitor`` for episode statistics): one
    :class:`~training.residual.ResidualVecEnv`, or a :class:`~training.mixed.MixedVecEnv` of it and the
    ``[[mix]]`` parts; with ``calibrate`` and ``calibrate > 0`` its observation normalisation is
    measured on the base policy first (a resumed run restores it instead)."""
    spec = ResidualSpec(
        beta=float(config["beta"]),
        units=config["units"],
        base=config["base"],
        filter_noise=tuple(float(v) for v in config.get("filter_noise", DEFAULTS["filter_noise"])),
        history=int(config["history"]),
        gate=config["gate"],
        plain=config["mode"] == "plain",
    )
    main = {"scenario": config["scenario"], "n_episodes": config["n_episodes"],
            "random_field": config["random_field"]}  # fmt: skip
    shield = bool(config.get("shield", False))
    parts = [
        _part(p, spec, config["residual_weight"], "" if k == 0 else f"mix[{k - 1}]: ", shield)
        for k, p in enumerate([main, *config["mix"]])
    ]
    venv = parts[0] if len(parts) == 1 else MixedVecEnv(parts)
    venv.seed(config["seed"])
    if calibrate and config["calibrate"]:
        venv.calibrate(int(config["calibrate"]))
        venv.seed(config["seed"])  # training starts from the same episodes with or without calibration
    return VecMonitor(venv)


def _part(part: dict, spec, weight: float, where: str, shield: bool = False):
    generated = is_generated(part["scenario"])
    field = part.get("random_field") or {}
    if field and not generated:
        raise ValueError(
            f"{where}[random_field] arguments need a generated scenario, not {part['scenario']!r} "
            "(random_field or random_field_disturbed)"
        )
    kwargs = {"random_field": field} if generated else {}
    if shield:  # the safety shield in the env's step: PPO learns with it in the loop
        kwargs["shield"] = True
    return ResidualVecEnv(part["scenario"], part["n_episodes"], spec=spec, residual_weight=weight, **kwargs)


def make_model(config: dict, venv, tensorboard_log: str | None = None):
    """PPO with the residual's zero-initialised action head (``mode = "residual"``)."""
    policy_kwargs = {
        "net_arch": list(config["policy"]["net_arch"]),
        "log_std_init": float(config["policy"]["log_std_init"]),
    }
    policy_class = LayerNormPolicy if config["policy"].get("layer_norm", False) else "MlpPolicy"
    model = PPO(
        policy_class,
        venv,
        seed=config["seed"],
        policy_kwargs=policy_kwargs,
        tensorboard_log=tensorboard_log,
        verbose=0,
        **config["ppo"],
    )
    if config["mode"] == "residual":
        with torch.no_grad():  # start exactly at the reference policy: residual mean 0
            model.policy.action_net.weight.zero_()
            model.policy.action_net.bias.zero_()
    return model


class ProgressBar(BaseCallback):
    """A tqdm bar over ``total`` timesteps as an SB3 callback (SB3's own needs ``rich``)."""

    def __init__(self, total: int) -> None:
        super().__init__()
        self.total = total

    def _on_training_start(self):
        self.bar = tqdm(total=self.total, unit="step", desc="train", mininterval=1.0)

    def _on_step(self):
        self.bar.update(self.num_timesteps - self.bar.n)
        return True

    def _on_training_end(self):
        self.bar.close()


class Interrupted(Exception):
    """Training stopped on SIGINT at a rollout boundary; ``checkpoint`` resumes it exactly."""

    def __init__(self, out: Path, timesteps: int, model: Path) -> None:
        super().__init__(
            f"interrupted at {timesteps:,} timesteps; wrote {model} and a checkpoint: resume with "
            f"auv-env train --resume {model.with_suffix('')}"
        )
        self.out, self.timesteps, self.model = out, timesteps, model


def train(config: dict | None = None, progress: bool = True, *, resume: str | Path | None = None,
          overwrite: bool = False, callbacks=()) -> Path:  # fmt: skip
    """Train as configured, or continue a run from its latest checkpoint (the result equals the
    uninterrupted run's bit for bit); returns the path of the model (``OUT/NAME.zip``). ``resume`` is
    the run's output directory, or ``OUT/NAME`` when that directory holds several runs.

    Runs on one thread unless ``AUV_ENV_THREADS`` says otherwise (:mod:`auv_env.threads`); PPO's
    weights depend on the thread count, so the model records it. The run's name is locked in its
    output directory (runs of other names may share it). On SIGINT the run stops at the next rollout
    boundary, writes the model so far and a checkpoint, and raises :class:`Interrupted`; a second
    SIGINT stops at once. A model of the same name that a different config trained is not replaced
    unless ``overwrite``; a fresh run removes the old run's checkpoints of its name. ``callbacks`` are
    extra SB3 callbacks."""
    if (config is None) == (resume is None):
        raise ValueError("give either a training config or a run directory to resume, not both")
    out, name = (Path(config["out"]), config["name"]) if resume is None else _resume_target(Path(resume))
    with DirectoryLock(out, "training run", name), for_training() as threads:
        if config is not None:
            _replace_run(config, out, name, overwrite)
        return _train(config, out, name, progress, threads, list(callbacks))


def _replace_run(config: dict, out: Path, name: str, overwrite: bool) -> None:
    """Before a fresh run: refuse to replace another config's model, and clear the old checkpoints of
    this name (a later --resume must never pick one up)."""
    previous = out / f"{name}.zip"
    if previous.is_file() and not overwrite:
        recorded = (read_metadata(previous) or {}).get("config")
        fix = "choose another name (--set name=NAME) or directory (--set out=DIR), or pass --overwrite"
        if recorded is None:
            raise ValueError(f"{previous} exists and does not record the config that trained it; {fix}")
        before = {k: v for k, v in recorded.items() if k != "out"}
        now = {k: v for k, v in config.items() if k != "out"}
        changed = _differing(before, now)
        if changed:
            raise ValueError(
                f"{previous} exists from a run with another config (differing in {'; '.join(changed)}); {fix}"
            )
    for old in checkpoint_files(out / "checkpoints", name):
        old.unlink()


def _differing(before: dict, now: dict, prefix: str = "") -> list[str]:
    """The keys (``ppo.learning_rate``) whose values differ, each with both values."""
    out = []
    for key in sorted(before.keys() | now.keys()):
        a, b = before.get(key), now.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differing(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}: {a!r} there, {b!r} now")
    return out


def _resume_target(path: Path) -> tuple[Path, str]:
    """``(out, name)`` of the run to resume: ``path`` is its output directory or ``OUT/NAME``."""
    if path.is_dir():
        names = checkpointed_runs(path / "checkpoints")
        if len(names) == 1:
            return path, names[0]
        if names:
            choices = ", ".join(str(path / n) for n in names)
            raise ValueError(f"{path} holds checkpoints of several runs; resume one of {choices}")
        raise ValueError(f"{path / 'checkpoints'}: no complete checkpoint to resume from")
    out, name = path.parent, path.name.removesuffix(".zip")
    if name not in checkpointed_runs(out / "checkpoints"):
        raise ValueError(f"{out / 'checkpoints'}: no complete checkpoint to resume from (run {name!r})")
    return out, name


def _train(config, out: Path, name: str, progress: bool, threads: int, extra: list) -> Path:
    resume = config is None
    started = time.perf_counter()
    if resume:
        model_path, state_path = latest_checkpoint(out / "checkpoints", name)
        config = read_metadata(model_path)["config"]
        config["out"] = str(out)
        validate(config)
        venv = make_venv(config, calibrate=False)  # the checkpoint's env carries its normalisation
        model = PPO.load(model_path, env=venv, device="cpu", tensorboard_log=str(out / "tensorboard"))
        restore_training_state(model, venv, read_state(state_path))
    else:
        venv = make_venv(config)
        model = make_model(config, venv, tensorboard_log=str(out / "tensorboard"))
    total = int(config["total_timesteps"])
    warmed = not resume and bool(config.get("critic_warmup", 0))
    if warmed:
        warm_up_critic(model, min(int(config["critic_warmup"]), total))
    checkpointer = Checkpointer(config, out, threads, started)
    if resume:  # the wall time before the interruption counts too
        checkpointer.earlier_seconds = float(read_metadata(model_path).get("train_seconds", 0.0))
    callbacks = [checkpointer, EnvMetrics(), *extra]
    if progress:
        callbacks.insert(0, ProgressBar(total))
    # Only the main thread may set a handler; elsewhere (a Ray Tune trial runs in a thread) the
    # caller owns interruption, and the periodic checkpoints are what a restart resumes from.
    handle_sigint = threading.current_thread() is threading.main_thread()
    if handle_sigint:
        previous = signal.getsignal(signal.SIGINT)
        signal.signal(signal.SIGINT, checkpointer.request_stop)
    try:
        model.learn(
            total - model.num_timesteps,
            callback=CallbackList(callbacks),
            tb_log_name=config["name"],
            reset_num_timesteps=not (resume or warmed),
        )
    except _Stop:
        path = checkpointer.save_model(model, complete=False)
        raise Interrupted(out, model.num_timesteps, path) from None
    finally:
        if handle_sigint:
            signal.signal(signal.SIGINT, previous)
    return checkpointer.save_model(model, complete=True)


def warm_up_critic(model, timesteps: int) -> None:
    """Fit only the value function on ``timesteps`` of rollouts of the initial policy (for a residual,
    the base policy with PPO's small exploration around it), so the first policy updates are driven by
    advantages of a trained critic rather than a random one. The actor is not updated; the timesteps
    count towards the run's total."""
    total, callback = model._setup_learn(
        timesteps, callback=None, reset_num_timesteps=True, tb_log_name="warmup"
    )
    callback.on_training_start(locals(), globals())
    policy = model.policy
    critic = [*policy.mlp_extractor.value_net.parameters(), *policy.value_net.parameters()]
    optimizer = torch.optim.Adam(
        critic,
        lr=float(model.learning_rate) if not callable(model.learning_rate) else model.learning_rate(1.0),
    )
    while model.num_timesteps < total:
        model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)
        policy.set_training_mode(True)
        for _ in range(model.n_epochs):
            for batch in model.rollout_buffer.get(model.batch_size):
                values = policy.predict_values(batch.observations).flatten()
                loss = functional.mse_loss(batch.returns, values)
                optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(critic, model.max_grad_norm)
                optimizer.step()
        policy.set_training_mode(False)
    callback.on_training_end()


class _Stop(Exception):
    pass


class EnvMetrics(BaseCallback):
    """An SB3 callback logging the fleet's own metrics per rollout to TensorBoard (``env/...``), beside
    SB3's return and loss curves: a return can rise while the formation gets worse (design section 12)."""

    def _on_rollout_start(self) -> None:
        self.sums = np.zeros(2)
        self.steps = 0
        self.clearance = np.inf
        self.ended = self.collided = 0

    def _on_step(self) -> bool:
        step = self.training_env.venv.fleet_step
        self.sums += step.errors[:, [0, 2]].mean(axis=0)
        self.steps += 1
        self.clearance = min(self.clearance, float(step.clearance.min()))
        ended = step.terminated | step.truncated
        self.ended += int(ended.sum())
        self.collided += int((step.terminated & step.collision.any(axis=1)).sum())
        return True

    def _on_rollout_end(self) -> None:
        if not self.steps:
            return
        formation, velocity = self.sums / self.steps
        self.logger.record("env/formation_error", formation)
        self.logger.record("env/velocity_consensus_error", velocity)
        if np.isfinite(self.clearance):
            self.logger.record("env/min_clearance", self.clearance)
        self.logger.record("env/episodes_ended", self.ended)
        self.logger.record("env/collision_rate", self.collided / max(self.ended, 1))


class Checkpointer(BaseCallback):
    """Checkpoints between rollouts (the one point where the whole state is on hand), every
    ``checkpoint_every`` timesteps and on SIGINT; writes the final model with its metadata."""

    def __init__(self, config: dict, out: Path, threads: int, started: float) -> None:
        super().__init__()
        self.config, self.out, self.threads = config, out, threads
        self.every = int(config["checkpoint_every"])
        self.stop_requested = False
        self._last = None
        self.earlier_seconds = 0.0
        self._started = started  # from building the env on (time.perf_counter)

    def request_stop(self, signum, frame) -> None:
        self.stop_requested = True
        signal.signal(signal.SIGINT, signal.default_int_handler)  # a second Ctrl-C stops at once
        print("\nstopping at the end of this rollout (Ctrl-C again to abort without saving)", file=sys.stderr)

    def _on_training_start(self) -> None:
        self._last = self.model.num_timesteps

    def _on_rollout_start(self) -> None:
        steps = self.model.num_timesteps
        due = self.every and steps - self._last >= self.every
        if due or self.stop_requested:
            self.save_checkpoint()
            self._last = steps
        if self.stop_requested:
            raise _Stop

    def _on_step(self) -> bool:
        return True

    def metadata(self, complete: bool) -> dict:
        meta = {
            k: self.config[k] for k in ("mode", "scenario", "beta", "n_episodes", "total_timesteps", "seed")
        }
        meta.update(threads=self.threads, timesteps=int(self.model.num_timesteps), complete=complete)
        # wall time from building the env (with its calibration) on, over every session of the run
        seconds = self.earlier_seconds + time.perf_counter() - self._started
        meta.update(
            train_seconds=round(seconds, 1), timesteps_per_second=round(self.model.num_timesteps / seconds)
        )
        meta["residual"] = self.model.get_env().venv.residual_spec.to_metadata()
        meta["torch_cpu"] = _torch_cpu()  # torch's kernels, so its round-off, depend on the instruction set
        meta["config"] = self.config
        return meta

    def save_checkpoint(self) -> None:
        directory = self.out / "checkpoints"
        directory.mkdir(parents=True, exist_ok=True)
        model_path, state_path = checkpoint_paths(directory, self.config["name"], self.model.num_timesteps)
        save_model(self.model, model_path, self.metadata(complete=False))
        write_state(state_path, training_state(self.model, self.model.get_env()))  # last: marks it complete

    def save_model(self, model, complete: bool) -> Path:
        path = self.out / f"{self.config['name']}.zip"
        meta = self.metadata(complete)
        save_model(model, path, meta)
        write_summary(path, meta)
        return path


def _torch_cpu() -> str:
    return str(torch.backends.cpu.get_cpu_capability())
