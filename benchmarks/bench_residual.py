"""Where a residual PPO iteration's wall time goes: the env side (the reference's base action, the
batched step and the observation) against PPO's own (acting and learning).

    python benchmarks/bench_residual.py [--timesteps 98304] [--rounds 3]

Trains ``training/configs/residual.toml`` (16 episodes x 3 AUVs, 128-step rollouts, 5 epochs) for
``--timesteps`` on one thread (the training default), timing ``step_wait`` of the training VecEnv
(everything the env does per step, the base action included) and ``PPO.train`` (the gradient
updates); the rest of ``learn`` is acting (policy forward passes) and SB3's rollout bookkeeping.
Target (issue #12): the env side at most 25% of the wall time. Rounds are fresh models.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def one_round(timesteps: int, out: str) -> dict[str, float]:
    from auv_env.threads import for_training
    from training.train import load_config, make_model, make_venv

    config = load_config(
        ROOT / "training" / "configs" / "residual.toml",
        {"total_timesteps": timesteps, "out": out, "checkpoint_every": 0},
    )
    with for_training():
        venv = make_venv(config)
        model = make_model(config, venv)
        inner = venv.venv  # VecMonitor -> ResidualVecEnv
        timers = {"env": 0.0, "train": 0.0}

        def timed(fn, key):
            def wrapper(*args, **kwargs):
                t0 = time.perf_counter()
                try:
                    return fn(*args, **kwargs)
                finally:
                    timers[key] += time.perf_counter() - t0

            return wrapper

        inner.step_wait = timed(inner.step_wait, "env")
        model.train = timed(model.train, "train")
        t0 = time.perf_counter()
        model.learn(timesteps)
        total = time.perf_counter() - t0
    return {"total": total, **timers, "steps": model.num_timesteps}


def profile(steps: int = 500) -> None:
    """Per-step milliseconds of the env side's parts (cProfile, one thread, zero residual)."""
    import cProfile
    import pstats

    import numpy as np

    from auv_env.threads import for_training
    from training.residual import ResidualVecEnv

    with for_training():
        venv = ResidualVecEnv("multi_obstacle_disturbed", 16, beta=0.3)
        venv.seed(0)
        venv.reset()
        zero = np.zeros((venv.num_envs, 6), np.float32)
        for _ in range(600):  # past the first twins: every kernel compiled
            venv.step(zero)
        t0 = time.perf_counter()
        for _ in range(steps):
            venv.step(zero)
        plain = (time.perf_counter() - t0) / steps * 1e3
        prof = cProfile.Profile()
        prof.enable()
        for _ in range(steps):
            venv.step(zero)
        prof.disable()
    stats = pstats.Stats(prof).stats
    parts = {
        "the controller (act_batch)": ("consensus_gyro.py", "_act_batch"),
        "the batch step (BatchedFleet.step)": ("batched.py", "step"),
        "its observation": ("batched.py", "_observe"),
    }
    print(f"env step, 16 episodes x 3 AUVs: {plain:.3f} ms (unprofiled); under cProfile:")
    for label, name in parts.items():
        cum = sum(v[3] for k, v in stats.items() if k[0].endswith(name[0]) and k[2] == name[1])
        print(f"  {label}: {cum / steps * 1e3:.3f} ms")


def main() -> None:
    from auv_env.threads import print_thread_settings

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=98_304, help="timesteps per round (16 rollouts)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--profile", action="store_true", help="only the env side's parts, per step")
    args = parser.parse_args()
    if args.profile:
        return profile()
    from auv_env.threads import for_training

    with tempfile.TemporaryDirectory() as out:
        one_round(30_720, out)  # warm-up past the first episode ends: every kernel compiled
        rounds = [one_round(args.timesteps, out) for _ in range(args.rounds)]
    with for_training():
        print_thread_settings()  # as the rounds ran
    share = [r["env"] / r["total"] for r in rounds]
    rate = [r["steps"] / r["total"] for r in rounds]
    med = {k: statistics.median(r[k] for r in rounds) for k in ("total", "env", "train")}
    title = f"residual PPO, {args.timesteps:,} timesteps, median of {args.rounds}"
    print(f"| {title} | seconds | share of wall time |")
    print("|---|---:|---:|")
    print(f"| env side (base action, step, observation) | {med['env']:.2f} | {statistics.median(share):.0%} "
          f"({min(share):.0%}-{max(share):.0%}) |")  # fmt: skip
    print(f"| PPO updates (train) | {med['train']:.2f} | {med['train'] / med['total']:.0%} |")
    rest = med["total"] - med["env"] - med["train"]
    print(f"| acting and rollout bookkeeping | {rest:.2f} | {rest / med['total']:.0%} |")
    print(f"| total | {med['total']:.2f} | {statistics.median(rate):,.0f} timesteps/s |")


if __name__ == "__main__":
    main()
