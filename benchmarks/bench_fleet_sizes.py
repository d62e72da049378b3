"""Agent-steps per second against the fleet's size, and a batch of mixed sizes against uniform ones.

Run: ``python -m benchmarks.bench_fleet_sizes [--agents 3000] [--rounds 5]``. Every batch holds the
same total of AUVs (``--agents``) in random fields of five spheres (``shape = "grid"``) under the
same small random actions, drawn beforehand; the batches take turns over several rounds (this
machine's speed drifts within minutes) and the tables give medians. Design section 21.

1. ``N`` = 3, 10, 30, 100 AUVs per episode, with every topology neighbour observed (``max_neighbours
   = None``: the complete graph's ``N - 1``) and with ``max_neighbours`` = 2, 4, 6 (the nearest): the
   ratio to ``N = 3`` under the same setting. The issue's target is 0.6x at ``N = 100``.
2. ``n_auvs = [3, 8]`` drawn per episode (padded to 8: the AUVs beyond the drawn size never fly) against
   uniform batches of 5 and of 6 AUVs holding about as many AUVs present; rates count present AUVs.
   The target is 0.9x.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from auv_env.env.batched import BatchedFleet
from auv_env.threads import print_thread_settings

SIZES = (3, 10, 30, 100)
NEIGHBOURS = (None, 2, 4, 6)


def _batch(n_auvs, episodes: int, max_neighbours, steps: int, seed: int = 0):
    field = {"n_auvs": n_auvs, "shape": "grid", "n_obstacles": 5}
    fleet = BatchedFleet("random_field", episodes, random_field=field, max_neighbours=max_neighbours)
    fleet.reset(seeds=seed)
    actions = np.random.default_rng(seed).uniform(-0.1, 0.1, (steps, episodes, fleet.n_auvs, 6))
    for a in actions[:3]:  # compiled and warm
        fleet.step(a)
    return fleet, actions


def _rate(fleet: BatchedFleet, actions: np.ndarray) -> float:
    """AUV-steps per second of the AUVs present over the steps of ``actions``."""
    present = 0
    start = time.perf_counter()
    for a in actions:
        present += int(fleet.step(a).present.sum())
    return present / (time.perf_counter() - start)


def _medians(batches: dict, rounds: int) -> dict:
    rates = {name: [] for name in batches}
    for _ in range(rounds):
        for name, (fleet, actions) in batches.items():
            rates[name].append(_rate(fleet, actions))
    return {name: statistics.median(r) for name, r in rates.items()}


def sizes_table(agents: int, steps: int, rounds: int) -> str:
    batches = {(n, k): _batch(n, max(agents // n, 1), k, steps) for k in NEIGHBOURS for n in SIZES}
    rate = _medians(batches, rounds)
    lines = [
        "| max_neighbours | " + " | ".join(f"N = {n}" for n in SIZES) + " | N = 100 / N = 3 |",
        "|---|" + "---:|" * (len(SIZES) + 1),
    ]
    for k in NEIGHBOURS:
        cells = " | ".join(f"{rate[(n, k)] / 1e6:.2f}M" for n in SIZES)
        label = "None (all)" if k is None else str(k)
        lines.append(f"| {label} | {cells} | {rate[(SIZES[-1], k)] / rate[(SIZES[0], k)]:.2f}x |")
    return "\n".join(lines)


def mixed_table(agents: int, steps: int, rounds: int) -> str:
    lines = [
        "| max_neighbours | n_auvs = [3, 8] | 5 AUVs | 6 AUVs | ratio to 5 | ratio to 6 |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for k in (None, 4):
        batches = {
            "mixed": _batch([3, 8], round(agents / 5.5), k, steps),
            5: _batch(5, agents // 5, k, steps),
            6: _batch(6, agents // 6, k, steps),
        }
        rate = _medians(batches, rounds)
        label = "None (all)" if k is None else str(k)
        lines.append(
            f"| {label} | {rate['mixed'] / 1e6:.2f}M | {rate[5] / 1e6:.2f}M | {rate[6] / 1e6:.2f}M | "
            f"{rate['mixed'] / rate[5]:.2f}x | {rate['mixed'] / rate[6]:.2f}x |"
        )
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=3000, help="AUVs per batch")
    parser.add_argument("--steps", type=int, default=20, help="steps per batch and round")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args(argv)
    print_thread_settings()
    print(
        f"AUV-steps per second (present AUVs), {args.agents} AUVs per batch, medians of {args.rounds} rounds"
    )
    print()
    print(sizes_table(args.agents, args.steps, args.rounds))
    print()
    print(mixed_table(args.agents * 2, args.steps, args.rounds))


if __name__ == "__main__":
    main()
