"""Compiled numeric kernels (numba), typed for mypy: the one decorator every layer uses.

The loop's hot spots (capsule proximity, skin localization, the emulator's ray bookkeeping) are
tight loops over a few hundred points; as numpy expressions they cost one to four microseconds
per call in dispatch alone, dozens of calls per cycle. Compiled with numba they run as one call
each. Kernels are nopython, release the GIL and are cached on disk (``__pycache__``, or
``NUMBA_CACHE_DIR``; the systemd unit and the container set it). Where no cache location is
writable (a read-only install without ``NUMBA_CACHE_DIR``) they compile without a cache at each
start instead of failing. ``NUMBA_DISABLE_JIT=1`` runs them as plain Python (same results).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])

__all__ = ["kernel"]


def kernel(func: F) -> F:
    """Compile ``func`` in nopython mode (cached, GIL released), keeping its signature."""
    try:
        return cast(F, numba.njit(cache=True, nogil=True, fastmath=False)(func))
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return cast(F, numba.njit(cache=False, nogil=True, fastmath=False)(func))
