"""A torch policy acting on Gymnasium's AsyncVectorEnv of the centralised env (worker processes).

The workers step ``auv_env/AUVFormation-v3``; the main process holds a small torch MLP, acts with it
every step and takes a gradient step every 64 (a REINFORCE-shaped loss, enough to keep torch's pools
busy as a learner's would). Install: the project's own ``pip install torch==2.13.0 && pip install -e
".[rl]"``.

    python examples/clients/gymnasium_async.py --steps 2000

The last stdout line is one JSON object: client, env_steps, seconds (the loop only), env_steps_per_s.
"""

from __future__ import annotations

import argparse
import json
import time


def make(scenario: str):
    def thunk():
        import gymnasium

        import auv_env  # noqa: F401 - registers the id in the worker

        return gymnasium.make("auv_env/AUVFormation-v3", scenario=scenario)

    return thunk


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="env steps (over all workers)")
    parser.add_argument("--scenario", default="multi_obstacle")
    parser.add_argument("--envs", type=int, default=2, help="worker processes")
    args = parser.parse_args(argv)

    import gymnasium
    import torch

    envs = gymnasium.vector.AsyncVectorEnv([make(args.scenario) for _ in range(args.envs)])
    obs_size, act_size = envs.single_observation_space.shape[0], envs.single_action_space.shape[0]
    policy = torch.nn.Sequential(
        torch.nn.Linear(obs_size, 256), torch.nn.Tanh(), torch.nn.Linear(256, 256), torch.nn.Tanh(),
        torch.nn.Linear(256, act_size),
    )  # fmt: skip
    optimiser = torch.optim.Adam(policy.parameters(), lr=1e-4)
    obs, _ = envs.reset(seed=0)
    batch, steps = [], 0
    start = time.perf_counter()
    while steps < args.steps:
        mean = policy(torch.as_tensor(obs, dtype=torch.float32))
        action = (mean + 0.1 * torch.randn_like(mean)).clamp(-1, 1)
        obs, reward, _, _, _ = envs.step(action.detach().numpy())
        batch.append((mean, action.detach(), torch.as_tensor(reward, dtype=torch.float32)))
        steps += args.envs
        if len(batch) == 64:
            loss = sum(((m - a) ** 2).sum(-1).mul(-r).mean() for m, a, r in batch) / len(batch)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            batch = []
    seconds = time.perf_counter() - start
    envs.close()
    print(json.dumps({"client": "gymnasium_async", "env_steps": steps, "seconds": seconds,
                      "env_steps_per_s": steps / seconds}))  # fmt: skip


if __name__ == "__main__":
    main()
