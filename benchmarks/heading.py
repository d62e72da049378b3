"""Where each contender's fleet ends up heading: the check v2's progress term could not make (it charged
only a shortfall of speed *along* the initial velocity), and what the study's course target summarises.

    python -m benchmarks.heading [--seeds 3] [--first-seed 7300]

For the reference, ``residual_shielded``, ``residual_shielded_v3`` and ``residual_neutral`` (all five
training seeds each, flown shielded) and ``residual_robust`` (training seed 0), on the study's
obstacle scenarios: the median over the seeds of the fleet centroid's change of depth over the
episode (m; the paper's scenarios fly in the plane ``z = 0``) and the angle between its final and its
initial mean velocity (degrees). Prints a Markdown table.
"""

from __future__ import annotations

import argparse

import numpy as np

from training.contenders import load_contender
from training.episodes import centroid_velocity, course_change, fly

SCENARIOS = ("multi_obstacle", "multi_obstacle_disturbed", "random_field", "random_field_disturbed")
SHIELDED = "shielded:residual:training/models/{}/seed{}.zip"
SHIELDED_MODELS = ("residual_shielded", "residual_shielded_v3", "residual_neutral")
ROBUST = "residual:training/models/residual_robust/seed0.zip"
POLICIES = (
    "reference",
    *(SHIELDED.format(name, k) for name in SHIELDED_MODELS for k in range(5)),
    ROBUST,
)


def heading_and_depth(factory, scenario: str, seed: int) -> tuple[float, float]:
    """``(depth change (m), heading change (deg))`` of the fleet centroid over one episode."""
    states = [
        env.fleet_state() for env, _, infos in fly(factory, scenario, seed) if infos is None or not env.agents
    ]
    start, end = states[0], states[-1]  # at the reset, and after the last step
    depth = float(end.pose[:, 2, 3].mean() - start.pose[:, 2, 3].mean())
    return depth, course_change(centroid_velocity(start), centroid_velocity(end))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--first-seed", type=int, default=7300)
    args = parser.parse_args(argv)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    print(f"Seeds {seeds[0]}-{seeds[-1]}; medians over the seeds.\n")
    print("| scenario | contender | depth change (m) | heading change (deg) |")
    print("|---|---|---:|---:|")
    for scenario in SCENARIOS:
        for spec in POLICIES:
            factory = load_contender(spec)
            runs = np.array([heading_and_depth(factory, scenario, s) for s in seeds])
            name = spec.replace("training/models/", "").replace(".zip", "")
            print(
                f"| {scenario} | {name} | {np.median(runs[:, 0]):+.1f} | {np.median(runs[:, 1]):.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
