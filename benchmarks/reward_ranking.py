"""Does the reward rank the paper's controller first? Mean per-agent return of the reference and of every
gaming policy (:mod:`baselines.gaming`) on every registered scenario, ``auv_formation_v3``.

    python benchmarks/reward_ranking.py [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse

import numpy as np

import auv_env
from baselines.gaming import ALL_GAMING, episode_return


def table(seeds=(0, 1, 2)) -> str:
    """The Markdown table: one row per scenario, the mean return over ``seeds`` per policy."""
    policies = ["reference", *ALL_GAMING]
    lines = [
        "| scenario | " + " | ".join(policies) + " | reference first |",
        "|---|" + "---:|" * len(policies) + "---|",
    ]
    for name in auv_env.builtin_scenarios():
        returns = {p: np.mean([episode_return(name, p, seed)["return"] for seed in seeds]) for p in policies}
        best = max(returns, key=returns.get)
        cells = " | ".join(f"{returns[p]:,.0f}" for p in policies)
        lines.append(f"| {name} | {cells} | {'yes' if best == 'reference' else 'NO: ' + best} |")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args(argv)
    print(table(args.seeds))
    print(f"\nmean per-agent return over seeds {args.seeds}")


if __name__ == "__main__":
    main()
