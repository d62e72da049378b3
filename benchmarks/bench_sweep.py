"""A sweep's wall time: 2 configurations x 2 seeds run one trial at a time, against 2 trials at once.

    python benchmarks/bench_sweep.py [--timesteps 30000] [--rounds 1]

Each run is ``auv-env sweep`` in a fresh process (its own Ray, in-process, on this machine's cores)
on the same sweep file with ``max_concurrent`` 1 or 2, into fresh directories; every trial trains a
residual (``training/configs/residual.toml``) then scores it on 4 validation seeds. Each trial runs
one thread (``cpus_per_trial = 1``), so 2 trials at once use the 2 cores without oversubscribing
them. The trials' scores must agree between the two runs (training is deterministic per seed).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

SWEEP = """
name = "bench"
base = "{base}"
seeds = [0, 1]
out = "{out}"

[set]
total_timesteps = {timesteps}
checkpoint_every = 0

[grid]
beta = [0.15, 0.3]

[validation]
scenarios = ["multi_obstacle_disturbed"]
seeds = [5000, 5001, 5002, 5003]

[resources]
cpus_per_trial = 1
max_concurrent = {concurrent}
"""


def run(concurrent: int, timesteps: int, where: Path) -> tuple[float, dict]:
    out = where / f"c{concurrent}-{time.monotonic_ns()}"
    path = out.with_suffix(".toml")
    base = ROOT / "training" / "configs" / "residual.toml"
    path.write_text(SWEEP.format(base=base, out=out, timesteps=timesteps, concurrent=concurrent))
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", "AUV_ENV_THREADS")}
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "auv_env.cli", "sweep", "--config", str(path), "--quiet"],
        capture_output=True,
        text=True,
        env=env,
    )
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"sweep failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    with open(out / "results.csv") as f:
        scores = {r["trial"]: r["score"] for r in csv.DictReader(f)}
    trials = [json.loads(p.read_text()) for p in sorted((out / "trials").glob("*/result.json"))]
    train = sum(t["train_seconds"] for t in trials)
    return seconds, {"scores": scores, "train_seconds": train, "threads": {t["threads"] for t in trials}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=30_000, help="training timesteps per trial")
    parser.add_argument("--rounds", type=int, default=1, help="interleaved rounds of both runs")
    args = parser.parse_args()
    print(
        f"cores: {os.cpu_count()}; trials: 1 thread each (cpus_per_trial = 1); {args.timesteps:,} timesteps"
    )
    times: dict[int, list[float]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as where:
        first = None
        for _ in range(args.rounds):
            for concurrent in (1, 2):
                seconds, info = run(concurrent, args.timesteps, Path(where))
                times[concurrent].append(seconds)
                first = first or info["scores"]
                same = "yes" if info["scores"] == first else "NO"
                print(
                    f"max_concurrent={concurrent}: {seconds:6.1f} s wall (trials' training "
                    f"{info['train_seconds']:.1f} s in all, threads {sorted(info['threads'])}); "
                    f"scores identical to the first run: {same}",
                    flush=True,
                )
    serial, parallel = min(times[1]), min(times[2])
    print("| 4 trials (2 configurations x 2 seeds) | one at a time | 2 at once | speed-up |")
    print("|---|---:|---:|---:|")
    ratio = serial / parallel
    print(f"| wall time (best of {args.rounds}) | {serial:.1f} s | {parallel:.1f} s | {ratio:.2f}x |")


if __name__ == "__main__":
    main()
