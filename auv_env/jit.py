"""How this package compiles its numba code.

Four decorators, so that every compiled function says which kind it is:

* :data:`kernel`: a compiled function with its own machine code (loops over vehicles, episodes,
  pairs), cached on disk.
* :data:`noalloc_kernel`: a :data:`kernel` that allocates nothing and pays nothing for array views,
  for the hot loops (below).
* :data:`element_kernel`: a one-element building block (a Lie-group formula, one vehicle's
  acceleration, one sphere's section) that numba inlines into each compiled caller at its IR level.
  Called as a separate function, every array view passed to it (``pose[a]``, ``out[0:3, 3]``) costs an
  atomic reference-count increment and decrement; inlined, numba's reference-count pruning removes
  most of those pairs (not all: in loops with branches many survive, which is what
  :data:`noalloc_kernel` is for). The atomics were about half of the integrator's time, and on shared
  arrays they also stopped the threads of a parallel loop from scaling (measured on 2 cores: RKMK4 for
  3,072 vehicles went from 1.15 to 0.48 ms). They stay callable from Python.
* :data:`parallel_kernel`: a :data:`kernel` whose ``numba.prange`` loops run on all cores.

:func:`stack_array` gives a :data:`noalloc_kernel` a small scratch array on its own stack frame.

**The disk cache cannot outlive a source change.** numba stamps a cached function with a hash of its
own file only, so a caller compiled with an inlined kernel from another file kept running the old
kernel after that file changed (zeroing ``coad_into`` in ``lie/kernels.py`` left ``rkmk4_step``
bit-identical until ``__pycache__`` was deleted). This package's kernels are therefore cached by
:class:`KernelCacheLocator`, whose stamp is :data:`SOURCE_STAMP`: one hash of every module of
``auv_env`` and ``baselines`` that holds compiled code. Any edit to any of them recompiles them all
(about a minute on 2 cores); nothing else changes numba's caching. Where no cache directory can be
written, the kernels compile without a cache, with a warning; a corrupt cache file (a run killed while
numba wrote it) is recompiled and overwritten, with a warning.
"""

from __future__ import annotations

import hashlib
import pickle
import warnings
from pathlib import Path

import numpy as np
from numba import njit, types
from numba.core import caching, cgutils
from numba.extending import intrinsic

__all__ = [
    "FIRST",
    "on_disk",
    "stack_array",
    "SOURCE_STAMP",
    "KernelCacheLocator",
    "element_kernel",
    "kernel",
    "kernel_sources",
    "noalloc_kernel",
    "parallel_kernel",
]

_PACKAGE = Path(__file__).resolve().parent
_ROOTS = (_PACKAGE, _PACKAGE.parent / "baselines")


def kernel_sources() -> list[Path]:
    """The files whose compiled code this package caches: this module and every module that uses it."""
    out = []
    for root in _ROOTS:
        for path in sorted(root.rglob("*.py")):
            if path == Path(__file__).resolve() or b"auv_env.jit" in path.read_bytes():
                out.append(path)
    return out


def _stamp() -> bytes:
    h = hashlib.sha256()
    for path in kernel_sources():
        h.update(path.relative_to(_PACKAGE.parent).as_posix().encode())
        h.update(b"\0")
        h.update(path.read_bytes())
    return h.digest()


#: Hash of every kernel source of the package (:func:`kernel_sources`), the stamp of every cache entry.
SOURCE_STAMP = _stamp()


def _ours(py_file: str) -> bool:
    path = Path(py_file).resolve()
    return any(root in path.parents for root in _ROOTS)


class _PackageStamped:
    """Stamps a cache entry with :data:`SOURCE_STAMP` instead of the hash of its own file."""

    def get_source_stamp(self):
        return SOURCE_STAMP

    @classmethod
    def from_function(cls, py_func, py_file):
        if not _ours(py_file):
            return None  # another package's function: numba's own locators, unchanged
        return super().from_function(py_func, py_file)


class _UserProvided(_PackageStamped, caching.UserProvidedCacheLocator):
    """``NUMBA_CACHE_DIR``, when the user set one."""


class KernelCacheLocator(_PackageStamped, caching.InTreeCacheLocator):
    """The package's ``__pycache__`` directories, stamped with :data:`SOURCE_STAMP`."""


class _UserWide(_PackageStamped, caching.UserWideCacheLocator):
    """The user's cache directory, for a package installed where it cannot write."""


def _install_locators() -> None:
    ours = [_UserProvided, KernelCacheLocator, _UserWide]
    locators = caching.CacheImpl._locator_classes  # numba's list, tried in order for every function
    if locators[: len(ours)] != ours:
        locators[:0] = ours


_install_locators()

#: What a truncated or garbled cache file raises when numba unpickles it.
_CORRUPT = (EOFError, pickle.UnpicklingError, ValueError, TypeError, AttributeError, IndexError, ImportError)


