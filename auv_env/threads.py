"""Thread policy: numba's pool, torch's pool and other processes share the cores.

numba's ``omp`` layer and torch share one OpenMP runtime here (a numba parallel kernel resets torch's
thread count to numba's), and OpenMP's idle workers spin for a while before they sleep, taking the
core a competing process needs. ``python benchmarks/bench_threads.py`` measures the settings on 2
cores, idle and with one busy process; the policy follows its figures (docs/performance.md, "Threads"):

* **Training and evaluation** (``auv-env train``, ``auv-env evaluate``) run one thread per process:
  small batches, torch and numba alternating, and one thread was the fastest setting idle and under
  load alike (all cores ran at 0.12x of it under load).
* **The library** (``BatchedFleet``, the envs) keeps numba's thread count (all cores) and OpenMP's own
  wait policy, and its :class:`Governor` picks the parallel or the serial kernels per step by timing
  both: fastest idle and under load.
* **Inside a client's training loop** (torch in the process: SB3, TorchRL, BenchMARL, RLlib, AgileRL),
  an env or batch applies the training policy to the process once, at construction or reset
  (:func:`share_with_torch`): torch and numba one thread each, unless a thread count was chosen
  (``AUV_ENV_THREADS``, ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``, or a ``torch.set_num_threads`` to
  other than torch's default). torch's intra-op pool spins on the cores a competing process needs,
  and a numba parallel kernel resets torch's count to numba's, so torch alone at one thread is not
  enough for the batch.
  ``OMP_WAIT_POLICY=PASSIVE`` (sleeping workers) would soften the loss under load, but it slows every
  OpenMP user in the process when idle (torch-based VMAS ran at half speed), so the package does not
  set it.
* ``AUV_ENV_THREADS=N`` (the one option) sets numba's and torch's thread counts, ``N >= 1``, for both.
"""

from __future__ import annotations

import glob
import logging
import os
import sys
import threading
from contextlib import contextmanager

__all__ = [
    "ENV_VAR",
    "Governor",
    "acquire_parallel",
    "release_parallel",
    "TRAINING_THREADS",
    "configure",
    "for_training",
    "print_thread_settings",
    "settings",
    "share_with_torch",
    "thread_count",
]

#: The environment variable that sets the thread count of every pool the package uses.
ENV_VAR = "AUV_ENV_THREADS"
#: Threads per training or evaluation process when ``AUV_ENV_THREADS`` is unset.
TRAINING_THREADS = 1
#: Environment variables by which a user, or Ray in its workers, has chosen torch's thread count.
CHOSEN_BY = (ENV_VAR, "OMP_NUM_THREADS", "MKL_NUM_THREADS")

_log = logging.getLogger(__name__)


def thread_count() -> int | None:
    """``AUV_ENV_THREADS`` as an integer, or ``None`` when unset; a clear error when invalid."""
    text = os.environ.get(ENV_VAR)
    if text is None or text.strip() == "":
        return None
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise ValueError(f"{ENV_VAR} must be an integer >= 1 (threads per process), got {text!r}")
    return n


def configure() -> None:
    """Apply ``AUV_ENV_THREADS``; called by ``import auv_env`` before anything imports numba."""
    n = thread_count()
    if n is not None:
        if "numba" not in sys.modules:
            # numba reads this once, at import; set later, its next compile would find it changed and
            # refuse ("cannot set NUMBA_NUM_THREADS ... once the threads have been launched")
            os.environ.setdefault("NUMBA_NUM_THREADS", str(n))
        os.environ.setdefault("OMP_NUM_THREADS", str(n))  # torch's pool, if torch starts after us
        if "numba" in sys.modules or os.environ["NUMBA_NUM_THREADS"] != str(n):
            # numba is there already, or starts with another count: set it (else numba is not imported
            # here, so that `import auv_env` and `auv-env --help` stay light)
            import numba

            numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))


@contextmanager
def for_training():
    """Within the block, numba and torch run ``AUV_ENV_THREADS`` threads, else :data:`TRAINING_THREADS`;
    their previous counts come back afterwards. Yields the count."""
    import numba

    try:
        import torch
    except ImportError:
        torch = None
    before = numba.get_num_threads(), (torch.get_num_threads() if torch is not None else None)
    n = min(thread_count() or TRAINING_THREADS, numba.config.NUMBA_NUM_THREADS)
    numba.set_num_threads(n)
    if torch is not None:
        torch.set_num_threads(n)
    try:
        yield n
    finally:
        numba.set_num_threads(before[0])
        if torch is not None:
            torch.set_num_threads(before[1])


