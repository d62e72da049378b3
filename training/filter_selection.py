"""Filter selection: the Kalman filter's process noise for the ``filtered`` contender, chosen on
validation seeds by a grid search (``auv-env study select-filter``; the choice on record is
``docs/study/filter_selection.md``, and the defaults of :mod:`baselines.state_filter` are its first row).
"""

from __future__ import annotations

import itertools

import numpy as np
from tqdm import tqdm

from training.contenders import ContenderFactory, load_contender
from training.episodes import run_episode
from training.protocol import VALIDATION_SEEDS

__all__ = ["FILTER_GRID", "FILTER_SCENARIOS", "filter_markdown", "select_filter"]

FILTER_GRID = {"acceleration_noise": (0.01, 0.1, 1.0), "angular_acceleration_noise": (1e-6, 1e-5, 1e-4, 1e-3)}
FILTER_SCENARIOS = ("formation_disturbed", "multi_obstacle_disturbed", "random_field_disturbed")


def select_filter(
    seeds=None, scenarios=FILTER_SCENARIOS, grid=FILTER_GRID, progress: bool = True
) -> list[dict]:
    """Every (acceleration_noise, angular_acceleration_noise) of ``grid`` for the filtered reference on
    the validation ``seeds``: rows with the mean over ``scenarios`` of its RMS error relative to the
    reference's and its collisions, best first (fewest collisions, then the lowest error)."""
    seeds = VALIDATION_SEEDS[:8] if seeds is None else seeds
    reference = load_contender("reference")
    ref = {
        s: np.mean([run_episode(reference, s, k)["rms_formation_error"] for k in seeds]) for s in scenarios
    }
    combos = list(itertools.product(*grid.values()))
    bar = None
    if progress:
        bar = tqdm(total=len(combos), unit="setting", desc="filter settings")
    rows = []
    for combo in combos:
        settings = dict(zip(grid, combo, strict=True))
        filtered = ContenderFactory("filtered", "filtered", filter_noise=combo)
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
