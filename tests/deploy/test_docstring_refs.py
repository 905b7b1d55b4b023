"""Docstrings name only modules and objects that exist (cross-references drift when code moves)."""

from __future__ import annotations

import importlib
import re
from types import ModuleType

from tests.support import ROOT

#: a Sphinx cross-reference to one of this repository's packages
REF = re.compile(
    r":(?:mod|class|func|meth|attr|data|exc|obj):`~?((?:skind|hal|drivers)(?:\.\w+)+)`"
)


def _resolves(target: str) -> bool:
    """True if ``target`` is a module, or an attribute path (or a declared field) below one."""
    parts = target.split(".")
    obj: object = None
    rest: list[str] = []
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        rest = parts[i:]
        break
    if not isinstance(obj, ModuleType):
        return False
    for name in rest:
        if hasattr(obj, name):
            obj = getattr(obj, name)
            continue
        declared = {
            *getattr(obj, "__annotations__", {}),
            *getattr(obj, "model_fields", {}),
            *getattr(obj, "__dataclass_fields__", {}),
        }
        return name in declared  # an instance attribute declared on its class
    return True


def test_every_cross_reference_in_a_docstring_resolves() -> None:
    refs = [
        (path.relative_to(ROOT).as_posix(), m.group(1))
        for package in ("skind", "hal", "drivers")
        for path in sorted((ROOT / package).rglob("*.py"))
        for m in REF.finditer(path.read_text(encoding="utf-8"))
    ]
    assert len(refs) > 50  # the pattern still finds the tree's references
    broken = [f"{path}: {target}" for path, target in refs if not _resolves(target)]
    assert not broken, "docstrings name what does not exist:\n" + "\n".join(broken)
