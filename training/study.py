"""The residual study: every contender on every test scenario and test seed (and, for a learned one,
every training seed), summarised the way the RL-evaluation literature asks (Agarwal et al. 2021,
"Deep RL at the edge of the statistical precipice") and checked against the study's targets.

``auv-env study [--out docs/study] [--test-seeds N] [--workers N | --address HOST:PORT]`` runs the
episodes of :mod:`training.protocol` from the shipped models and writes into ``OUT``:

* ``episodes.csv``: one row per (contender, training seed, scenario, test seed): the per-episode
  figures of :func:`auv_env.metrics.episode_metrics` (failures charged);
* ``overview.md``: per scenario, each contender's IQM ratio to the reference and its collisions;
* ``summary.csv`` / ``table.md``: per scenario and contender, the interquartile mean (IQM) of each
  figure with its 95% stratified-bootstrap interval over all (training seed, test seed) runs, the IQM
  of the paired ratio to the reference on the same test seed, and per training seed the change of
  the mean against the reference's mean;
* ``targets.md``: each target of the study, met or not, with its numbers;
* ``intervals.png`` (IQM of the paired ratio, with its interval, per scenario), ``profiles.png``
  (performance profiles of that ratio, per scenario group), ``seeds.png`` (every training seed's change
  against the reference, per scenario);
* ``study.json``: what produced it (seeds, models and their SHA-256, library versions).

``--episodes CSV`` redoes the summary, the targets and the figures from an ``episodes.csv`` without
running an episode. The statistics are those of rliable (the IQM, stratified-bootstrap percentile
intervals, performance profiles), computed with ``scipy.stats`` (``trim_mean``, ``bootstrap`` with one
sample per task, which is the stratified bootstrap) from a fixed generator, so a rerun gives the same
intervals. rliable itself is not used: its 1.2.0 needs ``arch < 8``, and arch 7 fails to import under
pandas 3; pinning pandas for a trimmed mean and a percentile bootstrap is the worse trade.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from training.protocol import SCENARIOS, TEST_SEEDS, TestScenario

__all__ = [
    "CONTENDERS",
    "Contender",
    "analyse",
    "bootstrap_iqm",
    "performance_profile",
    "run_study",
    "targets",
]

MODELS = Path(__file__).resolve().parent / "models"
FIGURES = ("rms_formation_error", "effort", "collisions", "failed", "min_clearance", "time_to_formation")
#: Bootstrap replications per interval (rliable's default is 50,000; 2,000
#: keeps the table's ~200 intervals to seconds).
REPS = 2000
BOOTSTRAP_SEED = 0
#: Performance-profile thresholds on the ratio to the reference (log-spaced, 0.01x to 100x).
TAUS = np.geomspace(0.01, 100.0, 81)


@dataclass(frozen=True)
class Contender:
    """A policy of the study: ``kind`` ``reference`` / ``filtered`` (scripted: one run per test seed) or
    ``residual`` / ``ppo`` with one model per training seed, ``DIRECTORY/seed{k}.zip``."""

    name: str
    kind: str
    directory: Path | None = None
    label: str = ""

    def models(self) -> list[tuple[int, Path | None]]:
        """``(training seed, model path)`` pairs; ``(0, None)`` for a scripted policy."""
        if self.directory is None:
            return [(0, None)]
        found = sorted(
            (int(p.stem.removeprefix("seed")), p)
            for p in Path(self.directory).glob("seed*.zip")
            if p.stem.removeprefix("seed").isdigit()
        )
        if not found:
            raise ValueError(
                f"{self.name}: no models {self.directory}/seed*.zip (see training/models/README.md)"
            )
        return found

    def policy_spec(self, model: Path | None) -> str:
        return self.kind if model is None else f"{self.kind}:{model}"


CONTENDERS = (
    Contender("reference", "reference", label="the paper's controller"),
    Contender("filtered", "filtered", label="reference on the Kalman filter's estimate"),
    Contender("plain_field", "ppo", MODELS / "plain_field", "plain PPO (no base policy)"),
    Contender("residual", "residual", MODELS / "residual", "residual, first design"),
    Contender("residual_robust", "residual", MODELS / "residual_robust", "residual, robust design"),
)


# ---- running the episodes -----------------------------------------------------------------------


def plan(contenders, scenarios, test_seeds) -> list[dict]:
    """The episodes to run, in table order."""
    jobs = []
    for scenario in scenarios:
        for c in contenders:
            for training_seed, model in c.models():
                for seed in test_seeds:
                    jobs.append(
                        {
                            "contender": c.name,
                            "training_seed": training_seed,
                            "policy": c.policy_spec(model),
                            "scenario": scenario.name,
                            "test_seed": int(seed),
                            "_test": scenario,
                        }
                    )
    return jobs


def run_episodes(jobs: list[dict], workers: int = 0, address: str | None = None, progress: bool = True):
    """Every job's per-episode figures, serially here or on Ray workers (identical either way)."""
    if workers or address:
        from training.distributed import absolute_policy
        from training.distributed import run_episodes as remote

        items = [
            (absolute_policy(j["policy"]), j["_test"].scenario, j["test_seed"], j["_test"].random_field)
            for j in jobs
        ]
        return remote(items, workers=workers, address=address, progress=progress)
    from auv_env.threads import for_training
    from training.evaluate import load_policy, run_episode

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), unit="episode", desc="study")
    policies: dict = {}
    out = []
    with for_training():
        for j in jobs:
            if j["policy"] not in policies:
                policies[j["policy"]] = load_policy(j["policy"])
            test: TestScenario = j["_test"]
            out.append(
                run_episode(policies[j["policy"]], test.scenario, j["test_seed"], test.random_field or None)
            )
            if bar is not None:
                bar.update()
    if bar is not None:
        bar.close()
    return out


