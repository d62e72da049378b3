"""Nothing lost (issue #31): run names that round-trip, a guard that reads the checkpoints' own config,
models of unfinished runs labelled, stale temporaries removed, one model-file reader, TOML that names
its file. Each test failed on the code before its fix."""

from __future__ import annotations

import json
import os
import warnings
import zipfile
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from auv_env.tables import TableError  # noqa: E402
from training.contenders import IncompleteModelWarning, load_contender  # noqa: E402
from training.model_file import ModelFileError, read_metadata  # noqa: E402
from training.train import RunConflict, load_config, train  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "training" / "models" / "residual" / "seed0.zip"
ROLLOUT = 16 * 2 * 3  # n_steps x episodes x AUVs
TINY = {
    "scenario": "formation_disturbed",
    "n_episodes": 2,
    "total_timesteps": 3 * ROLLOUT,
    "checkpoint_every": ROLLOUT,
    "ppo": {"n_steps": 16, "batch_size": 48, "n_epochs": 1},
}


def _tiny(out: Path, **changes) -> dict:
    return load_config(None, {**TINY, "out": str(out), **changes})


def _snapshot(directory: Path) -> dict:
    return {p.relative_to(directory): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """A run named with a dot, killed (as by kill -9) just before its final save: its checkpoints at
    one and two rollouts, TensorBoard logs up to the third, no final model."""
    out = tmp_path_factory.mktemp("killed")
    model = train(_tiny(out, name="exp.1"), progress=False)
    model.unlink()
    model.with_name("exp.1.toml").unlink()
    return out


# ---- 1. a run name with a dot ------------------------------------------------------------------


def test_a_run_name_with_a_dot_keeps_every_checkpoint_and_resumes(killed, tmp_path):
    names = {p.name for p in (killed / "checkpoints").iterdir()}
    assert names == {f"exp.1_{s}_steps.{x}" for s in (ROLLOUT, 2 * ROLLOUT) for x in ("state.pkl", "zip")}
    out = tmp_path / "run"
    train(_tiny(out, name="exp.2", total_timesteps=2 * ROLLOUT), progress=False)
    resumed = train(resume=_copy(killed, out) / "exp.1", progress=False)  # one out, two dotted runs
    assert resumed == out / "exp.1.zip" and read_metadata(resumed)["complete"] is True
    assert read_metadata(out / "exp.2.zip")["config"]["name"] == "exp.2"
    assert load_contender(f"residual:{out / 'exp.1'}").name == "residual:exp.1"  # not exp.zip


@pytest.mark.parametrize("name", ["x.zip", "x.toml", "checkpoints", "tensorboard", "x.state.pkl"])
def test_run_names_that_cannot_be_resumed_are_refused(name):
    with pytest.raises(TableError, match=r"name: expected a non-empty file name .* not end in \.zip"):
        load_config(None, {"name": name})


# ---- 2. a fresh run and a killed run's checkpoints ----------------------------------------------


def test_a_fresh_run_with_another_config_keeps_a_killed_runs_checkpoints(killed, tmp_path):
    out = _copy(killed, tmp_path / "run")
    before = _snapshot(out)
    with pytest.raises(RunConflict, match=r"holds 4 checkpoint file\(s\) of run 'exp.1' .*ppo.learning_rate"):
        train(_tiny(out, name="exp.1", ppo={**TINY["ppo"], "learning_rate": 1e-4}), progress=False)
    with pytest.raises(TableError, match=r"seed: expected an integer in \[0, 4294967295\]"):
        train(_tiny(out, name="exp.1", seed=2**32), progress=False)
    # even with --overwrite, a config that fails while the run is built deletes nothing
    with pytest.raises(ValueError, match="need a generated scenario"):
        train(_tiny(out, name="exp.1", random_field={"spacing": 5.0}), progress=False, overwrite=True)
    after = _snapshot(out)
    assert {k: v for k, v in after.items() if k.name != ".exp.1.lock"} == {
        k: v for k, v in before.items() if k.name != ".exp.1.lock"
    }


def test_the_cli_names_the_checkpoints_and_the_keys_and_the_way_on(killed, tmp_path, capsys):
    from auv_env.cli import main

    out = _copy(killed, tmp_path / "run")
    argv = ["train", "--quiet", "--set", f"out={out}", "--set", "name=exp.1", "--set", "beta=0.25"]
    argv += [f"--set={k}={v}" for k, v in TINY.items() if k != "ppo"]
    argv += [f"--set=ppo.{k}={v}" for k, v in TINY["ppo"].items()]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exp.1_96_steps.zip .. exp.1_192_steps.zip" in err
    assert "beta: 0.5 there, 0.25 now" in err and f"--resume {out / 'exp.1'}" in err and "--overwrite" in err


# ---- 3. a model of an unfinished run -------------------------------------------------------------


def test_a_model_of_an_unfinished_run_is_labelled_and_warned_about(killed, tmp_path, capsys):
    from auv_env.cli import main

    cut = tmp_path / "exp.1.zip"  # what Ctrl-C (or an old killed run) leaves as the final model
    cut.write_bytes((killed / "checkpoints" / f"exp.1_{ROLLOUT}_steps.zip").read_bytes())
    with pytest.warns(IncompleteModelWarning, match=f"{cut} is from a run that did not finish"):
        factory = load_contender(f"residual:{cut}")
    assert factory.name == f"residual:exp.1 (incomplete: {ROLLOUT} of {3 * ROLLOUT} timesteps)"
    argv = ["evaluate", "--policies", f"residual:{cut}", "--scenarios", "formation_disturbed",
            "--seeds", "1", "--first-seed", "0", "--out", str(tmp_path / "e"), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert f"auv-env evaluate: warning: {cut} is from a run that did not finish" in err
    assert "incomplete" in (tmp_path / "e" / "evaluation.csv").read_text()
    # checkpoints and shipped selections are partial on purpose: no warning, no label
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert (
            load_contender(f"residual:{killed / 'checkpoints' / 'exp.1_96_steps.zip'}").name
            == "residual:exp.1_96_steps"
        )
        assert load_contender(f"residual:{SHIPPED}").name == "residual:seed0"


# ---- 5. a resumed sweep trial's cost -------------------------------------------------------------


def test_a_resumed_trials_seconds_cover_every_attempt(killed, tmp_path):
    from training.sweep import run_trial

    trial = tmp_path / "trial"
    trial.mkdir()
    (trial / "checkpoints").mkdir()
    for p in (killed / "checkpoints").iterdir():  # the first attempt, killed after its checkpoints
        (trial / "checkpoints" / p.name.replace("exp.1", "model")).write_bytes(p.read_bytes())
    earlier = read_metadata(trial / "checkpoints" / f"model_{2 * ROLLOUT}_steps.zip")["train_seconds"]
    config = _tiny(trial, name="model")
    spec = {"trial": "t", "config": config, "scenarios": ["formation_disturbed"], "seeds": [0],
            "metric": "rms_formation_error", "cpus": 1}  # fmt: skip
    result = run_trial(spec)
    meta = read_metadata(trial / "model.zip")
    assert result["train_seconds"] == meta["train_seconds"] > earlier
    assert result["timesteps_per_second"] == meta["timesteps_per_second"]


# ---- 6. stale temporaries, bounds, a stripped model, TensorBoard ----------------------------------


def test_a_resume_removes_its_stale_temporaries_and_logs_each_step_once(killed, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = _copy(killed, tmp_path / "run")
    ours = [out / ".exp.1.zip.k2j_9xab.tmp", out / "checkpoints" / ".exp.1_288_steps.state.pkl.abcdefgh.tmp"]
    theirs = [out / ".exp.2.zip.k2j_9xab.tmp", out / "notes.tmp", out / "checkpoints" / ".exp.1.zip.tmp"]
    for p in ours + theirs:
        p.write_bytes(b"half a model")
    train(resume=out / "exp.1", progress=False)
    assert not any(p.exists() for p in ours) and all(p.exists() for p in theirs)
    logs = EventAccumulator(str(out / "tensorboard" / "exp.1_1"))
    logs.Reload()
    tags = logs.Tags()["scalars"]
    assert "env/formation_error" in tags
    for tag in tags:
        steps = [e.step for e in logs.Scalars(tag)]
        assert len(steps) == len(set(steps)), (tag, steps)


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"beta": 1e300}, r"beta: expected a number in \(0, 100\]"),
        ({"policy": {"log_std_init": 1e30}}, r"policy.log_std_init: expected a number in \[-20, 5\]"),
    ],
)
def test_values_past_their_bounds_are_refused(changes, match):
    with pytest.raises(TableError, match=match):
        load_config(None, changes)


