"""Multi-agent PPO with RLlib (new API stack) on the PettingZoo ParallelEnv.

``auv-env rllib --config training/configs/rllib.toml`` trains PPO on ``auv_formation_v3`` through
RLlib's ``ParallelPettingZooEnv``, with the env's own reward and no change to the env. One policy is
shared by all AUVs (``policies = "shared"``, parameter sharing as in the SB3 training) or each AUV has
its own (``"per_agent"``). Every iteration logs RLlib's return and losses plus the fleet's metrics
(``env/formation_error``, ``env/velocity_consensus_error``, ``env/min_clearance``,
``env/collision_rate``: the names the SB3 training logs) to TensorBoard in ``OUT/NAME/tensorboard``
and to ``OUT/NAME/progress.csv``; the final checkpoint is ``OUT/NAME/checkpoint``.

RLlib pins gymnasium (1.2.2 for ray 2.61), older than the rest of this project uses, so it has its
own environment (``pip install torch==2.13.0 && pip install -e ".[rllib]"`` in a separate venv; the
docs/ray.md has the lines). The config:

    name = "rllib_shared"
    scenario = "multi_obstacle_disturbed"
    policies = "shared"          # or "per_agent"
    iterations = 50              # RLlib training iterations
    seed = 0
    out = "runs/rllib"
    env_runners = 1              # sampling processes (0: sample in this process)
    [ppo]                        # PPOConfig.training(...): lr, train_batch_size_per_learner,
                                 # minibatch_size, num_epochs, gamma, lambda_, clip_param, entropy_coeff
    [model]                      # fcnet_hiddens = [64, 64]
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

import auv_env
from auv_env.checks import is_integer
from auv_env.io import DirectoryLock, atomic_file
from auv_env.tables import Check, TableError, check_table, choice, integer, number, text
from training.config_file import load_config_file
from training.distributed import absolute_scenario, connect

__all__ = ["DEFAULTS", "build_algorithm", "load_config", "require_rllib", "train_rllib"]

DEFAULTS = {
    "name": "rllib_shared",
    "scenario": "multi_obstacle_disturbed",
    "policies": "shared",
    "iterations": 50,
    "seed": 0,
    "out": "runs/rllib",
    "env_runners": 1,
    "ppo": {
        "lr": 3e-4,
        "train_batch_size_per_learner": 4000,
        "minibatch_size": 500,
        "num_epochs": 5,
        "gamma": 0.99,
        "lambda_": 0.95,
        "clip_param": 0.2,
        "entropy_coeff": 0.0,
    },
    "model": {"fcnet_hiddens": [64, 64]},
}
PPO_KEYS = {
    "lr": number(0, low_open=True),
    "train_batch_size_per_learner": integer(1),
    "minibatch_size": integer(1),
    "num_epochs": integer(1),
    "gamma": number(0, 1, low_open=True),
    "lambda_": number(0, 1),
    "clip_param": number(0, low_open=True),
    "entropy_coeff": number(0),
    "vf_loss_coeff": number(0),
    "grad_clip": number(0, low_open=True),
}
CHECKS = {
    "name": text("a non-empty name", lambda v: "/" not in v and v != ""),
    "scenario": text("a scenario name or a .toml path"),
    "policies": choice("shared", "per_agent"),
    "iterations": integer(1),
    "seed": integer(0),
    "out": text("a directory path"),
    "env_runners": integer(0),
}
#: The ``[model]`` table's one key.
MODEL_KEYS = {
    "fcnet_hiddens": Check(
        "a non-empty list of layer widths >= 1",
        lambda v: isinstance(v, list) and bool(v) and all(is_integer(w) and w >= 1 for w in v),
    ),
}
#: The fleet metrics logged per episode, under the SB3 training's TensorBoard names.
ENV_METRICS = ("formation_error", "velocity_consensus_error", "min_clearance", "collision_rate")


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> dict:
    """Defaults, updated by a TOML file and a dictionary; an invalid key or value is a
    :class:`~auv_env.tables.TableError` (a ``ValueError``) naming it, and the file it came from."""
    return load_config_file(DEFAULTS, path, overrides, "RLlib", "training/configs/rllib.toml", _validate)


def _validate(config: dict) -> None:
    check_table(config, CHECKS, closed=False)
    check_table(config["ppo"], PPO_KEYS, "ppo", unknown="not a PPO setting this entry point passes")
    check_table(config["model"], MODEL_KEYS, "model", what="key (only fcnet_hiddens)")
    if config["ppo"]["minibatch_size"] > config["ppo"]["train_batch_size_per_learner"]:
        raise TableError(
            "ppo.minibatch_size must not exceed ppo.train_batch_size_per_learner", key="ppo.minibatch_size"
        )


def require_rllib():
    try:
        from ray import rllib  # noqa: F401
    except ImportError as err:
        raise RuntimeError(
            "RLlib is not installed in this environment. It pins gymnasium, so give it its own: "
            "python3 -m venv .venv-rllib && . .venv-rllib/bin/activate && "
            'pip install torch==2.13.0 && pip install -e ".[rllib]"'
        ) from err


# RLlib lives in an environment of its own (it pins gymnasium): ``auv-env rllib`` reads and checks a
# config in any environment, so every ``ray`` import below (and TensorBoard's writer, of the same
# extra) is deferred to the function that needs it.


def _make_env(env_config: dict):
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    return ParallelPettingZooEnv(auv_env.parallel_env(env_config["scenario"]))


def _callbacks():
    from ray.rllib.callbacks.callbacks import RLlibCallback

    class FleetMetrics(RLlibCallback):
        """Per episode: the mean formation and velocity-consensus errors, the least clearance and
        whether it ended in a collision, from the env's info (all AUVs share these values)."""

        def on_episode_step(self, *, episode, **kwargs) -> None:
            infos = episode.get_infos(-1)
            info = next(iter(infos.values()), None) if infos else None
            if not info or "formation_error" not in info:
                return
            data = episode.custom_data.setdefault(
                "fleet", {"sums": np.zeros(2), "steps": 0, "clearance": np.inf}
            )
            data["sums"] += (info["formation_error"], info["velocity_consensus_error"])
            data["steps"] += 1
            data["clearance"] = min(data["clearance"], info["min_clearance"])
            data["collided"] = data.get("collided", False) or any(i.get("collision") for i in infos.values())

        def on_episode_end(self, *, episode, metrics_logger=None, **kwargs) -> None:
            data = episode.custom_data.get("fleet")
            if not data or not data["steps"] or metrics_logger is None:
                return
            formation, velocity = data["sums"] / data["steps"]
            metrics_logger.log_value("env/formation_error", float(formation), reduce="mean")
            metrics_logger.log_value("env/velocity_consensus_error", float(velocity), reduce="mean")
            if np.isfinite(data["clearance"]):
                metrics_logger.log_value("env/min_clearance", float(data["clearance"]), reduce="min")
            metrics_logger.log_value("env/collision_rate", float(data.get("collided", False)), reduce="mean")

    return FleetMetrics


