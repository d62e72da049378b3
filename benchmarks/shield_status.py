"""How often the safety shield acts, and how often its QP is infeasible, on the study's scenarios: the
share of AUV-steps per shield status (:mod:`baselines.shield`: untouched, modified, infeasible) for
shielded contenders, and the collisions that still happen.

    python -m benchmarks.shield_status [--seeds 5] [--first-seed 7300]

Infeasible means the barriers and the wrench limits cannot all hold: the shield keeps the barriers,
the action scale clips the wrench, and nothing is guaranteed for that step (design section 17). The
contenders are the shielded reference, the shielded ``residual_robust`` and ``residual_shielded`` and
``residual_neutral`` (training seed 0 of each), on the study's obstacle scenarios and held-out layouts, the
shield's test seeds (7300-...). Prints a Markdown table.
"""

from __future__ import annotations

import argparse

import numpy as np

from baselines.shield import INFEASIBLE, MODIFIED
from training.contenders import load_contender
from training.episodes import fly
from training.protocol import SCENARIOS

CONTENDERS = (
    "shielded:reference",
    "shielded:residual:training/models/residual_robust/seed0.zip",
    "shielded:residual:training/models/residual_shielded/seed0.zip",
    "shielded:residual:training/models/residual_neutral/seed0.zip",
)


def statuses(factory, scenario, seed: int) -> tuple[np.ndarray, bool]:
    """Counts of AUV-steps per status ``(3,)`` over one episode, and whether it collided. The status is
    the one the shield gave the action of each step."""
    counts, collided = np.zeros(3, dtype=np.int64), False
    for env, contender, infos in fly(factory, scenario.scenario, seed, scenario.random_field):
        if infos is None:  # the reset: nothing shielded yet
            continue
        counts += np.bincount(contender.last_status.reshape(-1), minlength=3)
        collided |= any(infos[a]["collision"] for a in env.possible_agents)
    return counts, collided


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--first-seed", type=int, default=7300)
    args = parser.parse_args(argv)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    scenarios = [s for s in SCENARIOS if not s.name.startswith("formation")]
    print(f"Seeds {seeds[0]}-{seeds[-1]}; shares of AUV-steps.\n")
    print("| contender | scenario | modified | infeasible | episodes with a collision |")
    print("|---|---|---:|---:|---:|")
    total = {}
    for spec in CONTENDERS:
        factory = load_contender(spec)
        name = spec.replace("training/models/", "").replace(".zip", "")
        for scenario in scenarios:
            runs = [statuses(factory, scenario, s) for s in seeds]
            counts = np.sum([c for c, _ in runs], axis=0)
            share = counts / counts.sum()
            total[name] = total.get(name, 0) + counts
            print(f"| {name} | {scenario.name} | {share[MODIFIED]:.2%} | {share[INFEASIBLE]:.3%} | "
                  f"{sum(c for _, c in runs)}/{len(runs)} |", flush=True)  # fmt: skip
    print("\nOver every scenario: " + "; ".join(
        f"{name}: modified {c[MODIFIED] / c.sum():.2%}, infeasible {c[INFEASIBLE] / c.sum():.3%} of "
        f"{c.sum():,} AUV-steps" for name, c in total.items()
    ))  # fmt: skip


if __name__ == "__main__":
    main()
