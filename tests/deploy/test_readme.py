"""The README names only files and modules that exist, and its cycle table maps steps to files."""

from __future__ import annotations

import re

from tests.support import ROOT

README = (ROOT / "README.md").read_text(encoding="utf-8")
#: top-level folders of this repository that a README path may start with
TOP = ("skind/", "hal/", "drivers/", "tests/", "benchmarks/", "config/", "systemd/", "docs/")


def test_every_path_the_readme_names_exists() -> None:
    paths = {
        m.split(" ")[0].rstrip(",")
        for m in re.findall(r"`([^`\s]+(?: [^`]*)?)`", README)
        if m.startswith(TOP)
    }
    paths = {p for p in paths if "*" not in p and "{" not in p and "<" not in p}
    assert len(paths) > 20  # the parse still finds the architecture's files
    missing = sorted(p for p in paths if not (ROOT / p).exists())
    assert not missing, f"README names paths that do not exist: {missing}"


def test_the_cycle_table_has_nine_steps_each_with_an_existing_file() -> None:
    rows = re.findall(r"^\| (\d)\. ([^|]+)\| ([^|]+)\|", README, re.M)
    assert [int(r[0]) for r in rows] == list(range(1, 10))
    for _, step, owner in rows:
        files = re.findall(r"`((?:skind|hal|drivers)/[^`]+\.py)`", owner)
        if "ArmBackend.write" in owner:
            files = files or ["hal/interface.py"]
        assert files, f"step {step.strip()!r} names no module"
        for f in files:
            assert (ROOT / f).is_file(), f
    steps = re.findall(r"^\s+(\d)\. ", (ROOT / "skind/runtime/cycle.py").read_text(), re.M)
    assert [int(s) for s in steps] == list(range(1, 10))  # the cycle's docstring, same steps
