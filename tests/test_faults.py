"""Fault injection: forks, threads, a corrupt cache, a full disk, a second run, SIGINT, bad CLI input."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from auv_env.cli import main
from auv_env.io import DirectoryLock, atomic_file, write_json

ROOT = Path(__file__).resolve().parents[1]
STEP_64 = """
import numpy as np, auv_env
from auv_env.env.batched import BatchedFleet
def run(q=None):
    b = BatchedFleet("multi_obstacle", 64)
    b.reset(seeds=0)
    for _ in range(3):
        r = b.step(np.zeros((64, 3, 6)))
    total = float(r.reward.sum())
    if q is not None:
        q.put(total)
    return total
"""


def _python(code: str, env=None, cwd=None, timeout=300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, env=env, cwd=cwd,
        timeout=timeout,
    )  # fmt: skip


def test_a_child_forked_after_parallel_kernels_ran_steps_the_same_batch():
    p = _python(STEP_64 + textwrap.dedent("""
        import multiprocessing as mp, numba
        reference = run()
        assert numba.get_num_threads() > 1 and numba.threading_layer() == "omp", numba.threading_layer()
        ctx = mp.get_context("fork")
        q = ctx.Queue()
        child = ctx.Process(target=run, args=(q,))
        child.start()
        child.join(120)
        assert child.exitcode == 0, child.exitcode
        assert q.get(timeout=5) == reference
        print("ok")
    """), env={"NUMBA_NUM_THREADS": "2"})  # fmt: skip
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr[-2000:]


def test_two_threads_stepping_batches_at_once_under_the_workqueue_layer():
    p = _python(STEP_64 + textwrap.dedent("""
        import threading, numba
        reference = run()
        assert numba.threading_layer() == "workqueue"
        out = []
        threads = [threading.Thread(target=lambda: out.append(run())) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert out == [reference] * 4, out
        print("ok")
    """), env={"NUMBA_THREADING_LAYER": "workqueue", "NUMBA_NUM_THREADS": "2"})  # fmt: skip
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr[-2000:]


@pytest.mark.slow
def test_a_truncated_cache_file_is_recompiled_with_a_warning(tmp_path):
    copy = tmp_path / "repo"
    for part in ("auv_env", "baselines"):
        shutil.copytree(ROOT / part, copy / part, ignore=shutil.ignore_patterns("__pycache__"))
    env = {"PYTHONPATH": str(copy)}
    run = "import auv_env; auv_env.simulate('formation', duration=1.0); print('ran')"
    assert _python(run, env=env, cwd=tmp_path).returncode == 0
    cache = copy / "auv_env" / "env" / "__pycache__"  # the env's step, which simulate runs
    index = next(cache.glob("step._step_serial-*.nbi"))
    data = next(cache.glob("step._step_serial-*.nbc"))
    index.write_bytes(index.read_bytes()[:20])  # a run killed while numba wrote them
    data.write_bytes(data.read_bytes()[:100])
    second = _python(run, env=env, cwd=tmp_path)
    assert second.returncode == 0 and "ran" in second.stdout, second.stderr[-2000:]
    assert "is corrupt" in second.stderr and "recompiling" in second.stderr
    strict = run.replace("import auv_env", "import warnings; warnings.simplefilter('error'); import auv_env")
    third = _python(strict, env=env, cwd=tmp_path)
    assert third.returncode == 0 and "ran" in third.stdout, third.stderr[-2000:]  # rewritten: no warning


# ---- outputs -------------------------------------------------------------------------------------


def test_an_atomic_write_that_fails_keeps_the_previous_file(tmp_path):
    target = tmp_path / "metrics.json"
    write_json(target, {"good": 1.0, "nan": float("nan")})
    assert target.read_text() == '{\n  "good": 1.0,\n  "nan": null\n}\n'  # strict JSON
    with pytest.raises(RuntimeError, match="boom"), atomic_file(target, "w") as f:
        f.write("half")
        raise RuntimeError("boom")
    assert target.read_text().startswith('{\n  "good"')
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]  # no temporary file left


def test_a_full_disk_during_simulate_keeps_the_earlier_outputs(tmp_path):
    out = tmp_path / "run"
    assert main(["simulate", "formation", "--duration", "2", "--quiet", "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    # a file-size limit makes every write past 4 kB fail as a full disk would (EFBIG instead of ENOSPC)
    p = _python(f"""
        import resource, signal, sys
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
        from auv_env.cli import main
        sys.exit(main(["simulate", "formation", "--duration", "3", "--quiet", "--out", {str(out)!r}]))
    """)
    assert p.returncode == 1, p.stderr
    assert p.stderr.count("\n") == 1 and "auv-env simulate: error: cannot write or read" in p.stderr
    assert {q.name: q.read_bytes() for q in out.iterdir()} == before


def test_a_second_run_on_a_locked_directory_is_refused(tmp_path):
    with DirectoryLock(tmp_path, "training run"):
        with pytest.raises(RuntimeError, match=rf"in use by another training run \(pid {os.getpid()}\)"):
            with DirectoryLock(tmp_path, "training run"):
                pass
    with DirectoryLock(tmp_path):  # released
        pass
    with (
        DirectoryLock(tmp_path, "training run", "residual"),
        DirectoryLock(tmp_path, "training run", "plain"),
    ):
        pass  # two runs of different names share a directory: their files never mix


# ---- the command line ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["simulate", "formation", "--set", "name.x.y=1"],
            "--set name.x.y: name is 'formation', not a table",
        ),
        (
            ["simulate", "formation", "--set", "controller.avoidance_plane=[1,2]"],
            "controller.avoidance_plane",
        ),
        (["simulate", "formation", "--duration", "1e308"], "at most 1,000,000 are supported"),
        (["simulate", "formation", "--duration", "1e12"], "at most 1,000,000 are supported"),
        (["simulate", "formation", "--out", "/dev/full/x"], "cannot write or read /dev/full/x"),
        (["train", "--set", "ppo=5"], "ppo: expected a table"),
        (["train", "--set", "ppo={n_steps=0}"], "ppo.n_steps: expected an integer >= 2"),
        (["train", "--set", "checkpoint_every=-10"], "checkpoint_every: expected an integer >= 0"),
        (["train", "--set", "total_timesteps=-5"], "total_timesteps: expected an integer >= 1"),
        (["train", "--set", "total_timesteps=1.5"], "total_timesteps: expected an integer >= 1"),
        (["train", "--set", "name="], "name: expected a non-empty file name"),
        (["train", "--config", "missing.toml"], "training config 'missing.toml' does not exist"),
        (["train", "--resume", "nowhere"], "no complete checkpoint to resume from"),
        (["evaluate", "--seeds", "0"], "--seeds must be in [1, 20] (the study's test seeds), got 0"),
        (["evaluate", "--seeds", "0", "--first-seed", "5"], "--seeds must be >= 1"),
    ],
)
def test_cli_errors_are_one_line_naming_what_to_change(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main([*argv, "--quiet"] if argv[0] != "evaluate" else argv) != 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert message in err, err
    assert not list(Path(tmp_path).glob("runs/**/*.zip"))


def test_debug_shows_the_traceback():
    with pytest.raises(ValueError, match="not a table"):
        main(["simulate", "formation", "--set", "name.x.y=1", "--debug"])


# ---- models and resuming ---------------------------------------------------------------------------


def test_models_carry_their_metadata_and_refuse_the_wrong_kind(tmp_path):
    pytest.importorskip("stable_baselines3")
    from training.checkpoint import read_metadata
    from training.contenders import load_contender

    plain = ROOT / "training" / "models" / "plain_field" / "seed0.zip"
    with pytest.raises(ValueError, match="trained with mode = 'plain': evaluate it as ppo:"):
        load_contender(f"residual:{plain}")
    bare = tmp_path / "bare.zip"  # SB3's members only, no .toml beside: no silent default beta
    with zipfile.ZipFile(plain) as src, zipfile.ZipFile(bare, "w") as dst:
        for member in src.namelist():
            if member != "auv_env.json":
                dst.writestr(member, src.read(member))
    with pytest.raises(ValueError, match="carries no training metadata"):
        load_contender(f"ppo:{bare}")
    assert read_metadata(ROOT / "training" / "models" / "residual_robust" / "seed0.zip")["beta"] == 0.3
    broken = tmp_path / "broken.zip"
    broken.write_bytes(b"")  # what a kill during an in-place write used to leave
    with pytest.raises(ValueError, match="not a model file"):
        load_contender(f"ppo:{broken}")


@pytest.mark.slow
def test_sigint_then_resume_equals_the_uninterrupted_run(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    from training.checkpoint import read_metadata
    from training.train import Interrupted, load_config, train

    n = 2 * 3  # environments
    base = {
        "scenario": "formation_disturbed",
        "n_episodes": 2,
        "total_timesteps": 16 * n * 6,
        "name": "r",
        "checkpoint_every": 16 * n * 2,
        "ppo": {"n_steps": 16, "batch_size": 48, "n_epochs": 2},
    }
    whole = train(load_config(None, {**base, "out": str(tmp_path / "whole")}), progress=False)

    class CtrlC(BaseCallback):  # a real SIGINT in the middle of the fourth rollout
        def _on_step(self):
            if self.num_timesteps == 16 * n * 3 + 5 * n:
                os.kill(os.getpid(), signal.SIGINT)
            return True

    with pytest.raises(Interrupted, match="resume with auv-env train --resume"):
        train(load_config(None, {**base, "out": str(tmp_path / "cut")}), progress=False, callbacks=[CtrlC()])
    cut = tmp_path / "cut" / "r.zip"
    assert read_metadata(cut)["complete"] is False and read_metadata(cut)["timesteps"] == 16 * n * 4
    # a checkpoint whose state was never written (killed mid-write) is skipped
    (tmp_path / "cut" / "checkpoints" / "r_999999_steps.zip").write_bytes(b"")
    resumed = train(resume=tmp_path / "cut", progress=False)
    assert read_metadata(resumed)["complete"] is True
    a, b = PPO.load(whole).policy.state_dict(), PPO.load(resumed).policy.state_dict()
    assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)
    # the test can fail: the first checkpoint's weights differ from the final ones
    first = PPO.load(tmp_path / "whole" / "checkpoints" / f"r_{16 * n * 2}_steps.zip").policy.state_dict()
    assert not all(np.array_equal(a[k].numpy(), first[k].numpy()) for k in a)
    assert zipfile.is_zipfile(resumed)


def test_resume_names_the_run_when_a_directory_holds_several(tmp_path):
    from training.train import _resume_target

    checkpoints = tmp_path / "checkpoints"
    checkpoints.mkdir()
    for name in ("plain", "residual"):
        (checkpoints / f"{name}_6144_steps.zip").write_bytes(b"")
        (checkpoints / f"{name}_6144_steps.state.pkl").write_bytes(b"")
    (checkpoints / "residual_12288_steps.zip").write_bytes(b"")  # no state: killed mid-write, not a run
    with pytest.raises(
        ValueError, match="holds checkpoints of several runs; resume one of .*plain, .*residual"
    ):
        _resume_target(tmp_path)
    assert _resume_target(tmp_path / "residual") == (tmp_path, "residual")
    with pytest.raises(ValueError, match=r"no complete checkpoint to resume from \(run 'other'\)"):
        _resume_target(tmp_path / "other")
