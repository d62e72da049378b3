"""The env inside other libraries' training loops: each client at package defaults against its best
thread setting, idle and beside one busy process.

Run: ``python benchmarks/bench_clients.py [--rounds 3] [--client NAME=PYTHON ...]``. A client is one of
the scripts in ``examples/clients/`` (SB3 + SuperSuit, TorchRL, BenchMARL, RLlib, AgileRL, Gymnasium's
AsyncVectorEnv); each runs in a fresh process of the interpreter given for it (``--client
benchmarl=/path/to/venv/bin/python``, the venvs of docs/clients.md), or of this interpreter when its
library imports here; the others are skipped with a line that says so. Settings: the package defaults
(nothing set), ``AUV_ENV_THREADS=1`` and ``AUV_ENV_THREADS=<cores>``. Every (client, setting) runs once
per round, in an order that rotates each round, under each condition: idle, then with ``python -c
'while True: pass'`` running. The table gives each setting's median env-steps/s and its ratio to the
best setting's median for that client and condition. Target (issue #33): the package default at
>= 0.9x of the best, idle and under load, for every client.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples" / "clients"

#: client -> (script, the module that must import, steps per run)
CLIENTS = {
    "sb3_supersuit": ("sb3_supersuit.py", "supersuit", 3000),
    "torchrl": ("torchrl_ppo.py", "torchrl", 2000),
    "benchmarl": ("benchmarl_mappo.py", "benchmarl", 1500),
    "rllib": ("rllib_ppo.py", "ray.rllib", 2000),
    "agilerl": ("agilerl_ippo.py", "agilerl", 3000),
    "gymnasium_async": ("gymnasium_async.py", "gymnasium", 3000),
}


def settings(cores: int) -> dict[str, dict[str, str]]:
    return {"package default": {}, "1 thread": {"AUV_ENV_THREADS": "1"},
            f"{cores} threads": {"AUV_ENV_THREADS": str(cores)}}  # fmt: skip


def importable(python: str, module: str) -> bool:
    if python == sys.executable:
        try:
            return importlib.util.find_spec(module) is not None
        except ModuleNotFoundError:
            return False
    code = f"import importlib.util, sys; sys.exit(importlib.util.find_spec({module!r}) is None)"
    return subprocess.run([python, "-c", code], capture_output=True).returncode == 0


def _environment(setting: dict[str, str]) -> dict[str, str]:
    """This process's environment without any thread count, then ``setting``."""
    base = {k: v for k, v in os.environ.items() if k not in ("AUV_ENV_THREADS", "OMP_NUM_THREADS")}
    return {**base, **setting}


def run(python: str, client: str, env: dict[str, str], steps: int) -> float:
    """One fresh process of ``client``'s example: its env-steps/s."""
    script, _, _ = CLIENTS[client]
    out = subprocess.run(
        [python, str(EXAMPLES / script), "--steps", str(steps)],
        env=_environment(env), capture_output=True, text=True, timeout=900, cwd=ROOT,
    )  # fmt: skip
    if out.returncode != 0:
        raise RuntimeError(f"{client} failed ({out.returncode}):\n{out.stderr[-3000:]}")
    return float(json.loads(out.stdout.strip().splitlines()[-1])["env_steps_per_s"])


def thread_line(python: str, env: dict[str, str]) -> str:
    """The counts a process of ``python`` settles at beside torch, under ``env``."""
    code = (
        "import torch, numba, auv_env; auv_env.parallel_env('formation').reset(seed=0); "
        "print(f'torch {torch.get_num_threads()}, numba {numba.get_num_threads()}')"
    )
    out = subprocess.run([python, "-c", code], env=_environment(env), capture_output=True, text=True)
    return out.stdout.strip() or out.stderr.strip().splitlines()[-1]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--client", action="append", default=[], metavar="NAME=PYTHON",
                        help="the interpreter of a client's venv (repeatable)")  # fmt: skip
    parser.add_argument("--only", nargs="+", choices=sorted(CLIENTS), default=None)
    parser.add_argument("--scale", type=float, default=1.0, help="multiply each client's steps per run")
    args = parser.parse_args(argv)
    pythons = {name: sys.executable for name in CLIENTS}
    for item in args.client:
        name, sep, python = item.partition("=")
        if not sep or name not in CLIENTS:
            raise SystemExit(f"--client {item!r}: expected NAME=PYTHON with NAME one of {sorted(CLIENTS)}")
        pythons[name] = python
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    choices = settings(cores)
    clients = []
    for name in args.only or CLIENTS:
        if importable(pythons[name], CLIENTS[name][1]):
            clients.append(name)
        else:
            print(f"{name}: {CLIENTS[name][1]} does not import in {pythons[name]}; skipped (docs/clients.md)")
    print(f"{cores} cores; {args.rounds} rounds; settings: " + "; ".join(
        f"{s} ({', '.join(f'{k}={v}' for k, v in e.items()) or 'nothing set'})" for s, e in choices.items()
    ))  # fmt: skip
    for name in clients:
        lines = "; ".join(f"{s}: {thread_line(pythons[name], e)}" for s, e in choices.items())
        print(f"threads seen beside torch, {name}: {lines}")
    rates: dict[tuple[str, str, str], list[float]] = {}
    jobs = [(c, s) for c in clients for s in choices]
    for condition in ("idle", "one busy process"):
        busy = None
        if condition != "idle":
            busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
            time.sleep(1.0)
        try:
            for r in range(args.rounds):
                shift = r % len(jobs)
                for client, setting in jobs[shift:] + jobs[:shift]:
                    steps = max(200, int(CLIENTS[client][2] * args.scale))
                    rate = run(pythons[client], client, choices[setting], steps)
                    rates.setdefault((client, condition, setting), []).append(rate)
                    print(f"  {condition}, round {r + 1}: {client}, {setting}: {rate:,.0f} env-steps/s",
                          file=sys.stderr, flush=True)  # fmt: skip
        finally:
            if busy is not None:
                busy.kill()
                busy.wait()
    print()
    print(
        f"{'client':<16}  {'condition':<16}  {'setting':<15}  {'median':>8}  {'x best':>6}  range env-steps/s"
    )
    for client in clients:
        for condition in ("idle", "one busy process"):
            medians = {s: statistics.median(rates[(client, condition, s)]) for s in choices}
            best = max(medians.values())
            for s in choices:
                values = rates[(client, condition, s)]
                row = f"{client:<16}  {condition:<16}  {s:<15}  {medians[s]:8,.0f}  {medians[s] / best:6.2f}"
                print(f"{row}  {min(values):,.0f}-{max(values):,.0f}")


if __name__ == "__main__":
    main()
