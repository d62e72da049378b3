"""Ray: sweeps (validation of their files, their output directory, trials retried after a dead worker,
resume), distributed evaluation equal to the serial one, and a real 2-node cluster."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import ray

from training.distributed import CONNECT_TIMEOUT, ClusterUnreachable, connect
from training.sweep import load_sweep, run_sweep

ROOT = Path(__file__).resolve().parents[1]
RESIDUAL = ROOT / "training" / "configs" / "residual.toml"
MODEL = ROOT / "training" / "models" / "residual_robust" / "seed0.zip"

TINY = f"""
name = "tiny"
base = "{RESIDUAL}"
seeds = [0]
out = "OUT"

[set]
total_timesteps = 8192
n_episodes = 2
checkpoint_every = 1024
ppo.n_steps = 64
ppo.batch_size = 128
ppo.n_epochs = 1

[grid]
beta = [0.2, 0.4]

[validation]
scenarios = ["multi_obstacle_disturbed"]
seeds = [5000, 5001]

[resources]
max_concurrent = 2
max_failures = 1
"""


def _sweep_file(tmp_path: Path, text: str = TINY, name: str = "sweep.toml", out: str = "out") -> Path:
    path = tmp_path / name
    path.write_text(text.replace('"OUT"', json.dumps(str(tmp_path / out))))
    return path


def _cli(*args: str, env: dict | None = None) -> subprocess.Popen:
    """``auv-env ARGS`` in its own process (its own Ray session), one thread per pool."""
    full = {**os.environ, "AUV_ENV_THREADS": "1", **(env or {})}
    full.pop("RAY_ADDRESS", None)
    return subprocess.Popen(
        [sys.executable, "-m", "auv_env.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=full,
    )


def _finish(proc: subprocess.Popen, timeout: float = 300) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def _rows(out: Path) -> dict[str, dict]:
    import csv

    with open(out / "results.csv") as f:
        return {r["trial"]: r for r in csv.DictReader(f)}


# ---- the sweep file -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t + "\nlearning_rate = 1\n", "unknown key"),
        (lambda t: t.replace("beta = [0.2, 0.4]", ""), r"\[grid\] is empty"),
        (lambda t: t.replace("beta = [0.2, 0.4]", "beta = []"), "grid.beta: expected a non-empty list"),
        (lambda t: t.replace("seeds = [0]", "seeds = [0, 1.5]"), "seeds: expected integers >= 0, got 1.5"),
        (lambda t: t.replace("seeds = [0]", 'seeds = "0"'), "seeds: expected a non-empty list"),
        (lambda t: t.replace("seeds = [0]", "seeds = [0, 0]"), "listed twice"),
        (lambda t: t.replace("seeds = [5000, 5001]", "seeds = []"), "validation.seeds"),
        (lambda t: t.replace("beta = [0.2, 0.4]", "beta = [0.2, -1]"), r"configuration 1 \(beta=-1\): beta"),
        (lambda t: t.replace("beta = [0.2, 0.4]", "seed = [1, 2]"), "sets each trial's name, out, seed"),
        (lambda t: t.replace("ppo.n_epochs = 1", "ppo.epochs = 1"), "ppo.epochs: not a PPO argument"),
        (lambda t: t + "\n[[configs]]\nbeta = 0.1\n", "either"),
        (
            lambda t: t.replace("seeds = [5000, 5001]", 'seeds = [5000]\nmetric = "speed"'),
            "validation.metric",
        ),
        (
            lambda t: t.replace("seeds = [5000, 5001]", 'seeds = [5000]\nbaseline = "apf"'),
            "validation.baseline",
        ),
        (lambda t: t.replace("max_failures = 1", "max_failures = -1"), "resources.max_failures"),
        (lambda t: t.replace("max_concurrent = 2", "gpus = 1"), r"unknown key\(s\) resources\.gpus"),
        (lambda t: t.replace('name = "tiny"', ""), "missing 'name'"),
        (lambda t: t.replace("[set]", "[set"), "not valid TOML"),
    ],
)
def test_a_bad_sweep_file_is_refused_before_ray_starts(tmp_path, edit, message):
    path = _sweep_file(tmp_path, edit(TINY))
    with pytest.raises(ValueError, match=message):
        load_sweep(path)
    assert not ray.is_initialized()
    assert not (tmp_path / "out").exists()


def test_a_sweep_file_gives_its_grid_and_a_list_of_configurations(tmp_path):
    grid = TINY.replace("beta = [0.2, 0.4]", "beta = [0.2, 0.4]\nppo.learning_rate = [1e-4, 3e-4]")
    sweep = load_sweep(_sweep_file(tmp_path, grid))
    assert [t.name for t in sweep.trials] == ["c0-seed0", "c1-seed0", "c2-seed0", "c3-seed0"]
    assert [(t.config["beta"], t.config["ppo"]["learning_rate"]) for t in sweep.trials] == [
        (0.2, 1e-4), (0.2, 3e-4), (0.4, 1e-4), (0.4, 3e-4)
    ]  # fmt: skip
    assert all(t.config["ppo"]["n_steps"] == 64 and t.config["total_timesteps"] == 8192 for t in sweep.trials)
    assert {t.config["out"] for t in sweep.trials} == {
        str(tmp_path / "out" / "trials" / t.name) for t in sweep.trials
    }
    listed = TINY.replace("[grid]\nbeta = [0.2, 0.4]", '[[configs]]\nbeta = 0.1\n[[configs]]\nmode = "plain"')
    sweep = load_sweep(_sweep_file(tmp_path, listed, name="listed.toml"))
    assert [(t.label, t.config["beta"], t.config["mode"]) for t in sweep.trials] == [
        ("beta=0.1", 0.1, "residual"), ("mode=plain", 0.3, "plain")
    ]  # fmt: skip


def test_a_sweep_names_the_baseline_its_candidates_are_scored_against(tmp_path):
    default = load_sweep(_sweep_file(tmp_path))
    assert default.baseline == "reference" and "baseline" not in default.identity()["validation"]
    named = TINY.replace("seeds = [5000, 5001]", 'seeds = [5000, 5001]\nbaseline = "predictor"')
    sweep = load_sweep(_sweep_file(tmp_path, named, name="named.toml"))
    assert sweep.baseline == "predictor" and sweep.identity()["validation"]["baseline"] == "predictor"
    shipped = load_sweep(ROOT / "training" / "configs" / "study" / "residual_acoustic_neutral.toml")
    assert shipped.baseline == "predictor"


def test_an_output_directory_belongs_to_one_sweep(tmp_path):
    first = load_sweep(_sweep_file(tmp_path))
    (first.out).mkdir()
    (first.out / "sweep.json").write_text(json.dumps(first.identity()))
    before = sorted(p.name for p in first.out.iterdir())
    other = load_sweep(_sweep_file(tmp_path, TINY.replace("[0.2, 0.4]", "[0.3]"), name="other.toml"))
    with pytest.raises(ValueError, match="holds another sweep"):
        run_sweep(other, progress=False)
    with pytest.raises(ValueError, match="pass --resume"):
        run_sweep(first, progress=False)
    assert sorted(p.name for p in first.out.iterdir() if not p.name.startswith(".")) == before
    elsewhere = load_sweep(_sweep_file(tmp_path, name="elsewhere.toml", out="plain_dir"))
    with pytest.raises(ValueError, match="no sweep to resume"):
        run_sweep(elsewhere, resume=True, progress=False)
    assert not elsewhere.out.exists()
    elsewhere.out.mkdir()
    (elsewhere.out / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a sweep's directory"):
        run_sweep(elsewhere, progress=False)
    assert sorted(p.name for p in elsewhere.out.iterdir() if not p.name.startswith(".")) == ["notes.txt"]
    assert not ray.is_initialized()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_address_is_a_clear_error_within_seconds(monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    address = f"127.0.0.1:{_free_port()}"
    start = time.monotonic()
    with pytest.raises(ClusterUnreachable, match=f"no Ray cluster answers at {address}"):
        connect(address)
    assert time.monotonic() - start < CONNECT_TIMEOUT + 5
    with pytest.raises(ValueError, match="expected HOST:PORT"):
        connect("localhost")
    assert not ray.is_initialized()
    from auv_env.cli import main

    assert main(["evaluate", "--workers", "1", "--address", address, "--seeds", "1", "--quiet"]) == 2


# ---- sweeps on Ray ------------------------------------------------------------------------------


def _wait_for(path: Path, pattern: str, timeout: float = 120) -> Path:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        found = sorted(path.glob(pattern))
        if found:
            return found[0]
        time.sleep(0.2)
    raise AssertionError(f"nothing matched {path / pattern} within {timeout} s")


def _kill_after_first_checkpoint(trial_dir: Path) -> None:
    _wait_for(trial_dir / "checkpoints", "*.state.pkl")
    os.kill(int((trial_dir / "worker.pid").read_text()), signal.SIGKILL)


@pytest.mark.slow
def test_a_trial_whose_worker_dies_is_retried_from_its_checkpoint_and_a_sweep_resumes(tmp_path):
    from training.sweep import run_trial

    path = _sweep_file(tmp_path)
    sweep = load_sweep(path)
    proc = _cli("sweep", "--config", str(path), "--quiet")
    _kill_after_first_checkpoint(sweep.out / "trials" / "c0-seed0")
    code, out, err = _finish(proc)
    assert code == 0, err
    rows = _rows(sweep.out)
    assert [rows[t]["status"] for t in ("c0-seed0", "c1-seed0")] == ["ok", "ok"]
    assert [rows[t]["attempts"] for t in ("c0-seed0", "c1-seed0")] == ["2", "1"]
    best = json.loads((sweep.out / "best.json").read_text())
    assert best["beta=0.2"]["model"] == str(sweep.out / "trials" / "c0-seed0" / "model.zip")
    assert "| c0-seed0 | beta=0.2 | 0 | ok | 2 |" in (sweep.out / "results.md").read_text()

    # the killed trial continued exactly: an uninterrupted run of its config scores the same
    again = sweep.trials[0].config | {"out": str(tmp_path / "uninterrupted")}
    spec = {"trial": "again", "config": again, "scenarios": sweep.scenarios, "seeds": sweep.validation_seeds,
            "metric": sweep.metric, "cpus": 1}  # fmt: skip
    uninterrupted = run_trial(spec)
    assert float(rows["c0-seed0"]["score"]) == pytest.approx(
        uninterrupted["validation"][sweep.scenarios[0]]["rms_formation_error"], rel=0, abs=0
    )

    # a finished sweep resumes to the same table, with no trial run again
    code, out, err = _finish(_cli("sweep", "--config", str(path), "--resume", "--quiet"))
    assert code == 0, err
    again_rows = _rows(sweep.out)
    assert [again_rows[t]["attempts"] for t in ("c0-seed0", "c1-seed0")] == ["2", "1"]
    assert {t: r["score"] for t, r in again_rows.items()} == {t: r["score"] for t, r in rows.items()}


@pytest.mark.slow
def test_a_trial_that_fails_for_good_is_reported_and_the_sweep_goes_on(tmp_path):
    path = _sweep_file(tmp_path, TINY.replace("max_failures = 1", "max_failures = 0"))
    sweep = load_sweep(path)
    proc = _cli("sweep", "--config", str(path), "--quiet")
    _kill_after_first_checkpoint(sweep.out / "trials" / "c0-seed0")
    code, out, err = _finish(proc)
    assert code == 1, err
    rows = _rows(sweep.out)
    assert rows["c0-seed0"]["status"] == "failed" and rows["c0-seed0"]["error"]
    assert rows["c0-seed0"]["score"] == "nan" and rows["c0-seed0"]["model"] == ""
    assert rows["c1-seed0"]["status"] == "ok"
    best = json.loads((sweep.out / "best.json").read_text())
    assert best["beta=0.2"] == {"seeds": 1, "finished": 0, "failed": 1}
    assert "failed" in (sweep.out / "results.md").read_text()

    # --resume runs the failed trial again, from its checkpoint, and completes the table
    code, out, err = _finish(_cli("sweep", "--config", str(path), "--resume", "--quiet"))
    assert code == 0, err
    rows = _rows(sweep.out)
    assert rows["c0-seed0"]["status"] == "ok" and rows["c0-seed0"]["attempts"] == "2"


# ---- a real cluster -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def two_nodes():
    """A 2-node Ray cluster on this machine (one CPU each), shut down afterwards."""
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        yield cluster.address
    finally:
        cluster.shutdown()


@pytest.mark.slow
def test_evaluation_on_two_nodes_equals_the_serial_one_bit_for_bit(tmp_path, two_nodes):
    from training.evaluate import evaluate, write_table

    policies = ["reference", f"residual:{MODEL}"]
    scenarios = ["multi_obstacle_disturbed", "formation_disturbed"]
    write_table(evaluate(policies, scenarios, [1000, 1001, 1002], progress=False), tmp_path / "serial")
    args = ["evaluate", "--policies", *policies, "--scenarios", *scenarios, "--seeds", "3",
            "--first-seed", "1000", "--quiet"]  # fmt: skip
    code, out, err = _finish(
        _cli(*args, "--workers", "2", "--address", two_nodes, "--out", str(tmp_path / "ray"))
    )
    assert code == 0, err
    assert (tmp_path / "ray" / "evaluation.csv").read_bytes() == (
        tmp_path / "serial" / "evaluation.csv"
    ).read_bytes()


@pytest.mark.slow
def test_a_sweep_runs_on_both_nodes_of_a_cluster(tmp_path, two_nodes):
    path = _sweep_file(tmp_path, TINY.replace("total_timesteps = 8192", "total_timesteps = 1024"))
    code, out, err = _finish(_cli("sweep", "--config", str(path), "--address", two_nodes, "--quiet"))
    assert code == 0, err
    assert f"the Ray cluster at {two_nodes}" in out
    results = [json.loads(p.read_text()) for p in sorted((tmp_path / "out" / "trials").glob("*/result.json"))]
    assert len(results) == 2
    assert len({r["node"] for r in results}) == 2  # one CPU per node, two trials at once


def test_the_shipped_sweep_config_loads():
    sweep = load_sweep(ROOT / "training" / "configs" / "sweep.toml")
    assert [t.name for t in sweep.trials] == ["c0-seed0", "c0-seed1", "c1-seed0", "c1-seed1"]
    assert {t.config["beta"] for t in sweep.trials} == {0.15, 0.3}
    assert all(t.config["scenario"] == "multi_obstacle_disturbed" for t in sweep.trials)
    assert not set(sweep.validation_seeds) & {t.seed for t in sweep.trials}


def test_a_trial_can_keep_its_best_checkpoint_on_validation(tmp_path):
    """select = "checkpoint": every checkpoint and the final model are scored on the validation seeds;
    the trial keeps the one with the fewest collisions, then the lowest error relative to the
    reference's (computed against the reference on the same seeds)."""
    from training.evaluate import evaluate
    from training.sweep import RELATIVE, run_trial
    from training.train import load_config

    config = load_config(RESIDUAL, {"total_timesteps": 3072, "n_episodes": 2, "checkpoint_every": 1024,
                                    "ppo": {"n_steps": 64, "batch_size": 128, "n_epochs": 1}, "name": "model",
                                    "out": str(tmp_path / "trial")})  # fmt: skip
    spec = {"trial": "t", "config": config, "scenarios": ["multi_obstacle_disturbed"], "seeds": [5000, 5001],
            "metric": RELATIVE, "select": "checkpoint", "cpus": 1}  # fmt: skip
    result = run_trial(spec)
    candidates = result["candidates"]
    assert len(candidates) == 3 and result["final_model"] in candidates  # 2 checkpoints + the final model
    ranked = min(candidates, key=lambda c: (candidates[c]["collisions"], candidates[c]["score"]))
    assert result["model"] == ranked
    reference = evaluate(["reference"], spec["scenarios"], spec["seeds"], progress=False)[0]
    chosen = evaluate([f"residual:{ranked}"], spec["scenarios"], spec["seeds"], progress=False)[0]
    assert candidates[ranked]["score"] == pytest.approx(
        chosen["rms_formation_error"] / reference["rms_formation_error"], rel=1e-12
    )