# ---- statistics ---------------------------------------------------------------------------------


def _stratified(scores: np.ndarray, statistic, reps: int, seed: int):
    """``(point, low, high)`` of ``statistic`` over ``scores (runs, tasks)``: a stratified bootstrap
    (every task's runs resampled on their own, ``scipy.stats.bootstrap`` with one sample per task), 95%
    percentile intervals, from a generator seeded with ``seed``. ``statistic(pooled)`` gets the runs of
    every task pooled along its last axis and returns ``(k,)`` values."""
    from scipy import stats

    samples = [scores[:, t] for t in range(scores.shape[1])]

    def pooled(*resampled, axis=-1):
        x = np.concatenate([np.moveaxis(a, axis, -1) for a in resampled], axis=-1)
        return np.moveaxis(statistic(x), -1, 0)

    point = statistic(scores.T.reshape(-1))
    result = stats.bootstrap(
        samples,
        pooled,
        n_resamples=reps,
        method="percentile",
        confidence_level=0.95,
        vectorized=True,
        rng=np.random.default_rng(seed),
    )
    return point, result.confidence_interval.low, result.confidence_interval.high


def _iqm(x: np.ndarray) -> np.ndarray:
    """The interquartile mean (25% trimmed mean) along the last axis, as ``(..., 1)``."""
    from scipy import stats

    return stats.trim_mean(x, 0.25, axis=-1)[..., None]


def bootstrap_iqm(scores: np.ndarray, reps: int = REPS, seed: int = BOOTSTRAP_SEED):
    """``(IQM, (low, high))`` of ``scores (runs, tasks)`` (or ``(runs,)``) with a stratified bootstrap's
    95% percentile interval (:func:`_stratified`); a constant gives a zero-width interval."""
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim == 1:
        scores = scores[:, None]
    if np.all(scores == scores.flat[0]):  # nothing to resample
        v = float(scores.flat[0])
        return v, (v, v)
    point, low, high = _stratified(scores, _iqm, reps, seed)
    return float(point[0]), (float(low[0]), float(high[0]))


def performance_profile(ratios: np.ndarray, taus=TAUS, reps: int = REPS, seed: int = BOOTSTRAP_SEED):
    """``(profile, (low, high))`` over ``taus``: the fraction of runs whose ratio to the reference is at
    most ``tau`` (up and left is better), from ``ratios (runs, tasks)``, with stratified-bootstrap 95%
    bands (:func:`_stratified`)."""
    ratios = np.asarray(ratios, dtype=np.float64)
    if ratios.ndim == 1:
        ratios = ratios[:, None]
    taus = np.asarray(taus, dtype=np.float64)

    def profile(x):
        return np.mean(x[..., None] <= taus, axis=-2)

    point, low, high = _stratified(ratios, profile, reps, seed)
    # a threshold every resample agrees on (all runs below, or none) has a zero-width band
    return point, (np.where(np.isnan(low), point, low), np.where(np.isnan(high), point, high))


