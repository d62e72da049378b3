"""Speed of the closed loop: the paper's 50 s run, and one controller + physics step for large fleets.

Run: ``python benchmarks/bench_sim.py``. Targets (issue #3): the 50 s ``multi_obstacle`` run with the
reference policy at most 0.1 s of wall time after warm-up; one closed-loop step for N = 100 on a
complete graph at most 5 ms.
"""

from __future__ import annotations

import argparse
import time
import timeit

import numpy as np

import auv_env
from auv_env.env.batched import BatchedFleet
from auv_env.threads import print_thread_settings
from auv_env.world.scenario import scenario_from_dict
from baselines import ConsensusGyroPolicy


def fleet_scenario(n: int, topology: str, seed: int = 0):
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    slots = [{"position": [-10.0 * (i // side), 10.0 * (i % side), 0.0]} for i in range(n)]
    auvs = [
        {
            "position": (np.array(s["position"]) + rng.normal(size=3)).tolist(),
            "twist": [0, 0, 0, *rng.normal(size=3).tolist()],
        }
        for s in slots
    ]
    obstacles = [{"center": [30.0, 10.0 * k, -1.0], "radius": 2.0} for k in range(10)]
    return scenario_from_dict(
        {
            "name": f"{topology}{n}",
            "formation": {"topology": topology, "slots": slots},
            "auv": auvs,
            "obstacle": obstacles,
        }
    )


def closed_loop_step_ms(n: int, topology: str, number: int) -> float:
    scn = fleet_scenario(n, topology)
    policy = ConsensusGyroPolicy(scn)
    fleet = BatchedFleet(scn, 1, autoreset=False, terminate_on_failure=False, max_cycles=10**6)
    fleet.reset(seeds=0)

    def step():  # what simulate does each control step
        fleet.step_wrench(policy(fleet.perceived_state(0))[None])

    step()
    return min(timeit.repeat(step, number=number, repeat=5)) / number * 1e3


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    args = parser.parse_args(argv)
    print_thread_settings()
    repeat = 2 if args.quick else 7
    scn = auv_env.load_scenario("multi_obstacle")
    auv_env.simulate(scn)  # warm-up: compile and cache
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        auv_env.simulate(scn)
        runs.append(time.perf_counter() - t0)
    print(f"{'measure':<58} {'value':>9}  target")
    label = f"50 s multi_obstacle run, reference policy (s, best of {repeat})"
    print(f"{label:<58} {min(runs):>9.4f}  <= 0.1")
    number = 5 if args.quick else 20
    for n, topology in ((3, "complete"), (10, "complete"), (100, "complete"), (100, "ring")):
        ms = closed_loop_step_ms(n, topology, number)
        target = "<= 5" if (n, topology) == (100, "complete") else ""
        print(f"{f'closed-loop step, N = {n}, {topology} (ms)':<58} {ms:>9.3f}  {target}")


if __name__ == "__main__":
    main()
