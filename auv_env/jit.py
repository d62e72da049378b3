"""How this package compiles its numba code.

Two decorators, so that every compiled function says which kind it is:

* :data:`kernel`: a compiled function with its own machine code (loops over vehicles, episodes,
  pairs), cached on disk.
* :data:`element_kernel`: a one-element building block (a Lie-group formula, one vehicle's
  acceleration, one sphere's section) that numba inlines into each compiled caller at its IR level.
  Called as a separate function, every array view passed to it (``pose[a]``, ``out[0:3, 3]``) costs an
  atomic reference-count increment and decrement; inlined, numba's reference-count pruning removes
  those pairs. The atomics were about half of the integrator's time, and on shared arrays they also
  stopped the threads of a parallel loop from scaling (measured on 2 cores: RKMK4 for 3,072 vehicles
  went from 1.15 to 0.48 ms). They stay callable from Python.
"""

from __future__ import annotations

from numba import njit

__all__ = ["element_kernel", "kernel", "parallel_kernel"]

#: A compiled, disk-cached function; ``error_model="numpy"`` makes ``x / 0`` give inf/nan, not raise.
kernel = njit(cache=True, error_model="numpy")
#: :data:`kernel` whose ``numba.prange`` loops run on all cores.
parallel_kernel = njit(cache=True, error_model="numpy", parallel=True)
#: A one-element building block, inlined into its compiled callers (see the module docstring).
element_kernel = njit(cache=True, error_model="numpy", inline="always")