def _matrix(rows: list[dict], key: str) -> tuple[np.ndarray, list[int], list[int]]:
    """``values (training seeds, test seeds)`` of ``key`` for one contender on one scenario."""
    train = sorted({r["training_seed"] for r in rows})
    test = sorted({r["test_seed"] for r in rows})
    m = np.full((len(train), len(test)), np.nan)
    for r in rows:
        m[train.index(r["training_seed"]), test.index(r["test_seed"])] = r[key]
    return m, train, test


#: the smallest reference error a ratio divides by (the undisturbed formation's is about 6e-5)
RATIO_FLOOR = 1e-9


def analyse(episodes: list[dict], scenarios=SCENARIOS) -> list[dict]:
    """One summary row per (scenario, contender) from the per-episode rows (see the module docstring)."""
    summary = []
    for test in scenarios:
        mine = [e for e in episodes if e["scenario"] == test.name]
        if not mine:
            continue
        ref_rows = [e for e in mine if e["contender"] == "reference"]
        ref = {key: _matrix(ref_rows, key)[0][0] for key in FIGURES} if ref_rows else None
        for name in dict.fromkeys(e["contender"] for e in mine):
            rows = [e for e in mine if e["contender"] == name]
            row = {"scenario": test.name, "group": test.group, "contender": name}
            values = {key: _matrix(rows, key)[0] for key in FIGURES}
            row["training_seeds"], row["test_seeds"] = values["effort"].shape
            for key in FIGURES:
                finite = values[key][np.isfinite(values[key])]
                if finite.size == 0:
                    row[key], row[key + "_low"], row[key + "_high"] = math.nan, math.nan, math.nan
                    continue
                iqm, (low, high) = bootstrap_iqm(finite.reshape(-1, 1))
                row[key], row[key + "_low"], row[key + "_high"] = iqm, low, high
            if ref is not None:
                ratio = values["rms_formation_error"] / np.maximum(
                    ref["rms_formation_error"][None], RATIO_FLOOR
                )
                iqm, (low, high) = bootstrap_iqm(ratio.reshape(-1, 1))
                row["error_ratio"], row["error_ratio_low"], row["error_ratio_high"] = iqm, low, high
                # per training seed: its mean over the test seeds against the reference's mean
                mean_ref = {k: float(np.mean(ref[k])) for k in ("rms_formation_error", "effort")}
                per_seed_error = (
                    values["rms_formation_error"].mean(axis=1)
                    / max(mean_ref["rms_formation_error"], RATIO_FLOOR)
                    - 1
                )
                per_seed_effort = values["effort"].mean(axis=1) / max(mean_ref["effort"], RATIO_FLOOR)
                row["seed_error_change"] = [float(v) for v in per_seed_error]
                row["median_error_change"] = float(np.median(per_seed_error))
                row["median_effort_ratio"] = float(np.median(per_seed_effort))
                row["seeds_better"] = int(np.sum(per_seed_error < 0))
                row["seed_collisions"] = [int(v) for v in values["collisions"].sum(axis=1)]
                row["seed_failures"] = [int(v) for v in values["failed"].sum(axis=1)]
                row["reference_collisions"] = int(ref["collisions"].sum())
                row["reference_failures"] = int(ref["failed"].sum())
            summary.append(row)
    return summary


# ---- targets ------------------------------------------------------------------------------------

DISTURBED = ("disturbed", "held-out disturbed")
UNDISTURBED = ("undisturbed", "held-out undisturbed")


