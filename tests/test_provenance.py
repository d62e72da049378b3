"""Outputs that say how they were made, and runs that do not overwrite each other (auv_env.provenance)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import auv_env
from auv_env.cli import build_parser, main

SHORT = ["--duration", "1", "--quiet"]


def metrics(out) -> dict:
    return json.loads((out / "metrics.json").read_text())


def test_metrics_and_rollout_record_the_command_inputs_and_code(tmp_path):
    argv = ["simulate", "random_field_disturbed", "--seed", "3", "--set", "controller.k1=0.5", *SHORT,
            "--no-figures", "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 0
    record = metrics(tmp_path)["provenance"]
    assert record["command"] == "auv-env " + " ".join(argv)
    assert record["scenario_source"] == "random_field_disturbed"
    assert record["scenario"] == metrics(tmp_path)["scenario"] != "random_field_disturbed"  # the draw's name
    assert (record["seed"], record["overrides"], record["policy"]) == (3, ["controller.k1=0.5"], "reference")
    assert record["duration"] == 1.0 and record["auv_env_version"] == auv_env.__version__
    assert record["outputs"] == ["rollout.npz"]
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=auv_env.__path__[0]
    )
    if head.returncode == 0:  # a checkout (CI's clean clone): the commit and whether it was edited
        assert record["git_commit"] == head.stdout.strip() and isinstance(record["git_dirty"], bool)
    in_rollout = json.loads(str(np.load(tmp_path / "rollout.npz")["provenance"]))
    assert in_rollout == {k: v for k, v in record.items() if k != "outputs"}


def test_another_seed_is_refused_and_changes_nothing(tmp_path, capsys):
    assert main(["simulate", "random_field", "--seed", "3", *SHORT, "--out", str(tmp_path)]) == 0
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert main(["simulate", "random_field", "--seed", "4", *SHORT, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "holds another run" in err and "seed: 3 there, 4 now" in err and "--overwrite" in err
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    # the same command again replaces its own set without asking
    assert main(["simulate", "random_field", "--seed", "3", *SHORT, "--out", str(tmp_path)]) == 0


def test_overwrite_replaces_the_whole_set(tmp_path):
    assert main(["simulate", "multi_obstacle", *SHORT, "--out", str(tmp_path)]) == 0
    assert (tmp_path / "obstacle_distance.png").exists()
    assert main(["simulate", "formation", *SHORT, "--out", str(tmp_path)]) == 2  # refused
    assert main(["simulate", "formation", *SHORT, "--out", str(tmp_path), "--overwrite"]) == 0
    listed = metrics(tmp_path)["provenance"]["outputs"]
    shown = [p.name for p in tmp_path.iterdir() if not p.name.startswith(".")]  # not the run's lock
    assert sorted(shown) == sorted([*listed, "metrics.json"])
    assert not (tmp_path / "obstacle_distance.png").exists()  # formation has no obstacles: not stale


def test_files_without_a_metrics_json_are_not_taken_over(tmp_path, capsys):
    (tmp_path / "trajectories.png").write_bytes(b"someone's")
    assert main(["simulate", "formation", *SHORT, "--out", str(tmp_path)]) == 2
    assert "trajectories.png but no metrics.json" in capsys.readouterr().err
    assert (tmp_path / "trajectories.png").read_bytes() == b"someone's"


def test_the_default_directory_is_per_seed(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "random_field", *SHORT, "--no-figures"]) == 0
    assert main(["simulate", "random_field", "--seed", "3", *SHORT, "--no-figures"]) == 0
    assert metrics(tmp_path / "runs" / "random_field")["provenance"]["seed"] == 0
    assert metrics(tmp_path / "runs" / "random_field-seed3")["provenance"]["seed"] == 3


def test_a_video_without_out_writes_only_the_video(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "formation", *SHORT, "--video", "mo.gif"]) == 0
    assert (tmp_path / "mo.gif").stat().st_size > 1000 and not (tmp_path / "runs").exists()


def test_a_gif_needs_only_pillow(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio", None)  # as if imageio were not installed
    monkeypatch.setitem(sys.modules, "imageio.v2", None)
    path = tmp_path / "run.gif"
    assert (
        main(["simulate", "formation", *SHORT, "--no-figures", "--out", str(tmp_path), "--video", str(path)])
        == 0
    )
    from PIL import Image

    with Image.open(path) as gif:
        assert gif.n_frames == 11 and gif.size == (800, 480)


def test_bad_outputs_are_refused_before_the_run(tmp_path, monkeypatch, capsys):
    import auv_env.sim

    def no_run(*args, **kwargs):
        raise AssertionError("the simulation ran")

    monkeypatch.setattr(auv_env.sim, "simulate", no_run)
    argv = ["simulate", "formation", *SHORT, "--out", str(tmp_path / "out")]
    assert main([*argv, "--video", str(tmp_path / "run.avi")]) == 2
    assert "give a .mp4 or .gif path" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # as if it were not installed
    assert main([*argv, "--video", str(tmp_path / "run.mp4")]) == 2
    assert "needs imageio-ffmpeg" in capsys.readouterr().err
    monkeypatch.undo()
    monkeypatch.setattr(auv_env.sim, "simulate", no_run)
    assert main(["simulate", "formation", "--seed", "-1", "--out", str(tmp_path)]) == 2
    assert "--seed must be an integer >= 0" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_reference_is_the_one_name_and_the_old_ones_stay(tmp_path):
    assert main(["simulate", "formation", *SHORT, "--no-figures", "--out", str(tmp_path / "a")]) == 0
    assert main(["simulate", "formation", *SHORT, "--no-figures", "--policy", "consensus_gyro",
                 "--out", str(tmp_path / "b")]) == 0  # fmt: skip
    assert metrics(tmp_path / "a")["policy"] == metrics(tmp_path / "b")["policy"] == "reference"
    a, b = (np.load(tmp_path / d / "rollout.npz")["pose"] for d in "ab")
    assert np.array_equal(a, b)
    from training.contenders import load_contender

    assert load_contender("consensus_gyro").kind == load_contender("reference").kind == "reference"


def test_every_help_lists_every_policy_and_default():
    sub = build_parser()._subparsers._group_actions[0].choices
    evaluate = " ".join(sub["evaluate"].format_help().split())
    for name in ("reference", "consensus_gyro", "filtered", "zero", "residual:PATH", "ppo:PATH"):
        assert name in evaluate
    simulate = " ".join(sub["simulate"].format_help().split())
    for name in ("reference", "consensus_gyro", "zero", "module:factory", "only Pillow"):
        assert name in simulate
    from training.protocol import TEST_SEEDS, VALIDATION_SEEDS

    assert f"{TEST_SEEDS[0]}-{TEST_SEEDS[-1]}" in evaluate
    assert f"{VALIDATION_SEEDS[0]}-{VALIDATION_SEEDS[-1]}" in evaluate
    args = build_parser().parse_args(["study"])
    assert args.out == "runs/study"  # never the committed docs/study unless told
    args = build_parser().parse_args(["evaluate"])
    assert args.first_seed is None and args.seeds == 20


def test_evaluate_runs_the_test_seeds_by_default(monkeypatch, tmp_path):
    import training.evaluate
    from training.protocol import TEST_SEEDS

    seen = {}

    def fake(policies, scenarios, seeds, **kwargs):
        seen["seeds"] = seeds
        raise KeyboardInterrupt

    monkeypatch.setattr(training.evaluate, "evaluate", fake)
    assert main(["evaluate", "--seeds", "3", "--out", str(tmp_path)]) == 130
    assert seen["seeds"] == list(TEST_SEEDS[:3])
    assert main(["evaluate", "--seeds", "2", "--first-seed", "40", "--out", str(tmp_path)]) == 130
    assert seen["seeds"] == [40, 41]


def test_a_builtin_scenario_prints_as_a_file_to_start_from(tmp_path, capsys):
    assert main(["scenarios", "--toml", "multi_obstacle"]) == 0
    mine = tmp_path / "my_scenario.toml"
    mine.write_text(capsys.readouterr().out)
    copy, builtin = auv_env.load_scenario(str(mine)), auv_env.load_scenario("multi_obstacle")
    assert copy.name == builtin.name and np.array_equal(copy.initial_pose, builtin.initial_pose)
    assert np.array_equal(copy.obstacles.centers, builtin.obstacles.centers)
    assert main(["scenarios", "--toml", "random_field"]) == 2
    assert "generated families have none" in capsys.readouterr().err


@pytest.mark.slow
def test_precompile_compiles_what_the_main_job_needs(tmp_path):
    # on an empty cache of its own: afterwards a fresh process finds the integrator and the metrics cached
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "AUV_ENV_THREADS": "1"}
    probe = (
        "from auv_env.dynamics.rigid_body import _advance_range; from auv_env.jit import on_disk; "
        "import auv_env.metrics as m; kernels = [getattr(m, k) for k in dir(m)]; "
        "kernels = [k for k in kernels if hasattr(k, '_cache')]; "
        "print(on_disk(_advance_range), any(map(on_disk, kernels)))"
    )
    run = lambda *argv: subprocess.run([sys.executable, *argv], env=env, capture_output=True, text=True)  # noqa: E731
    assert run("-c", probe).stdout.split() == ["False", "False"]
    done = run("-m", "auv_env.cli", "precompile", "--only", "simulate")
    assert done.returncode == 0, done.stderr[-2000:]
    assert "simulate:" in done.stdout and "kernels cached" in done.stdout
    assert run("-c", probe).stdout.split() == ["True", "True"]


def test_overwrite_replaces_only_the_sets_files(tmp_path):
    (tmp_path / "holiday.png").write_bytes(b"mine")
    (tmp_path / "notes.txt").write_text("mine")
    assert main(["simulate", "formation", *SHORT, "--out", str(tmp_path), "--overwrite"]) == 0
    assert main(["simulate", "multi_obstacle", *SHORT, "--out", str(tmp_path), "--overwrite"]) == 0
    assert (tmp_path / "holiday.png").read_bytes() == b"mine" and (tmp_path / "notes.txt").exists()
    assert main(["simulate", "formation", *SHORT, "--no-figures", "--out", str(tmp_path / "x.npz")]) == 0
    assert (tmp_path / "x.npz" / "rollout.npz").is_file()  # a directory named so holds the set


def test_the_same_settings_in_another_form_are_the_same_run(tmp_path):
    first = ["simulate", "formation", "--set", "controller.k1=0.5", "--set", "controller.k2=0.5", "--quiet",
             "--no-figures", "--out", str(tmp_path)]  # fmt: skip
    assert main(first) == 0
    again = ["simulate", "formation", "--set", "controller.k2=0.5", "--set", "controller.k1=0.4", "--set",
             "controller.k1=0.5", "--duration", str(auv_env.load_scenario("formation").duration), "--quiet",
             "--no-figures", "--out", str(tmp_path)]  # fmt: skip
    assert main(again) == 0  # the same settings and the scenario's own duration: not another run


def test_the_commit_is_this_checkouts_only(tmp_path):
    from auv_env.provenance import git_state

    if subprocess.run(["git", "--version"], capture_output=True).returncode != 0:
        return
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    inside = tmp_path / "venv" / "site-packages"
    inside.mkdir(parents=True)
    assert git_state(inside) == {}  # inside someone else's repository: not this package's commit
    assert git_state(tmp_path / "no-such-dir") == {}
