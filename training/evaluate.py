"""Evaluation: policies x scenarios x held-out seeds -> a table with 95% confidence intervals.

Policies: ``reference`` (the paper's controller), ``filtered`` (the reference on the
:class:`~baselines.state_filter.KalmanStateFilter` estimate), ``residual:PATH`` (a base policy + a
trained residual), ``ppo:PATH`` (plain PPO), ``zero`` (no action). Every episode runs through
``auv_formation_v1`` from ``reset(seed=s)``; a policy acts on what the env's observation shows (the
scripted ones on the perceived state), through the same :class:`~training.residual.ResidualAdapter`
that trained it. The per-episode figures are :func:`auv_env.metrics.episode_metrics`'s, with failures
charged (an episode that ends early holds its last formation error to the horizon): ``rms_formation_error``,
``time_to_formation`` (s; the horizon if it never settles), ``effort`` (kN^2 s), ``min_clearance`` (m),
``collisions`` and ``failed`` (0 or 1).

The table gives the mean over seeds and the half-width of its 95% t-interval; ``training.study`` gives
the interquartile means with bootstrap intervals over training and test seeds.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import auv_env
from auv_env.io import atomic_file, write_text
from auv_env.metrics import SETTLING_TIME, episode_metrics
from auv_env.sim import ALIASES
from auv_env.world.state import FleetState
from baselines.state_filter import ACCELERATION_NOISE, ANGULAR_ACCELERATION_NOISE
from training.residual import History, ResidualAdapter, ResidualSpec

__all__ = ["EvalPolicy", "evaluate", "load_policies", "load_policy", "run_episode", "write_table"]

METRICS = ("rms_formation_error", "time_to_formation", "effort", "min_clearance", "collisions", "failed")


def _scripted(name: str) -> ResidualSpec:
    """The spec that flies a scripted policy: a zero residual on the reference, or on the filter with
    its validated process noise."""
    if name == "reference":
        return ResidualSpec(base="reference")
    return ResidualSpec(base="filtered", filter_noise=(ACCELERATION_NOISE, ANGULAR_ACCELERATION_NOISE))


SCRIPTED = ("reference", "filtered")


@dataclass
class EvalPolicy:
    """A policy for evaluation: ``kind`` in reference / filtered / residual / ppo / zero, an SB3 model
    for the learned ones, and the :class:`ResidualSpec` its input and output follow."""

    name: str
    kind: str
    model: object = None
    spec: ResidualSpec = field(default_factory=ResidualSpec)

    @property
    def beta(self) -> float:
        return self.spec.beta


def load_policy(spec: str) -> EvalPolicy:
    """``reference``, ``filtered``, ``zero``, ``residual:PATH[.zip]`` or ``ppo:PATH[.zip]``; the
    simulator's old names (``consensus_gyro``, ``none``) are accepted for the same policies."""
    spec = ALIASES.get(spec, spec)
    if spec in SCRIPTED:
        return EvalPolicy(spec, spec, spec=_scripted(spec))
    if spec == "zero":
        return EvalPolicy(spec, spec)
    kind, _, path = spec.partition(":")
    if kind not in ("residual", "ppo") or not path:
        raise ValueError(
            f"unknown policy {spec!r}; expected reference (or consensus_gyro), filtered, zero, residual:PATH "
            "or ppo:PATH"
        )
    from stable_baselines3 import PPO

    path = Path(path)
    if not path.exists() and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    if not path.exists():
        raise ValueError(f"no model at {str(path)!r}")
    from training.checkpoint import read_metadata

    meta = read_metadata(path)
    if meta is None:
        raise ValueError(
            f"{path} carries no training metadata (mode, beta) and has no {path.with_suffix('.toml').name} "
            "beside it; models written by auv-env train carry both"
        )
    mode = meta.get("mode", "residual")
    if (kind == "residual") != (mode == "residual"):
        want = "residual" if mode == "residual" else "ppo"
        raise ValueError(f"{path} was trained with mode = {mode!r}: evaluate it as {want}:{path}")
    if kind == "residual" and "beta" not in meta:
        raise ValueError(f"{path}: its metadata gives no beta (the residual's scale)")
    return EvalPolicy(
        f"{kind}:{path.stem}", kind, PPO.load(path, device="cpu"), ResidualSpec.from_metadata(meta)
    )