def build_algorithm(config: dict):
    """The RLlib PPO algorithm of a config (new API stack): one shared RLModule or one per AUV."""
    require_rllib()
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    scenario = absolute_scenario(config["scenario"])
    agents = auv_env.parallel_env(scenario).possible_agents  # also checks the scenario, here
    register_env("auv_formation_v3", _make_env)
    if config["policies"] == "shared":
        modules = {"shared": RLModuleSpec()}

        def mapping(agent_id, episode, **kwargs):
            return "shared"
    else:
        modules = {agent: RLModuleSpec() for agent in agents}

        def mapping(agent_id, episode, **kwargs):
            return agent_id

    ppo = PPOConfig()
    ppo = (
        ppo.api_stack(enable_rl_module_and_learner=True, enable_env_runner_and_connector_v2=True)
        .environment("auv_formation_v3", env_config={"scenario": scenario})
        .env_runners(num_env_runners=config["env_runners"], num_cpus_per_env_runner=1)
        .multi_agent(policies=set(modules), policy_mapping_fn=mapping)
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(rl_module_specs=modules),
            model_config={"fcnet_hiddens": list(config["model"]["fcnet_hiddens"]), "vf_share_layers": False},
        )
        .training(**config["ppo"])
        .callbacks(_callbacks())
        .debugging(seed=config["seed"], log_level="WARN")
        .reporting(metrics_num_episodes_for_smoothing=20)
    )
    return ppo.build_algo()


def _flat(result: dict) -> dict:
    """The numbers of one iteration worth a column: return, episode length, the fleet's metrics."""
    runners = result.get("env_runners", {})
    row = {
        "iteration": result.get("training_iteration"),
        "env_steps": result.get(
            "num_env_steps_sampled_lifetime", runners.get("num_env_steps_sampled_lifetime")
        ),
        "episode_return_mean": runners.get("episode_return_mean"),
        "episode_len_mean": runners.get("episode_len_mean"),
    }
    for name in ENV_METRICS:
        row[f"env/{name}"] = runners.get(f"env/{name}")
    return row


def train_rllib(config: dict, progress: bool = True, address: str | None = None) -> Path:
    """Train as configured; returns the checkpoint directory (``OUT/NAME/checkpoint``)."""
    require_rllib()
    import ray

    out = Path(config["out"]).resolve() / config["name"]
    with DirectoryLock(out, "RLlib run", "rllib"):
        opened = not ray.is_initialized()
        connect(address)
        algo = build_algorithm(config)
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out / "tensorboard"))
        rows = []
        bar = None
        if progress:
            bar = tqdm(total=config["iterations"], unit="iter", desc="rllib")
        try:
            start = time.perf_counter()
            for _ in range(config["iterations"]):
                row = _flat(algo.train())
                row["seconds"] = time.perf_counter() - start
                rows.append(row)
                for key, value in row.items():
                    if key not in ("iteration", "env_steps") and isinstance(value, (int, float)):
                        writer.add_scalar(key if "/" in key else f"rllib/{key}", value, row["env_steps"] or 0)
                if bar is not None:
                    bar.update()
                    bar.set_postfix(ret=row["episode_return_mean"], err=row["env/formation_error"])
            checkpoint = Path(algo.save_to_path(str(out / "checkpoint")))
        finally:
            if bar is not None:
                bar.close()
            writer.close()
            algo.stop()
            if opened:
                ray.shutdown()
        with atomic_file(out / "progress.csv", "w") as f:
            writer_csv = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer_csv.writeheader()
            writer_csv.writerows(rows)
    return checkpoint
