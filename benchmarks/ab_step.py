"""Paired rounds: a BatchedFleet step of this checkout against another commit's, back to back.

    python benchmarks/ab_step.py REV [--rounds 40] [--steps 50] [--scenario multi_obstacle]
                                     [--episodes 1024] [--threads 1|default]

This machine's speed drifts by tens of percent within minutes, more than most changes to the step are
worth, so comparing two timings taken minutes apart says little. Here both versions stay resident in
two worker processes (``REV``'s ``auv_env`` and ``baselines`` extracted with ``git archive`` into a
temporary directory, which its worker imports first), which take turns: each round times ``--steps``
steps of one and then of the other, in alternating order, with the same random actions. The drift
then cancels in each round's ratio; the table gives each version's median step time and the median
and quartiles of the per-round ratios (this checkout's time over ``REV``'s: below 1 is faster).

With ``--threads 1`` (the default) both workers run on one thread pinned to the same core, as the
per-core comparison of ``bench_batched.py --threads 1``; with ``--threads default``, on the package's
default threads. The first run of an old commit compiles its kernels (a minute or two; cached after).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def worker(scenario: str, episodes: int, steps: int, one_thread: bool) -> None:
    """A worker's loop: one timing (ms per step) per line read from stdin, printed as JSON."""
    if one_thread:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        os.environ["AUV_ENV_THREADS"] = "1"
    import numba
    import numpy as np

    import auv_env
    from auv_env.env.batched import BatchedFleet

    if one_thread:
        numba.set_num_threads(1)
    fleet = BatchedFleet(scenario, episodes)
    fleet.reset(seeds=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, episodes, fleet.n_auvs, 6)).astype(np.float32)
    for a in actions[:10]:  # compiles on a cold cache
        fleet.step(a)
    print(json.dumps({"ready": True, "version": auv_env.__version__, "from": auv_env.__file__}), flush=True)
    for _ in sys.stdin:
        t0 = time.perf_counter()
        for a in actions:
            fleet.step(a)
        print(json.dumps({"ms": (time.perf_counter() - t0) / steps * 1e3}), flush=True)


def _start(args, pythonpath: str | None) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    cmd = [
        sys.executable, __file__, "--worker", "--scenario", args.scenario, "--episodes", str(args.episodes),
        "--steps", str(args.steps), "--threads", args.threads,
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd="/")
    line = proc.stdout.readline()
    if not line.startswith("{"):
        proc.kill()
        raise SystemExit(f"a worker did not start ({'this checkout' if pythonpath is None else pythonpath})")
    ready = json.loads(line)
    print(f"worker: auv-env {ready['version']} from {ready['from']}", file=sys.stderr)
    return proc


def _time(proc: subprocess.Popen) -> float:
    proc.stdin.write("go\n")
    proc.stdin.flush()
    return json.loads(proc.stdout.readline())["ms"]


def _extract(rev: str, into: str) -> None:
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", "--format=tar", rev, "auv_env", "baselines"],
        capture_output=True,
        check=False,
    )
    if archive.returncode:
        raise SystemExit(f"git archive {rev}: {archive.stderr.decode().strip()}")
    with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as f:
        f.extractall(into, filter="data")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rev", nargs="?", help="the commit to compare with (anything git archive takes)")
    parser.add_argument("--rounds", type=int, default=40)
    parser.add_argument("--steps", type=int, default=50, help="steps per timing")
    parser.add_argument("--scenario", default="multi_obstacle")
    parser.add_argument("--episodes", type=int, default=1024)
    parser.add_argument("--threads", choices=["1", "default"], default="1")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        return worker(args.scenario, args.episodes, args.steps, args.threads == "1")
    if not args.rev:
        parser.error("give the commit to compare with, e.g. python benchmarks/ab_step.py HEAD~1")
    if args.rounds < 4:
        parser.error("--rounds must be at least 4 (the table gives quartiles)")
    from auv_env.threads import print_thread_settings

    print_thread_settings()
    with tempfile.TemporaryDirectory(prefix="auv-env-ab-") as old_root:
        _extract(args.rev, old_root)
        old, new = _start(args, old_root), _start(args, None)
        times = {"old": [], "new": []}
        ratios = []
        try:
            for r in range(args.rounds):
                if r % 2 == 0:
                    a, b = _time(old), _time(new)
                else:
                    b, a = _time(new), _time(old)
                times["old"].append(a)
                times["new"].append(b)
                ratios.append(b / a)
        finally:
            for proc in (old, new):
                proc.stdin.close()
                proc.wait()
    q1, median, q3 = statistics.quantiles(ratios, n=4)
    label = f"{args.scenario}, {args.episodes:,} episodes, threads {args.threads}, {args.rounds} rounds"
    old_ms, new_ms = statistics.median(times["old"]), statistics.median(times["new"])
    print(f"| {label} | ms per step | this / {args.rev}, median of the rounds (quartiles) |")
    print("|---|---:|---:|")
    print(f"| {args.rev} | {old_ms:.3f} | |")
    print(f"| this checkout | {new_ms:.3f} | {median:.4f} ({q1:.4f}-{q3:.4f}) |")


if __name__ == "__main__":
    main()
