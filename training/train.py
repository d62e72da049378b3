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
from contextlib import contextmanager, suppress
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.logger import Logger, TensorBoardOutputFormat
from stable_baselines3.common.utils import get_latest_run_id
from stable_baselines3.common.vec_env import VecMonitor
from torch.nn import functional
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from auv_env.io import DirectoryLock
from auv_env.threads import for_training
from auv_env.world.registry import is_generated
from training.checkpoint import (
    read_state,
    restore_training_state,
    save_model,
    training_state,
    write_state,
    write_summary,
)
from training.mixed import MixedVecEnv
from training.model_file import METADATA, ModelFileError, load_model, read_metadata
from training.policies import LayerNormPolicy
from training.residual import ResidualSpec, ResidualVecEnv
from training.run_files import RunFiles, checkpointed_runs
from training.set_extractor import FleetSetExtractor, set_extractor_kwargs
from training.train_config import DEFAULTS, V1_PROGRESS_WEIGHT, load_config, validate

__all__ = ["DEFAULTS", "Interrupted", "RunConflict", "load_config", "make_model", "make_venv", "train"]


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
        neutral=bool(config.get("neutral", False)),
        plain=config["mode"] == "plain",
    )
    main = {"scenario": config["scenario"], "n_episodes": config["n_episodes"],
            "random_field": config["random_field"]}  # fmt: skip
    shield = bool(config.get("shield", False))
    progress = float(config.get("progress_weight", V1_PROGRESS_WEIGHT))
    ages = True if config.get("neighbour_ages") else None  # False: the env's default (a channel's only)
    nearest = int(config.get("max_neighbours", 0)) or None
    parts = [
        _part(p, spec, config["residual_weight"], "" if k == 0 else f"mix[{k - 1}]: ", shield, progress, ages,
              nearest)
        for k, p in enumerate([main, *config["mix"]])
    ]  # fmt: skip
    venv = parts[0] if len(parts) == 1 else MixedVecEnv(parts)
    venv.seed(config["seed"])
    if calibrate and config["calibrate"]:
        venv.calibrate(int(config["calibrate"]))
        venv.seed(config["seed"])  # training starts from the same episodes with or without calibration
    return VecMonitor(venv)


def _part(part: dict, spec, weight: float, where: str, shield: bool, progress_weight: float, ages=None,
          max_neighbours: int | None = None):  # fmt: skip
    generated = is_generated(part["scenario"])
    field = part.get("random_field") or {}
    if field and not generated:
        raise ValueError(
            f"{where}[random_field] arguments need a generated scenario, not {part['scenario']!r} "
            "(random_field or random_field_disturbed)"
        )
    kwargs = {"random_field": field} if generated else {}
    kwargs["progress_weight"] = progress_weight
    if shield:  # the safety shield in the env's step: PPO learns with it in the loop
        kwargs["shield"] = True
    if ages is not None:  # one observation layout under a channel and without one
        kwargs["neighbour_ages"] = bool(ages)
    if max_neighbours is not None:  # one observation layout for every fleet size
        kwargs["max_neighbours"] = max_neighbours
    return ResidualVecEnv(part["scenario"], part["n_episodes"], spec=spec, residual_weight=weight, **kwargs)


def make_model(config: dict, venv, tensorboard_log: str | None = None):
    """PPO with the residual's zero-initialised action head (``mode = "residual"``)."""
    policy_kwargs = {
        "net_arch": list(config["policy"]["net_arch"]),
        "log_std_init": float(config["policy"]["log_std_init"]),
    }
    if config["policy"].get("extractor", "mlp") == "sets":
        policy_kwargs |= _set_extractor(config, venv)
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


def _set_extractor(config: dict, venv) -> dict:
    """The policy arguments of the permutation-invariant extractor (:mod:`training.set_extractor`),
    from the training env's observation layout and normalisation."""
    inner = venv.venv if isinstance(venv, VecMonitor) else venv
    first = inner.parts[0] if isinstance(inner, MixedVecEnv) else inner
    if not config.get("max_neighbours"):
        raise ValueError(
            "policy.extractor = 'sets' serves fleets of any size through max_neighbours slots: set "
            "max_neighbours (e.g. 4)"
        )
    kwargs = set_extractor_kwargs(
        first.fleet.layout, first.adapter.base_size, first.residual_spec.history, first.residual_spec
    )
    kwargs["width"] = int(config["policy"].get("width", 64))
    return {"features_extractor_class": FleetSetExtractor, "features_extractor_kwargs": kwargs}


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

    def __init__(self, files: RunFiles, timesteps: int, model: Path) -> None:
        super().__init__(
            f"interrupted at {timesteps:,} timesteps; wrote {model} and a checkpoint: resume with "
            f"auv-env train --resume {files.target}"
        )
        self.out, self.timesteps, self.model = files.out, timesteps, model


