"""Ray: joining a cluster (or starting one in-process), thread counts per worker, and evaluation
episodes spread over workers.

With no address (and no ``RAY_ADDRESS``), :func:`connect` starts Ray inside this process on this
machine's cores: nothing to start beforehand. With ``--address HOST:PORT`` it joins the cluster whose
head ``ray start --head`` printed; an address that does not answer is an error within seconds, not a
hang. Every node needs this package installed, and the paths a job writes (models, tables) must be
on a filesystem every node sees.

Each task or trial runs with its CPU share as its thread count (numba and torch, through
``AUV_ENV_THREADS``): Ray packs one task per CPU, and more threads than that would fight over the
cores (README, "Threads").
"""

from __future__ import annotations

import math
import os
import socket
from contextlib import contextmanager
from pathlib import Path

__all__ = [
    "ClusterUnreachable",
    "absolute_policy",
    "absolute_scenario",
    "cluster_cpus",
    "connect",
    "run_episodes",
    "worker_threads",
]

#: Seconds to wait for a cluster's head to answer before giving up.
CONNECT_TIMEOUT = 5.0
#: Episodes per task are chosen so each worker gets about this many tasks (a dead worker's task is
#: retried whole, and the progress bar moves per task).
TASKS_PER_WORKER = 4


class ClusterUnreachable(RuntimeError):
    """``--address`` (or ``RAY_ADDRESS``) names a cluster that does not answer."""


def absolute_scenario(scenario: str) -> str:
    """A scenario a worker finds wherever it starts: a registered name as it is, a file's path made
    absolute (workers do not share the driver's working directory)."""
    from auv_env.world.registry import builtin_scenarios

    if scenario in builtin_scenarios() or not Path(scenario).exists():
        return scenario
    return str(Path(scenario).resolve())


def absolute_policy(spec: str) -> str:
    """``residual:PATH`` and ``ppo:PATH`` with the path made absolute; other specs as they are."""
    kind, sep, path = spec.partition(":")
    if not sep or kind not in ("residual", "ppo"):
        return spec
    return f"{kind}:{Path(path).resolve()}"


def _require_ray():
    try:
        import ray
    except ImportError as err:
        raise RuntimeError(
            'Ray is not installed: pip install torch==2.13.0 && pip install -e ".[ray]"'
        ) from err
    return ray


def _check_reachable(address: str) -> None:
    """Fail fast on an address whose head does not answer (``ray.init`` would retry for a minute)."""
    if address == "auto":
        return  # Ray looks up the cluster started on this machine and fails at once if there is none
    target = address.removeprefix("ray://")
    host, sep, port = target.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"--address {address!r}: expected HOST:PORT (as `ray start --head` prints) or auto")
    try:
        with socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT):
            pass
    except OSError as err:
        raise ClusterUnreachable(
            f"no Ray cluster answers at {address} ({err.strerror or err}); start its head with "
            "`ray start --head --port=6379` or check the address"
        ) from None


def connect(address: str | None = None, num_cpus: int | None = None) -> str:
    """Join the cluster at ``address`` (else ``RAY_ADDRESS``), or start Ray in this process with
    ``num_cpus`` CPUs (default: all). Reuses a connection already made. Returns a description."""
    ray = _require_ray()
    if ray.is_initialized():
        return "the Ray session already open"
    address = address or os.environ.get("RAY_ADDRESS") or None
    quiet = {"logging_level": "WARNING", "log_to_driver": False, "configure_logging": True}
    if address:
        _check_reachable(address)
        ray.init(address=address, **quiet)
        return f"the Ray cluster at {address}"
    ray.init(num_cpus=num_cpus, include_dashboard=False, **quiet)
    return f"Ray on this machine ({cluster_cpus()} CPUs)"


def cluster_cpus() -> int:
    """CPUs the connected cluster offers."""
    ray = _require_ray()
    return int(ray.cluster_resources().get("CPU", 0))


@contextmanager
def worker_threads(cpus: int):
    """Inside a Ray task or trial: numba and torch run ``cpus`` threads (its CPU share) in the block."""
    from auv_env.threads import ENV_VAR, for_training

    before = os.environ.get(ENV_VAR)
    os.environ[ENV_VAR] = str(max(1, int(cpus)))
    try:
        with for_training() as n:
            yield n
    finally:
        if before is None:
            os.environ.pop(ENV_VAR, None)
        else:
            os.environ[ENV_VAR] = before


def _episode_chunk(items: list[tuple]) -> list[dict]:
    """A task's episodes ``(policy spec, scenario, seed[, random_field])``, each as the serial
    evaluation runs it."""
    from training.evaluate import load_policy, run_episode

    policies: dict = {}
    out = []
    with worker_threads(1):
        for spec, scenario, seed, *field in items:
            if spec not in policies:
                policies[spec] = load_policy(spec)
            out.append(run_episode(policies[spec], scenario, seed, *field))
    return out


def run_episodes(
    episodes: list[tuple],
    workers: int = 0,
    address: str | None = None,
    progress: bool = True,
) -> list[dict]:
    """Per-episode metrics of ``episodes`` in their order, computed by up to ``workers`` Ray tasks at
    once (0: one per CPU of the cluster). A task whose worker dies is retried (Ray's default: 3
    times); a task that raises stops the evaluation with its error."""
    if workers < 0:
        raise ValueError(f"--workers must be >= 0 (0: one per CPU of the cluster), got {workers}")
    ray = _require_ray()
    connect(address)
    workers = workers or max(1, cluster_cpus())
    size = max(1, math.ceil(len(episodes) / (workers * TASKS_PER_WORKER)))
    chunks = [episodes[i : i + size] for i in range(0, len(episodes), size)]
    task = ray.remote(num_cpus=1)(_episode_chunk)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(episodes), unit="episode", desc=f"evaluate ({workers} workers)")
    results: list = [None] * len(chunks)
    pending: dict = {}
    queue = list(enumerate(chunks))
    try:
        while queue or pending:
            while queue and len(pending) < workers:  # at most `workers` tasks in flight
                k, chunk = queue.pop(0)
                pending[task.remote(chunk)] = k
            done, _ = ray.wait(list(pending), num_returns=1)
            k = pending.pop(done[0])
            results[k] = ray.get(done[0])
            if bar is not None:
                bar.update(len(chunks[k]))
    except ray.exceptions.RayTaskError as err:
        raise RuntimeError(f"an evaluation task failed: {err.cause!r}") from err.cause
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if bar is not None:
            bar.close()
    return [r for chunk in results for r in chunk]
