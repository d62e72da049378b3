"""The study's report: its Markdown tables (``table.md``, ``overview.md``, ``targets.md``), its figures
(``intervals.png``, ``profiles.png``, ``seeds.png``) and its CSV files (``episodes.csv``,
``summary.csv``), every one written atomically (:mod:`auv_env.io`). :mod:`training.study` says what
each holds.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from auv_env.io import atomic_file
from training.statistics import FIGURES, MOTION, RATIO_FLOOR, TAUS, matrix, performance_profile

__all__ = [
    "EPISODE_COLUMNS",
    "figures",
    "fmt",
    "overview_markdown",
    "read_episodes",
    "table_markdown",
    "targets_markdown",
    "write_episodes",
    "write_summary",
]


def fmt(v: float) -> str:
    if not math.isfinite(v):
        return "-" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return f"{v:.3g}"


def table_markdown(summary: list[dict]) -> str:
    head = (
        "| scenario | contender | RMS formation error, IQM [95% CI] | ratio to reference, IQM [95% CI] | "
        "per-seed change of the mean | effort (kN^2 s), IQM | progress, IQM | course change (deg), IQM | "
        "collisions | failed |"
    )
    lines = [head, "|---|---|---:|---:|---|---:|---:|---:|---:|---:|"]
    for r in summary:
        ratio = "-"
        seeds = "-"
        if "error_ratio" in r and r["contender"] != "reference":
            ratio = f"{fmt(r['error_ratio'])} [{fmt(r['error_ratio_low'])}, {fmt(r['error_ratio_high'])}]"
            seeds = " ".join(f"{v:+.0%}" for v in r["seed_error_change"])
        runs = r["training_seeds"] * r["test_seeds"]
        collisions = (
            sum(r.get("seed_collisions", [0]))
            if r["contender"] != "reference"
            else r.get("reference_collisions", 0)
        )
        failed = (
            sum(r.get("seed_failures", [0]))
            if r["contender"] != "reference"
            else r.get("reference_failures", 0)
        )
        lines.append(
            f"| {r['scenario']} | {r['contender']} | {fmt(r['rms_formation_error'])} "
            f"[{fmt(r['rms_formation_error_low'])}, {fmt(r['rms_formation_error_high'])}] | "
            f"{ratio} | {seeds} | "
            f"{fmt(r['effort'])} | {fmt(r.get('progress_ratio', math.nan))} | "
            f"{fmt(r.get('course_change', math.nan))} | {collisions}/{runs} | "
            f"{failed}/{runs} |"
        )
    return "\n".join(lines) + "\n"


def overview_markdown(summary: list[dict]) -> str:
    """One row per scenario: the reference's IQM error and, per contender, the IQM of its paired ratio
    to the reference with the 95% interval, and its collisions over all runs."""
    contenders = [c for c in dict.fromkeys(r["contender"] for r in summary) if c != "reference"]
    head = "| scenario | reference: RMS error (collisions) | " + " | ".join(
        f"{c}: ratio (collisions)" for c in contenders
    )
    lines = [head + " |", "|---|---:|" + "---:|" * len(contenders)]
    by = {(r["scenario"], r["contender"]): r for r in summary}
    for scenario in dict.fromkeys(r["scenario"] for r in summary):
        ref = by.get((scenario, "reference"))
        if ref is None:
            continue
        cells = [f"{fmt(ref['rms_formation_error'])} ({ref['reference_collisions']}/{ref['test_seeds']})"]
        for c in contenders:
            r = by.get((scenario, c))
            if r is None:
                cells.append("-")
                continue
            runs = r["training_seeds"] * r["test_seeds"]
            cells.append(
                f"{fmt(r['error_ratio'])} [{fmt(r['error_ratio_low'])}, {fmt(r['error_ratio_high'])}] "
                f"({sum(r['seed_collisions'])}/{runs})"
            )
        lines.append(f"| {scenario} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def targets_markdown(rows: list[dict], learned: str) -> str:
    met = sum(r["met"] for r in rows)
    lines = [
        f"{met} of {len(rows)} targets met by `{learned}` (median over its training seeds).",
        "",
        "| scenario | group | target | met | numbers |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['scenario']} | {r['group']} | {r['target']} | {'yes' if r['met'] else '**no**'} | "
            f"{r['numbers']} |"
        )
    return "\n".join(lines) + "\n"


def _ratios(episodes: list[dict], contender: str, scenario: str) -> np.ndarray:
    rows = [e for e in episodes if e["scenario"] == scenario and e["contender"] == contender]
    ref = [e for e in episodes if e["scenario"] == scenario and e["contender"] == "reference"]
    m = matrix(rows, "rms_formation_error")[0]
    r = matrix(ref, "rms_formation_error")[0]
    return (m / np.maximum(r, RATIO_FLOOR)).reshape(-1)


def figures(episodes: list[dict], summary: list[dict], out: Path) -> list[Path]:
    """``intervals.png``, ``profiles.png`` and ``seeds.png`` in ``out`` (see the module docstring)."""
    contenders = [c for c in dict.fromkeys(r["contender"] for r in summary) if c != "reference"]
    colors = {c: f"C{k}" for k, c in enumerate(contenders)}
    by = {(r["scenario"], r["contender"]): r for r in summary}

    def interval(ax, scenario, k, c):
        r = by.get((scenario, c))
        if r is not None and "error_ratio" in r:
            below, above = r["error_ratio"] - r["error_ratio_low"], r["error_ratio_high"] - r["error_ratio"]
            ax.errorbar(r["error_ratio"], k, xerr=[[below], [above]], fmt="o", color=colors[c], capsize=3)

    def seeds(ax, scenario, k, c):
        r = by.get((scenario, c))
        if r is not None and "seed_error_change" in r:
            change = np.asarray(r["seed_error_change"])
            ax.plot(1 + change, np.full(change.size, k), "o", color=colors[c], ms=4, alpha=0.8)

    panels = [
        (
            "intervals.png",
            interval,
            "RMS formation error / the reference's on the same test seed: IQM and 95% "
            "stratified-bootstrap interval (1: level with the reference; dotted: 30% below)",
        ),
        (
            "seeds.png",
            seeds,
            "each training seed: its mean RMS formation error over the test seeds / the "
            "reference's (dotted: the 30% target)",
        ),
    ]
    written = []
    for name, draw, label in panels:
        fig = _scenario_panels(summary, contenders, draw, label)
        written.append(_save(fig, out / name))
    written.append(_save(_profiles(episodes, summary, contenders, colors), out / "profiles.png"))
    return written


def _scenario_panels(summary, contenders, draw, label: str):
    """One log-x panel per scenario, a row per contender, ``draw(ax, scenario, row, contender)`` drawing
    it, with the reference's level (1) and the 30% target (0.7) marked."""
    scenarios = list(dict.fromkeys(r["scenario"] for r in summary))
    cols = 5
    lines = -(-len(scenarios) // cols)
    fig = Figure(figsize=(3.0 * cols, 0.6 + (0.32 * len(contenders) + 0.8) * lines), layout="constrained")
    axes = fig.subplots(lines, cols, squeeze=False)
    for ax in axes.flat[len(scenarios) :]:
        ax.set_visible(False)
    for ax, scenario in zip(axes.flat, scenarios, strict=False):
        for k, c in enumerate(contenders):
            draw(ax, scenario, k, c)
        ax.axvline(1.0, color="k", lw=0.8)
        ax.axvline(0.7, color="k", lw=0.6, ls=":")
        ax.set_xscale("log")
        ax.set_yticks(range(len(contenders)), contenders, fontsize=7)
        ax.set_ylim(len(contenders) - 0.5, -0.5)
        ax.set_title(scenario, fontsize=8)
        ax.tick_params(axis="x", labelsize=7)
    fig.supxlabel(label, fontsize=8)
    return fig


def _profiles(episodes, summary, contenders, colors):
    """Performance profiles of the ratio to the reference, one panel per scenario group."""
    scenarios = list(dict.fromkeys(r["scenario"] for r in summary))
    groups = list(dict.fromkeys(r["group"] for r in summary))
    fig = Figure(figsize=(3.2 * len(groups), 3.0), layout="constrained")
    axes = fig.subplots(1, len(groups), squeeze=False)[0]
    for ax, group in zip(axes, groups, strict=True):
        names = [s for s in scenarios if any(r["scenario"] == s and r["group"] == group for r in summary)]
        for c in contenders:
            columns = [_ratios(episodes, c, s) for s in names]
            if not columns or len({len(col) for col in columns}) > 1 or len(columns[0]) < 2:
                continue  # a profile's bootstrap band needs two runs or more per scenario
            profile, (low, high) = performance_profile(np.stack(columns, axis=1))
            ax.plot(TAUS, profile, color=colors[c], label=c)
            ax.fill_between(TAUS, low, high, color=colors[c], alpha=0.2, lw=0)
        ax.axvline(1.0, color="k", lw=0.8)
        ax.set_xscale("log")
        ax.set_ylim(0, 1.02)
        ax.set_title(f"{group} ({len(names)} scenario{'s' if len(names) > 1 else ''})", fontsize=8)
        ax.set_xlabel("tau: error / reference's", fontsize=7)
        ax.tick_params(labelsize=7)
    axes[0].set_ylabel("fraction of runs with ratio <= tau", fontsize=7)
    axes[0].legend(fontsize=6, loc="lower right")
    return fig


def _save(fig, path: Path) -> Path:
    with atomic_file(path) as f:
        fig.savefig(f, format="png", dpi=110)
    return path


EPISODE_COLUMNS = ("contender", "training_seed", "policy", "scenario", "test_seed", *FIGURES, *MOTION)


def write_episodes(jobs: list[dict], results: list[dict], path: Path) -> list[dict]:
    """``episodes.csv``: a row per job (its public keys) and its episode's figures; returns the rows."""
    rows = [
        {**{k: v for k, v in j.items() if not k.startswith("_")}, **r}
        for j, r in zip(jobs, results, strict=True)
    ]
    with atomic_file(path, "w") as f:
        # the motion figures besides the progress ratio (stall time, ...) are the claims', not the study's
        writer = csv.DictWriter(f, fieldnames=list(EPISODE_COLUMNS), extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    return rows


def read_episodes(path: Path) -> list[dict]:
    """The rows of an ``episodes.csv``, typed back."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r["training_seed"] = int(r["training_seed"])
        r["test_seed"] = int(r["test_seed"])
        for k in FIGURES:
            r[k] = float(r[k])
        for k in MOTION:  # NaN in a study run before it was recorded
            r[k] = float(r.get(k) or "nan")
    return rows


def write_summary(summary: list[dict], path: Path) -> Path:
    """``summary.csv``: a row per (scenario, contender), every key :func:`training.statistics.analyse`
    gave any row."""
    with atomic_file(path, "w") as f:
        columns = list(dict.fromkeys(k for r in summary for k in r))
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(summary)
    return path
