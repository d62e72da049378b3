"""The thread policy (auv_env.threads): applied at import, one option, clear errors."""

import json
import os
import subprocess
import sys

import pytest

from auv_env import threads

PROBE = (
    "import json, auv_env, numba; from auv_env.threads import settings; "
    "print(json.dumps({**settings(), 'omp': __import__('os').environ.get('OMP_WAIT_POLICY')}))"
)


def probe(**env) -> dict:
    unset = ("AUV_ENV_THREADS", "OMP_WAIT_POLICY", "NUMBA_NUM_THREADS")
    base = {k: v for k, v in os.environ.items() if k not in unset}
    out = subprocess.run([sys.executable, "-c", PROBE], env={**base, **env}, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_leaves_the_openmp_wait_policy_to_the_user():
    assert probe()["omp"] is None  # a process-wide policy would slow other OpenMP users (torch)
    assert probe(OMP_WAIT_POLICY="PASSIVE")["omp"] == "PASSIVE"


def test_one_option_sets_the_thread_count():
    import numba

    assert probe(AUV_ENV_THREADS="1")["numba threads"] == 1
    assert probe()["numba threads"] == numba.config.NUMBA_DEFAULT_NUM_THREADS  # unset: all cores
    assert probe(AUV_ENV_THREADS="1")["torch threads"] == 1


@pytest.mark.parametrize("bad", ["0", "-2", "two", "1.5"])
def test_a_bad_thread_count_is_a_clear_error(bad, monkeypatch):
    monkeypatch.setenv(threads.ENV_VAR, bad)
    with pytest.raises(ValueError, match="AUV_ENV_THREADS must be an integer >= 1"):
        threads.thread_count()


def test_training_runs_one_thread_unless_the_option_says_otherwise(monkeypatch):
    torch = pytest.importorskip("torch")
    import numba

    before = (numba.get_num_threads(), torch.get_num_threads())
    monkeypatch.delenv(threads.ENV_VAR, raising=False)
    with threads.for_training() as n:
        assert n == threads.TRAINING_THREADS == 1
        assert numba.get_num_threads() == torch.get_num_threads() == 1
    assert (numba.get_num_threads(), torch.get_num_threads()) == before  # restored
    monkeypatch.setenv(threads.ENV_VAR, str(numba.config.NUMBA_NUM_THREADS))
    with threads.for_training() as n:
        assert n == numba.config.NUMBA_NUM_THREADS == torch.get_num_threads()
    assert (numba.get_num_threads(), torch.get_num_threads()) == before


@pytest.mark.parametrize("faster", ["parallel", "serial"])
def test_the_governor_runs_the_kernels_it_measured_faster_and_keeps_probing(faster, monkeypatch):
    import time

    import numba

    if numba.get_num_threads() < 2:
        pytest.skip("needs two numba threads for parallel kernels")
    monkeypatch.setattr(threads.Governor, "active", property(lambda self: True))
    governor = threads.Governor()
    modes = []
    for _ in range(200):
        with governor.step():
            serial = not threads.acquire_parallel() or (threads.release_parallel() or False)
            modes.append(serial)
            time.sleep(0.0002 if serial == (faster == "serial") else 0.002)
    assert not threads._local.serial  # the choice ends with the step
    chosen = sum(modes[20:]) if faster == "serial" else len(modes[20:]) - sum(modes[20:])
    probes = 180 // threads.Governor.PROBE_EVERY * threads.Governor.PROBE_STEPS
    assert chosen >= 180 - probes - 3  # the faster one, but for the probes of the other
    assert chosen < 180  # it kept measuring the other
    assert governor.summary().startswith("governor: ")


def test_the_governor_is_off_when_the_thread_count_is_set(monkeypatch):
    monkeypatch.setenv(threads.ENV_VAR, "2")
    governor = threads.Governor()
    with governor.step():
        pass
    assert governor.steps == 0 and "inactive" in governor.summary()


def test_the_option_works_when_numba_was_imported_first():
    # numba reads NUMBA_NUM_THREADS at import: setting it afterwards made its next compile refuse to run
    code = (
        "import numba, auv_env, numpy as np; from auv_env.threads import settings; "
        "f = numba.njit(lambda x: x + 1); f(1); print(settings()['numba threads'])"
    )
    base = {k: v for k, v in os.environ.items() if k not in ("AUV_ENV_THREADS", "NUMBA_NUM_THREADS")}
    out = subprocess.run(
        [sys.executable, "-c", code], env={**base, "AUV_ENV_THREADS": "1"}, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "1"


CLIENT = """
import json, logging, sys
logging.basicConfig(level=logging.INFO, stream=sys.stdout, format="LOG %(message)s")
{before}
import numba, numpy as np
from auv_env.env.batched import BatchedFleet
import auv_env
env = auv_env.parallel_env("formation")
{after}
env.reset(seed=0)
fleet = BatchedFleet("multi_obstacle", 64)  # enough episodes for the parallel kernels
fleet.reset(seeds=0)
for _ in range(40):
    fleet.step(np.zeros((64, 3, 6)))
print(json.dumps({{"torch": torch.get_num_threads(), "numba": numba.get_num_threads()}}))
"""


def client(before="import torch", after="", **env) -> tuple[dict, str]:
    """Run an env and a batch beside torch in a fresh process: the thread counts at the end, and the log."""
    pytest.importorskip("torch")
    unset = ("AUV_ENV_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
    base = {k: v for k, v in os.environ.items() if k not in unset}
    code = CLIENT.format(before=before, after=after)
    out = subprocess.run([sys.executable, "-c", code], env={**base, **env}, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.strip().splitlines()
    return json.loads(lines[-1]), "\n".join(line for line in lines if line.startswith("LOG"))


def test_an_env_beside_torch_runs_one_thread_for_torch_and_numba():
    counts, log = client()
    assert counts == {"torch": 1, "numba": 1}  # and the batch's parallel kernels did not raise torch's
    assert "torch shares this process" in log and "AUV_ENV_THREADS" in log


def test_torch_imported_after_the_env_is_settled_at_the_next_reset():
    counts, log = client(before="", after="import torch")
    assert counts == {"torch": 1, "numba": 1}
    assert log.count("torch shares this process") == 1  # once per process


def test_a_chosen_torch_count_is_kept_and_numba_follows_it():
    import numba

    cores = numba.config.NUMBA_NUM_THREADS
    if cores < 2:
        pytest.skip("needs two cores to tell the counts apart")
    # chosen in the environment (as Ray does in its workers): kept
    counts, log = client(OMP_NUM_THREADS=str(cores))
    assert counts == {"torch": cores, "numba": cores} and log == ""
    # chosen in the process: one thread, which numba's parallel kernels no longer reset to numba's
    counts, log = client(before="import torch; torch.set_num_threads(1)")
    assert counts == {"torch": 1, "numba": 1} and log == ""


def test_the_option_sets_torch_also_when_torch_came_first():
    import numba

    n = min(2, numba.config.NUMBA_NUM_THREADS)
    counts, log = client(AUV_ENV_THREADS=str(n))
    assert counts == {"torch": n, "numba": n} and log == ""


def test_without_torch_nothing_is_decided(monkeypatch):
    monkeypatch.setattr(threads, "_torch_decided", False)
    monkeypatch.delitem(sys.modules, "torch", raising=False)
    assert threads.share_with_torch() is None
    assert threads._torch_decided is False  # asked again at the next reset
