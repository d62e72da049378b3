"""IPPO from AgileRL on the PettingZoo ParallelEnv, with AgileRL's in-process vector env.

AgileRL groups agents by the prefix of their ids (``auv_0``, ``auv_1``, ... are the group ``auv``), so
the AUVs share one actor and one critic (parameter sharing). The loop is AgileRL's on-policy
multi-agent loop (``agilerl.training.train_multi_agent_on_policy``) cut to one agent, no evolution:
collect ``learn_step`` steps, then ``agent.learn``. Install: docs/clients.md, "AgileRL".

    python examples/clients/agilerl_ippo.py --steps 4000 --scenario multi_obstacle

The last stdout line is one JSON object: client, env_steps, seconds (the training loop only), env_steps_per_s.
"""

from __future__ import annotations

import argparse
import json
import time


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4000, help="env steps to train for (fleet steps)")
    parser.add_argument("--scenario", default="multi_obstacle")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    import numpy as np
    import torch
    from agilerl.algorithms import IPPO
    from agilerl.vector.dummy_vec_env import PzDummyVecEnv

    import auv_env

    torch.manual_seed(args.seed)
    env = PzDummyVecEnv(auv_env.parallel_env(args.scenario))  # one env, stepped in this process
    agent_ids = list(env.possible_agents)
    # whole rollouts of at most 1000 fleet steps that add up to --steps (exactly when it divides)
    rollouts = -(-args.steps // 1000)
    learn_step = -(-args.steps // rollouts)
    agent = IPPO(
        observation_spaces=[env.single_observation_space(a) for a in agent_ids],
        action_spaces=[env.single_action_space(a) for a in agent_ids],
        agent_ids=agent_ids,
        net_config={"encoder_config": {"hidden_size": [64, 64]}},
        batch_size=min(200, learn_step),
        lr=3e-4,
        learn_step=learn_step,
        update_epochs=2,
        device="cpu",
    )
    keys = ("states", "actions", "log_probs", "rewards", "dones", "values")

    env_steps = 0
    start = time.perf_counter()
    obs, info = env.reset(seed=args.seed)
    done = {a: np.zeros(1) for a in agent_ids}
    for _ in range(rollouts):
        memory = {k: {a: [] for a in agent_ids} for k in keys}
        for _ in range(learn_step):
            action, log_prob, _entropy, value = agent.get_action(obs=obs, infos=info)
            clipped = {a: np.clip(np.asarray(u), -1.0, 1.0) for a, u in action.items()}
            next_obs, reward, termination, truncation, info = env.step(clipped)
            env_steps += 1  # PzDummyVecEnv resets within the step that ends an episode
            for a in agent_ids:
                for k, v in zip(keys, (obs, action, log_prob, reward, done, value), strict=True):
                    memory[k][a].append(v[a])
            done = {a: np.logical_or(termination[a], truncation[a]).astype(float) for a in agent_ids}
            obs = next_obs
        agent.learn((*(memory[k] for k in keys), obs, done))
    seconds = time.perf_counter() - start
    env.close()
    print(
        json.dumps(
            {
                "client": "agilerl",
                "env_steps": int(env_steps),
                "seconds": seconds,
                "env_steps_per_s": env_steps / seconds,
            }
        )
    )


if __name__ == "__main__":
    main()
