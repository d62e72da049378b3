"""What the acoustic channel and the sonar cost in a batch step, against the same step without them.

Run: ``python -m benchmarks.bench_acoustic [--rounds 11]``. For ``N = 3`` and ``N = 10`` AUVs (random
fields of 6 spheres, about 3,000 AUVs per batch), the batch steps with zero actions (the env's step
alone: no policy) under exact exchange, under random_field_acoustic's modem, with a sonar, and with
both, taking turns over several rounds (this machine's speed drifts within minutes). The table gives
each variant's median time per step and the share of the step the channel and the sonar take,
``1 - t_plain / t``, with ``t / t_plain`` the median over the rounds of each round's ratio to the plain
step timed beside it (so that the drift between rounds cancels), against the issue's budget: at most
25% at N = 3 and 40% at N = 10. One process, the same run for every variant.

A second table times the reference's controller under that modem (N = 3, 1,024 episodes): on held
states, with the ``twist`` prediction and with the ``model`` prediction (the ``predictor``'s, design
section 18), per control step, with the fleet flying each controller's wrenches, as ratios to the held
reference in the same rounds.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

import auv_env
from auv_env.env.batched import BatchedFleet
from auv_env.threads import print_thread_settings
from baselines import ConsensusGyroPolicy, ControllerMemory

TOTAL_AUVS = 3072
STEPS = 60
BUDGET = {3: 0.25, 10: 0.40}


def _fleet(n: int, communication: bool, sonar: bool) -> BatchedFleet:
    field = {"n_auvs": n, "n_obstacles": 6}
    if communication:
        comm = dict(auv_env.load_scenario("multi_obstacle_acoustic").raw["communication"])
        field["communication"] = comm | {"cycle": max(4.0, 0.6 * n)}  # n slots of 0.58 s at least
    if sonar:
        field["sonar"] = {}
    fleet = BatchedFleet("random_field", TOTAL_AUVS // n, random_field=field)
    fleet.reset(seeds=list(range(fleet.n_episodes)))
    return fleet


def _time(fleet: BatchedFleet) -> float:
    zeros = np.zeros((fleet.n_episodes, fleet.n_auvs, 6))
    start = time.perf_counter()
    for _ in range(STEPS):
        fleet.step(zeros)
    return (time.perf_counter() - start) / STEPS


def _time_controller(fleet: BatchedFleet, policy: ConsensusGyroPolicy, memory) -> tuple[float, object]:
    """Seconds per call of ``policy`` over :data:`STEPS` steps that fly its wrenches, and its memory."""
    spent = 0.0
    for _ in range(STEPS):
        states, views = fleet.perceived_states(), fleet.perceived_views()
        start = time.perf_counter()
        wrench, memory = policy.act_batch(states, memory, views)
        spent += time.perf_counter() - start
        fleet.step_wrench(wrench)
    return spent / STEPS, memory


def _controllers(rounds: int) -> list[tuple]:
    """``(prediction, episodes, seconds per call, ratio to the held reference)`` at N = 3."""
    predictions = {"held": None, "twist": "twist", "model": "model"}
    runs = {}
    for name, predict in predictions.items():
        fleet = _fleet(3, True, False)
        policy = ConsensusGyroPolicy(fleet.scenario, predict=predict)
        memory = ControllerMemory.initial(3, fleet.n_episodes)
        _, memory = _time_controller(fleet, policy, memory)  # compile and warm up
        runs[name] = [fleet, policy, memory]
    times = {name: [] for name in predictions}
    for _ in range(rounds):
        for name, run in runs.items():
            spent, run[2] = _time_controller(*run)
            times[name].append(spent)
    median = {name: statistics.median(t) for name, t in times.items()}
    ratio = {  # per round, as for the step
        name: statistics.median(t / h for t, h in zip(times[name], times["held"], strict=True))
        for name in predictions
    }
    return [(name, runs[name][0].n_episodes, median[name], ratio[name]) for name in predictions]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=11)
    args = parser.parse_args(argv)
    print_thread_settings()
    variants = {
        "plain": (False, False),
        "channel": (True, False),
        "sonar": (False, True),
        "both": (True, True),
    }
    rows = []
    for n in BUDGET:
        fleets = {name: _fleet(n, *flags) for name, flags in variants.items()}
        for fleet in fleets.values():  # compile and warm up
            _time(fleet)
        times = {name: [] for name in variants}
        for _ in range(args.rounds):
            for name, fleet in fleets.items():
                times[name].append(_time(fleet))
        median = {name: statistics.median(t) for name, t in times.items()}
        for name in variants:  # each round's ratio to that round's plain step: the drift cancels
            ratio = statistics.median(t / p for t, p in zip(times[name], times["plain"], strict=True))
            rows.append((n, fleets[name].n_episodes, name, median[name], 1.0 - 1.0 / ratio))
    print(f"\n{TOTAL_AUVS} AUVs per batch, {STEPS} steps per timing, median of {args.rounds} rounds\n")
    print("| N | episodes | variant | ms per step | share of the step | budget |")
    print("|---|---|---|---|---|---|")
    for n, e, name, t, share in rows:
        budget = "" if name == "plain" else f"{BUDGET[n]:.0%} ({'met' if share <= BUDGET[n] else 'missed'})"
        shown = "" if name == "plain" else f"{share:.0%}"
        print(f"| {n} | {e} | {name} | {1e3 * t:.2f} | {shown} | {budget} |")
    print("\nThe reference's controller under the modem, N = 3, per control step\n")
    print("| prediction | episodes | ms per call | x held |")
    print("|---|---|---|---|")
    for name, e, t, ratio in _controllers(args.rounds):
        print(f"| {name} | {e} | {1e3 * t:.2f} | {ratio:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
