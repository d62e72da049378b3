"""What the safety shield costs a batch step: ``BatchedFleet.step`` with ``shield=True`` against the same
batch without it, in the same process, pair by pair.

    python benchmarks/bench_shield.py [--episodes 64] [--steps 300] [--rounds 5]

Both batches fly the same seeded random fields (``random_field_disturbed``: 3 AUVs, 5 spheres, noise,
limits) under the same random actions, so the shield has obstacles and neighbours to check and acts
now and then (the fraction of AUV-steps it changed is printed). Target (issue #29): the shield costs at
most 30% of a batch step at N = 3. Rounds alternate the order of the two; the ratio is the median
round's.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from auv_env.env.batched import BatchedFleet
from auv_env.threads import print_thread_settings


def timed_steps(fleet: BatchedFleet, actions: np.ndarray) -> tuple[float, float]:
    """Seconds per step over ``actions (steps, E, N, 6)``, and the fraction of AUV-steps shielded."""
    fleet.reset(seeds=list(range(fleet.n_episodes)))
    changed = 0
    t0 = time.perf_counter()
    for a in actions:
        fleet.step(a)
        if fleet.shield_status is not None:
            changed += int((fleet.shield_status > 0).sum())
    seconds = (time.perf_counter() - t0) / len(actions)
    return seconds, changed / actions[:, :, :, 0].size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--scenario", default="random_field_disturbed")
    args = parser.parse_args()
    print_thread_settings()
    plain = BatchedFleet(args.scenario, args.episodes)
    shielded = BatchedFleet(args.scenario, args.episodes, shield=True)
    actions = np.random.default_rng(0).uniform(-0.3, 0.3, (args.steps, args.episodes, plain.n_auvs, 6))
    timed_steps(plain, actions[:20])  # compile and warm both
    timed_steps(shielded, actions[:20])
    ratios, rows = [], []
    for r in range(args.rounds):
        order = (plain, shielded) if r % 2 == 0 else (shielded, plain)
        got = {id(f): timed_steps(f, actions) for f in order}
        (t_plain, _), (t_shield, frac) = got[id(plain)], got[id(shielded)]
        ratios.append(t_shield / t_plain)
        rows.append((t_plain, t_shield, frac))
    k = int(np.argsort(ratios)[len(ratios) // 2])
    t_plain, t_shield, frac = rows[k]
    shape = f"{args.episodes} episodes x {plain.n_auvs} AUVs, {args.steps} steps, {args.rounds} rounds"
    print(f"{args.scenario}, {shape}")
    print(f"step without the shield: {t_plain * 1e3:.3f} ms   with it: {t_shield * 1e3:.3f} ms")
    print(
        f"the shield's cost: {100 * (statistics.median(ratios) - 1):.1f}% of a step (median round; rounds: "
        + ", ".join(f"{100 * (x - 1):.1f}%" for x in ratios)
        + f"); it changed {100 * frac:.1f}% of AUV-steps"
    )


if __name__ == "__main__":
    main()