def _rewritten(tmp_path: Path, name: str, change) -> Path:
    """A copy of a shipped model with ``change(members)`` applied to its members (a dict)."""
    with zipfile.ZipFile(SHIPPED) as src:
        members = {m: src.read(m) for m in src.namelist()}
    change(members)
    path = tmp_path / name
    with zipfile.ZipFile(path, "w") as dst:
        for member, data in members.items():
            dst.writestr(member, data)
    return path


def _meta(edit):
    def change(members):
        members["auv_env.json"] = json.dumps(edit(json.loads(members["auv_env.json"]))).encode()

    return change


# ---- 7. corrupt model files -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda t: _cut(t), r"cut.zip: truncated or not an SB3 model"),
        (lambda t: _rewritten(t, "j.zip", lambda m: m.update({"auv_env.json": b"{mode: 1"})),
         r"j.zip \(member auv_env.json\): not valid JSON"),
        (lambda t: _rewritten(t, "d.zip", lambda m: m.update({"data": b"{]"})),
         r"d.zip \(member data\): not valid JSON"),
        (lambda t: _rewritten(t, "p.zip", lambda m: m.update({"policy.pth": os.urandom(2000)})),
         r"p.zip \(member policy.pth\): not a torch archive of weights"),
        (lambda t: _rewritten(t, "l.zip", lambda m: m.update({"auv_env.json": b"[1, 2]"})),
         r"l.zip \(member auv_env.json\): expected a JSON object, got a list"),
        (lambda t: _rewritten(t, "s.zip", _meta(lambda d: {k: v for k, v in d.items() if k != "residual"})),
         r"s.zip \(member auv_env.json\): its residual spec cannot be read: no 'residual' table"),
    ],
)  # fmt: skip
def test_a_corrupt_model_is_one_typed_line_naming_the_file_and_the_part(make, match, tmp_path):
    path = make(tmp_path)
    before = path.read_bytes()
    with pytest.raises(ModelFileError, match=match) as caught:
        load_contender(f"residual:{path}")
    assert "\n" not in str(caught.value) and str(path) in str(caught.value)
    assert path.read_bytes() == before