def train(config: dict | None = None, progress: bool = True, *, resume: str | Path | None = None,
          overwrite: bool = False, callbacks=()) -> Path:  # fmt: skip
    """Train as configured, or continue a run from its latest checkpoint (the result equals the
    uninterrupted run's bit for bit); returns the path of the model (``OUT/NAME.zip``). ``resume`` is
    the run's output directory, or ``OUT/NAME`` when that directory holds several runs.

    Runs on one thread unless ``AUV_ENV_THREADS`` says otherwise (:mod:`auv_env.threads`); PPO's
    weights depend on the thread count, so the model records it. The run's name is locked in its
    output directory (runs of other names may share it), and the temporary files a killed write of
    this run left there are removed. On SIGINT the run stops at the next rollout boundary, writes the
    model so far and a checkpoint, and raises :class:`Interrupted`; a second SIGINT stops at once.

    A fresh run does not replace a model, or the checkpoints of an unfinished run, that a different
    config made (:class:`RunConflict`) unless ``overwrite``; the old checkpoints of its name are
    removed only once the new run is built, so a config that fails at once deletes nothing.
    ``callbacks`` are extra SB3 callbacks."""
    if (config is None) == (resume is None):
        raise ValueError("give either a training config or a run directory to resume, not both")
    if resume is None:
        files = RunFiles(Path(config["out"]), config["name"])
    else:
        files = RunFiles(*_resume_target(Path(resume)))
    lock = DirectoryLock(files.out, "training run", files.name)
    with lock, for_training() as threads, _quiet_writer_threads():
        for stale in files.temporaries():
            stale.unlink(missing_ok=True)
        replaced = [] if config is None else _replaced_files(config, files, overwrite)
        return _train(config, files, progress, threads, list(callbacks), replaced)


class RunConflict(ValueError):
    """A fresh run whose name in its directory holds another config's model or checkpoints."""


def _replaced_files(config: dict, files: RunFiles, overwrite: bool) -> list[Path]:
    """Before a fresh run: refuse to replace another config's model or an unfinished run's
    checkpoints (comparing against the checkpoints' own metadata); returns the old checkpoint files,
    which the new run removes once it is built (a later --resume must never pick one up)."""
    old = files.checkpoint_files()
    if overwrite:
        return old
    fix = "choose another name (--set name=NAME) or directory (--set out=DIR), or pass --overwrite"
    if files.model.is_file():
        _same_config(config, files.model, f"{files.model} exists", fix)
    models = files.checkpoint_models()
    if models:
        what = (
            f"{files.checkpoints} holds {len(old)} checkpoint file(s) of run {files.name!r} "
            f"({models[0].name} .. {models[-1].name})"
        )
        resume = f"continue that run with auv-env train --resume {files.target}, or {fix}"
        _same_config(config, models[-1], what, resume)
    return old


def _same_config(config: dict, model: Path, what: str, fix: str) -> None:
    """Refuse unless ``model`` records ``config`` (the output directory aside)."""
    try:
        recorded = (read_metadata(model) or {}).get("config")
    except ModelFileError as err:
        raise RunConflict(f"{what}, and its config cannot be read ({err}); {fix}") from None
    if not isinstance(recorded, dict):
        raise RunConflict(f"{what} and does not record the config that made it; {fix}")
    # a key added since that run was made (shield, in 0.13) takes its default there: it had none
    before = {k: v for k, v in _with_defaults(recorded).items() if k != "out"}
    now = {k: v for k, v in _with_defaults(config).items() if k != "out"}
    changed = _differing(before, now)
    if changed:
        raise RunConflict(f"{what} from a run with another config (differing in {'; '.join(changed)}); {fix}")


def _with_defaults(config: dict) -> dict:
    """``config`` over the training defaults (the ``ppo`` and ``policy`` tables merged key by key); one
    recorded before the progress weight existed was trained without it (:data:`V1_PROGRESS_WEIGHT`)."""
    merged = {**DEFAULTS, "progress_weight": V1_PROGRESS_WEIGHT, **config}
    for table in ("ppo", "policy"):
        merged[table] = {**DEFAULTS[table], **(config.get(table) or {})}
    return merged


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


