"""Ahead-of-use compilation of the loop's numeric kernels (numba), typed for mypy.

The cycle's hot spots (capsule proximity, skin localization) are tight loops over a few hundred
points; as numpy expressions they cost one to four microseconds per call in dispatch alone,
dozens of calls per cycle. Compiled with numba they run as one call each. Kernels are compiled
on first use and cached on disk (``__pycache__``, or ``NUMBA_CACHE_DIR``); ``NUMBA_DISABLE_JIT=1``
runs them as plain Python (same results, for debugging).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])

__all__ = ["kernel"]


def kernel(func: F) -> F:
    """Compile ``func`` in nopython mode (cached, GIL released), keeping its signature."""
    return cast(F, numba.njit(cache=True, nogil=True, fastmath=False)(func))
