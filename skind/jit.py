"""The numba kernel decorator of the whole tree (defined in :mod:`hal.jit`; skind imports hal)."""

from __future__ import annotations

from hal.jit import kernel

__all__ = ["kernel"]
