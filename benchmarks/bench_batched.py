"""Agent-steps per second of the batched simulator against VMAS ``navigation`` (CPU), in one run.

Run: ``python benchmarks/bench_batched.py`` (needs ``pip install -e ".[bench]"`` for ``vmas``). Both get
3 agents, 1,024 parallel episodes and random actions drawn beforehand, and are timed after a warm-up.
Target (issue #5): at least 3x VMAS. The simulators take turns over several rounds (this machine's speed
drifts by tens of percent within minutes); the table gives each one's median rate, the ratio of the
medians, and the lowest and highest ratio of a single round. Random actions at full scale end most
episodes within a few seconds (collisions), so about 35 of the 1,024 episodes reset at every step; the
random_field row draws a new field for each of them.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from auv_env.env.batched import BatchedFleet
from auv_env.threads import print_thread_settings

N_ENVS = 1024
N_AGENTS = 3


def vmas_runner(steps: int):
    """A function timing ``steps`` VMAS steps (agent-steps/s), or None without vmas."""
    try:
        import torch
        import vmas
    except ImportError:
        return None
    env = vmas.make_env(
        scenario="navigation",
        num_envs=N_ENVS,
        device="cpu",
        continuous_actions=True,
        n_agents=N_AGENTS,
        seed=0,
    )
    env.reset()
    torch.manual_seed(0)
    actions = [[env.get_random_action(a) for a in env.agents] for _ in range(steps)]
    for a in actions[:5]:
        env.step(a)

    def run() -> float:
        t0 = time.perf_counter()
        for a in actions:
            env.step(a)
        return N_ENVS * N_AGENTS * steps / (time.perf_counter() - t0)

    return run


def fleet_runner(steps: int, scenario: str, n_episodes: int = N_ENVS, n_auvs: int = N_AGENTS):
    """A function timing ``steps`` BatchedFleet steps (agent-steps/s)."""
    kwargs = {"random_field": {"n_auvs": n_auvs, "shape": "grid"}} if scenario == "random_field" else {}
    fleet = BatchedFleet(scenario, n_episodes, **kwargs)
    fleet.reset(seeds=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, n_episodes, fleet.n_auvs, 6)).astype(np.float32)
    for a in actions[:3]:
        fleet.step(a)

    def run() -> float:
        t0 = time.perf_counter()
        for a in actions:
            fleet.step(a)
        return n_episodes * fleet.n_auvs * steps / (time.perf_counter() - t0)

    return run


def fleet_rate(n_episodes: int, n_auvs: int, steps: int, scenario: str = "random_field") -> float:
    """One timing of ``steps`` steps (for the scaling study)."""
    return fleet_runner(steps, scenario, n_episodes, n_auvs)()


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="steps per timing")
    parser.add_argument("--rounds", type=int, default=5, help="turns each simulator takes")
    args = parser.parse_args(argv)
    print_thread_settings()
    vmas = vmas_runner(args.steps)
    runners = {
        "auv-env BatchedFleet, multi_obstacle": fleet_runner(args.steps, "multi_obstacle"),
        "auv-env BatchedFleet, random_field": fleet_runner(args.steps, "random_field"),
    }
    rates: dict[str, list[float]] = {"VMAS navigation": [], **{name: [] for name in runners}}
    for _ in range(args.rounds):
        if vmas is not None:
            rates["VMAS navigation"].append(vmas())
        for name, run in runners.items():
            rates[name].append(run())
    header = f"simulator ({N_AGENTS} agents, {N_ENVS:,} parallel episodes, CPU, median of {args.rounds})"
    print(f"{header:<68} {'agent-steps/s':>14} {'x VMAS':>7} {'x VMAS, rounds':>15}")
    if vmas is None:
        print("vmas is not installed (pip install -e '.[bench]'): no VMAS anchor in this run")
    else:
        print(f"{'VMAS navigation':<68} {statistics.median(rates['VMAS navigation']):>14,.0f} {1.0:>7.2f}")
    anchor = rates["VMAS navigation"]
    for name in runners:
        rate = statistics.median(rates[name])
        if anchor:
            per_round = [ours / theirs for ours, theirs in zip(rates[name], anchor, strict=True)]
            ratio, spread = rate / statistics.median(anchor), f"{min(per_round):.2f}-{max(per_round):.2f}"
        else:
            ratio, spread = float("nan"), "-"
        print(f"{name:<68} {rate:>14,.0f} {ratio:>7.2f} {spread:>15}")


if __name__ == "__main__":
    main()
