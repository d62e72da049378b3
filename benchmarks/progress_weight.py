"""How large the reward's progress weight must be: for each candidate weight, the braked references
(:data:`baselines.gaming.BRAKING_RATES`) that score at least the reference's return, on validation seeds
of every registered scenario except the traps (where the reference is not meant to be best).

    python -m benchmarks.progress_weight [--weights 0 0.5 1 2 3 4] [--seeds 5000 5001 5002]

The default, :data:`auv_env.env.core.PROGRESS_WEIGHT`, is the smallest candidate with none; the
reward test (``tests/test_reward.py``) then checks every gaming policy on other seeds (0 and 1).
Prints a Markdown table and the choice.
"""

from __future__ import annotations

import argparse

from tqdm import tqdm

import auv_env
from baselines.gaming import BRAKING_RATES, braking_name, episode_return

TRAPS = ("trap_sphere", "trap_concave", "trap_graze", "trap_crossing")


def beaten(weight: float, seeds, scenarios) -> list[str]:
    """The (scenario, seed, braked reference) cases whose return is at least the reference's."""
    out = []
    for scenario in tqdm(scenarios, desc=f"weight {weight:g}", leave=False):
        for seed in seeds:
            reference = episode_return(scenario, "reference", seed, progress_weight=weight)["return"]
            for rate in BRAKING_RATES:
                braked = episode_return(scenario, braking_name(rate), seed, progress_weight=weight)["return"]
                if braked >= reference:
                    out.append(f"{scenario} seed {seed} braking {rate:g}/s (+{braked - reference:,.0f})")
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", type=float, nargs="+", default=[0.0, 0.5, 1.0, 2.0, 3.0, 4.0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[5000, 5001, 5002])
    args = parser.parse_args(argv)
    scenarios = [s for s in auv_env.builtin_scenarios() if s not in TRAPS]
    cases = len(scenarios) * len(args.seeds) * len(BRAKING_RATES)
    print(f"Seeds {args.seeds}; {len(scenarios)} scenarios; braking rates {list(BRAKING_RATES)} 1/s.\n")
    print("| progress weight | braked references at or above the reference | cases |")
    print("|---:|---:|---|")
    chosen = None
    for weight in sorted(args.weights):
        cases_beaten = beaten(weight, args.seeds, scenarios)
        shown = "; ".join(cases_beaten[:4]) + (" ..." if len(cases_beaten) > 4 else "")
        print(f"| {weight:g} | {len(cases_beaten)} of {cases} | {shown or 'none'} |", flush=True)
        if not cases_beaten and chosen is None:
            chosen = weight
    print(f"\nsmallest weight with none: {chosen if chosen is not None else 'none of these'}")


if __name__ == "__main__":
    main()
