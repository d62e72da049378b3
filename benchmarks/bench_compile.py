"""The first run's compile time: the README's main job with an empty numba cache, then warm.

    python benchmarks/bench_compile.py

Runs ``auv-env simulate multi_obstacle`` (figures included) in fresh processes with a fresh
``NUMBA_CACHE_DIR``: cold as a user runs it (with the helper process of :mod:`auv_env.precompile`
compiling the dynamics and metrics on a second core), cold serially (``AUV_ENV_COMPILE_HELPER=0``),
then warm (loading every kernel). A cold run minus the warm one is its compile time (target, issue
#12: at most 15 s here). Then lists the kernels that
took longest to compile serially (numba's compile events, nested: a caller's time includes its callees').
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

PROBE = """
import time
from numba.core import event
with event.install_recorder("numba:compile") as rec:
    import auv_env
    from auv_env.metrics import rollout_metrics
    r = auv_env.simulate(auv_env.load_scenario("multi_obstacle"), policy="reference", duration=1.0)
    rollout_metrics(r)
starts, spans = {}, []
for ts, ev in rec.buffer:
    d = ev.data["dispatcher"]
    key = (id(d), str(ev.data.get("args")))
    if ev.is_start:
        starts[key] = ts
    else:
        spans.append((ts - starts.get(key, ts), d.py_func.__module__ + "." + d.py_func.__qualname__))
for seconds, name in sorted(spans, reverse=True)[:8]:
    print(f"| {name} | {seconds:.1f} |")
"""


def timed(args: list[str], env: dict) -> float:
    start = time.perf_counter()
    subprocess.run(args, env=env, check=True, capture_output=True)
    return time.perf_counter() - start


def main() -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("AUV_ENV_THREADS", "AUV_ENV_COMPILE_HELPER")}
    cold = {}
    with tempfile.TemporaryDirectory() as out:
        job = [sys.executable, "-m", "auv_env.cli", "simulate", "multi_obstacle", "--out", out, "--quiet"]
        for name, extra in (("with the helper (default)", {}), ("serial", {"AUV_ENV_COMPILE_HELPER": "0"})):
            with tempfile.TemporaryDirectory() as cache:
                cold[name] = timed(job, {**env, **extra, "NUMBA_CACHE_DIR": cache})
                if not extra:
                    warm = timed(job, {**env, "NUMBA_CACHE_DIR": cache})
    print(f"cores: {len(os.sched_getaffinity(0))}\n")
    print("| main job (auv-env simulate multi_obstacle) | cold (s) | warm (s) | compiling: cold - warm (s) |")
    print("|---|---:|---:|---:|")
    for name, seconds in cold.items():
        print(f"| {name} | {seconds:.1f} | {warm:.1f} | {seconds - warm:.1f} |")
    with tempfile.TemporaryDirectory() as cache:
        listing = subprocess.run(
            [sys.executable, "-c", PROBE], env={**env, "NUMBA_CACHE_DIR": cache},
            check=True, capture_output=True, text=True,
        ).stdout  # fmt: skip
    print("\n| kernel (compiled cold, nested) | seconds |\n|---|---:|\n" + listing.rstrip())


if __name__ == "__main__":
    main()
