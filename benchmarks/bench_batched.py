"""Agent-steps per second of the batched simulator against VMAS ``navigation`` (CPU), in one run.

Run: ``python benchmarks/bench_batched.py`` (needs ``pip install -e ".[bench]"`` for ``vmas``). Both get
3 agents, 1,024 parallel episodes and random actions drawn beforehand, and are timed after a warm-up.
Target (issue #5): at least 3x VMAS. Random actions at full scale end most episodes within a few seconds
(collisions), so the random_field row also pays for drawing a new field at every reset (about 0.3 ms of
Python each); the fixed-scenario row resets by copying.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from auv_env.env.batched import BatchedFleet


def vmas_rate(n_envs: int, steps: int) -> float | None:
    try:
        import torch
        import vmas
    except ImportError:
        return None
    env = vmas.make_env(
        scenario="navigation", num_envs=n_envs, device="cpu", continuous_actions=True, n_agents=3, seed=0
    )
    env.reset()
    torch.manual_seed(0)
    actions = [[env.get_random_action(a) for a in env.agents] for _ in range(steps)]
    for a in actions[:5]:
        env.step(a)
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    return n_envs * 3 * steps / (time.perf_counter() - t0)


def fleet_rate(n_episodes: int, n_auvs: int, steps: int, scenario: str = "random_field") -> float:
    kwargs = {"random_field": {"n_auvs": n_auvs, "shape": "grid"}} if scenario == "random_field" else {}
    fleet = BatchedFleet(scenario, n_episodes, **kwargs)
    fleet.reset(seeds=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, n_episodes, fleet.n_auvs, 6)).astype(np.float32)
    for a in actions[:3]:
        fleet.step(a)
    t0 = time.perf_counter()
    for a in actions:
        fleet.step(a)
    return n_episodes * fleet.n_auvs * steps / (time.perf_counter() - t0)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=50)
    args = parser.parse_args(argv)
    vmas = vmas_rate(1024, args.steps)
    rows = [
        ("auv-env BatchedFleet, multi_obstacle", fleet_rate(1024, 3, args.steps, "multi_obstacle")),
        ("auv-env BatchedFleet, random_field", fleet_rate(1024, 3, args.steps)),
    ]
    print(f"{'simulator (3 agents, 1,024 parallel episodes, CPU)':<52} {'agent-steps/s':>14} {'x VMAS':>7}")
    if vmas is None:
        print("vmas is not installed (pip install -e '.[bench]'): no VMAS anchor in this run")
    else:
        print(f"{'VMAS navigation':<52} {vmas:>14,.0f} {1.0:>7.2f}")
    for name, rate in rows:
        print(f"{name:<52} {rate:>14,.0f} {rate / vmas if vmas else float('nan'):>7.2f}")


if __name__ == "__main__":
    main()