def _cut(tmp_path: Path) -> Path:
    """The model cut just after its last torch archive: the outer zip's directory is lost, and zipfile
    finds that archive's instead (what the old reader took for a model without metadata)."""
    with zipfile.ZipFile(SHIPPED) as archive:
        members = archive.infolist()
    last = max(k for k, m in enumerate(members) if m.filename.endswith(".pth"))
    path = tmp_path / "cut.zip"
    path.write_bytes(SHIPPED.read_bytes()[: members[last + 1].header_offset])
    with zipfile.ZipFile(path) as inner:
        assert "data" not in inner.namelist()
    return path


def test_a_corrupt_checkpoint_is_refused_by_resume_naming_it(killed, tmp_path):
    out = _copy(killed, tmp_path / "run")
    state = out / "checkpoints" / f"exp.1_{2 * ROLLOUT}_steps.state.pkl"
    state.write_bytes(b"garbage" * 10)
    with pytest.raises(ModelFileError, match=f"{state}: the checkpoint's training state cannot be read"):
        train(resume=out / "exp.1", progress=False)


def _copy(source: Path, target: Path) -> Path:
    for p in source.rglob("*"):
        if p.is_file() and not p.name.endswith(".lock"):
            (target / p.relative_to(source)).parent.mkdir(parents=True, exist_ok=True)
            (target / p.relative_to(source)).write_bytes(p.read_bytes())
    return target


