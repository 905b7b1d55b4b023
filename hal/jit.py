"""Compiled numeric kernels (numba), typed for mypy: the one decorator every layer uses.

The loop's hot spots (capsule proximity, skin localization, the emulator's ray bookkeeping) are
tight loops over a few hundred points; as numpy expressions they are dozens of small calls per
cycle, each dominated by its dispatch. Compiled with numba they run as one call each. Kernels
are nopython, release the GIL and are cached on disk. ``NUMBA_DISABLE_JIT=1`` runs them as plain
Python (same results).

**Cache key.** numba invalidates a cached kernel only when its own source file changes: a kernel
that calls a kernel of another file (or reads a constant from it, frozen into the machine code)
would keep stale code when only that file changes. So every package's kernels are cached in a
directory of their own per *source key*, a hash over the ``*.py`` files of the kernel's
top-level package and of ``hal`` (whose kernels any layer may call), computed once per package
per process: any change of those sources selects a fresh directory, and kernels may call each
other across files. The parent of these directories is ``NUMBA_CACHE_DIR`` when set (the systemd
unit and the container set it), else the package's ``__pycache__``. Where that is not writable
(a read-only install without ``NUMBA_CACHE_DIR``) kernels compile without a cache at each start
instead of failing. Old key directories are not pruned (trees sharing one ``NUMBA_CACHE_DIR``
keep their own).

**Structures.** Kernels with many inputs take them grouped in ``typing.NamedTuple`` structures
built once at construction time; they cross into compiled code as plain tuples (:func:`fields`),
because numba types a plain tuple argument in C but a named tuple in Python, on every call.
Kernels unpack them by position, in field order.
"""

from __future__ import annotations

import functools
import hashlib
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])
T = TypeVar("T", bound=tuple[Any, ...])

__all__ = ["cache_dir", "fields", "kernel", "source_key"]

#: numba's settings (attributes it sets from the environment at import, unknown to mypy)
_CONFIG: Any = numba.config
#: ``NUMBA_CACHE_DIR`` as the user set it (numba reads the variable once, at its import)
_USER_CACHE_DIR: str = str(_CONFIG.CACHE_DIR or "")


def _package_root(package: str) -> Path | None:
    """Directory of an imported top-level package, None for a module outside any package."""
    module = sys.modules.get(package)
    paths = getattr(module, "__path__", None)
    if not paths:
        return None
    return Path(next(iter(paths))).resolve()


@functools.cache
def source_key(package: str) -> str | None:
    """Hex digest over the ``*.py`` sources of ``package`` and of ``hal`` (paths and contents).

    None when ``package`` is not an imported package with files (a script, a namespace).
    """
    roots = {p: _package_root(p) for p in sorted({package, "hal"})}
    if roots[package] is None:
        return None
    digest = hashlib.blake2b(digest_size=10)
    for name, root in roots.items():
        if root is None:
            continue
        for path in sorted(root.rglob("*.py")):
            digest.update(f"{name}/{path.relative_to(root).as_posix()}\0".encode())
            digest.update(path.read_bytes())
            digest.update(b"\0")
    return digest.hexdigest()


@functools.cache
def cache_dir(package: str) -> str | None:
    """The writable per-key cache directory of ``package``'s kernels, None if there is none."""
    key = source_key(package)
    root = _package_root(package)
    if key is None or root is None:
        return None
    parent = Path(_USER_CACHE_DIR) if _USER_CACHE_DIR else root / "__pycache__"
    path = parent / f"numba-{package}-{key}"
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError:
        return None
    return str(path)


def kernel(func: F) -> F:
    """Compile ``func`` in nopython mode (cached under its source key, GIL released)."""
    package = func.__module__.partition(".")[0]
    where = cache_dir(package)
    if where is None and _package_root(package) is not None:
        # a package whose cache cannot be keyed (read-only, no NUMBA_CACHE_DIR): no cache
        return cast(F, numba.njit(cache=False, nogil=True, fastmath=False)(func))
    saved = _CONFIG.CACHE_DIR
    if where is not None:
        # numba picks a kernel's cache location when it is decorated, from this setting
        _CONFIG.CACHE_DIR = where
    try:
        return cast(F, numba.njit(cache=True, nogil=True, fastmath=False)(func))
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return cast(F, numba.njit(cache=False, nogil=True, fastmath=False)(func))
    finally:
        _CONFIG.CACHE_DIR = saved


def fields(struct: T) -> T:
    """``struct`` as the plain tuple of its fields, to pass into kernels (see the module doc).

    Typed as the structure itself, so that mypy checks what a kernel receives; kernels read it
    by position (``a, b = struct``), never by attribute name.
    """
    return cast(T, tuple(struct))
