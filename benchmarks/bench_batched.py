"""Agent-steps per second of the batched simulator against VMAS and JaxMARL (CPU), in one run.

Run: ``python benchmarks/bench_batched.py [--threads 1]`` (needs ``pip install -e ".[bench]"`` for
``vmas``). Every simulator gets 3 agents, 1,024 parallel episodes and random actions drawn beforehand,
and is timed after a warm-up. The anchors: VMAS ``navigation`` and ``simple_spread`` (torch), and
JaxMARL's MPE ``simple_spread`` with continuous actions (``jax.jit(jax.vmap(env.step))`` called once
per step, its own auto-reset). JaxMARL pins an older gymnasium than this project, so it runs in its own
venv: a persistent worker process started with ``--jax-python`` (default ``.venv-jax/bin/python`` if it
exists; set it up with ``python3 -m venv .venv-jax && .venv-jax/bin/pip install torch==2.13.0
jaxmarl==0.2.0 && .venv-jax/bin/pip install -e ".[bench]"``).

``--threads 1`` pins every simulator to one thread and this process and the worker to one core
(``sched_setaffinity``): numba, torch and XLA (``--xla_cpu_multi_thread_eigen=false
intra_op_parallelism_threads=1``), the per-core comparison. The simulators take turns over several
rounds (this machine's speed drifts by tens of percent within minutes); the table gives each one's
median rate, the ratio of the medians to each anchor, and the lowest and highest ratio of a single
round. Random actions at full scale end most of our episodes within a few seconds (collisions), so
about 35 of the 1,024 episodes reset at every step; the random_field row draws a new field for each.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from auv_env.env.batched import BatchedFleet
from auv_env.threads import print_thread_settings

N_ENVS = 1024
N_AGENTS = 3


ROOT = Path(__file__).resolve().parent.parent
XLA_ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def pin_one_thread() -> None:
    """This process on one core, every pool on one thread (call before importing torch or jax)."""
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    os.environ["AUV_ENV_THREADS"] = "1"
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ["XLA_FLAGS"] = XLA_ONE_THREAD
    import numba

    numba.set_num_threads(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def vmas_runner(steps: int, scenario: str = "navigation"):
    """A function timing ``steps`` VMAS steps (agent-steps/s), or None without vmas."""
    try:
        import torch
        import vmas
    except ImportError:
        return None
    env = vmas.make_env(
        scenario=scenario,
        num_envs=N_ENVS,
        device="cpu",
        continuous_actions=True,
        seed=0,
        n_agents=N_AGENTS,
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


def jaxmarl_steps(steps: int):
    """In a process where jaxmarl imports: a function timing ``steps`` JaxMARL MPE simple_spread steps."""
    import jax
    from jaxmarl import make

    env = make("MPE_simple_spread_v3", action_type="Continuous", num_agents=N_AGENTS)
    key = jax.random.PRNGKey(0)
    _, state = jax.vmap(env.reset)(jax.random.split(key, N_ENVS))
    step = jax.jit(jax.vmap(env.step))
    dim = env.action_space(env.agents[0]).shape[0]
    draws = jax.random.uniform(jax.random.PRNGKey(1), (steps, N_ENVS, N_AGENTS, dim))
    actions = [{a: draws[t, :, i] for i, a in enumerate(env.agents)} for t in range(steps)]
    keys = list(jax.random.split(jax.random.PRNGKey(2), (steps, N_ENVS)))
    for t in range(3):
        _, state, *_ = step(keys[t], state, actions[t])
    jax.block_until_ready(state)

    def run() -> float:
        nonlocal state
        t0 = time.perf_counter()
        for t in range(steps):
            _, state, *_ = step(keys[t], state, actions[t])
        jax.block_until_ready(state)
        return N_ENVS * N_AGENTS * steps / (time.perf_counter() - t0)

    return run


def jaxmarl_worker(steps: int, one_thread: bool) -> None:
    """The worker's loop: one timing per line read from stdin, printed as JSON."""
    if one_thread:
        pin_one_thread()
    run = jaxmarl_steps(steps)
    import jax

    print(
        json.dumps({"ready": True, "jax": jax.__version__, "cpus": sorted(os.sched_getaffinity(0))}),
        flush=True,
    )
    for _ in sys.stdin:
        print(json.dumps({"rate": run()}), flush=True)


def _message(proc: subprocess.Popen) -> dict:
    """The worker's next JSON line (jaxmarl prints its own lines on import); {} if it ended."""
    for line in proc.stdout:
        if line.startswith("{"):
            return json.loads(line)
    return {}