def test_ship_copies_every_seeds_kept_checkpoint_with_its_record(tmp_path):
    import csv

    from training.checkpoint import read_metadata
    from training.shipping import ship
    from training.sweep import RELATIVE, run_trial
    from training.train import load_config

    sweep = tmp_path / "sweep"
    rows = []
    for seed in (0, 1):
        config = load_config(
            RESIDUAL,
            {
                "total_timesteps": 2048,
                "n_episodes": 2,
                "checkpoint_every": 1024,
                "ppo": {"n_steps": 64, "batch_size": 128, "n_epochs": 1},
                "name": "model",
                "seed": seed,
                "out": str(sweep / "trials" / f"c0-seed{seed}"),
            },
        )
        run_trial(
            {
                "trial": f"c0-seed{seed}",
                "config": config,
                "scenarios": ["formation_disturbed"],
                "seeds": [5000],
                "metric": RELATIVE,
                "select": "checkpoint",
                "cpus": 1,
            }
        )
        rows.append({"trial": f"c0-seed{seed}", "configuration": "base", "seed": seed, "status": "ok"})
    with open(sweep / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    shipped = ship(sweep, tmp_path / "models")
    assert [s["seed"] for s in shipped] == [0, 1]
    for s in shipped:
        model = tmp_path / "models" / s["model"]
        kept = json.loads((sweep / "trials" / f"c0-seed{s['seed']}" / "result.json").read_text())["model"]
        assert model.read_bytes() == Path(kept).read_bytes() and model.with_suffix(".toml").is_file()
        assert s["timesteps"] == read_metadata(model)["timesteps"] and s["run_train_seconds"] > 0
        assert len(s["candidates"]) == 2 and str(s["timesteps"]) in s["candidates"]
    assert (tmp_path / "models" / "selection.md").read_text().count("\n") == 4
    assert json.loads((tmp_path / "models" / "selection.json").read_text())["baseline"] == "reference"
    (sweep / "sweep.json").write_text(json.dumps({"validation": {"baseline": "predictor"}}))
    ship(sweep, tmp_path / "models")  # the baseline the sweep scored against is the one recorded
    assert json.loads((tmp_path / "models" / "selection.json").read_text())["baseline"] == "predictor"
    assert "relative to the predictor's" in (tmp_path / "models" / "selection.md").read_text()
    rows[1]["status"] = "failed"
    with open(sweep / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    with pytest.raises(ValueError, match="did not finish"):
        ship(sweep, tmp_path / "models")


def test_a_checkpoint_that_slows_the_fleet_is_not_kept_for_its_lower_error():
    """Checkpoint selection ranks collisions, then the scenarios where the fleet lost progress (kept
    below 95% of the reference's), then the error: a residual that brakes its fleet has the lowest
    error and is not the one kept."""
    from training.sweep import choose_candidate

    braking = (0, 2, 0.1, "braking.zip", {})
    flying = (0, 0, 0.6, "flying.zip", {})
    colliding = (1, 0, 0.3, "colliding.zip", {})
    assert choose_candidate([braking, flying, colliding])[3] == "flying.zip"
    assert choose_candidate([braking, colliding])[3] == "braking.zip"  # no collision comes first
    assert choose_candidate([(0, 0, 0.6, "a.zip", {}), (0, 0, 0.6, "b.zip", {})])[3] == "a.zip"
