"""auv_env.jit's stack scratch: an array a noalloc kernel can use without allocating."""

import numba
import numpy as np
import pytest

from auv_env.jit import noalloc_kernel, stack_array

SIZE = 48


@noalloc_kernel
def _scaled_sums(x, out):
    """Writes ``x * i`` into a stack array, then per entry of ``out`` the sum of the first entries."""
    scratch = stack_array(SIZE)
    for i in range(scratch.shape[0]):
        scratch[i] = x * i
    for j in range(out.shape[0]):
        total = 0.0
        for i in range(j + 1):
            total += scratch[i]
        out[j] = total
    return scratch.shape[0]


def test_stack_array_is_a_writable_array_of_its_size_in_a_noalloc_kernel():
    out = np.zeros(SIZE)
    assert _scaled_sums(2.0, out) == SIZE
    assert np.array_equal(out, 2.0 * np.cumsum(np.arange(SIZE)))
    out2 = np.zeros(SIZE)
    _scaled_sums(-1.0, out2)  # a fresh frame: nothing carried over from the last call
    assert np.array_equal(out2, -np.cumsum(np.arange(SIZE)))


def test_stack_array_needs_a_size_known_at_compile_time():
    @numba.njit(_nrt=False)
    def runtime_size(n):
        return stack_array(n).shape[0]

    with pytest.raises(numba.core.errors.TypingError):
        runtime_size(8)
