"""Shield selection: the safety shield's barrier rates and margin (:mod:`baselines.shield`), chosen on
validation seeds by a grid search on the shielded reference (``auv-env study select-shield``; the choice
on record is ``docs/shield/shield_selection.md``, and the defaults of :mod:`baselines.shield` are its
first row). The target: the shield on its own never makes the reference worse."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
from tqdm import tqdm

from baselines.shield import SHIELD_SETTINGS
from training.contenders import load_contender
from training.episodes import run_episode
from training.protocol import PROGRESS_KEPT, VALIDATION_SEEDS

__all__ = ["PROGRESS_KEPT", "SHIELD_GRID", "SHIELD_SCENARIOS", "select_shield", "shield_markdown"]

SHIELD_GRID = {"alpha": (0.5, 1.0, 2.0, 4.0, 8.0), "margin": (0.05, 0.1, 0.2)}
SHIELD_SCENARIOS = (
    "multi_obstacle_disturbed", "moving_obstacle_disturbed", "random_field_disturbed", "multi_obstacle",
    "random_field",
)  # fmt: skip


def select_shield(
    seeds=None, scenarios=SHIELD_SCENARIOS, grid=SHIELD_GRID, progress: bool = True
) -> list[dict]:
    """Every ``(alpha, margin)`` of ``grid`` (``alpha_1 = alpha_2 = alpha``) for ``shielded:reference``
    on the validation ``seeds``: rows with its collisions, the reference's, its mean RMS error relative
    to the reference's over ``scenarios`` (and the worst scenario's), and the least ratio over the
    scenarios of its median progress to the reference's; best first: fewest collisions, then those that
    keep the mission (:data:`PROGRESS_KEPT`), then the lowest error."""
    seeds = VALIDATION_SEEDS[:8] if seeds is None else seeds
    reference = load_contender("reference")
    ref_runs = {s: [run_episode(reference, s, k, motion=True) for k in seeds] for s in scenarios}
    ref_progress = {s: np.median([r["progress_ratio"] for r in ref_runs[s]]) for s in scenarios}
    ref_error = {s: np.mean([r["rms_formation_error"] for r in ref_runs[s]]) for s in scenarios}
    ref_collisions = int(sum(r["collisions"] for runs in ref_runs.values() for r in runs))
    combos = list(itertools.product(*grid.values()))
    bar = tqdm(total=len(combos), unit="setting", desc="shield settings") if progress else None
    rows = []
    base = load_contender("shielded:reference")
    for alpha, margin in combos:
        settings = SHIELD_SETTINGS._replace(alpha_1=alpha, alpha_2=alpha, margin=margin)
        factory = replace(base, shield_settings=settings)
        runs = {s: [run_episode(factory, s, k, motion=True) for k in seeds] for s in scenarios}
        kept = min(np.median([r["progress_ratio"] for r in runs[s]]) / ref_progress[s] for s in scenarios)
        ratio = np.mean(
            [np.mean([r["rms_formation_error"] for r in runs[s]]) / ref_error[s] for s in scenarios]
        )
        worst = max(np.mean([r["rms_formation_error"] for r in runs[s]]) / ref_error[s] for s in scenarios)
        rows.append({
            "alpha": alpha, "margin": margin,
            "collisions": int(sum(r["collisions"] for s in scenarios for r in runs[s])),
            "reference_collisions": ref_collisions,
            "relative_error": float(ratio), "worst_relative_error": float(worst),
            "progress_kept": float(kept),
        })  # fmt: skip
        if bar is not None:
            bar.update()
    if bar is not None:
        bar.close()
    return sorted(
        rows, key=lambda r: (r["collisions"], r["progress_kept"] < PROGRESS_KEPT, r["relative_error"])
    )


def shield_markdown(rows: list[dict], seeds) -> str:
    lines = [
        f"The shielded reference on validation seeds {seeds[0]}-{seeds[-1]} of "
        f"{', '.join(SHIELD_SCENARIOS)}: its collisions (the reference's: "
        f"{rows[0]['reference_collisions']}), and its RMS formation error relative to the reference's "
        "(mean, and the worst scenario's), and the least ratio over the scenarios of its fleet's median "
        f"progress to the reference's; best first: fewest collisions, then progress kept (>= "
        f"{PROGRESS_KEPT:g}), then the lowest error (`auv-env study select-shield`). The first row is "
        "`baselines/shield.py`'s `SHIELD_SETTINGS`.",
        "",
        "| alpha_1 = alpha_2 (1/s) | margin (m) | collisions | progress kept | relative error "
        "| worst scenario |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['alpha']:g} | {r['margin']:g} | {r['collisions']} | {r['progress_kept']:.2f} | "
            f"{r['relative_error']:.3f} | {r['worst_relative_error']:.3f} |"
        )
    return "\n".join(lines) + "\n"
