"""The base install: ``pip install .[franka]`` into a clean venv, as a robot PC gets it.

The venv is made without system site packages and the package is installed from a copy of the
tree (not editable), with pip configured as for ``make install`` (this machine's index and
wheel folder come from pip's own configuration). Everything runs outside the source tree with
no PYTHONPATH, so only the installed package is found.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.franka_sim import FrankySim, franky_sim_available, franky_sim_server
from tests.integration.conftest import free_port
from tests.support import ROOT

pytestmark = pytest.mark.slow

#: what the wheel is built from (the rest of the checkout is not part of the package)
SOURCES = ("pyproject.toml", "README.md", "skind", "hal", "drivers")


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}


def _run(args: list[str], cwd: Path, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        args, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout, check=False
    )


class Venv:
    """A clean venv with skind installed from a copy of the tree."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.src = root / "src"
        self.bin = root / "venv" / "bin"
        self.work = root / "work"  # cwd of every command: no skind/ beside it

    @property
    def python(self) -> str:
        return str(self.bin / "python")

    @property
    def skind(self) -> str:
        return str(self.bin / "skind")

    def create(self, extras: str) -> None:
        self.src.mkdir()
        self.work.mkdir()
        ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
        for name in SOURCES:
            path = ROOT / name
            if path.is_dir():
                shutil.copytree(path, self.src / name, ignore=ignore)
            else:
                shutil.copy2(path, self.src / name)
        res = _run([sys.executable, "-m", "venv", str(self.root / "venv")], self.work)
        assert res.returncode == 0, res.stderr
        res = _run(
            [self.python, "-m", "pip", "install", "--quiet", f"{self.src}[{extras}]"],
            self.work,
            timeout=900.0,
        )
        assert res.returncode == 0, res.stdout + res.stderr


@pytest.fixture(scope="module")
def franka_venv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Venv]:
    venv = Venv(tmp_path_factory.mktemp("franka-venv"))
    venv.create("franka")
    yield venv


def test_the_base_install_has_no_pybullet_matplotlib_cantools(franka_venv: Venv) -> None:
    probe = "import skind, hal, drivers, pylibfranka; print(skind.__file__)"
    res = _run([franka_venv.python, "-c", probe], franka_venv.work)
    assert res.returncode == 0, res.stderr
    assert "site-packages" in res.stdout and str(ROOT) not in res.stdout
    for module in ("pybullet", "pybullet_data", "matplotlib", "cantools"):
        res = _run([franka_venv.python, "-c", f"import {module}"], franka_venv.work)
        assert res.returncode != 0, f"{module} is importable in the base install"
        assert "ModuleNotFoundError" in res.stderr


def test_cli_and_check_config_work_without_pybullet(franka_venv: Venv) -> None:
    res = _run([franka_venv.skind, "--help"], franka_venv.work)
    assert res.returncode == 0, res.stderr
    assert "check-config" in res.stdout and "run" in res.stdout
    res = _run(
        [franka_venv.skind, "check-config", str(ROOT / "config" / "franka-sim.toml")],
        franka_venv.work,
    )
    assert res.returncode == 0, res.stderr
    assert '"urdf": "skind:panda"' in res.stdout


def _franka_config_without_emulator(sim: FrankySim, port: int, path: Path) -> Path:
    """config/franka-sim.toml against ``sim``, the skin on its (silent) buses, no emulator."""
    text = (ROOT / "config" / "franka-sim.toml").read_text(encoding="utf-8")
    for old, new in (
        ('skin_emulator = "kinematic"', 'skin_emulator = "off"'),
        ('ip = "127.0.0.1"', f'ip = "{sim.ip}"'),
        ('listen = ["tcp/127.0.0.1:7447"]', f'listen = ["tcp/127.0.0.1:{port}"]'),
    ):
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.franka
@pytest.mark.skipif(not franky_sim_available(), reason="franky-sim is not installed")
def test_the_franka_daemon_runs_against_franky_sim(franka_venv: Venv, tmp_path: Path) -> None:
    """``skind run`` on franka-sim.toml (skin emulator off) in the venv without pybullet.

    franky-sim runs from the test interpreter's venv (it needs MuJoCo, not part of the base
    install). The skin stays silent on its virtual buses, so goals would be refused; the loop
    runs for 2 s and the daemon exits cleanly.
    """
    with franky_sim_server() as sim:
        cfg = _franka_config_without_emulator(sim, free_port(), tmp_path / "franka.toml")
        res = _run(
            [franka_venv.skind, "run", "--config", str(cfg), "--duration", "2"],
            franka_venv.work,
            timeout=300.0,
        )
    assert res.returncode == 0, res.stdout + res.stderr
    assert "mode=idle" in res.stdout, res.stdout
    assert "pybullet" not in res.stderr
