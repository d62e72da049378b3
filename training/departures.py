"""How a fleet re-forms after it loses an AUV (design section 20): the scripted contenders on the
shipped loss scenarios, over fresh test seeds.

``auv-env study departures [--out docs/fleets/departures] [--seeds 20]`` flies every contender of
:data:`CONTENDERS` on each scenario of :data:`LOSS_SCENARIOS` (an AUV lost at 8 s, while the fleet still
forms), on the seeds :data:`DEPARTURE_TEST_SEEDS` (nothing was chosen on them), and writes into
``OUT``: ``episodes.csv`` (one row per episode: the departure's pre-loss level, the peak excess over
it, the re-formation time, collisions), ``table.md`` (medians and quartiles per scenario and
contender, and how many episodes re-formed within :data:`WITHIN` s), ``departures.png`` (the remaining
fleet's formation error around the loss, per seed) and ``departures.json`` (what produced them).

The re-formation time is :func:`auv_env.metrics.departures`': from the loss to the first sample at or
below the remaining AUVs' pre-loss formation error (floored at the formation tolerance) after their
error rose above it.
"""

from __future__ import annotations

import csv
from importlib.metadata import version
from pathlib import Path

import numpy as np
from tqdm import tqdm

import auv_env
from auv_env.io import write_json, write_text
from auv_env.metrics import formation_error, rollout_metrics
from auv_env.threads import for_training

__all__ = ["CONTENDERS", "DEPARTURE_TEST_SEEDS", "LOSS_SCENARIOS", "WITHIN", "run_departures"]

#: the shipped scenarios with a scheduled loss
LOSS_SCENARIOS = ("formation_loss", "formation_disturbed_loss", "multi_obstacle_loss")
#: the contenders flown (``simulate``'s policies)
CONTENDERS = ("reference", "filtered", "apf")
#: fresh test seeds (the study's are 7100-7119, the acoustic ones 7400-7419)
DEPARTURE_TEST_SEEDS = tuple(range(7600, 7620))
#: the time (s) the table counts a re-formation within: the issue asks for "a stated time"
WITHIN = 30.0


def _row(scenario: str, contender: str, seed: int, metrics: dict) -> dict:
    (d,) = metrics["departures"]
    return {
        "scenario": scenario,
        "contender": contender,
        "seed": seed,
        "auv": d["auv"],
        "t_loss": d["t"],
        "level": d["level"],
        "peak_excess": d["peak_excess"],
        "reformation_time": "" if d["reformation_time"] is None else d["reformation_time"],
        "collisions": metrics["collisions"],
        "formation_error_final": metrics["formation_error_final"],
    }


def run_departures(
    out: str | Path, seeds=DEPARTURE_TEST_SEEDS, *, progress: bool = True, contenders=CONTENDERS
) -> dict:
    """Fly the study and write its files into ``out``; returns what ``departures.json`` holds.
    ``contenders`` are ``simulate``'s policies (a learned one as ``residual:PATH``)."""
    for_training()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows, traces = [], {}
    contenders = tuple(contenders)
    jobs = [(s, c, seed) for s in LOSS_SCENARIOS for c in contenders for seed in seeds]
    for scenario, contender, seed in tqdm(jobs, desc="departures", disable=not progress):
        rollout = auv_env.simulate(scenario, contender, seed=seed)
        metrics = rollout_metrics(rollout)
        rows.append(_row(scenario, contender, seed, metrics))
        if contender == "reference":
            remaining = rollout.present[-1]
            error = formation_error(rollout.pose, rollout.scenario.formation.slots, remaining)[0]
            traces.setdefault(scenario, []).append((rollout.t, error, rows[-1]["t_loss"]))
    with open(out / "episodes.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    write_text(out / "table.md", table_markdown(rows, len(seeds), contenders))
    _figure(traces, out / "departures.png")
    meta = {
        "command": f"auv-env study departures --out {out} --seeds {len(seeds)}"
        + "".join(f" --policy {c}" for c in contenders if c not in CONTENDERS),
        "seeds": list(seeds),
        "scenarios": list(LOSS_SCENARIOS),
        "contenders": list(contenders),
        "within": WITHIN,
        "auv_env": version("auv-env"),
    }
    write_json(out / "departures.json", meta)
    return meta


def label(contender: str) -> str:
    """A contender's name in the table: a model as ``kind:FOLDER/NAME``."""
    kind, _, path = contender.partition(":")
    if not path:
        return contender
    p = Path(path)
    return f"{kind}:{p.parent.name}/{p.name.removesuffix('.zip')}"


def _quartiles(values, fmt: str = ".1f") -> str:
    if not values:
        return "-"
    q1, q2, q3 = np.percentile(values, [25, 50, 75])
    return f"{q2:{fmt}} ({q1:{fmt}}-{q3:{fmt}})"


def table_markdown(rows: list[dict], n_seeds: int, contenders=CONTENDERS) -> str:
    """Per scenario and contender: the median (quartiles) re-formation time, peak excess and pre-loss
    level, how many episodes re-formed within :data:`WITHIN` s, and the collisions."""
    lines = [
        f"After AUV 2 is lost at 8 s, {n_seeds} test seeds per row ({DEPARTURE_TEST_SEEDS[0]}-"
        f"{DEPARTURE_TEST_SEEDS[n_seeds - 1]}); re-formation: back at or below the remaining pair's pre-loss "
        "formation error (floored at the 0.05 tolerance) after rising above it.",
        "",
        f"| scenario | contender | re-formation time (s), median (quartiles) | re-formed within {WITHIN:g} s "
        "| peak excess | pre-loss level | episodes with a collision |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for scenario in LOSS_SCENARIOS:
        for contender in contenders:
            mine = [r for r in rows if r["scenario"] == scenario and r["contender"] == contender]
            times = [float(r["reformation_time"]) for r in mine if r["reformation_time"] != ""]
            within = sum(t <= WITHIN for t in times)
            excess, level = (_quartiles([r[key] for r in mine], ".3g") for key in ("peak_excess", "level"))
            lines.append(
                f"| `{scenario}` | {label(contender)} | {_quartiles(times)} | {within} of {len(mine)} | "
                f"{excess} | {level} | {sum(r['collisions'] > 0 for r in mine)} |"
            )
    return "\n".join(lines) + "\n"


def _figure(traces: dict, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.4 * len(traces)), layout="constrained")
    axes = fig.subplots(len(traces), 1, squeeze=False)[:, 0]
    for ax, (scenario, runs) in zip(axes, traces.items(), strict=True):
        for t, error, _ in runs:
            ax.plot(t, error, color="C0", alpha=0.35, linewidth=0.8)
        ax.axvline(runs[0][2], color="r", linestyle="--", linewidth=0.8, label="AUV 2 lost")
        ax.set_yscale("log")
        ax.set_ylabel("remaining pair's\nformation error")
        ax.set_title(f"{scenario}: the reference, {len(runs)} seeds", fontsize=10)
        ax.legend(fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.savefig(path, dpi=110)
