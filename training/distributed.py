"""Ray: joining a cluster (or starting one in-process) and thread counts per worker (the episodes
spread over workers are :mod:`training.episodes`', the sweeps' trials :mod:`training.sweep`'s).

With no address (and no ``RAY_ADDRESS``), :func:`connect` starts Ray inside this process on this
machine's cores: nothing to start beforehand. With ``--address HOST:PORT`` it joins the cluster whose
head ``ray start --head`` printed; an address that does not answer is an error within seconds, not a
hang. Every node needs this package installed, and the paths a job writes (models, tables) must be
on a filesystem every node sees.

Each task or trial runs with its CPU share as its thread count (numba and torch, through
``AUV_ENV_THREADS``): Ray packs one task per CPU, and more threads than that would fight over the
cores (docs/performance.md, "Threads").
"""

from __future__ import annotations

import os
import socket
from contextlib import contextmanager
from pathlib import Path

from auv_env.threads import ENV_VAR, for_training
from auv_env.world.registry import builtin_scenarios

__all__ = [
    "ClusterUnreachable",
    "absolute_scenario",
    "cluster_cpus",
    "connect",
    "require_ray",
    "worker_threads",
]

#: Seconds to wait for a cluster's head to answer before giving up.
CONNECT_TIMEOUT = 5.0


class ClusterUnreachable(RuntimeError):
    """``--address`` (or ``RAY_ADDRESS``) names a cluster that does not answer."""


def absolute_scenario(scenario: str) -> str:
    """A scenario a worker finds wherever it starts: a registered name as it is, a file's path made
    absolute (workers do not share the driver's working directory)."""
    if scenario in builtin_scenarios() or not Path(scenario).exists():
        return scenario
    return str(Path(scenario).resolve())


def require_ray():
    """The ``ray`` module, or a ``RuntimeError`` saying how to install it."""
    try:
        import ray  # an optional extra: imported only for a run that asks for Ray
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
    ray = require_ray()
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
    ray = require_ray()
    return int(ray.cluster_resources().get("CPU", 0))


@contextmanager
def worker_threads(cpus: int):
    """Inside a Ray task or trial: numba and torch run ``cpus`` threads (its CPU share) in the block."""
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
