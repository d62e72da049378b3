"""The study's statistics: per (scenario, contender), interquartile means with stratified-bootstrap
intervals over (training seed, test seed) runs, paired ratios to the reference, performance profiles,
and the study's targets checked against them.

The statistics are those of rliable (Agarwal et al. 2021, "Deep RL at the edge of the statistical
precipice": the IQM, stratified-bootstrap percentile intervals, performance profiles), computed with
``scipy.stats`` (``trim_mean``, ``bootstrap`` with one sample per task, which is the stratified
bootstrap) from a fixed generator, so a rerun gives the same intervals. rliable itself is not used: its
1.2.0 needs ``arch < 8``, and arch 7 fails to import under pandas 3; pinning pandas for a trimmed mean
and a percentile bootstrap is the worse trade.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from training.protocol import COURSE_SLACK, PROGRESS_KEPT, SCENARIOS

__all__ = [
    "BOOTSTRAP_SEED",
    "FIGURES",
    "MOTION",
    "RATIO_FLOOR",
    "REPS",
    "TAUS",
    "analyse",
    "bootstrap_iqm",
    "matrix",
    "performance_profile",
    "targets",
]

#: The per-episode figures the study summarises (:func:`auv_env.metrics.episode_metrics`).
FIGURES = ("rms_formation_error", "effort", "collisions", "failed", "min_clearance", "time_to_formation")
#: ... and how each fleet travelled (:func:`training.episodes.motion_metrics`): its progress ratio (1
#: cruising on, 0 standing still) and its course change (degrees). Studies run before one existed have
#: no such column: then it is NaN and its target is left out.
MOTION = ("progress_ratio", "course_change")
#: Bootstrap replications per interval (rliable's default is 50,000; 2,000
#: keeps the table's ~200 intervals to seconds).
REPS = 2000
BOOTSTRAP_SEED = 0
#: Performance-profile thresholds on the ratio to the reference (log-spaced, 0.01x to 100x).
TAUS = np.geomspace(0.01, 100.0, 81)


def _stratified(scores: np.ndarray, statistic, reps: int, seed: int):
    """``(point, low, high)`` of ``statistic`` over ``scores (runs, tasks)``: a stratified bootstrap
    (every task's runs resampled on their own, ``scipy.stats.bootstrap`` with one sample per task), 95%
    percentile intervals, from a generator seeded with ``seed``. ``statistic(pooled)`` gets the runs of
    every task pooled along its last axis and returns ``(k,)`` values."""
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


def matrix(rows: list[dict], key: str) -> tuple[np.ndarray, list[int], list[int]]:
    """``values (training seeds, test seeds)`` of ``key`` for one contender on one scenario."""
    train = sorted({r["training_seed"] for r in rows})
    test = sorted({r["test_seed"] for r in rows})
    m = np.full((len(train), len(test)), np.nan)
    for r in rows:
        m[train.index(r["training_seed"]), test.index(r["test_seed"])] = r.get(
            key, math.nan
        )  # NaN: unrecorded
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
        ref = {key: matrix(ref_rows, key)[0][0] for key in (*FIGURES, *MOTION)} if ref_rows else None
        for name in dict.fromkeys(e["contender"] for e in mine):
            rows = [e for e in mine if e["contender"] == name]
            row = {"scenario": test.name, "group": test.group, "contender": name}
            values = {key: matrix(rows, key)[0] for key in (*FIGURES, *MOTION)}
            row["training_seeds"], row["test_seeds"] = values["effort"].shape
            for key in (*FIGURES, *MOTION):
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
                # per training seed: its mean progress over the reference's (NaN: not recorded)
                seed_progress = values["progress_ratio"].mean(axis=1)  # NaN if any episode lacks it
                ref_progress = float(np.mean(ref["progress_ratio"]))
                if not math.isfinite(ref_progress):  # not recorded: no progress target
                    kept = np.full_like(seed_progress, np.nan)
                elif ref_progress > 0:
                    kept = seed_progress / ref_progress
                else:  # a reference that made no progress: nothing to keep
                    kept = np.where(np.isnan(seed_progress), np.nan, 1.0)
                row["median_progress_kept"] = float(np.median(kept))
                # per training seed: its mean course change over the reference's (NaN: not recorded)
                ref_course = float(np.mean(ref["course_change"]))
                row["median_course_excess"] = float(
                    np.median(values["course_change"].mean(axis=1) - ref_course)
                )
                row["reference_course_change"] = ref_course
                row["reference_collisions"] = int(ref["collisions"].sum())
                row["reference_failures"] = int(ref["failed"].sum())
            summary.append(row)
    return summary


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
      error and 1.1x its effort, with no more collisions or failed episodes;
    * everywhere, when the episodes recorded it: the median seed's fleet covers at least
      :data:`~training.protocol.PROGRESS_KEPT` of the distance the reference's covers, and ends on a
      course at most :data:`~training.protocol.COURSE_SLACK` degrees further off its initial one than
      the reference's (means over the test seeds).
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
        kept = r.get("median_progress_kept", math.nan)
        if math.isfinite(kept):  # a slowed fleet flies a cheap formation: the error alone would not see it
            checks.append(
                (
                    f"keeps {PROGRESS_KEPT:.0%} of the reference's progress",
                    kept >= PROGRESS_KEPT,
                    f"median seed {kept:.2f}x",
                )
            )
        excess = r.get("median_course_excess", math.nan)
        if math.isfinite(excess):  # a fleet turned away from the obstacles: the error would not see it
            checks.append(
                (
                    f"keeps the reference's course (within {COURSE_SLACK:g} degrees)",
                    excess <= COURSE_SLACK,
                    f"median seed {r['reference_course_change'] + excess:.0f} deg, reference "
                    f"{r['reference_course_change']:.0f}",
                )
            )
        for target, met, numbers in checks:
            out.append(
                {"scenario": scenario, "group": group, "target": target, "met": bool(met), "numbers": numbers}
            )
    return out
