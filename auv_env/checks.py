"""The two questions every argument check in the package asks, answered once.

``True`` and ``False`` are Python integers, and ``float(10**400)`` raises: both are easy to get wrong in
each of a dozen validators. The validators keep their own messages (naming their key or argument) and
ask these.
"""

from __future__ import annotations

import math
import numbers

__all__ = ["is_integer", "is_real"]


def is_integer(value) -> bool:
    """An integer (Python or NumPy), not a boolean."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def is_real(value) -> bool:
    """A finite real number (Python or NumPy, integers included), not a boolean."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer beyond float64
        return False
