"""The command line: scenarios, simulate end to end (files, figures, overrides, free drift), errors."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from auv_env.cli import main


def test_scenarios_lists_the_builtins(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in ("formation", "multi_obstacle", "moving_obstacle"):
        assert name in out


def test_simulate_writes_rollout_metrics_and_figures(tmp_path):
    assert main(["simulate", "multi_obstacle", "--out", str(tmp_path), "--quiet"]) == 0
    data = np.load(tmp_path / "rollout.npz")
    T = 501
    assert data["t"].shape == (T,) and data["pose"].shape == (T, 3, 4, 4) and data["twist"].shape == (T, 3, 6)
    assert data["wrench"].shape == (T, 3, 6) and np.array_equal(data["wrench"][-1], data["wrench"][-2])
    assert data["obstacle_center"].shape == (T, 3, 3) and data["obstacle_radius"].shape == (3,)
    assert data["twin_active"].dtype == bool and data["twin_active"].shape == (T, 3)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["collisions"] == 0 and metrics["avoiding_auvs"] == [1, 2]
    for name in ("trajectories", "snapshots", "distances", "velocities", "thrust", "obstacle_distance"):
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000


def test_figures_are_titled_in_words_and_drop_the_flat_panels(tmp_path, monkeypatch):
    """The paper's scenarios fly in a plane: their z velocity and u_3 panels would be flat zeros on a
    +-0.04 axis, so they are named in the title instead; titles say the scenario and policy in words."""
    import auv_env.plots as plots
    from auv_env import simulate

    figures = {}
    real_save = plots._save

    def keep(fig, path):
        figures[path.name] = fig
        return real_save(fig, path)

    monkeypatch.setattr(plots, "_save", keep)
    plots.write_figures(simulate("multi_obstacle", "reference", duration=5.0), tmp_path)
    velocity = figures["velocities.png"]
    assert len(velocity.axes) == 2 and "(z: 0 throughout)" in velocity.get_suptitle()
    assert velocity.get_suptitle().endswith("The paper's three spheres, the paper's controller")
    assert (
        len(figures["thrust.png"].axes) == 2 and "(u_3: 0 throughout)" in figures["thrust.png"].get_suptitle()
    )
    drifting = simulate("multi_obstacle", "zero", duration=2.0, overrides=["auv.0.twist=[0,0,0,0.5,0,-0.3]"])
    figures.clear()
    plots.write_figures(drifting, tmp_path)
    assert len(figures["velocities.png"].axes) == 2  # x and z move, y stays 0
    assert "(y: 0 throughout)" in figures["velocities.png"].get_suptitle()
    assert plots.policy_title("shielded:residual:runs/a/seed3.zip") == "residual policy seed3, shielded"
    assert plots.policy_title("ppo:training/models/plain_field/seed0.zip") == "plain PPO seed0"
    assert plots.policy_title("filtered") == "the paper's controller on a Kalman filter"
    assert plots.policy_title("my_module:factory") == "my_module:factory"  # unknown: as given


def test_overrides_duration_and_free_drift(tmp_path):
    assert (
        main(
            [
                "simulate",
                "formation",
                "--policy",
                "none",
                "--duration",
                "5",
                "--set",
                "controller.k1=0.5",
                "--out",
                str(tmp_path),
                "--quiet",
                "--no-figures",
            ]
        )
        == 0
    )
    data = np.load(tmp_path / "rollout.npz")
    assert data["t"][-1] == 5.0 and not data["wrench"].any()
    assert not list(tmp_path.glob("*.png"))


def test_bad_input_is_a_message_and_exit_code_2(tmp_path, capsys):
    assert main(["simulate", "multi_obstacle", "--set", "controller.k9=1", "--out", str(tmp_path)]) == 2
    assert "controller.k9" in capsys.readouterr().err
    assert main(["simulate", "nowhere", "--out", str(tmp_path)]) == 2
    assert main(["simulate", "formation", "--policy", "magic", "--out", str(tmp_path)]) == 2
    assert main(["simulate", "formation", "--duration", "0.05", "--out", str(tmp_path)]) == 2
    assert not (tmp_path / "rollout.npz").exists()


def test_console_script_runs_as_a_module():
    out = subprocess.run(
        [sys.executable, "-m", "auv_env.cli", "scenarios"], capture_output=True, text=True, check=True
    )
    assert "moving_obstacle" in out.stdout


def test_train_and_evaluate_commands_end_to_end(tmp_path, capsys):
    out = tmp_path / "train"
    config = Path(__file__).resolve().parent.parent / "training" / "configs" / "residual.toml"
    assert (
        main(
            [
                "train",
                "--config",
                str(config),
                "--set",
                "total_timesteps=1024",
                "--set",
                "n_episodes=2",
                "--set",
                f'out="{out}"',
                "--set",
                "checkpoint_every=0",
                "--set",
                "ppo={n_steps = 64, batch_size = 128}",
                "--quiet",
            ]
        )
        == 0
    )
    model = out / "residual.zip"
    assert model.exists() and (out / "residual.toml").exists()
    assert (
        main(
            [
                "evaluate",
                "--policies",
                "reference",
                f"residual:{model}",
                "--scenarios",
                "formation_disturbed",
                "--seeds",
                "2",
                "--out",
                str(tmp_path / "eval"),
                "--quiet",
            ]
        )
        == 0
    )
    table = (tmp_path / "eval" / "evaluation.md").read_text()
    assert "| formation_disturbed | reference |" in table and "residual:residual" in table
    record = json.loads((tmp_path / "eval" / "provenance.json").read_text())
    assert record["command"].startswith("auv-env evaluate --policies reference residual:")
    assert record["seeds"] == [7100, 7101] and record["scenarios"] == ["formation_disturbed"]
    assert record["outputs"] == ["evaluation.csv", "evaluation.md", "evaluation.png"]
    assert main(["train", "--set", "mode=sideways", "--quiet"]) == 2
    assert "mode" in capsys.readouterr().err
    assert main(["evaluate", "--policies", "ppo:/no/such/model", "--quiet"]) == 2


def test_version(capsys):
    import auv_env

    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.strip() == f"auv-env {auv_env.__version__}"


@pytest.mark.parametrize(
    "args, message",
    [
        (["study", "--test-seeds", "0"], "--test-seeds must be in"),
        (["study", "--test-seeds", "21"], "--test-seeds must be in"),
        (["study", "--contenders", "reference", "oracle"], "unknown contender"),
        (["study", "--contenders", "filtered"], "keep it among --contenders"),
        (["study", "--workers", "-1"], "--workers must be >= 0"),
        (["study", "select-filter", "--seeds", "0"], "--seeds must be in"),
        (["study", "ship", "nowhere", "models"], "no results.csv"),
    ],
)
def test_study_refuses_bad_arguments_with_one_line(tmp_path, capsys, args, message):
    before = sorted(tmp_path.iterdir())
    assert main([*args, *(["--out", str(tmp_path / "out")] if args[1:2] != ["ship"] else [])]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert sorted(tmp_path.iterdir()) == before  # nothing written


@pytest.mark.parametrize("threads", [None, "1"])
def test_the_command_line_starts_without_the_heavy_modules(threads):
    # what keeps `auv-env --help` fast (timed by benchmarks/bench_startup.py, not here)
    code = (
        "import sys; from auv_env.cli import build_parser; build_parser(); "
        "print(sorted(m for m in ('numba', 'scipy', 'gymnasium', 'numpy', 'torch') if m in sys.modules))"
    )
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("AUV_ENV_THREADS", "NUMBA_NUM_THREADS")}
    env.update({} if threads is None else {"AUV_ENV_THREADS": threads})
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize(
    "order",
    ["import auv_env, gymnasium", "import gymnasium, auv_env",
     # a lookup that is not an import (torchrl makes one) must not lose the registration
     "import auv_env, importlib.util; importlib.util.find_spec('gymnasium'); import gymnasium"],
)  # fmt: skip
def test_the_gymnasium_id_is_registered_whichever_is_imported_first(order):
    code = f"{order}; import gymnasium; print('auv_env/AUVFormation-v3' in gymnasium.registry)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"