def deterministic_actor(model):
    """``x (rows, F) -> actions (rows, 6)``: ``model.predict(x, deterministic=True)`` without its
    per-call overhead (mode switches, checks): the same operations, so the same numbers
    (``tests/test_protocol.py``), in a third of the time."""
    import torch

    policy = model.policy
    policy.set_training_mode(False)
    low, high = model.action_space.low, model.action_space.high

    def act(x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            obs = torch.as_tensor(np.asarray(x, dtype=np.float32))
            features = policy.extract_features(obs, policy.pi_features_extractor)
            mean = policy.action_net(policy.mlp_extractor.forward_actor(features))
        return np.clip(mean.numpy(), low, high)

    return act


def _batch_of_one(state: FleetState) -> FleetState:
    return FleetState(np.array([state.t]), *(np.asarray(a)[None] for a in state[1:]))


def run_episode(policy: EvalPolicy, scenario: str, seed: int, random_field: dict | None = None) -> dict:
    """One episode from ``reset(seed=seed)``; returns the per-episode metrics above. ``random_field``:
    generator arguments of a generated scenario (the study's held-out layouts)."""
    env = auv_env.parallel_env(scenario, **({"random_field": random_field} if random_field else {}))
    obs, infos = env.reset(seed=seed)
    agents = env.possible_agents
    scale = env.action_scale
    adapter = None if policy.kind == "zero" else ResidualAdapter(policy.spec, env.scenario, scale, env.layout)
    if policy.model is not None:
        size = (env.observation_space(agents[0]).shape[0] + adapter.base_size) * policy.spec.history
        if policy.model.observation_space.shape != (size,):
            raise ValueError(
                f"{policy.name} takes observations of {policy.model.observation_space.shape[0]} entries, but "
                f"{scenario!r} gives {size}: it was trained on another fleet or obstacle count"
            )
    memory = None if adapter is None else adapter.initial_memory(1)
    actor = None if policy.model is None else deterministic_actor(policy.model)
    history = History(policy.spec.history)
    first = infos[agents[0]]
    t, error, clearance, force = [first["t"]], [first["formation_error"]], [first["min_clearance"]], []
    collided = False
    while env.agents:
        if adapter is None:
            action = np.zeros((len(agents), 6))
        else:
            seen = np.stack([obs[a] for a in agents])
            base, memory = adapter.base_actions(_batch_of_one(env.perceived_state()), memory)
            gate = adapter.gate(memory, seen[None])
            base, gate = base[0], None if gate is None else gate[0]
            residual = np.zeros((len(agents), 6))
            if policy.model is not None:
                frames = adapter.frames(seen, base, gate)
                x = history.start(frames) if history.frames is None else history.push(frames)
                residual = actor(x)
            action = adapter.applied(base, residual, gate)
        obs, _, terms, truncs, infos = env.step(
            {a: np.asarray(action[i], dtype=np.float64) for i, a in enumerate(agents)}
        )
        info = infos[agents[0]]
        force.append(np.clip(action, -1, 1)[:, 3:] * scale[3:])
        t.append(info["t"])
        error.append(info["formation_error"])
        clearance.append(info["min_clearance"])
        collided |= any(infos[a]["collision"] for a in agents)
    dt = env.scenario.control_dt
    return episode_metrics(t, error, np.array(force), clearance, collided, dt, env.max_cycles * dt)


def _interval(values: np.ndarray) -> tuple[float, float]:
    """Mean and the half-width of its 95% t-interval (NaNs dropped)."""
    from scipy import stats

    v = values[np.isfinite(values)]
    if v.size == 0:
        return float("nan"), float("nan")
    if v.size == 1 or np.all(v == v[0]):
        return float(v.mean()), 0.0
    half = stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size)
    return float(v.mean()), float(half)


def evaluate(
    policies: list[str],
    scenarios: list[str],
    seeds: list[int],
    progress: bool = True,
    *,
    workers: int = 0,
    address: str | None = None,
) -> list[dict]:
    """One row per (scenario, policy): mean and 95% half-width of each metric over the seeds; on one
    thread unless ``AUV_ENV_THREADS`` says otherwise (:mod:`auv_env.threads`).

    ``workers > 0`` (or an ``address``) spreads the episodes over Ray workers
    (:mod:`training.distributed`); every episode runs the same code on one thread there, so the table
    is identical, bit for bit, to the serial one."""
    loaded = load_policies(policies)
    episodes = [(p, scenario, seed) for scenario in scenarios for p in policies for seed in seeds]
    if workers or address:
        from training.distributed import absolute_policy, absolute_scenario, run_episodes

        remote = [(absolute_policy(p), absolute_scenario(s), seed) for p, s, seed in episodes]
        results = run_episodes(remote, workers=workers, address=address, progress=progress)
    else:
        from auv_env.threads import for_training

        by_spec = dict(zip(policies, loaded, strict=True))
        with for_training():
            results = _run_serial(episodes, by_spec, progress)
    return _rows(loaded, scenarios, seeds, results)


