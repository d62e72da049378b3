"""The training config: its TOML schema, defaults and checks (``auv-env train --config FILE``), apart from
the SB3 runner (:mod:`training.train`) so that a config is read and refused without loading torch.

``auv-env train --config training/configs/residual.toml`` reads a TOML file:

    name = "residual"            # run name: the model is written to OUT/NAME.zip (training/run_files.py)
    mode = "residual"            # or "plain" (no base policy)
    scenario = "random_field"    # any registered scenario (auv-env scenarios) or a TOML path
    n_episodes = 16              # parallel episodes (x N AUVs environments)
    total_timesteps = 1_000_000  # AUV-environment steps
    seed = 0                     # 0 .. 2**32 - 1
    beta = 0.5                   # residual scale (a fraction of the limits, or rad/s^2 and m/s^2), <= 100
    units = "normalised"         # or "acceleration": the residual as a body acceleration (transfers)
    base = "reference"           # or "filtered": the reference on the Kalman filter's estimate;
                                 # or "predictor": on neighbour states propagated from their packets
    filter_noise = [0.1, 1e-5]   # that filter's process noise (m^2/s^3, rad^2/s^3)
    history = 1                  # frames (observation + base) the policy sees, newest first
    gate = "none"                # "avoidance" / "obstacles": where the residual acts (training/residual.py)
    neutral = false              # the residual exerts no net force on the fleet (training/residual.py)
    calibrate = 0                # steps of the base policy that fix the observation normalisation (0: none)
    residual_weight = 0.0        # a training cost on the residual's size, w |r|^2 / 6 per step
    critic_warmup = 0            # timesteps of base-policy rollouts that fit only the critic first
    shield = false               # the safety shield in the env's step (baselines/shield.py)
    neighbour_ages = false       # true: every env observes neighbour ages, exact exchange too (as 0),
                                 # so one policy serves both; false: only a channel's env does
    max_neighbours = 0           # > 0: every env observes its D nearest neighbours (one layout for every
                                 # fleet size: design section 21); 0: every neighbour in the topology
    progress_weight = 3.0        # the env reward's progress term (auv_formation_v3; 0 is v1's reward)
    out = "runs/train"           # models, checkpoints, TensorBoard logs
    checkpoint_every = 200_000   # timesteps between checkpoints (0: none)
    [random_field]               # generator arguments, with a generated scenario (random_field...)
    [[mix]]                      # more scenarios trained at once (domain randomisation), each with
                                 # scenario, n_episodes and optionally [mix.random_field]
    [ppo]                        # PPO arguments: learning_rate, n_steps, batch_size, n_epochs, gamma, ...
    [policy]                     # net_arch = [64, 64], log_std_init = -2.5 (in [-20, 5]), layer_norm = false,
                                 # extractor = "mlp" or "sets" (training/set_extractor.py), width = 64

Every key and value is checked with :mod:`auv_env.tables`: an unknown key or a bad value is a
:class:`~auv_env.tables.TableError` naming it, and the file it came from.
"""

from __future__ import annotations

from pathlib import Path

from auv_env.checks import is_integer, is_real
from auv_env.tables import Check, TableError, boolean, check_table, choice, integer, number, table, text
from training.config_file import load_config_file
from training.run_files import is_run_name, run_name_rule

__all__ = [
    "CHECKS", "DEFAULTS", "MIX_KEYS", "POLICY_KEYS", "PPO_KEYS", "V1_PROGRESS_WEIGHT", "load_config",
    "validate",
]  # fmt: skip

DEFAULTS = {
    "name": "residual",
    "mode": "residual",
    "scenario": "random_field",
    "n_episodes": 16,
    "total_timesteps": 1_000_000,
    "seed": 0,
    "beta": 0.5,
    "units": "normalised",
    "base": "reference",
    "filter_noise": [0.1, 1e-5],
    "history": 1,
    "gate": "none",
    "neutral": False,
    "calibrate": 0,
    "residual_weight": 0.0,
    "critic_warmup": 0,
    "shield": False,
    "progress_weight": 3.0,  # auv_env.env.core.PROGRESS_WEIGHT (a test keeps them equal: no numba here)
    "neighbour_ages": False,
    "max_neighbours": 0,
    "out": "runs/train",
    "checkpoint_every": 200_000,
    "random_field": {},
    "mix": [],
    "ppo": {
        "learning_rate": 3e-4,
        "n_steps": 128,
        "batch_size": 1024,
        "n_epochs": 5,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "clip_range": 0.2,
        "ent_coef": 0.0,
    },
    "policy": {"net_arch": [64, 64], "log_std_init": -2.5},
}