def _train(config, files: RunFiles, progress: bool, threads: int, extra: list, replaced: list) -> Path:
    resume = config is None
    started = time.perf_counter()
    tensorboard = str(files.tensorboard)
    if resume:
        model_path, state_path = files.latest_checkpoint()
        meta = read_metadata(model_path) or {}
        config = meta.get("config")
        if not isinstance(config, dict):
            raise ModelFileError(
                model_path, "records no training config, so the run cannot be resumed", METADATA
            )
        config = {**config, "out": str(files.out)}
        validate(config)
        venv = make_venv(config, calibrate=False)  # the checkpoint's env carries its normalisation
        model = load_model(model_path, env=venv, device="cpu", tensorboard_log=tensorboard)
        restore_training_state(model, venv, read_state(state_path))
    else:
        venv = make_venv(config)
        model = make_model(config, venv, tensorboard_log=tensorboard)
    model.set_logger(_logger(files, model.num_timesteps if resume else None))
    for old in replaced:  # the new run is built: the old run's checkpoints may go
        old.unlink(missing_ok=True)
    total = int(config["total_timesteps"])
    warmed = not resume and bool(config.get("critic_warmup", 0))
    if warmed:
        warm_up_critic(model, min(int(config["critic_warmup"]), total))
    checkpointer = Checkpointer(config, files, threads, started)
    if resume:  # the wall time before the interruption counts too
        checkpointer.earlier_seconds = float(meta.get("train_seconds", 0.0))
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
        try:
            model.learn(
                total - model.num_timesteps,
                callback=CallbackList(callbacks),
                tb_log_name=config["name"],
                reset_num_timesteps=not (resume or warmed),
            )
        except BaseException:
            with suppress(OSError):  # the logs' own error would hide the one to report
                model.logger.close()
            raise
        model.logger.close()  # every point written while the writer thread's errors are caught
    except _Stop:
        path = checkpointer.save_model(model, complete=False)
        raise Interrupted(files, model.num_timesteps, path) from None
    finally:
        if handle_sigint:
            signal.signal(signal.SIGINT, previous)
    return checkpointer.save_model(model, complete=True)


def _logger(files: RunFiles, resumed_at: int | None):
    """SB3's logger, writing to TensorBoard where SB3's own would (``tensorboard/NAME_K``: a new K for
    a fresh run, the last one for a resumed run). A resumed session's writer has ``purge_step`` just
    past its checkpoint: the points the interrupted session logged after it are hidden, so no (tag,
    step) appears twice."""
    latest = get_latest_run_id(str(files.tensorboard), files.name)
    run = max(latest, 1) if resumed_at is not None else latest + 1
    purge = None if resumed_at is None else resumed_at + 1
    return Logger(None, output_formats=[_TensorBoard(files.tensorboard / f"{files.name}_{run}", purge)])


class _TensorBoard(TensorBoardOutputFormat):
    """SB3's TensorBoard output with a ``purge_step``, whose errors name its log directory (its
    writer thread's error, a full disk, reaches the main thread without a file name)."""

    def __init__(self, folder: Path, purge_step: int | None) -> None:
        self.folder = folder
        if purge_step is not None:
            _after_newest_event_file(folder)
        with _named(folder):
            self.writer = SummaryWriter(log_dir=str(folder), purge_step=purge_step)
        self._is_closed = False

    def write(self, *args, **kwargs) -> None:
        with _named(self.folder):
            super().write(*args, **kwargs)

    def close(self) -> None:
        with _named(self.folder):
            super().close()


def _after_newest_event_file(folder: Path) -> None:
    """Wait until the clock's second is past the newest event file's in ``folder``. TensorBoard reads a
    run's files in name order, and a name starts with its creation second: a resumed session's file made
    in the same second as the killed one's may sort first, and then its purge mark comes before the
    steps it should drop (a resume within a second of the kill happens in tests, on fast machines)."""
    seconds = [
        int(f.name.split(".")[3])
        for f in folder.glob("events.out.tfevents.*")
        if f.name.split(".")[3].isdigit()
    ]
    while seconds and int(time.time()) <= max(seconds):
        time.sleep(0.05)


@contextmanager
def _named(folder: Path):
    try:
        yield
    except OSError as err:
        if err.filename is not None:
            raise
        raise OSError(err.errno, err.strerror or str(err), f"{folder} (the TensorBoard log)") from None


@contextmanager
def _quiet_writer_threads():
    """TensorBoard's writer thread prints its error's traceback when it dies (a full disk), and the
    main thread raises the same error at its next write: keep the one error, drop the traceback."""
    previous = threading.excepthook

    def hook(args) -> None:
        if type(args.thread).__name__ != "_AsyncWriterThread":
            previous(args)

    threading.excepthook = hook
    try:
        yield
    finally:
        threading.excepthook = previous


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

    def __init__(self, config: dict, files: RunFiles, threads: int, started: float) -> None:
        super().__init__()
        self.config, self.files, self.threads = config, files, threads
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
            train_seconds=round(seconds, 3), timesteps_per_second=round(self.model.num_timesteps / seconds)
        )
        meta["residual"] = self.model.get_env().venv.residual_spec.to_metadata()
        meta["torch_cpu"] = _torch_cpu()  # torch's kernels, so its round-off, depend on the instruction set
        meta["config"] = self.config
        return meta

    def save_checkpoint(self) -> None:
        self.files.checkpoints.mkdir(parents=True, exist_ok=True)
        model_path, state_path = self.files.checkpoint(self.model.num_timesteps)
        save_model(self.model, model_path, self.metadata(complete=False))
        write_state(state_path, training_state(self.model, self.model.get_env()))  # last: marks it complete

    def save_model(self, model, complete: bool) -> Path:
        path = self.files.model
        meta = self.metadata(complete)
        save_model(model, path, meta)
        write_summary(path, meta)
        return path


def _torch_cpu() -> str:
    return str(torch.backends.cpu.get_cpu_capability())
