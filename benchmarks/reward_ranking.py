"""Does the reward rank the paper's controller first? Mean per-agent return of the reference and of every
gaming policy (:mod:`baselines.gaming`) on every registered scenario, ``auv_formation_v1``.

    python benchmarks/reward_ranking.py [--seeds 0 1 2] [--markdown]
"""

from __future__ import annotations

import argparse

import numpy as np

import auv_env
from baselines.gaming import GAMING_POLICIES, episode_return


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--markdown", action="store_true", help="print only the Markdown table")
    args = parser.parse_args()
    policies = ["reference", *GAMING_POLICIES]
    print("| scenario | " + " | ".join(policies) + " | reference first |")
    print("|---|" + "---:|" * len(policies) + "---|")
    for name in auv_env.builtin_scenarios():
        returns = {
            p: np.mean([episode_return(name, p, seed)["return"] for seed in args.seeds]) for p in policies
        }
        best = max(returns, key=returns.get)
        cells = " | ".join(f"{returns[p]:,.0f}" for p in policies)
        print(f"| {name} | {cells} | {'yes' if best == 'reference' else 'NO: ' + best} |")
    if not args.markdown:
        print(
            f"\nmean per-agent return over seeds {args.seeds}; gaming policies: {', '.join(GAMING_POLICIES)}"
        )


if __name__ == "__main__":
    main()