def targets(summary: list[dict], learned: str = "residual_robust") -> list[dict]:
    """The study's targets for the contender ``learned``, each ``{target, scenario, met, numbers}``.

    * disturbed scenarios (held-out layouts included): the median training seed's mean RMS error at
      least 30% below the reference's; at least 4 of 5 seeds below it; the median seed no more
      collisions and no more effort than the reference;
    * the noise floor (``formation_disturbed``): the better of ``filtered`` and ``learned`` at least 30%
      below the reference;
    * undisturbed scenarios (held-out layouts included): the median seed within +3% of the reference's
      error and 1.1x its effort, with no more collisions or failed episodes.
    """
    out = []
    by = {(r["scenario"], r["contender"]): r for r in summary}
    for (scenario, name), r in by.items():
        if name != learned or "median_error_change" not in r:
            continue
        group = r["group"]
        collisions = int(np.median(r["seed_collisions"]))
        failures = int(np.median(r["seed_failures"]))
        if group in DISTURBED:
            checks = [
                (
                    "error at least 30% below the reference",
                    r["median_error_change"] <= -0.30,
                    f"median seed {r['median_error_change']:+.0%}",
                ),
                (
                    "at least 4 of 5 seeds better",
                    r["seeds_better"] >= 4 and r["training_seeds"] >= 5,
                    f"{r['seeds_better']} of {r['training_seeds']}",
                ),
                (
                    "no more collisions",
                    collisions <= r["reference_collisions"],
                    f"median seed {collisions}, reference {r['reference_collisions']}",
                ),
                (
                    "no more effort",
                    r["median_effort_ratio"] <= 1.0,
                    f"median seed {r['median_effort_ratio']:.2f}x",
                ),
            ]
        elif group == "noise floor":
            filtered = by.get((scenario, "filtered"))
            filtered_change = filtered["median_error_change"] if filtered else math.inf
            best = min(r["median_error_change"], filtered_change)
            checks = [
                (
                    "better of filtered and the residual at least 30% below the reference",
                    best <= -0.30,
                    f"filtered {filtered_change:+.0%}, {learned} median seed {r['median_error_change']:+.0%}",
                ),
            ]
        elif group in UNDISTURBED:
            checks = [
                (
                    "error within +3% of the reference",
                    r["median_error_change"] <= 0.03,
                    f"median seed {r['median_error_change']:+.1%}",
                ),
                (
                    "effort within 1.1x",
                    r["median_effort_ratio"] <= 1.1,
                    f"median seed {r['median_effort_ratio']:.2f}x",
                ),
                (
                    "no more collisions or failures",
                    collisions <= r["reference_collisions"] and failures <= r["reference_failures"],
                    f"median seed {collisions} / {failures}, reference {r['reference_collisions']} / "
                    f"{r['reference_failures']}",
                ),
            ]
        else:
            continue
        for target, met, numbers in checks:
            out.append(
                {"scenario": scenario, "group": group, "target": target, "met": bool(met), "numbers": numbers}
            )
    return out


# ---- writing ------------------------------------------------------------------------------------


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "-" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return f"{v:.3g}"


