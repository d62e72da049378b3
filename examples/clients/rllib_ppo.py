"""PPO with RLlib (new API stack) on the PettingZoo ParallelEnv, one policy shared by all AUVs.

It reuses the project's entry point, ``training/rllib.py`` (``build_algorithm``: RLlib's
``ParallelPettingZooEnv`` around ``auv_env.parallel_env``, a shared RLModule, the fleet-metric
callbacks), with a small batch and sampling in this process (``env_runners = 0``). Install:
docs/clients.md, "RLlib" (its own venv: RLlib pins gymnasium).

    python examples/clients/rllib_ppo.py --steps 2000 --scenario multi_obstacle

The last stdout line is one JSON object: client, env_steps, seconds (the training loop only), env_steps_per_s.
"""

from __future__ import annotations

import argparse
import json
import time


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="env steps to train for (fleet steps)")
    parser.add_argument("--scenario", default="multi_obstacle")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    import ray

    from training.distributed import connect
    from training.rllib import build_algorithm, load_config

    # whole iterations of at most 1000 env steps that add up to --steps (exactly when it divides)
    iterations = -(-args.steps // 1000)
    batch = -(-args.steps // iterations)
    config = load_config(
        None,
        {
            "scenario": args.scenario,
            "seed": args.seed,
            "iterations": iterations,
            "env_runners": 0,
            "ppo": {
                "train_batch_size_per_learner": batch,
                "minibatch_size": min(250, batch),
                "num_epochs": 2,
            },
        },
    )
    connect(None)
    algo = build_algorithm(config)
    start = time.perf_counter()
    for _ in range(iterations):
        result = algo.train()
    seconds = time.perf_counter() - start
    runners = result.get("env_runners", {})
    env_steps = result.get("num_env_steps_sampled_lifetime", runners.get("num_env_steps_sampled_lifetime"))
    algo.stop()
    ray.shutdown()
    print(
        json.dumps(
            {
                "client": "rllib",
                "env_steps": int(env_steps),
                "seconds": seconds,
                "env_steps_per_s": env_steps / seconds,
            }
        )
    )


if __name__ == "__main__":
    main()
