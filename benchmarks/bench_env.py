"""Env-steps per second of auv_formation_v3 against PettingZoo's MPE simple_spread, in one run.

Run: ``python benchmarks/bench_env.py`` (needs ``pip install -e ".[bench]"`` for ``mpe2``). Both envs get
random actions drawn beforehand (so the timing is the envs', not the samplers'), are reset when an
episode ends, and are timed over the same number of steps after a warm-up. Target (issue #4):
``auv_formation_v3`` with 3 AUVs at least 4x MPE with 3 agents.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import auv_env
from auv_env.threads import print_thread_settings
from auv_env.world.random_field import random_field


def steps_per_second(env, actions: list[dict], repeat: int) -> float:
    """Best of ``repeat`` passes over ``actions``; ``env`` already reset."""
    best = 0.0
    for _ in range(repeat):
        t0 = time.perf_counter()
        for a in actions:
            env.step(a)
            if not env.agents:
                env.reset()
        best = max(best, len(actions) / (time.perf_counter() - t0))
    return best


def mpe_env():
    """MPE's simple_spread with 3 agents: ``simple_spread_v4`` since mpe2 1.2, ``_v3`` before."""
    try:
        from mpe2 import simple_spread_v4 as simple_spread
    except ImportError:
        from mpe2 import simple_spread_v3 as simple_spread
    return simple_spread.parallel_env(N=3, max_cycles=25)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    print_thread_settings()
    rng = np.random.default_rng(0)
    rows = []
    try:
        mpe = mpe_env()
        mpe.reset(seed=0)
        acts = [{a: int(rng.integers(5)) for a in mpe.possible_agents} for _ in range(args.steps)]
        steps_per_second(mpe, acts[:200], 1)  # warm-up
        mpe_rate = steps_per_second(mpe, acts, args.repeat)
        rows.append((f"MPE {mpe.metadata['name']}, 3 agents", mpe_rate))
    except ImportError as err:
        import importlib.metadata
        import importlib.util

        mpe_rate = None
        if importlib.util.find_spec("mpe2") is None:
            print("mpe2 is not installed (pip install -e '.[bench]'): no MPE anchor in this run")
        else:  # installed, but neither name this benchmark knows (a rename past the bench extra's range)
            print(
                f"mpe2 {importlib.metadata.version('mpe2')} has neither simple_spread_v4 nor "
                f"simple_spread_v3 ({err}): no MPE anchor in this run; the bench extra pins the versions "
                "it was tested with"
            )
    for n in (3, 10, 100):
        if n == 3:
            env = auv_env.parallel_env("multi_obstacle")
        else:
            env = auv_env.parallel_env(random_field(0, n_auvs=n, shape="grid", n_obstacles=10))
        env.reset(seed=0)
        steps = args.steps if n < 100 else max(200, args.steps // 20)
        acts = [
            {a: rng.uniform(-1, 1, 6).astype(np.float32) for a in env.possible_agents} for _ in range(steps)
        ]
        steps_per_second(env, acts[:100], 1)  # warm-up (compilation)
        rows.append((f"auv_formation_v3, {n} AUVs", steps_per_second(env, acts, args.repeat)))
    print(f"{'env':<34} {'env-steps/s':>12} {'agent-steps/s':>14} {'x MPE':>7}")
    for name, rate in rows:
        agents = 3 if "MPE" in name else int(name.split(", ")[1].split()[0])
        ratio = f"{rate / mpe_rate:.2f}" if mpe_rate else "-"
        print(f"{name:<34} {rate:>12,.0f} {rate * agents:>14,.0f} {ratio:>7}")


if __name__ == "__main__":
    main()
