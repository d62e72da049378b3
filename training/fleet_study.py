"""One residual for every fleet (design section 22): the fleet-invariant residual against the reference
and the filtered reference by fleet size, vehicle mix and disturbance, on the study's test seeds.

``auv-env study fleets [--models training/models/residual_fleet] [--out docs/fleets/study]
[--test-seeds 20] [--workers 2]`` flies every contender on every family of :data:`FAMILIES` at every
size of :data:`FLEET_SIZES` (12 was never trained on: training drew 3 to 8), on the test seeds
7100-7119 (nothing was chosen on them), and on the 3-AUV scenarios of :data:`THREE_AUV` against the
shipped 3-AUV ``residual_robust``. It writes into ``OUT``:

* ``episodes.csv``: one row per episode;
* ``table.md``: per family and size, the reference's mean RMS formation error, and for the filtered
  reference and the residual the interquartile mean (IQM) of the ratio to the reference on the same
  test seed with its 95% stratified-bootstrap interval (the residual's over every training seed x test
  seed run), effort ratios, progress, collisions and failures;
* ``targets.md``: issue #27's targets, judged on the median training seed;
* ``fleet_sizes.png``: the error ratio against fleet size, one panel per family;
* ``fleets.json``: what produced them.

Failures are charged as everywhere in the study (:func:`auv_env.metrics.episode_metrics`).
"""

from __future__ import annotations

import csv
import math
from importlib.metadata import version
from pathlib import Path

import numpy as np

from auv_env.io import write_json, write_text
from training.episodes import run_episodes
from training.protocol import GAIN, HARM_EFFORT, HARM_ERROR, TEST_SEEDS
from training.shipping import shipped_models
from training.statistics import RATIO_FLOOR, bootstrap_iqm, matrix

__all__ = [
    "FAMILIES", "FLEET_SIZES", "THREE_AUV", "fleet_contenders", "fleet_targets", "run_fleet_study",
    "summarise",
]  # fmt: skip

#: Fleet sizes of the table: 3, 5 and 8 inside the training range (3-8), 12 outside it.
FLEET_SIZES = (3, 5, 8, 12)
#: (generated family, group, vehicles) of the table's rows.
FAMILIES = (
    ("random_field_disturbed", "disturbed", "homogeneous"),
    ("random_field_mixed_disturbed", "disturbed", "mixed"),
    ("random_field", "undisturbed", "homogeneous"),
    ("random_field_mixed", "undisturbed", "mixed"),
)
#: The 3-AUV scenarios on which the fleet residual meets the shipped 3-AUV residual_robust.
THREE_AUV = (
    ("multi_obstacle_disturbed", "disturbed"),
    ("moving_obstacle_disturbed", "disturbed"),
    ("random_field_disturbed", "disturbed"),
    ("multi_obstacle_mixed_disturbed", "disturbed"),
    ("multi_obstacle", "undisturbed"),
    ("moving_obstacle", "undisturbed"),
    ("random_field", "undisturbed"),
    ("multi_obstacle_mixed", "undisturbed"),
)
FLEET_MODELS = Path("training/models/residual_fleet")
ROBUST_MODELS = Path("training/models/residual_robust")
SCRIPTED = ("reference", "filtered")
#: the size table's compared contenders, after the reference
LEARNED_ROW = ("filtered", "residual_fleet")
FIGURES = ("rms_formation_error", "effort", "collisions", "failed", "progress_ratio")


def fleet_contenders(models: Path = FLEET_MODELS) -> dict[str, list[str]]:
    """Contender name -> its specs (one per training seed; one for a scripted contender)."""
    return {
        **{name: [name] for name in SCRIPTED},
        "residual_fleet": [f"residual:{p}" for p in shipped_models(models)],
    }


