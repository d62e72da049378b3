"""MAPPO with TorchRL on the PettingZoo ParallelEnv: a data collector and ClipPPOLoss updates.

The env is wrapped by TorchRL's ``PettingZooWrapper`` (the AUVs form one group, ``"auv"``). The
policy is one MLP shared by every AUV (decentralised, on each AUV's own observation); the critic is
centralised (``MultiAgentMLP(centralised=True)`` sees every AUV's observation), as in TorchRL's
multi-agent PPO tutorial. Install: docs/clients.md, "TorchRL".

    python examples/clients/torchrl_ppo.py --steps 4000 --scenario multi_obstacle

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

    import torch
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torch import nn

    try:
        from torchrl.collectors import Collector  # torchrl >= 0.12 (SyncDataCollector's new name)
    except ImportError:
        from torchrl.collectors import SyncDataCollector as Collector
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    import auv_env

    torch.manual_seed(args.seed)
    env = PettingZooWrapper(env=auv_env.parallel_env(args.scenario), use_mask=False, seed=args.seed)
    (group,) = env.group_map  # every AUV in one group
    n_agents = len(env.group_map[group])
    obs_key, action_key = (group, "observation"), (group, "action")
    obs_dim = env.observation_spec[obs_key].shape[-1]
    action_spec = env.full_action_spec_unbatched[action_key]
    act_dim = action_spec.shape[-1]

    actor_net = nn.Sequential(
        MultiAgentMLP(
            n_agent_inputs=obs_dim,
            n_agent_outputs=2 * act_dim,
            n_agents=n_agents,
            centralised=False,
            share_params=True,
            depth=2,
            num_cells=64,
            activation_class=nn.Tanh,
        ),
        NormalParamExtractor(),
    )
    policy = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=[obs_key], out_keys=[(group, "loc"), (group, "scale")]),
        in_keys=[(group, "loc"), (group, "scale")],
        out_keys=[action_key],
        spec=env.full_action_spec[action_key],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=True,
        log_prob_key=(group, "sample_log_prob"),
    )
    critic = TensorDictModule(
        MultiAgentMLP(
            n_agent_inputs=obs_dim,
            n_agent_outputs=1,
            n_agents=n_agents,
            centralised=True,
            share_params=True,
            depth=2,
            num_cells=64,
            activation_class=nn.Tanh,
        ),
        in_keys=[obs_key],
        out_keys=[(group, "state_value")],
    )
    loss = ClipPPOLoss(
        actor_network=policy,
        critic_network=critic,
        clip_epsilon=0.2,
        entropy_coeff=1e-4,
        normalize_advantage=False,
    )
    loss.set_keys(
        reward=(group, "reward"),
        action=action_key,
        value=(group, "state_value"),
        done=(group, "done"),
        terminated=(group, "terminated"),
        sample_log_prob=(group, "sample_log_prob"),
    )
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    optim = torch.optim.Adam(loss.parameters(), lr=3e-4)

    # whole batches of at most 1000 fleet steps that add up to --steps (exactly when it divides)
    batches = -(-args.steps // 1000)
    frames_per_batch = -(-args.steps // batches)
    collector = Collector(
        env, policy, frames_per_batch=frames_per_batch, total_frames=frames_per_batch * batches, device="cpu"
    )
    minibatch, epochs = min(200, frames_per_batch), 2

    env_steps = 0
    start = time.perf_counter()
    for batch in collector:
        env_steps += batch.numel()  # fleet steps (the wrapped env is unbatched)
        with torch.no_grad():
            loss.value_estimator(
                batch, params=loss.critic_network_params, target_params=loss.target_critic_network_params
            )
        flat = batch.reshape(-1)
        for _ in range(epochs):
            for index in torch.randperm(flat.numel()).split(minibatch):
                terms = loss(flat[index])
                total = terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
                optim.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
                optim.step()
        collector.update_policy_weights_()
    seconds = time.perf_counter() - start
    collector.shutdown()
    print(
        json.dumps(
            {
                "client": "torchrl",
                "env_steps": int(env_steps),
                "seconds": seconds,
                "env_steps_per_s": env_steps / seconds,
            }
        )
    )


if __name__ == "__main__":
    main()