def table_markdown(summary: list[dict]) -> str:
    head = (
        "| scenario | contender | RMS formation error, IQM [95% CI] | ratio to reference, IQM [95% CI] | "
        "per-seed change of the mean | effort (kN^2 s), IQM | collisions | failed |"
    )
    lines = [head, "|---|---|---:|---:|---|---:|---:|---:|"]
    for r in summary:
        ratio = "-"
        seeds = "-"
        if "error_ratio" in r and r["contender"] != "reference":
            ratio = f"{_fmt(r['error_ratio'])} [{_fmt(r['error_ratio_low'])}, {_fmt(r['error_ratio_high'])}]"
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
            f"| {r['scenario']} | {r['contender']} | {_fmt(r['rms_formation_error'])} "
            f"[{_fmt(r['rms_formation_error_low'])}, {_fmt(r['rms_formation_error_high'])}] | "
            f"{ratio} | {seeds} | "
            f"{_fmt(r['effort'])} | {collisions}/{runs} | {failed}/{runs} |"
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
        cells = [f"{_fmt(ref['rms_formation_error'])} ({ref['reference_collisions']}/{ref['test_seeds']})"]
        for c in contenders:
            r = by.get((scenario, c))
            if r is None:
                cells.append("-")
                continue
            runs = r["training_seeds"] * r["test_seeds"]
            cells.append(
                f"{_fmt(r['error_ratio'])} [{_fmt(r['error_ratio_low'])}, {_fmt(r['error_ratio_high'])}] "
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
    m = _matrix(rows, "rms_formation_error")[0]
    r = _matrix(ref, "rms_formation_error")[0]
    return (m / np.maximum(r, RATIO_FLOOR)).reshape(-1)


def figures(episodes: list[dict], summary: list[dict], out: Path) -> list[Path]:
    """``intervals.png``, ``profiles.png`` and ``seeds.png`` in ``out`` (see the module docstring)."""
    from auv_env.io import atomic_file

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
        written.append(_save(fig, out / name, atomic_file))
    written.append(_save(_profiles(episodes, summary, contenders, colors), out / "profiles.png", atomic_file))
    return written


def _scenario_panels(summary, contenders, draw, label: str):
    """One log-x panel per scenario, a row per contender, ``draw(ax, scenario, row, contender)`` drawing
    it, with the reference's level (1) and the 30% target (0.7) marked."""
    from matplotlib.figure import Figure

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
    from matplotlib.figure import Figure

    scenarios = list(dict.fromkeys(r["scenario"] for r in summary))
    groups = list(dict.fromkeys(r["group"] for r in summary))
    fig = Figure(figsize=(3.2 * len(groups), 3.0), layout="constrained")
    axes = fig.subplots(1, len(groups), squeeze=False)[0]
    for ax, group in zip(axes, groups, strict=True):
        names = [s for s in scenarios if any(r["scenario"] == s and r["group"] == group for r in summary)]
        for c in contenders:
            columns = [_ratios(episodes, c, s) for s in names]
            if not columns or any(len(col) == 0 for col in columns) or len({len(col) for col in columns}) > 1:
                continue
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


def _save(fig, path: Path, atomic_file) -> Path:
    with atomic_file(path) as f:
        fig.savefig(f, format="png", dpi=110)
    return path


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


EPISODE_COLUMNS = ("contender", "training_seed", "policy", "scenario", "test_seed", *FIGURES)


def write_episodes(jobs: list[dict], results: list[dict], path: Path) -> list[dict]:
    from auv_env.io import atomic_file

    rows = [
        {**{k: v for k, v in j.items() if not k.startswith("_")}, **r}
        for j, r in zip(jobs, results, strict=True)
    ]
    with atomic_file(path, "w") as f:
        writer = csv.DictWriter(f, fieldnames=list(EPISODE_COLUMNS))
        writer.writeheader()
        writer.writerows(rows)
    return rows


def read_episodes(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r["training_seed"] = int(r["training_seed"])
        r["test_seed"] = int(r["test_seed"])
        for k in FIGURES:
            r[k] = float(r[k])
    return rows


def run_study(
    out: str | Path = "docs/study",
    *,
    contenders=CONTENDERS,
    scenarios=SCENARIOS,
    test_seeds=TEST_SEEDS,
    learned: str = "residual_robust",
    episodes_csv: str | Path | None = None,
    workers: int = 0,
    address: str | None = None,
    progress: bool = True,
) -> dict:
    """Run (or, with ``episodes_csv``, re-read) the study and write everything into ``out``."""
    from auv_env.io import write_json, write_text

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if episodes_csv is not None:
        episodes = read_episodes(Path(episodes_csv))
        identity = None
    else:
        jobs = plan(contenders, scenarios, test_seeds)
        results = run_episodes(jobs, workers=workers, address=address, progress=progress)
        episodes = write_episodes(jobs, results, out / "episodes.csv")
        identity = _identity(contenders, scenarios, test_seeds)
    summary = analyse(episodes, scenarios)
    verdicts = targets(summary, learned)
    with open(out / "summary.csv", "w", newline="") as f:
        columns = list(dict.fromkeys(k for r in summary for k in r))
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(summary)
    write_text(out / "table.md", table_markdown(summary))
    write_text(out / "overview.md", overview_markdown(summary))
    write_text(out / "targets.md", targets_markdown(verdicts, learned))
    written = figures(episodes, summary, out)
    if identity is not None:
        write_json(out / "study.json", identity)
    return {"summary": summary, "targets": verdicts, "paths": written}


def _identity(contenders, scenarios, test_seeds) -> dict:
    from importlib.metadata import version

    return {
        "test_seeds": [int(s) for s in test_seeds],
        "scenarios": [
            {"name": s.name, "scenario": s.scenario, "group": s.group, "random_field": s.random_field}
            for s in scenarios
        ],
        "contenders": [
            {
                "name": c.name,
                "kind": c.kind,
                "models": {
                    str(k): {
                        "path": str(p.relative_to(MODELS.parent.parent))
                        if p.is_relative_to(MODELS.parent.parent)
                        else str(p),
                        "sha256": _sha256(p),
                    }
                    for k, p in c.models()
                    if p
                },
            }
            for c in contenders
        ],
        "bootstrap": {"reps": REPS, "seed": BOOTSTRAP_SEED},
        "versions": {p: version(p) for p in ("auv-env", "scipy", "stable-baselines3", "torch", "numpy")},
    }


# ---- shipping the models a sweep chose ----------------------------------------------------------


def ship(sweep_out: str | Path, models: str | Path) -> list[dict]:
    """Copy every seed's chosen model of a finished one-configuration study sweep to
    ``models/seed{k}.zip`` (with its ``.toml`` summary) and write ``models/selection.json`` and
    ``selection.md``: per seed, the validation figures of every candidate and the one kept, and the
    training cost of the whole run (wall time, timesteps/s). A seed that did not finish is an error:
    a shipped configuration has every seed or none."""
    import shutil

    from auv_env.io import write_json, write_text
    from training.checkpoint import read_metadata, write_summary

    sweep_out, models = Path(sweep_out), Path(models)
    results = sweep_out / "results.csv"
    if not results.is_file():
        raise ValueError(f"{sweep_out}: no results.csv; run the sweep first (auv-env sweep --config ...)")
    with open(results, newline="") as f:
        rows = list(csv.DictReader(f))
    if len({r["configuration"] for r in rows}) != 1:
        raise ValueError(f"{sweep_out} holds several configurations; a study sweep trains one")
    unfinished = [r["trial"] for r in rows if r["status"] != "ok"]
    if unfinished:
        raise ValueError(f"{sweep_out}: trials {unfinished} did not finish; resume the sweep (--resume)")
    models.mkdir(parents=True, exist_ok=True)
    for old in models.glob("seed*.*"):
        old.unlink()
    shipped = []
    for r in rows:
        result = json.loads((sweep_out / "trials" / r["trial"] / "result.json").read_text())
        chosen, final = Path(result["model"]), Path(result["final_model"])
        meta, final_meta = read_metadata(chosen), read_metadata(final)
        target = models / f"seed{int(r['seed'])}.zip"
        shutil.copyfile(chosen, target)
        write_summary(target, meta)
        shipped.append(
            {
                "seed": int(r["seed"]),
                "model": target.name,
                "timesteps": int(meta["timesteps"]),
                "run_timesteps": int(final_meta["timesteps"]),
                "run_train_seconds": float(final_meta["train_seconds"]),
                "run_timesteps_per_second": float(final_meta["timesteps_per_second"]),
                "validation": result["validation"],
                "candidates": {
                    str(read_metadata(Path(c))["timesteps"]): v for c, v in result["candidates"].items()
                },
                "sha256": _sha256(target),
            }
        )
    write_json(models / "selection.json", {"sweep": sweep_out.name, "seeds": shipped})
    lines = [
        "| seed | kept (timesteps) | each candidate (timesteps): validation collision rate summed over the "
        "scenarios / error relative to the reference's | run: wall time, timesteps/s |",
        "|---:|---:|---|---|",
    ]
    for s in shipped:
        cands = ", ".join(f"{k}: {v['collisions']:g} / {v['score']:.3g}" for k, v in s["candidates"].items())
        lines.append(
            f"| {s['seed']} | {s['timesteps']:,} | {cands} | {s['run_train_seconds']:.0f} s, "
            f"{s['run_timesteps_per_second']:,.0f} |"
        )
    write_text(models / "selection.md", "\n".join(lines) + "\n")
    return shipped


# ---- choosing the filter's noise model on validation seeds --------------------------------------

FILTER_GRID = {"acceleration_noise": (0.01, 0.1, 1.0), "angular_acceleration_noise": (1e-6, 1e-5, 1e-4, 1e-3)}
FILTER_SCENARIOS = ("formation_disturbed", "multi_obstacle_disturbed", "random_field_disturbed")


def select_filter(
    seeds=None, scenarios=FILTER_SCENARIOS, grid=FILTER_GRID, progress: bool = True
) -> list[dict]:
    """Every (acceleration_noise, angular_acceleration_noise) of ``grid`` for the filtered reference on
    the validation ``seeds``: rows with the mean over ``scenarios`` of its RMS error relative to the
    reference's and its collisions, best first (fewest collisions, then the lowest error)."""
    import itertools

    from training.evaluate import EvalPolicy, load_policy, run_episode
    from training.protocol import VALIDATION_SEEDS
    from training.residual import ResidualSpec

    seeds = VALIDATION_SEEDS[:8] if seeds is None else seeds
    reference = load_policy("reference")
    ref = {
        s: np.mean([run_episode(reference, s, k)["rms_formation_error"] for k in seeds]) for s in scenarios
    }
    combos = list(itertools.product(*grid.values()))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(combos), unit="setting", desc="filter settings")
    rows = []
    for combo in combos:
        settings = dict(zip(grid, combo, strict=True))
        filtered = EvalPolicy("filtered", "filtered", spec=ResidualSpec(base="filtered", filter_noise=combo))
        runs = {s: [run_episode(filtered, s, k) for k in seeds] for s in scenarios}
        ratio = np.mean([np.mean([r["rms_formation_error"] for r in runs[s]]) / ref[s] for s in scenarios])
        collisions = sum(r["collisions"] for s in scenarios for r in runs[s])
        rows.append({**settings, "relative_error": float(ratio), "collisions": int(collisions)})
        if bar is not None:
            bar.update()
    if bar is not None:
        bar.close()
    return sorted(rows, key=lambda r: (r["collisions"], r["relative_error"]))


def filter_markdown(rows: list[dict], seeds) -> str:
    lines = [
        f"Filtered reference on validation seeds {seeds[0]}-{seeds[-1]} of {', '.join(FILTER_SCENARIOS)}: "
        "mean RMS formation error relative to the reference's, and collisions; best first (`auv-env study "
        "select-filter`). The first row is the default of `baselines/state_filter.py`.",
        "",
        "| acceleration_noise (m^2/s^3) | angular_acceleration_noise (rad^2/s^3) | relative error "
        "| collisions |",
        "|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['acceleration_noise']:g} | {r['angular_acceleration_noise']:g} | "
            f"{r['relative_error']:.3f} | {r['collisions']} |"
        )
    return "\n".join(lines) + "\n"


# ---- what each change did: ablation sweeps on the validation seeds ------------------------------


def ablation(sweeps: list[str | Path], full: str | Path, seeds: int = 3) -> str:
    """A markdown table from one-change-at-a-time study sweeps (``training/configs/study/ablation.toml``,
    ``additions.toml``) beside the full configuration's own runs (its study sweep, the final model of
    its first ``seeds`` training seeds, scored by the same validation). Per configuration: the median
    and every seed's validation error relative to the reference's, and the validation episodes with a
    collision."""
    full = Path(full)
    sweep_file = json.loads((full / "sweep.json").read_text())
    n_seeds = len(sweep_file["validation"]["seeds"])
    rows = [("(none: the robust residual as shipped, final models)", _full_runs(full, seeds, n_seeds))]
    for sweep in map(Path, sweeps):
        with open(sweep / "results.csv", newline="") as f:
            results = list(csv.DictReader(f))
        for label in dict.fromkeys(r["configuration"] for r in results):
            runs = []
            for r in (r for r in results if r["configuration"] == label):
                if r["status"] != "ok":
                    runs.append((math.nan, math.nan))
                    continue
                rate = sum(float(v) for k, v in r.items() if k.endswith(":collisions"))
                runs.append((float(r["score"]), round(rate * n_seeds)))
            rows.append((label, runs))
    lines = [
        "| change from the shipped configuration | median validation error / reference's | per seed "
        "| validation episodes with a collision |",
        "|---|---:|---|---:|",
    ]
    for label, runs in rows:
        scores = [s for s, _ in runs]
        collided = sum(c for _, c in runs if math.isfinite(c))
        lines.append(
            f"| {label} | {_fmt(float(np.median(scores)))} | {' '.join(_fmt(s) for s in scores)} | "
            f"{collided} of {len(runs) * 5 * n_seeds} |"
        )
    return "\n".join(lines) + "\n"


def _full_runs(full: Path, seeds: int, n_seeds: int) -> list[tuple[float, float]]:
    runs = []
    for k in range(seeds):
        result = json.loads((full / "trials" / f"c0-seed{k}" / "result.json").read_text())
        final = result["candidates"][result["final_model"]]
        runs.append((float(final["score"]), round(final["collisions"] * n_seeds)))
    return runs