def _jobs(contenders: dict, seeds) -> list[dict]:
    """One job per episode: the size table's, then the 3-AUV table's (with ``residual_robust``)."""
    cells = [
        ("sizes", family, group, vehicles, n) for family, group, vehicles in FAMILIES for n in FLEET_SIZES
    ]
    cells += [("three", scenario, group, "", 3) for scenario, group in THREE_AUV]
    three = {**contenders, "residual_robust": [f"residual:{p}" for p in shipped_models(ROBUST_MODELS)]}
    jobs = []
    for table, scenario, group, vehicles, n in cells:
        for name, specs in (contenders if table == "sizes" else three).items():
            for k, spec in enumerate(specs):
                cell = {
                    "table": table,
                    "scenario": scenario,
                    "group": group,
                    "vehicles": vehicles,
                    "n_auvs": n,
                }
                jobs += [
                    {**cell, "contender": name, "training_seed": k, "spec": spec, "test_seed": s}
                    for s in seeds
                ]
    return jobs


def _episode(job: dict) -> tuple:
    if job["table"] == "sizes":
        return job["spec"], job["scenario"], job["test_seed"], {"n_auvs": job["n_auvs"]}
    return job["spec"], job["scenario"], job["test_seed"]


def run_fleet_study(
    out: str | Path, seeds=TEST_SEEDS, *, models: Path = FLEET_MODELS, workers: int = 0, progress: bool = True
) -> dict:
    """Fly the study and write its files into ``out``; returns what ``fleets.json`` holds."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = _jobs(fleet_contenders(Path(models)), seeds)
    results = run_episodes([_episode(j) for j in jobs], workers=workers, progress=progress, desc="fleets",
                           motion=True)  # fmt: skip
    rows = [{**{k: v for k, v in j.items() if k != "spec"}, **{f: r[f] for f in FIGURES}}
            for j, r in zip(jobs, results, strict=True)]  # fmt: skip
    with open(out / "episodes.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return write_reports(rows, out, len(seeds), workers)


def read_rows(path: Path) -> list[dict]:
    """``episodes.csv`` back as rows with numbers."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for key in ("n_auvs", "training_seed", "test_seed"):
            r[key] = int(r[key])
        for key in FIGURES:
            r[key] = float(r[key])
    return rows


def write_reports(rows: list[dict], out: Path, n_seeds: int, workers: int = 0) -> dict:
    """``table.md``, ``targets.md``, ``fleet_sizes.png`` and ``fleets.json`` from the episode rows."""
    summary = summarise(rows)
    write_text(out / "table.md", table_markdown(summary, n_seeds))
    targets = fleet_targets(summary)
    write_text(out / "targets.md", targets_markdown(targets))
    _figure(summary, out / "fleet_sizes.png")
    meta = {
        "command": f"auv-env study fleets --out {out} --test-seeds {n_seeds}"
        + (f" --workers {workers}" if workers else ""),
        "test_seeds": sorted({r["test_seed"] for r in rows}),
        "sizes": list(FLEET_SIZES),
        "families": [f[0] for f in FAMILIES],
        "three_auv": [s for s, _ in THREE_AUV],
        "targets_met": sum(t["met"] for t in targets),
        "targets": len(targets),
        "auv_env": version("auv-env"),
    }
    write_json(out / "fleets.json", meta)
    return meta


def _matrix(rows: list[dict], key: str) -> np.ndarray:
    """``(training seeds, test seeds)`` of ``key`` (:func:`training.statistics.matrix`'s values)."""
    return matrix(rows, key)[0]


