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