# ---- inside a client's process ------------------------------------------------------------------
# Measured (python benchmarks/bench_clients.py, docs/performance.md, "Threads"): SB3 + SuperSuit, TorchRL and
# BenchMARL ran 3-9x slower at torch's default count than at one thread beside one busy process, and
# level when idle. RL networks are too small for an intra-op pool to pay on a few cores, and its idle
# workers spin on the core the other process needs.
_torch_decided = False


def share_with_torch() -> str | None:
    """Settle the thread counts of this process once torch shares it; every env and batch calls this at
    construction and at reset (a dictionary lookup once settled).

    numba's parallel kernels set OpenMP's count, and so torch's, to numba's: numba follows torch's count
    so that it stays. ``AUV_ENV_THREADS=N`` gives both ``N`` (also when torch was imported first); a
    count chosen otherwise (``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``, as Ray sets in its workers, or a
    ``torch.set_num_threads`` to other than torch's default) is kept; torch at its default count gets
    :data:`TRAINING_THREADS`, with one INFO line on the ``auv_env.threads`` logger. Returns what was
    decided, or ``None`` while there is nothing to decide (no torch yet): asked again next time."""
    global _torch_decided
    if _torch_decided:
        return None
    torch = sys.modules.get("torch")
    get, set_ = getattr(torch, "get_num_threads", None), getattr(torch, "set_num_threads", None)
    if get is None or set_ is None:  # absent, or still being imported
        return None
    import numba

    n = get()
    if n <= 1 and numba.get_num_threads() <= 1:  # nothing to settle yet (for_training, say): ask later
        return None
    _torch_decided = True
    chosen = [v for v in CHOSEN_BY if os.environ.get(v, "").strip()]
    option = thread_count()
    if option is not None:
        n = option
        decided = f"{ENV_VAR}={n}: torch and numba {n}"
    elif chosen or n <= 1 or n not in _default_counts():
        decided = f"kept torch's {n} ({', '.join(chosen) or 'set in this process'}); numba follows"
    else:
        _log.info(
            "auv_env: torch shares this process: torch and numba now run %d thread each (torch had %d); "
            "set AUV_ENV_THREADS=N to choose (docs/performance.md, 'Threads')",
            TRAINING_THREADS,
            n,
        )
        n = TRAINING_THREADS
        decided = f"torch at its default count: torch and numba {n}"
    # numba first: its set_num_threads starts its thread pool, which sets OpenMP's (so torch's) count
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
    set_(n)
    return decided


def _default_counts() -> set[int]:
    """The counts torch may pick by default: the usable CPUs, or the physical cores."""
    counts = {os.cpu_count() or 1}
    if hasattr(os, "sched_getaffinity"):
        counts.add(len(os.sched_getaffinity(0)))
    cores = set()
    for topology in glob.glob("/sys/devices/system/cpu/cpu[0-9]*/topology"):
        try:
            with open(f"{topology}/physical_package_id") as a, open(f"{topology}/core_id") as b:
                cores.add((a.read().strip(), b.read().strip()))
        except OSError:
            break
    if cores:
        counts.add(len(cores))
    return counts


def _layer(numba) -> str:
    try:
        return numba.threading_layer()  # the layer started by the first parallel kernel
    except ValueError:
        return f"not started yet (configured: {numba.config.THREADING_LAYER})"


def settings() -> dict:
    """The thread settings in force, for benchmarks to print."""
    import numba

    out = {
        ENV_VAR: os.environ.get(ENV_VAR, "(unset)"),
        "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "(unset)"),
        "numba threads": numba.get_num_threads(),
        "numba layer": _layer(numba),
    }
    try:
        import torch

        out["torch threads"] = torch.get_num_threads()
    except ImportError:
        pass
    return out


def print_thread_settings(file=None) -> None:
    """One line of :func:`settings` on standard error (benchmarks print it before they measure)."""
    import sys

    line = ", ".join(f"{k}={v}" for k, v in settings().items())
    print(f"threads: {line}", file=sys.stderr if file is None else file)


# ---- when a parallel kernel may run -----------------------------------------------------------------
# Two hazards of numba's threading layers, both turned into the serial kernel (same numbers, bit for
# bit) instead of a dead process:
# * ``omp`` (GNU OpenMP): a child forked after the parent ran a parallel region aborts in its first
#   one ("fork() called from a process already using GNU OpenMP"). Fork is Linux's default start
#   method (AsyncVectorEnv, SubprocVecEnv, many Ray setups), so a forked child runs serial kernels.
# * ``workqueue``: two threads in parallel regions at once abort the process ("Concurrent access has
#   been detected"). One parallel region at a time: a thread that finds one running goes serial.
_parallel_lock = threading.Lock()
_parallel_started = False
_forked_after_parallel = False


