"""PPO from stable-baselines3 on the PettingZoo ParallelEnv through SuperSuit (parameter sharing).

SuperSuit turns the ParallelEnv into a vector env with one slot per AUV
(``pettingzoo_env_to_vec_env_v1``) and stacks copies of it (``concat_vec_envs_v1``), so one SB3
policy acts for every AUV. Install: docs/clients.md, "stable-baselines3 + SuperSuit".

    python examples/clients/sb3_supersuit.py --steps 4000 --scenario multi_obstacle

Seeding: ``PPO(..., seed=0)`` calls ``env.seed(0)``, which SuperSuit's SB3 wrapper forwards to its
``ConcatVecEnv``; that class has no ``seed`` method since SuperSuit 3.8 moved to Gymnasium's
``reset(seed=...)`` (``AttributeError: 'ConcatVecEnv' object has no attribute 'seed'``). No SuperSuit
release that accepts gymnasium 1.x has it, so :class:`SeededSB3VecEnv` adds it: ``seed(s)`` stores the
seed and the next ``reset`` passes it on (SuperSuit seeds copy ``i`` with ``s + i``).

The last stdout line is one JSON object: client, env_steps, seconds (the training loop only), env_steps_per_s.
"""

from __future__ import annotations

import argparse
import json
import time


def make_vec_env(scenario: str, n_envs: int):
    import supersuit as ss
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

    import auv_env

    class SeededSB3VecEnv(SB3VecEnvWrapper):
        """SuperSuit's SB3 wrapper with the ``seed`` SB3 calls (see the module docstring)."""

        _pending_seed = None

        def seed(self, seed=None):
            self._pending_seed = seed
            return [None if seed is None else seed + i for i in range(self.num_envs)]

        def reset(self, seed=None, options=None):
            if seed is not None:
                self._pending_seed = seed
            observations, self.reset_infos = self.venv.reset(seed=self._pending_seed, options=options)
            self._pending_seed = None
            return observations

    env = ss.pettingzoo_env_to_vec_env_v1(auv_env.parallel_env(scenario))
    # base_class="gymnasium" gives the bare ConcatVecEnv; the subclass above is SB3's view of it
    venv = ss.concat_vec_envs_v1(env, n_envs, num_cpus=0, base_class="gymnasium")
    return SeededSB3VecEnv(venv), len(env.par_env.possible_agents)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4000, help="env steps to train for (fleet steps)")
    parser.add_argument("--scenario", default="multi_obstacle")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    n_envs = 2
    venv, n_agents = make_vec_env(args.scenario, n_envs)
    venv = VecMonitor(venv)
    # SB3 counts one timestep per vector slot: n_envs * n_agents agent-steps per fleet step
    slots = n_envs * n_agents
    # whole rollouts of at most 512 fleet steps that add up to --steps (exactly when it divides)
    rollouts = -(-args.steps // 512)
    n_steps = max(2, -(-args.steps // (n_envs * rollouts)))  # rollout length per slot
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=min(64, n_steps * slots),
        n_epochs=2,
        seed=args.seed,
        verbose=0,
        device="cpu",
    )
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps * n_agents)
    seconds = time.perf_counter() - start
    # learn() finishes the rollout it is in: count what it really stepped
    env_steps = model.num_timesteps // n_agents
    venv.close()
    print(
        json.dumps(
            {
                "client": "sb3_supersuit",
                "env_steps": int(env_steps),
                "seconds": seconds,
                "env_steps_per_s": env_steps / seconds,
            }
        )
    )


if __name__ == "__main__":
    main()