def jaxmarl_runner(steps: int, python: str | None, one_thread: bool):
    """A function timing JaxMARL through a worker in JaxMARL's own venv, or None without one."""
    python = python or str(ROOT / ".venv-jax" / "bin" / "python")
    if not Path(python).exists():
        return None
    env = {**os.environ, "PYTHONPATH": str(ROOT / "benchmarks")}
    if one_thread:
        env["XLA_FLAGS"] = XLA_ONE_THREAD
    args = [python, __file__, "--jaxmarl-worker", "--steps", str(steps)] + (
        ["--threads", "1"] if one_thread else []
    )
    proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    ready = _message(proc)
    if not ready.get("ready"):
        proc.kill()
        raise SystemExit("the JaxMARL worker did not start (see its error above)")
    print(f"JaxMARL worker: jax {ready['jax']}, cores {ready['cpus']}", file=sys.stderr)

    def run() -> float:
        proc.stdin.write("run\n")
        proc.stdin.flush()
        return _message(proc)["rate"]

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


def profile(steps: int) -> None:
    """Milliseconds per step of BatchedFleet multi_obstacle's parts, 1,024 episodes x 3 AUVs."""
    import cProfile
    import pstats

    run = fleet_runner(steps, "multi_obstacle")
    run()
    t0 = time.perf_counter()
    run()
    plain = (time.perf_counter() - t0) / steps * 1e3
    prof = cProfile.Profile()
    prof.enable()
    run()
    prof.disable()
    stats = pstats.Stats(prof).stats
    print_thread_settings()
    print(f"step, 1,024 episodes x 3 AUVs: {plain:.2f} ms (unprofiled); under cProfile:")

    def cumulative(file_end: str, function: str) -> float:
        per_run = sum(v[3] for k, v in stats.items() if k[0].endswith(file_end) and k[2] == function)
        return per_run / steps * 1e3

    whole = cumulative("batched.py", "step")
    compiled = cumulative("step.py", "step_batch")  # one compiled call: cProfile cannot see inside it
    print(f"  the step's compiled call (step_batch): {compiled:.2f} ms")
    print(f"  Python around it: {whole - compiled:.2f} ms")
    print(f"  the whole step: {whole:.2f} ms")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="steps per timing")
    parser.add_argument("--rounds", type=int, default=5, help="turns each simulator takes")
    parser.add_argument("--threads", type=int, choices=[1], default=None, help="1: one thread, one core each")
    parser.add_argument("--jax-python", default=None, help="the python of a venv with jaxmarl")
    parser.add_argument("--profile", action="store_true", help="only our step's parts (cProfile)")
    parser.add_argument("--jaxmarl-worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.jaxmarl_worker:
        return jaxmarl_worker(args.steps, args.threads == 1)
    if args.threads == 1:
        pin_one_thread()
    if args.profile:
        return profile(args.steps)
    print_thread_settings()
    print(f"cores: {sorted(os.sched_getaffinity(0))}", file=sys.stderr)
    anchors = {
        "VMAS navigation": vmas_runner(args.steps, "navigation"),
        "VMAS simple_spread": vmas_runner(args.steps, "simple_spread"),
        "JaxMARL MPE simple_spread (jit + vmap)": jaxmarl_runner(
            args.steps, args.jax_python, args.threads == 1
        ),
    }
    anchors = {name: run for name, run in anchors.items() if run is not None}
    runners = {
        "auv-env BatchedFleet, multi_obstacle": fleet_runner(args.steps, "multi_obstacle"),
        "auv-env BatchedFleet, random_field": fleet_runner(args.steps, "random_field"),
    }
    rates: dict[str, list[float]] = {name: [] for name in [*anchors, *runners]}
    for _ in range(args.rounds):
        for name, run in [*anchors.items(), *runners.items()]:
            rates[name].append(run())
    threads = "1 thread, 1 core each" if args.threads == 1 else "default threads"
    header = f"simulator ({N_AGENTS} agents, {N_ENVS:,} episodes, CPU, {threads}, median of {args.rounds})"
    short = {"VMAS navigation": "x VMAS nav", "VMAS simple_spread": "x VMAS spread"}
    columns = [short.get(a, "x JaxMARL spread") for a in anchors]
    print(f"{header:<80} {'agent-steps/s':>14} " + " ".join(f"{c:>22}" for c in columns))
    for missing in {"VMAS navigation", "VMAS simple_spread"} - set(anchors):
        print(f"{missing}: vmas is not installed (pip install -e '.[bench]'): no such anchor in this run")
    if not any("JaxMARL" in a for a in anchors):
        print("JaxMARL: no venv with jaxmarl (--jax-python or .venv-jax): no such anchor in this run")
    for name in rates:
        rate = statistics.median(rates[name])
        cells = []
        for anchor in anchors:
            per_round = [ours / theirs for ours, theirs in zip(rates[name], rates[anchor], strict=True)]
            ratio = rate / statistics.median(rates[anchor])
            cells.append(f"{ratio:.2f} ({min(per_round):.2f}-{max(per_round):.2f})")
        print(f"{name:<80} {rate:>14,.0f} " + " ".join(f"{c:>22}" for c in cells))


if __name__ == "__main__":
    main()