def _after_fork_in_child() -> None:
    global _forked_after_parallel, _parallel_lock
    _forked_after_parallel = _forked_after_parallel or _parallel_started
    _parallel_lock = threading.Lock()  # a lock held by another thread at the fork would never free


os.register_at_fork(after_in_child=_after_fork_in_child)


_local = threading.local()  # per thread: whether a Governor chose the serial kernels for this step


def acquire_parallel() -> bool:
    """True if the caller may run a parallel kernel now: more than one thread, not in a child forked
    after this process ran one, no other thread inside one, and no :class:`Governor` step that chose
    the serial kernels. Pair a True with :func:`release_parallel`."""
    global _parallel_started
    import numba

    if _forked_after_parallel or getattr(_local, "serial", False) or numba.get_num_threads() <= 1:
        return False
    if not _parallel_lock.acquire(blocking=False):
        return False
    _parallel_started = True
    return True


def release_parallel() -> None:
    _parallel_lock.release()


# ---- choosing between the parallel and the serial kernels by measuring both ----------------------
class Governor:
    """Per workload (one ``BatchedFleet``), picks the parallel or the serial kernels for each step by
    timing both: the one with the lower median over its last :attr:`WINDOW` steps runs, and now and
    then the other runs up to :attr:`PROBE_STEPS` steps to stay measured. A probe step that loses by
    far (:attr:`FAR`) ends its probe at once, and a probe that loses doubles the wait before the next
    one (from :attr:`PROBE_EVERY` up to :attr:`MAX_PROBE_EVERY` steps): a parallel probe under
    contention is what costs. Idle, the parallel kernels win; when another process takes a core,
    OpenMP's workers wait for it and the serial kernels win (docs/performance.md, "Threads"). Both give
    the same numbers bit for bit, so the choice never changes a result. Active only when
    ``AUV_ENV_THREADS`` is unset and numba has more than one thread: an explicit thread count is the
    user's choice.

    ``with governor.step(): ...`` wraps one step.
    """

    WINDOW = 8
    PROBE_EVERY = 64
    MAX_PROBE_EVERY = 4096
    PROBE_STEPS = 3
    #: A probe slower than this many times the chosen kernels' median backs the probing off.
    FAR = 1.5

    def __init__(self) -> None:
        self.times: dict[bool, list[float]] = {False: [], True: []}  # serial? -> recent step seconds
        self.steps = 0
        self.serial_steps = 0
        self.every = self.PROBE_EVERY
        self.next_probe = self.PROBE_EVERY
        self.probing = 0  # probe steps left
        self.probed = False  # which kind the current probe runs (serial?)
        self.probe_times: list[float] = []

    @property
    def active(self) -> bool:
        import numba

        return thread_count() is None and numba.get_num_threads() > 1 and not _forked_after_parallel

    def _best(self) -> bool:
        return _median(self.times[True]) < _median(self.times[False])

    def choice(self) -> bool:
        """Whether the next step runs the serial kernels."""
        parallel, serial = self.times[False], self.times[True]
        if len(parallel) < self.PROBE_STEPS:  # start measured: a few steps of each
            return False
        if len(serial) < self.PROBE_STEPS:
            return True
        if self.probing == 0 and self.steps >= self.next_probe:
            self.probing = self.PROBE_STEPS
            self.probed = not self._best()
            self.probe_times = []
        return self.probed if self.probing else self._best()

    @contextmanager
    def step(self):
        import time

        if not self.active:
            yield
            return
        serial = self.choice()
        _local.serial = serial
        start = time.perf_counter()
        try:
            yield
        finally:
            _local.serial = False
        seconds = time.perf_counter() - start
        if self.probing:
            self.probe_times.append(seconds)
            other = _median(self.times[not serial])
            self.probing = 0 if seconds > self.FAR * other else self.probing - 1  # far: stop at once
            if self.probing == 0:  # a probe that lost waits twice as long for the next one
                lost = _median(self.probe_times) > other
                self.every = min(2 * self.every, self.MAX_PROBE_EVERY) if lost else self.PROBE_EVERY
                self.next_probe = self.steps + self.every
        window = self.times[serial]
        window.append(seconds)
        del window[: -self.WINDOW]
        self.steps += 1
        self.serial_steps += serial

    def summary(self) -> str:
        """What it chose so far, for benchmarks."""
        if not self.steps:
            return "governor: inactive (AUV_ENV_THREADS set, or one thread)"
        return f"governor: {self.serial_steps} of {self.steps} steps on the serial kernels"


def _median(values: list[float]) -> float:
    ordered = sorted(values)
    return ordered[len(ordered) // 2]