#: The progress weight of a run recorded without one: it was trained on v1's reward, which had none.
V1_PROGRESS_WEIGHT = 0.0

#: PPO arguments a config's ``[ppo]`` table may set, with the check each value must pass.
PPO_KEYS = {
    "learning_rate": number(0, low_open=True),
    "n_steps": integer(2),
    "batch_size": integer(2),
    "n_epochs": integer(1),
    "gamma": number(0, 1, low_open=True),
    "gae_lambda": number(0, 1),
    "clip_range": number(0, low_open=True),
    "clip_range_vf": number(0, low_open=True),
    "normalize_advantage": boolean(),
    "ent_coef": number(0),
    "vf_coef": number(0),
    "max_grad_norm": number(0, low_open=True),
    "target_kl": number(0, low_open=True),
}
#: Seeds NumPy, torch and Python all take (NumPy refuses 2**32 and above).
MAX_SEED = 2**32 - 1
#: The residual's scale: at most 100 (rad/s^2 and m/s^2 in acceleration units; in normalised units
#: anything past 1 already spans the whole action range, and past this the clip hides every gradient).
MAX_BETA = 100.0
#: The policy's initial log standard deviation: exp(-20) to exp(5) (2e-9 to 148 on actions in [-1, 1]);
#: past these PPO's float32 Gaussian log-probabilities overflow and its first update is NaN.
LOG_STD_RANGE = (-20.0, 5.0)
#: The top-level keys' checks (the tables are checked key by key).
CHECKS = {
    "name": text(run_name_rule, is_run_name),
    "mode": choice("residual", "plain"),
    "scenario": text("a scenario name or a .toml path"),
    "n_episodes": integer(1),
    "total_timesteps": integer(1),
    "seed": integer(0, maximum=MAX_SEED),
    "beta": number(0, MAX_BETA, low_open=True),
    "out": text("a directory path"),
    "checkpoint_every": integer(0, note="0: no checkpoints"),
    "units": choice("normalised", "acceleration"),
    "base": choice("reference", "filtered", "predictor"),
    "history": integer(1),
    "filter_noise": Check(
        "two numbers > 0 (m^2/s^3, rad^2/s^3)",
        lambda v: isinstance(v, list) and len(v) == 2 and all(is_real(x) and x > 0 for x in v),
    ),
    "gate": choice("none", "avoidance", "obstacles"),
    "neutral": boolean(),
    "calibrate": integer(0, note="0: no normalisation"),
    "residual_weight": number(0),
    "critic_warmup": integer(0, note="0: none"),
    "shield": boolean(),
    "progress_weight": number(0, 1e6),
    "neighbour_ages": boolean(),
    "max_neighbours": integer(0, note="0: every neighbour"),
}
#: The keys of a ``[[mix]]`` entry.
MIX_KEYS = {
    "scenario": text("a scenario name or a .toml path"),
    "n_episodes": integer(1),
    "random_field": table("a table of generator arguments"),
}
#: The keys of the ``[policy]`` table.
POLICY_KEYS = {
    "net_arch": Check(
        "a list of layer widths >= 1, e.g. [64, 64]",
        lambda v: isinstance(v, list) and all(is_integer(w) and w >= 1 for w in v),
    ),
    "log_std_init": number(*LOG_STD_RANGE),
    "layer_norm": boolean(),
    "extractor": choice("mlp", "sets"),
    "width": integer(1),
}


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> dict:
    """Defaults, updated by a TOML file and a dictionary; any invalid key or value is a
    :class:`~auv_env.tables.TableError` (a ``ValueError``) naming it, and the file it came from."""
    return load_config_file(DEFAULTS, path, overrides, "training", "training/configs/", validate)


def validate(config: dict) -> None:
    """Check a merged config (:func:`load_config` does; a resumed run checks its recorded one)."""
    check_table(config, CHECKS, closed=False)
    check_table(config["ppo"], PPO_KEYS, "ppo", unknown="not a PPO argument this project passes")
    check_table(config["policy"], POLICY_KEYS, "policy")
    if not isinstance(config["mix"], list):
        raise TableError("mix: expected a list of tables ([[mix]] entries)", key="mix")
    for k, part in enumerate(config["mix"]):
        if not isinstance(part, dict) or "scenario" not in part:
            raise TableError(f"mix[{k}]: expected a table with at least a scenario", key=f"mix[{k}]")
        check_table(part, MIX_KEYS, f"mix[{k}]", unknown="not a key of a mix entry")
