"""Scaling study: batched steps per second against E and N, and the controller's cost against N.

Run: ``python benchmarks/scaling.py [--plot docs/figures/scaling.png]``. Prints two Markdown tables:
agent-steps per second of :class:`BatchedFleet` (random actions, random fields of 5 spheres) for
E = 1 .. 4,096 episodes and N = 3 .. 100 AUVs (E x N capped at 4e5 vehicles), and the time of one
reference-controller call for N = 3 .. 100 on complete and ring graphs; optionally a log-log plot.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from bench_batched import fleet_rate
from bench_sim import fleet_scenario

from auv_env.threads import print_thread_settings
from auv_env.world.state import initial_state
from baselines import ConsensusGyroPolicy

EPISODES = (1, 16, 256, 1024, 4096)
AUVS = (3, 10, 30, 100)


def controller_ms(n: int, topology: str, repeat: int = 5) -> float:
    scn = fleet_scenario(n, topology)
    policy = ConsensusGyroPolicy(scn)
    state = initial_state(scn)
    policy(state)
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        policy(state)
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plot", type=Path, default=None, help="write the log-log plot here")
    parser.add_argument("--quick", action="store_true", help="fewer sizes and steps")
    args = parser.parse_args(argv)
    print_thread_settings()
    episodes = EPISODES[:3] if args.quick else EPISODES
    rates = {}
    for n in AUVS:
        for e in episodes:
            if e * n > 400_000:
                continue
            steps = max(3, min(50, 20_000 // (e * n)))
            rates[(e, n)] = fleet_rate(e, n, steps)
    print("| E \\ N | " + " | ".join(str(n) for n in AUVS) + " |")
    print("|---:|" + "---:|" * len(AUVS))
    for e in episodes:
        cells = [f"{rates[(e, n)]:,.0f}" if (e, n) in rates else "-" for n in AUVS]
        print(f"| {e} | " + " | ".join(cells) + " |")
    print()
    cost = {(n, t): controller_ms(n, t) for t in ("complete", "ring") for n in (3, 10, 30, 100)}
    print("| N | controller, complete (ms) | controller, ring (ms) |")
    print("|---:|---:|---:|")
    for n in (3, 10, 30, 100):
        print(f"| {n} | {cost[(n, 'complete')]:.3f} | {cost[(n, 'ring')]:.3f} |")
    if args.plot:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(10, 4), layout="constrained")
        ax1, ax2 = fig.subplots(1, 2)
        for n in AUVS:
            es = [e for e in episodes if (e, n) in rates]
            ax1.loglog(es, [rates[(e, n)] for e in es], "o-", label=f"N = {n}")
        ax1.set(xlabel="episodes E", ylabel="agent-steps / s", title="BatchedFleet throughput")
        ax1.legend()
        ns = (3, 10, 30, 100)
        for t in ("complete", "ring"):
            ax2.loglog(ns, [cost[(n, t)] for n in ns], "o-", label=t)
        ax2.loglog(ns, [cost[(100, "complete")] * (n / 100) ** 2 for n in ns], "k:", label="~N^2")
        ax2.set(xlabel="AUVs N", ylabel="ms per call", title="reference controller cost")
        ax2.legend()
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=110)
        print(f"\nwrote {args.plot}")


if __name__ == "__main__":
    main()
