"""The kernel cache is keyed over the package's sources: calls across files stay fresh."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any, cast

import numba

from hal.jit import cache_dir, fields, kernel, source_key
from tests.support import ROOT

CALLER = """
from hal.jit import kernel
from kpkg.callee import inner


@kernel
def outer(x: float) -> float:
    return inner(x) + 1.0
"""

CALLEE = """
from hal.jit import kernel

FACTOR = {factor}


@kernel
def inner(x: float) -> float:
    return x * FACTOR
"""

RUN = (
    "import numba; from kpkg.caller import outer; "
    "print(outer(1.0), len(outer.stats.cache_hits), numba.config.CACHE_DIR)"
)


def _run(tmp: Path, cache: Path) -> tuple[float, int, str]:
    env = dict(os.environ, PYTHONPATH=f"{tmp}{os.pathsep}{ROOT}", NUMBA_CACHE_DIR=str(cache))
    env.pop("NUMBA_DISABLE_JIT", None)
    done = subprocess.run(
        [sys.executable, "-c", RUN], env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    value, hits, config_dir = done.stdout.split()
    return float(value), int(hits), config_dir


def test_editing_a_callee_file_recompiles_its_callers(tmp_path: Path) -> None:
    pkg = tmp_path / "kpkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "caller.py").write_text(textwrap.dedent(CALLER))
    (pkg / "callee.py").write_text(CALLEE.format(factor=2.0))
    cache = tmp_path / "cache"
    assert _run(tmp_path, cache) == (3.0, 0, str(cache))  # compiled, the setting restored
    assert _run(tmp_path, cache)[:2] == (3.0, 1)  # loaded from the cache
    (pkg / "callee.py").write_text(CALLEE.format(factor=5.0))  # the caller's file is unchanged
    assert _run(tmp_path, cache)[:2] == (6.0, 0)  # not the stale 3.0: compiled anew
    assert _run(tmp_path, cache)[:2] == (6.0, 1)
    keyed = sorted(p.name for p in cache.iterdir())
    assert len(keyed) == 2 and all(name.startswith("numba-kpkg-") for name in keyed)


def test_the_key_covers_the_package_and_hal() -> None:
    key = source_key("skind")
    assert key is not None and key == source_key("skind") != source_key("hal")
    assert source_key("__main__") is None  # a script: numba's own cache, as before
    where = cache_dir("skind")
    assert where is not None and where.endswith(f"numba-skind-{key}")


def test_an_unwritable_cache_compiles_without_one(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")  # a cache directory under a file cannot be made, even by root
    env = dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_CACHE_DIR=str(blocker / "cache"))
    code = (
        "import hal.jit as j; from skind.control.limiter import _at_rest; "
        "print(j.cache_dir('hal'), j.cache_dir('skind'), _at_rest._cache.__class__.__name__)"
    )
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert done.stdout.split() == ["None", "None", "NullCache"], done.stderr


def test_structures_cross_as_plain_tuples() -> None:
    from typing import NamedTuple

    class Pair(NamedTuple):
        a: float
        b: float

    @kernel
    def diff(p: Pair) -> float:
        a, b = p
        return a - b

    plain = fields(Pair(3.0, 1.0))
    assert type(plain) is tuple and plain == (3.0, 1.0)
    assert diff(plain) == 2.0
    if not cast(Any, numba.config).DISABLE_JIT:
        assert [str(t) for t in cast(Any, diff).signatures[0]] == ["UniTuple(float64 x 2)"]