def _recovering(load, on_corrupt):
    """Wrap an ``IndexDataCacheFile`` loader: for this package's entries (stamped with
    :data:`SOURCE_STAMP`), a corrupt file is a cache miss (recompiled, then overwritten) with a warning,
    not an error in every later run. Other packages' entries are left to numba."""

    def wrapper(self, *args):
        try:
            return load(self, *args)
        except _CORRUPT as err:
            if self._source_stamp != SOURCE_STAMP:
                raise
            warnings.warn(
                f"numba cache {self._index_path} is corrupt ({type(err).__name__}); recompiling",
                stacklevel=2,
            )
            return on_corrupt()

    return wrapper


def _install_recovery() -> None:
    cls = caching.IndexDataCacheFile
    if getattr(cls, "_auv_env_recovers", False):
        return

    def missing():
        raise OSError("corrupt cache data")  # IndexDataCacheFile.load treats OSError as a miss

    cls._load_index = _recovering(cls._load_index, dict)
    cls._load_data = _recovering(cls._load_data, missing)
    cls._auv_env_recovers = True


_install_recovery()


def _compiled(**options):
    """``njit`` with a disk cache, or without one when no cache directory can be written."""
    cached, uncached = njit(cache=True, **options), njit(cache=False, **options)

    def decorate(fn):
        try:
            return cached(fn)
        except RuntimeError as err:  # numba: "cannot cache function ...: no locator available"
            if "cannot cache" not in str(err):
                raise
            warnings.warn(
                f"{fn.__qualname__}: no writable cache directory, compiling without a cache", stacklevel=2
            )
            return uncached(fn)

    return decorate


#: A compiled, disk-cached function; ``error_model="numpy"`` makes ``x / 0`` give inf/nan, not raise.
kernel = _compiled(error_model="numpy")
#: :data:`kernel` whose ``numba.prange`` loops run on all cores.
parallel_kernel = _compiled(error_model="numpy", parallel=True)
#: A one-element building block, inlined into its compiled callers (see the module docstring).
element_kernel = _compiled(error_model="numpy", inline="always")
#: A :data:`kernel` compiled without numba's reference counting (its runtime, "NRT"): it cannot
#: allocate (its caller passes the scratch arrays), and in exchange the array views of its loops
#: (``pose[e]``, ``R[0:3, 0:3]``) cost nothing. With reference counting each view costs two atomic
#: operations that numba's pruning leaves in loops with branches; in the observation of 1,024
#: episodes they were 57% of the time (``perf``). The same numbers either way.
noalloc_kernel = _compiled(error_model="numpy", _nrt=False)


#: The first index of a range passed to a compiled range function, as a typed value: a literal ``0``
#: makes numba compile the function a second time (for ``Literal[int](0)``) next to callers that pass
#: an ``int64`` (4 s for RKMK4's range).
FIRST = np.int64(0)


@intrinsic
def _stack_float64(typingctx, size):
    """A ``(size,)`` float64 array (``size`` a literal) over an ``alloca`` in the calling function's
    entry block, with no meminfo (nothing to count or free)."""
    if not isinstance(size, types.IntegerLiteral):
        return None
    array_type = types.Array(types.float64, 1, "C")

    def codegen(context, builder, signature, args):
        from numba.np.arrayobj import make_array, populate_array

        n = size.literal_value
        data = cgutils.alloca_once(builder, context.get_value_type(types.float64), size=n)
        intp = context.get_value_type(types.intp)
        array = make_array(array_type)(context, builder)
        populate_array(
            array, data=data, shape=[intp(n)], strides=[intp(8)], itemsize=intp(8), meminfo=None,
        )  # fmt: skip
        return array._getvalue()

    return array_type(size), codegen


@element_kernel
def stack_array(size):
    """A ``(size,)`` float64 scratch array (``size`` a compile-time constant, e.g. a module global) on
    the stack of the compiled function that calls it, uninitialised: no allocation and no reference
    count, so a :data:`noalloc_kernel` can have one. It lives as long as that function's frame, so it
    must not be returned or kept. numba has no such array of its own (``numba.carray`` of a pointer
    is refused without reference counting), hence this small intrinsic."""
    return _stack_float64(size)


def on_disk(dispatcher) -> bool:
    """Whether ``dispatcher`` (a :data:`kernel`) is compiled in this process or cached on disk for the
    current sources, i.e. whether calling it will not compile. Progress displays use it to say that a
    first run is compiling rather than show a misleading rate."""
    if getattr(dispatcher, "signatures", None):
        return True
    try:
        return bool(dispatcher._cache._cache_file._load_index())  # numba's index, checked against the stamp
    except Exception:  # no cache, or numba changed its internals: assume a compile
        return False
