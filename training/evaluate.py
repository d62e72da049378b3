"""Evaluation: contenders x scenarios x held-out seeds -> a table with 95% confidence intervals.

Contenders: any spec of :mod:`training.contender` (``reference``, ``filtered``, ``zero``,
``residual:PATH``, ``ppo:PATH``), each episode run by :func:`training.episodes.run_episode` from
``reset(seed=s)``, serially or on Ray workers, with the per-episode figures of
:data:`training.protocol.METRICS`.

The table gives the mean over seeds and the half-width of its 95% t-interval; ``training.study`` gives
the interquartile means with bootstrap intervals over training and test seeds.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from scipy import stats

from auv_env.io import atomic_file, write_text
from auv_env.metrics import SETTLING_TIME
from auv_env.plots import policy_title
from auv_env.world.registry import load_scenario
from auv_env.world.scenario import ScenarioError
from training.contenders import ContenderFactory, load_contender
from training.episodes import METRICS, run_episodes

__all__ = ["EVALUATION_FILES", "METRICS", "evaluate", "load_contenders", "write_table"]

#: The files :func:`write_table` writes.
EVALUATION_FILES = ("evaluation.csv", "evaluation.md", "evaluation.png")


def _interval(values: np.ndarray) -> tuple[float, float]:
    """Mean and the half-width of its 95% t-interval (NaNs dropped)."""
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
    motion: bool = False,
) -> list[dict]:
    """One row per (scenario, policy): mean and 95% half-width of each metric over the seeds; on one
    thread unless ``AUV_ENV_THREADS`` says otherwise (:mod:`auv_env.threads`). ``motion`` adds the
    fleets' ``progress_ratio`` (:func:`training.episodes.motion_metrics`).

    ``workers > 0`` (or an ``address``) spreads the episodes over Ray workers
    (:func:`training.episodes.run_episodes`); every episode runs the same code on one thread there,
    so the table is identical, bit for bit, to the serial one."""
    loaded = load_contenders(policies)
    episodes = [(p, scenario, seed) for scenario in scenarios for p in policies for seed in seeds]
    by_spec = dict(zip(policies, loaded, strict=True))
    results = run_episodes(
        episodes, workers=workers, address=address, progress=progress, loaded=by_spec, motion=motion
    )
    return _rows(loaded, scenarios, seeds, results, ("progress_ratio",) if motion else ())


def load_contenders(policies: list[str]) -> list[ContenderFactory]:
    """Load each spec once; two models of one file name are told apart by their paths."""
    loaded = [load_contender(p) for p in policies]
    names = [p.name for p in loaded]
    for p, spec in zip(loaded, policies, strict=True):
        if names.count(p.name) > 1:
            p.name = spec.removesuffix(".zip")
    if len({p.name for p in loaded}) < len(loaded):
        raise ValueError(f"a policy is listed twice: {policies}")
    return loaded


def _rows(loaded: list[ContenderFactory], scenarios: list[str], seeds: list[int], results: list, extra=()):
    """The table from the per-episode results, listed scenario-major, then policy, then seed (``extra``:
    more per-episode figures to average besides :data:`METRICS`)."""
    rows = []
    k = 0
    for scenario in scenarios:
        for pol in loaded:
            per_seed = results[k : k + len(seeds)]
            k += len(seeds)
            row = {"scenario": scenario, "policy": pol.name, "episodes": len(seeds)}
            for m in (*METRICS, *extra):
                mean, half = _interval(np.array([r[m] for r in per_seed]))
                row[m], row[m + "_ci95"] = mean, half
            rows.append(row)
    return rows


def _scenario_title(name: str) -> str:
    """A panel's title: the scenario's title in words where it has one, its name under it."""
    try:
        title = load_scenario(name).display_title
    except (ScenarioError, OSError):
        return name
    return title if title == name.replace("_", " ") else f"{title}\n({name})"


def _figure(rows: list[dict]):
    """One small panel per scenario (three to a row, so the picture stays readable at any count),
    a horizontal bar per policy: the mean RMS formation error and its 95% interval. A policy without a
    value (no episode reached the settling time) is written out, not left as a silent gap; on a log
    axis an interval reaching below zero is drawn down to the axis' edge and marked as cut."""
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    columns = min(3, len(scenarios))
    lines = -(-len(scenarios) // columns)
    # wide enough for the axis label and the policies' names at one column too
    fig = Figure(
        figsize=(max(3.4 * columns, 6.0), 0.6 + (0.45 * len(policies) + 0.9) * lines), layout="constrained"
    )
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
        ax.set_yticks(y, [policy_title(p) for p in policies], fontsize=8)
        ax.invert_yaxis()
        ax.set_title(_scenario_title(scenario), fontsize=9)
        ax.tick_params(axis="x", labelsize=7)
    fig.supxlabel(f"RMS formation error (t >= {SETTLING_TIME:g} s)\nmean and 95% interval", fontsize=9)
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