# ---- 8. TOML files and the command line ------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (b"a = " + b"[" * 5000 + b"]" * 5000, "nested too deeply"),
        (b'name = "r\xe9sidual"\n', "not UTF-8"),
    ],
)
@pytest.mark.parametrize("command", ["train", "sweep", "simulate"])
def test_a_bad_toml_file_is_one_line_naming_it(command, text, match, tmp_path, capsys):
    from auv_env.cli import main

    path = tmp_path / "bad.toml"
    path.write_bytes(text)
    argv = ["simulate", str(path), "--quiet"] if command == "simulate" else [command, "--config", str(path)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and match in err, err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["simulate", "random_field", "--seed", "-1"], "--seed must be an integer >= 0, got -1"),
        (["simulate", "formation", "--policy", "os:system"], "'os:system': os.system(scenario) failed"),
        (["simulate", "formation", "--policy", "math:pi"], "'math:pi': math.pi is not callable"),
        (["simulate", "formation", "--policy", "math:floor"], "'math:floor': math.floor(scenario) failed"),
        (["simulate", "formation", "--policy", "builtins:repr"], "repr(scenario) returned a str, not"),
    ],
)  # fmt: skip
def test_bad_simulate_input_names_the_option(argv, message, capsys, tmp_path, monkeypatch):
    from auv_env.cli import main

    monkeypatch.chdir(tmp_path)
    assert main([*argv, "--quiet", "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    ("limit", "named"),
    [
        (60, "tensorboard/residual_1 (the TensorBoard log)"),
        (20_000, f"checkpoints/residual_{ROLLOUT}_steps.zip"),
    ],
)
def test_a_full_disk_during_training_is_one_line_naming_the_file(limit, named, tmp_path):
    import subprocess
    import sys
    import textwrap

    # a file-size limit makes every write past it fail as a full disk would (EFBIG instead of ENOSPC);
    # the env is built first, so that numba's cache is written before the limit
    code = textwrap.dedent(f"""
        import resource, signal, sys
        from training.train import load_config, make_venv
        make_venv(load_config(None, {{"scenario": "formation_disturbed", "n_episodes": 2}})).reset()
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit}))
        from auv_env.cli import main
        sets = ["out={tmp_path}", "scenario=formation_disturbed", "n_episodes=2", "total_timesteps=192",
                "checkpoint_every=96", "ppo.n_steps=16", "ppo.batch_size=48"]
        sys.exit(main(["train", "--quiet", *(f"--set={{s}}" for s in sets)]))
    """)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 1, p.stderr
    assert p.stderr.count("\n") == 1 and "Traceback" not in p.stderr, p.stderr
    assert f"auv-env train: error: cannot write or read {tmp_path / named}: File too large" in p.stderr, (
        p.stderr
    )


def test_an_output_set_that_fails_midway_keeps_the_previous_set_whole(tmp_path):
    import errno

    from auv_env.io import output_set

    out = tmp_path / "out"
    out.mkdir()
    (out / "a.png").write_bytes(b"old a")
    (out / "metrics.json").write_text("old")
    names = ["a.png", "b.png", "metrics.json"]
    with pytest.raises(OSError) as err:
        with output_set(out, names, last="metrics.json", kind="simulate") as stage:
            (stage / "a.png").write_bytes(b"new a")
            raise OSError(errno.ENOSPC, "No space left on device", str(stage / "metrics.json"))
    assert str(out / "metrics.json") in str(err.value)  # the file as it would be in out, not the stage
    assert (out / "a.png").read_bytes() == b"old a" and (out / "metrics.json").read_text() == "old"
    assert not list(out.glob(".simulate-*.tmp"))
    (out / "b.png").write_bytes(b"from the old set")
    with output_set(out, names, last="metrics.json", kind="simulate") as stage:
        (stage / "a.png").write_bytes(b"new a")
        (stage / "metrics.json").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["a.png", "metrics.json"]  # b.png was the old set's
    assert (out / "a.png").read_bytes() == b"new a"
