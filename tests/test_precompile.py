"""The first run's helper process (auv_env.precompile): it compiles exactly the signatures the main job
then loads, and it runs only where it can help."""

import json
import os
import subprocess
import sys

import pytest

from auv_env import cli, precompile

# The main job in its own process, serial, on the cache the helper filled: which of the helper's kernels
# it loaded (hits) and which it compiled anyway (misses).
JOB = """
import json, sys
from auv_env.cli import main
from auv_env.dynamics import rigid_body
from auv_env.env import step
from auv_env import metrics
main(["simulate", "multi_obstacle", "--out", sys.argv[1], "--quiet", "--no-figures"])
kernels = {
    "the env's step (RKMK4 inside)": step._step_serial,
    "twins' rkmk4": rigid_body._rkmk4_where,
    "fleet errors": metrics._fleet_errors_loop,
}
counts = {k: [sum(d._cache_hits.values()), sum(d._cache_misses.values())] for k, d in kernels.items()}
print(json.dumps(counts))
"""


@pytest.mark.slow
def test_the_helper_compiles_what_the_main_job_loads(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "AUV_ENV_THREADS": "1"}
    env["AUV_ENV_COMPILE_HELPER"] = "0"
    subprocess.run([sys.executable, "-m", "auv_env.precompile", "multi_obstacle"], env=env, check=True)
    out = subprocess.run(
        [sys.executable, "-c", JOB, str(tmp_path / "run")], env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    counts = json.loads(out.stdout.strip().splitlines()[-1])
    for name, (hits, misses) in counts.items():
        assert (hits, misses) != (0, 0), f"the main job never called {name}"
        assert misses == 0, f"the main job compiled {name} again: the helper compiled another signature"


def test_the_helper_stays_off_where_it_cannot_help(monkeypatch):
    started = []
    monkeypatch.setattr(precompile.subprocess, "Popen", lambda *a, **k: started.append(a))
    monkeypatch.setattr(precompile, "_cold", lambda: True)
    monkeypatch.setattr(precompile.os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    for threads, switch in (("1", None), (None, "0")):
        for name, value in ((precompile.ENV_VAR, switch), ("AUV_ENV_THREADS", threads)):
            if value is None:
                monkeypatch.delenv(name, raising=False)
            else:
                monkeypatch.setenv(name, value)
        assert precompile.start_helper("multi_obstacle") is None
    monkeypatch.setattr(precompile.os, "sched_getaffinity", lambda pid: {0}, raising=False)
    monkeypatch.delenv(precompile.ENV_VAR, raising=False)
    assert precompile.start_helper("multi_obstacle") is None  # one core: nothing to run it on
    monkeypatch.setattr(precompile, "_cold", lambda: False)
    monkeypatch.setattr(precompile.os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    assert precompile.start_helper("multi_obstacle") is None  # cached: nothing to compile
    assert started == []


def test_the_helper_gets_the_jobs_scenario_and_one_thread(monkeypatch):
    calls = []

    class Process:
        def __init__(self, args, env, **kw):
            calls.append((args, env))

        def poll(self):
            return None

        def terminate(self):
            calls.append("terminated")

        def wait(self):
            calls.append("waited")

    monkeypatch.setattr(precompile.subprocess, "Popen", Process)
    monkeypatch.setattr(precompile, "_cold", lambda: True)
    monkeypatch.setattr(precompile.os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    monkeypatch.delenv(precompile.ENV_VAR, raising=False)
    monkeypatch.delenv("AUV_ENV_THREADS", raising=False)
    helper = precompile.start_helper("my.toml", ["n_auvs=4"], seed=3)
    args, env = calls[0]
    assert args[1:] == ["-m", "auv_env.precompile", "my.toml", "--seed", "3", "--set", "n_auvs=4"]
    assert env["AUV_ENV_THREADS"] == "1"
    helper.stop()
    assert calls[1:] == ["terminated", "waited"]


def test_the_cli_stops_the_helper_when_the_job_fails(monkeypatch, tmp_path):
    stopped = []

    class Helper:
        def stop(self):
            stopped.append(True)

    monkeypatch.setattr(precompile, "start_helper", lambda *a, **k: Helper())
    # refused before the run (the scenario is read first): no helper was started
    code = cli.main(["simulate", str(tmp_path / "missing.toml"), "--out", str(tmp_path), "--quiet"])
    assert code != 0 and stopped == []
    import auv_env.sim

    def diverge(*args, **kwargs):
        raise FloatingPointError("overflow")

    monkeypatch.setattr(auv_env.sim, "simulate", diverge)  # the job fails while the helper runs
    code = cli.main(["simulate", "formation", "--out", str(tmp_path), "--quiet"])
    assert code != 0
    assert stopped == [True]
