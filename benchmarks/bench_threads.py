"""Thread settings against each other, idle and with one competing busy process (2 cores here).

    python benchmarks/bench_threads.py [--rounds 3]

Workloads, each in a fresh process so that every setting starts its own pools:

* ``batch``: ``BatchedFleet("multi_obstacle")``, 1,024 episodes x 3 AUVs, random actions (agent-steps/s);
* ``train``: ``auv-env train`` with ``training/configs/residual.toml`` for 24,576 timesteps (timesteps/s).

Settings: ``package default`` (``auv_env.threads``: the library's ``Governor`` choosing between the
parallel and the serial kernels step by step, training on one thread);
``1 thread`` (``AUV_ENV_THREADS=1``); ``all cores, spinning`` (``AUV_ENV_THREADS`` = the core count,
OpenMP's own wait policy, under which idle workers spin before they sleep); ``all cores, sleeping``
(the same with ``OMP_WAIT_POLICY=PASSIVE``). Rounds interleave the settings; each row gives the median
and its ratio to the best setting under the same condition.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CORES = str(os.cpu_count())
SETTINGS = {
    "package default": {},
    "1 thread": {"AUV_ENV_THREADS": "1"},
    "all cores, spinning": {"AUV_ENV_THREADS": CORES},
    "all cores, sleeping": {"AUV_ENV_THREADS": CORES, "OMP_WAIT_POLICY": "PASSIVE"},
}


def worker(kind: str) -> None:
    import auv_env
    from auv_env.threads import settings

    if kind == "batch":
        from auv_env.env.batched import BatchedFleet

        fleet = BatchedFleet("multi_obstacle", 1024)
        fleet.reset(seeds=0)
        actions = np.random.default_rng(0).uniform(-0.2, 0.2, (60, 1024, 3, 6))
        for a in actions[:10]:
            fleet.step(a)
        start = time.perf_counter()
        for a in actions[10:]:
            fleet.step(a)
        rate = 50 * 1024 * 3 / (time.perf_counter() - start)
    else:
        from training.train import load_config, train

        config = load_config(
            str(ROOT / "training/configs/residual.toml"),
            {"total_timesteps": 24_576, "out": "/tmp/bench_threads_train", "checkpoint_every": 0},
        )
        start = time.perf_counter()
        train(config, progress=False, overwrite=True)  # the same scratch run, again and again
        rate = 24_576 / (time.perf_counter() - start)
    del auv_env
    print(json.dumps({"rate": rate, "settings": settings()}))


def measure(kind: str, extra_env: dict) -> tuple[float, dict]:
    env = {k: v for k, v in os.environ.items() if k not in ("AUV_ENV_THREADS", "OMP_WAIT_POLICY")}
    env.update(extra_env)
    out = subprocess.run(
        [sys.executable, __file__, "--worker", kind], env=env, capture_output=True, text=True, cwd=ROOT
    )
    if out.returncode != 0:
        raise SystemExit(out.stderr)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    return result["rate"], result["settings"]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--worker", choices=["batch", "train"], help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        return worker(args.worker)
    for kind in ("batch", "train"):
        measure(kind, {})  # compile and cache the kernels once
    rows, seen = [], {}
    for condition in ("idle", "one busy process"):
        busy = None
        if condition != "idle":
            busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        try:
            for kind in ("batch", "train"):
                rates = {name: [] for name in SETTINGS}
                for _ in range(args.rounds):
                    for name, extra in SETTINGS.items():
                        rate, seen[name] = measure(kind, extra)
                        rates[name].append(rate)
                best = max(np.median(r) for r in rates.values())
                for name, r in rates.items():
                    rows.append((kind, condition, name, np.median(r), np.median(r) / best, min(r), max(r)))
        finally:
            if busy is not None:
                busy.kill()
    unit = {"batch": "agent-steps/s", "train": "timesteps/s"}
    print(f"{'workload':<8}  {'condition':<16}  {'setting':<22}  {'median':>10}  {'x best':>6}  range")
    for kind, condition, name, median, ratio, lo, hi in rows:
        spread = f"{lo:,.0f}-{hi:,.0f} {unit[kind]}"
        print(f"{kind:<8}  {condition:<16}  {name:<22}  {median:>10,.0f}  {ratio:>6.2f}  {spread}")
    print("\nthread settings seen by the workers:")
    for name, s in seen.items():
        print(f"  {name}: " + ", ".join(f"{k}={v}" for k, v in s.items()))


if __name__ == "__main__":
    main()
