"""Ablation: what each change of the shipped configuration did, from one-change-at-a-time study sweeps
scored on the validation seeds (``auv-env study ablation``).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from training.report import fmt

__all__ = ["ablation"]


def ablation(sweeps: list[str | Path], full: str | Path, seeds: int = 3) -> str:
    """A markdown table from one-change-at-a-time study sweeps (``training/configs/study/ablation.toml``,
    ``additions.toml``) beside the full configuration's own runs (its study sweep, the final model of
    its first ``seeds`` training seeds, scored by the same validation). Per configuration: the median
    and every seed's validation error relative to the reference's, and the validation episodes with a
    collision."""
    full = Path(full)
    sweep_file = json.loads((full / "sweep.json").read_text())
    n_seeds = len(sweep_file["validation"]["seeds"])
    # a run's validation episodes: one per validation scenario and seed (the ablation sweeps validate
    # on the full configuration's scenarios and seeds; was a bare 5, the study's five scenarios)
    per_run = len(sweep_file["validation"]["scenarios"]) * n_seeds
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
            f"| {label} | {fmt(float(np.median(scores)))} | {' '.join(fmt(s) for s in scores)} | "
            f"{collided} of {len(runs) * per_run} |"
        )
    return "\n".join(lines) + "\n"


def _full_runs(full: Path, seeds: int, n_seeds: int) -> list[tuple[float, float]]:
    runs = []
    for k in range(seeds):
        result = json.loads((full / "trials" / f"c0-seed{k}" / "result.json").read_text())
        final = result["candidates"][result["final_model"]]
        runs.append((float(final["score"]), round(final["collisions"] * n_seeds)))
    return runs
