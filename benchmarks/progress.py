"""How far each contender's fleet actually travels, beside its formation error: the check that the
study's figures (error, effort, collisions) cannot make, since none of them sees progress.

    python -m benchmarks.progress [--seeds 5] [--first-seed 7300]

For the reference, the filtered reference, the shipped ``residual_robust`` (training seed 0, trained on
v1's reward, which had no progress term), both shielded, and ``residual_shielded`` (training seed 0,
trained shielded on v2's reward), on the study's obstacle scenarios: the median over the seeds of the
fleet's progress ratio (its centroid's distance along its initial direction of travel over what its
initial velocity would have covered: 1 is cruising on, 0 standing still, below 0 turned back; the
disturbed scenarios' drag slows the reference to about 0.45) and of the RMS formation error
(:func:`training.episodes.motion_metrics`). Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import collections

import numpy as np

from training.episodes import run_episodes

SCENARIOS = ("multi_obstacle", "multi_obstacle_disturbed", "moving_obstacle_disturbed", "random_field",
             "random_field_disturbed")  # fmt: skip
MODEL = "training/models/residual_robust/seed0.zip"
SHIELDED_MODEL = "training/models/residual_shielded/seed0.zip"
POLICIES = (
    "reference", "filtered", "shielded:reference", f"residual:{MODEL}", f"shielded:residual:{MODEL}",
    f"shielded:residual:{SHIELDED_MODEL}",
)  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--first-seed", type=int, default=7300)
    args = parser.parse_args()
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    episodes = [(p, s, k) for s in SCENARIOS for p in POLICIES for k in seeds]
    results = run_episodes(episodes, motion=True, desc="progress")
    by = collections.defaultdict(list)
    for (policy, scenario, _), r in zip(episodes, results, strict=True):
        by[scenario, policy].append(r)
    print(f"Seeds {seeds[0]}-{seeds[-1]}; medians over the seeds.\n")
    print("| scenario | contender | progress ratio | RMS formation error | collisions |")
    print("|---|---|---:|---:|---:|")
    for (scenario, policy), rows in by.items():
        name = policy.replace(MODEL, "residual_robust/seed0").replace(
            SHIELDED_MODEL, "residual_shielded/seed0"
        )
        progress = np.median([r["progress_ratio"] for r in rows])
        error = np.median([r["rms_formation_error"] for r in rows])
        collisions = int(sum(r["collisions"] for r in rows))
        print(f"| {scenario} | {name} | {progress:.2f} | {error:.3g} | {collisions} |")


if __name__ == "__main__":
    main()