def summarise(rows: list[dict]) -> list[dict]:
    """One entry per (table, scenario, size, contender): means, the IQM ratios to the reference on the
    same test seed with intervals, and the median training seed's means (what the targets judge)."""
    out = []
    cells = dict.fromkeys((r["table"], r["scenario"], r["n_auvs"]) for r in rows)
    for table, scenario, n in cells:
        here = [r for r in rows if (r["table"], r["scenario"], r["n_auvs"]) == (table, scenario, n)]
        ref = _matrix([r for r in here if r["contender"] == "reference"], "rms_formation_error")[0]
        ref_effort = _matrix([r for r in here if r["contender"] == "reference"], "effort")[0]
        for name in dict.fromkeys(r["contender"] for r in here):
            mine = [r for r in here if r["contender"] == name]
            err, effort = _matrix(mine, "rms_formation_error"), _matrix(mine, "effort")
            ratio = err / np.maximum(ref, RATIO_FLOOR)
            iqm, (low, high) = bootstrap_iqm(ratio.reshape(-1))  # every (training, test seed) run
            per_seed = np.nanmean(err, axis=1) / max(float(np.nanmean(ref)), RATIO_FLOOR)
            median = int(np.argsort(per_seed)[(len(per_seed) - 1) // 2])  # the median training seed
            effort_ratio = np.nanmean(effort[median]) / max(float(np.nanmean(ref_effort)), 1e-9)
            entry = {
                "table": table, "scenario": scenario, "n_auvs": n, "group": mine[0]["group"],
                "vehicles": mine[0]["vehicles"], "contender": name, "runs": err.size,
                "error": float(np.nanmean(err)), "ratio_iqm": iqm, "ratio_low": low, "ratio_high": high,
                "seed_ratios": [float(v) for v in per_seed],
                "median_ratio": float(per_seed[median]),
                "median_effort_ratio": float(effort_ratio),
                "median_collisions": float(np.mean(_matrix(mine, "collisions")[median] > 0)),
                "median_failed": float(np.mean(_matrix(mine, "failed")[median])),
                "median_progress": float(np.nanmean(_matrix(mine, "progress_ratio")[median])),
                "collided_runs": int(sum(r["collisions"] > 0 for r in mine)),
                "failed_runs": int(sum(r["failed"] > 0 for r in mine)),
            }  # fmt: skip
            out.append(entry)
    return out


def _find(summary, table, scenario, n, contender):
    for s in summary:
        if (s["table"], s["scenario"], s["n_auvs"], s["contender"]) == (table, scenario, n, contender):
            return s
    return None


def fleet_targets(summary: list[dict], learned: str = "residual_fleet") -> list[dict]:
    """Issue #27's targets per size-table row, on the median training seed: disturbed, at least
    :data:`GAIN` lower error than the reference with no more collisions and no more effort;
    undisturbed, no harm (error within +3%, effort within 1.1x, no more collisions or failures). And
    on the 3-AUV table: the fleet residual's error at most ``residual_robust``'s."""
    out = []
    for s in summary:
        if s["contender"] != learned:
            continue
        ref = _find(summary, s["table"], s["scenario"], s["n_auvs"], "reference")
        more_collisions = s["median_collisions"] > ref["median_collisions"]
        more_failures = s["median_failed"] > ref["median_failed"]
        if s["table"] == "three":
            robust = _find(summary, "three", s["scenario"], 3, "residual_robust")
            met = (
                s["median_ratio"] <= robust["median_ratio"]
                and s["median_collisions"] <= robust["median_collisions"]
            )
            goal = "error <= residual_robust's, collisions <= its"
        elif s["group"] == "disturbed":
            met = s["median_ratio"] <= 1 - GAIN and not more_collisions and s["median_effort_ratio"] <= 1.0
            goal = f"error <= {1 - GAIN:g}x, collisions <=, effort <= 1x"
        else:
            met = (s["median_ratio"] <= HARM_ERROR and s["median_effort_ratio"] <= HARM_EFFORT
                   and not more_collisions and not more_failures)  # fmt: skip
            goal = f"error <= {HARM_ERROR:g}x, effort <= {HARM_EFFORT:g}x, collisions and failures <="
        out.append({**s, "goal": goal, "met": bool(met), "reference_collisions": ref["median_collisions"]})
    return out


def _g(v: float) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.3g}"


def _ratio(s: dict) -> str:
    """An IQM ratio and its interval."""
    return f"{_g(s['ratio_iqm'])} [{_g(s['ratio_low'])}, {_g(s['ratio_high'])}]"


def _runs(*entries: dict, key: str = "collided_runs") -> str:
    return " / ".join(f"{s[key]}/{s['runs']}" for s in entries)


def table_markdown(summary: list[dict], n_seeds: int) -> str:
    """The size table and the 3-AUV table (see the module docstring)."""
    lines = [
        f"{n_seeds} test seeds per row ({TEST_SEEDS[0]}-{TEST_SEEDS[n_seeds - 1]}); the residual's figures "
        "pool its training seeds x test seeds. Ratio: IQM of the error over the reference's on the same "
        "test seed [95% bootstrap]. Collided / failed: runs with a collision / that ended early. "
        "Progress: the fleet's distance along its initial direction over what its initial velocity "
        "would have covered (median training seed).",
        "",
        "| family | N | reference error | filtered ratio | residual ratio | residual effort ratio | "
        "progress (ref / residual) | collided (ref / filtered / residual) | failed (ref / residual) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for family, _, _ in FAMILIES:
        for n in FLEET_SIZES:
            ref, fil, res = (_find(summary, "sizes", family, n, c) for c in ("reference", *LEARNED_ROW))
            if ref is None:
                continue
            progress = f"{_g(ref['median_progress'])} / {_g(res['median_progress'])}"
            cells = [
                f"`{family}`", f"{n}{'' if n <= 8 else ' (unseen)'}", _g(ref["error"]), _ratio(fil),
                _ratio(res), _g(res["median_effort_ratio"]), progress, _runs(ref, fil, res),
                _runs(ref, res, key="failed_runs"),
            ]  # fmt: skip
            lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "The 3-AUV scenarios: the fleet residual against the shipped 3-AUV `residual_robust` (ratios to "
        "the reference, IQM [95% bootstrap]; collided runs).",
        "",
        "| scenario | reference error | residual_robust ratio | residual_fleet ratio | "
        "progress (ref / robust / fleet) | collided (ref / robust / fleet) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for scenario, _ in THREE_AUV:
        got = [
            _find(summary, "three", scenario, 3, c)
            for c in ("reference", "residual_robust", "residual_fleet")
        ]
        if got[0] is None:
            continue
        ref, rob, res = got
        progress = " / ".join(_g(s["median_progress"]) for s in got)
        cells = [f"`{scenario}`", _g(ref["error"]), _ratio(rob), _ratio(res), progress, _runs(*got)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def targets_markdown(targets: list[dict]) -> str:
    """The targets, one row each, and how many were met."""
    met = sum(t["met"] for t in targets)
    lines = [
        f"Issue #27's targets on the median training seed: **{met} of {len(targets)} met**.",
        "",
        "| table | scenario | N | goal | error ratio | effort ratio | "
        "runs with a collision (ref / residual) | met |",
        "|---|---|---:|---|---:|---:|---:|---|",
    ]
    for t in targets:
        collided = f"{_g(t['reference_collisions'])} / {_g(t['median_collisions'])}"
        cells = [
            t["table"], f"`{t['scenario']}`", str(t["n_auvs"]), t["goal"], _g(t["median_ratio"]),
            _g(t["median_effort_ratio"]), collided, "yes" if t["met"] else "**no**",
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _figure(summary: list[dict], path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 7), layout="constrained")
    axes = fig.subplots(2, 2, squeeze=False).flat
    for ax, (family, group, vehicles) in zip(axes, FAMILIES, strict=True):
        sizes = [n for n in FLEET_SIZES if _find(summary, "sizes", family, n, "reference")]
        for name, color in (("filtered", "C1"), ("residual_fleet", "C0")):
            got = [_find(summary, "sizes", family, n, name) for n in sizes]
            iqm = np.array([g["ratio_iqm"] for g in got])
            low = np.array([g["ratio_low"] for g in got])
            high = np.array([g["ratio_high"] for g in got])
            ax.plot(sizes, iqm, "o-", color=color, label=name.replace("_", " "))
            ax.fill_between(sizes, low, high, color=color, alpha=0.2)
            if name == "residual_fleet":
                seeds = np.array([g["seed_ratios"] for g in got])
                for k in range(seeds.shape[1]):
                    ax.plot(sizes, seeds[:, k], color=color, alpha=0.3, linewidth=0.7)
        ax.axhline(1.0, color="k", linewidth=0.8, label="the reference")
        if group == "disturbed":
            ax.axhline(1 - GAIN, color="g", linestyle=":", linewidth=0.8, label=f"target {1 - GAIN:g}x")
        ax.axvspan(3, 8, color="0.9", zorder=0, label="trained sizes")
        ax.set_yscale("log")
        ax.set_xticks(list(FLEET_SIZES))
        ax.set_xlabel("fleet size N")
        ax.set_ylabel("RMS formation error / the reference's")
        ax.set_title(f"{family}\n({group}, {vehicles} fleet)", fontsize=10)
        ax.legend(fontsize=7)
    fig.savefig(path, dpi=110)
