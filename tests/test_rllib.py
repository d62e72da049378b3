"""RLlib's multi-agent PPO entry point. The config checks run everywhere; training runs where RLlib is
installed (its own venv: it pins gymnasium), and ``.ci/run`` sets AUV_ENV_REQUIRE_RLLIB=1 there so a
missing RLlib fails instead of skipping."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import pytest

from training.rllib import load_config

ROOT = Path(__file__).resolve().parents[1]


def _rllib_installed() -> bool:
    try:
        import ray.rllib  # noqa: F401
    except ImportError:
        return False
    return True


needs_rllib = pytest.mark.skipif(
    not _rllib_installed() and not os.environ.get("AUV_ENV_REQUIRE_RLLIB"),
    reason="RLlib lives in its own venv (docs/ray.md, 'RLlib'); .ci/run tests it there",
)


def test_the_shipped_config_loads():
    config = load_config(ROOT / "training" / "configs" / "rllib.toml")
    assert config["policies"] == "shared" and config["ppo"]["minibatch_size"] == 500


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"policy": "shared"}, "unknown RLlib key"),
        ({"policies": "each"}, "policies: expected 'shared' or 'per_agent'"),
        ({"iterations": 0}, "iterations: expected an integer >= 1"),
        ({"iterations": 2.5}, "iterations"),
        ({"ppo": {"learning_rate": 1e-3}}, "ppo.learning_rate: not a PPO setting"),
        ({"ppo": {"lr": -1}}, "ppo.lr: expected a number > 0"),
        ({"ppo": {"minibatch_size": 9000}}, "must not exceed"),
        ({"model": {"fcnet_hiddens": []}}, "model.fcnet_hiddens: expected a non-empty list of layer widths"),
        ({"ppo": 3}, "ppo: expected a table"),
    ],
)
def test_a_bad_config_is_a_clear_error(overrides, message):
    with pytest.raises(ValueError, match=message):
        load_config(None, overrides)


@pytest.mark.skipif(_rllib_installed(), reason="checks the message where RLlib is missing")
def test_without_rllib_the_command_says_how_to_install_it(capsys):
    from auv_env.cli import main

    assert main(["rllib", "--set", "iterations=1"]) == 2
    assert 'pip install -e ".[rllib]"' in capsys.readouterr().err


@needs_rllib
@pytest.mark.parametrize("policies", ["shared", "per_agent"])
def test_one_small_iteration_trains_and_logs_the_fleet_metrics(tmp_path, policies):
    from training.rllib import ENV_METRICS, train_rllib

    config = load_config(
        None,
        {
            "iterations": 1,
            "env_runners": 0,
            "policies": policies,
            "out": str(tmp_path),
            "ppo": {"train_batch_size_per_learner": 600, "minibatch_size": 200, "num_epochs": 1},
        },
    )
    checkpoint = train_rllib(config, progress=False)
    modules = checkpoint / "learner_group" / "learner" / "rl_module"
    expected = {"shared"} if policies == "shared" else {"auv_0", "auv_1", "auv_2"}
    assert {p.name for p in modules.iterdir() if p.is_dir()} == expected
    with open(tmp_path / config["name"] / "progress.csv") as f:
        (row,) = list(csv.DictReader(f))
    assert float(row["env_steps"]) >= 600
    for name in ENV_METRICS:
        assert math.isfinite(float(row[f"env/{name}"])), name
    assert float(row["env/formation_error"]) > 0
    assert any((tmp_path / config["name"] / "tensorboard").iterdir())