def load_policies(policies: list[str]) -> list[EvalPolicy]:
    """Load each policy spec once; two models of one file name are told apart by their paths."""
    loaded = [load_policy(p) for p in policies]
    names = [p.name for p in loaded]
    for p, spec in zip(loaded, policies, strict=True):
        if names.count(p.name) > 1:
            p.name = spec.removesuffix(".zip")
    if len({p.name for p in loaded}) < len(loaded):
        raise ValueError(f"a policy is listed twice: {policies}")
    return loaded


def _run_serial(episodes: list[tuple], by_spec: dict, progress: bool) -> list[dict]:
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(episodes), unit="episode", desc="evaluate")
    results = []
    for spec, scenario, seed in episodes:
        results.append(run_episode(by_spec[spec], scenario, seed))
        if bar is not None:
            bar.update()
    if bar is not None:
        bar.close()
    return results


def _rows(loaded: list[EvalPolicy], scenarios: list[str], seeds: list[int], results: list) -> list[dict]:
    """The table from the per-episode results, listed scenario-major, then policy, then seed."""
    rows = []
    k = 0
    for scenario in scenarios:
        for pol in loaded:
            per_seed = results[k : k + len(seeds)]
            k += len(seeds)
            row = {"scenario": scenario, "policy": pol.name, "episodes": len(seeds)}
            for m in METRICS:
                mean, half = _interval(np.array([r[m] for r in per_seed]))
                row[m], row[m + "_ci95"] = mean, half
            rows.append(row)
    return rows


def _figure(rows: list[dict]):
    """One small panel per scenario (three to a row, so the picture stays readable at any count),
    a horizontal bar per policy: the mean RMS formation error and its 95% interval. A policy without a
    value (no episode reached the settling time) is written out, not left as a silent gap; on a log
    axis an interval reaching below zero is drawn down to the axis' edge and marked as cut."""
    from matplotlib.figure import Figure

    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    columns = min(3, len(scenarios))
    lines = -(-len(scenarios) // columns)
    fig = Figure(figsize=(3.4 * columns, 0.5 + (0.45 * len(policies) + 0.9) * lines), layout="constrained")
    axes = fig.subplots(lines, columns, squeeze=False)
    for ax in axes.flat[len(scenarios) :]:
        ax.set_visible(False)
    colors = [f"C{j}" for j in range(len(policies))]
    for ax, scenario in zip(axes.flat, scenarios, strict=False):
        sel = [next(r for r in rows if r["scenario"] == scenario and r["policy"] == p) for p in policies]
        mean = np.array([r["rms_formation_error"] for r in sel], dtype=float)
        half = np.nan_to_num(np.array([r["rms_formation_error_ci95"] for r in sel], dtype=float))
        shown = np.isfinite(mean)
        positive = mean[shown & (mean > 0)]
        log = positive.size == shown.sum() and positive.size > 1 and positive.max() > 20 * positive.min()
        y = np.arange(len(policies))
        low = np.where(log, np.minimum(half, 0.999 * np.nan_to_num(mean)), half)
        ax.barh(
            y[shown], mean[shown], xerr=[low[shown], half[shown]], color=np.array(colors)[shown], capsize=3
        )
        for k in np.flatnonzero(~shown):
            ax.text(0.02, y[k], f"no value (ended before {SETTLING_TIME:g} s)", va="center", fontsize=7,
                    transform=ax.get_yaxis_transform())  # fmt: skip
        if log:
            ax.set_xscale("log")
            for k in np.flatnonzero(shown & (half >= mean)):
                ax.annotate("interval cut at 0", (mean[k], y[k]), xytext=(4, 6), textcoords="offset points",
                            fontsize=6)  # fmt: skip
        ax.set_yticks(y, policies, fontsize=8)
        ax.invert_yaxis()
        ax.set_title(scenario, fontsize=9)
        ax.tick_params(axis="x", labelsize=7)
    fig.supxlabel(f"RMS formation error (t >= {SETTLING_TIME:g} s): mean and 95% interval", fontsize=9)
    return fig


def write_table(rows: list[dict], out: str | Path) -> list[Path]:
    """``evaluation.csv``, ``evaluation.md`` and ``evaluation.png`` in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_file(out / "evaluation.csv", "w") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    header = (
        "| scenario | policy | RMS formation error | time to formation (s) | effort (kN^2 s) | "
        "min clearance (m) | collisions | failed |"
    )
    lines = [header, "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        cells = [f"{r[m]:.3g} ± {r[m + '_ci95']:.2g}" for m in METRICS]
        lines.append(f"| {r['scenario']} | {r['policy']} | " + " | ".join(cells) + " |")
    write_text(out / "evaluation.md", "\n".join(lines) + "\n")

    fig = _figure(rows)
    with atomic_file(out / "evaluation.png") as f:
        fig.savefig(f, format="png", dpi=110)
    return [out / "evaluation.csv", out / "evaluation.md", out / "evaluation.png"]
