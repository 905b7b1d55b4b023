"""Logging: one console format, the level from the flag or the environment, journal priorities."""

from __future__ import annotations

import importlib.metadata
import logging
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from skind.cli import main
from skind.errors import SkindError
from skind.runtime import logs
from tests.support import ROOT


@pytest.fixture(autouse=True)
def restore_logging() -> Iterator[None]:
    """Leave the root handler and the package levels as the test found them."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    for h in list(root.handlers):
        if h not in handlers:
            root.removeHandler(h)
    root.setLevel(level)
    for name in logs.PACKAGES:
        logging.getLogger(name).setLevel(logging.NOTSET)


def emit_all() -> None:
    """One record per level from skind, hal and drivers, and an info from a foreign library."""
    logging.getLogger("skind.api.server").debug("d")
    logging.getLogger("skind.runtime.daemon").info("goal g1 accepted")
    logging.getLogger("hal.skin").warning("w")
    logging.getLogger("drivers.skin_can.reader").error("e")
    logging.getLogger("skind").critical("c")
    logging.getLogger("numba.core").info("foreign info")


def test_priorities_are_syslog_levels() -> None:
    got = [logs.priority(n) for n in (10, 20, 30, 40, 50)]
    assert got == [7, 6, 4, 3, 2]


def test_default_is_info_in_one_format_on_stderr(capsys: pytest.CaptureFixture[str]) -> None:
    assert logs.configure(None, {}) == logging.INFO
    emit_all()
    out, err = capsys.readouterr()
    assert out == ""
    assert err.splitlines() == [
        "INFO skind.runtime.daemon: goal g1 accepted",
        "WARNING hal.skin: w",
        "ERROR drivers.skin_can.reader: e",
        "CRITICAL skind: c",
    ]


def test_flag_wins_over_environment_and_environment_over_default(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert logs.configure(None, {logs.ENV_VAR: "WARNING"}) == logging.WARNING
    emit_all()
    assert "goal g1" not in capsys.readouterr().err
    assert logs.configure("debug", {logs.ENV_VAR: "error"}) == logging.DEBUG
    emit_all()
    err = capsys.readouterr().err
    assert "DEBUG skind.api.server: d" in err and "foreign info" not in err


def test_configuring_twice_keeps_one_handler(capsys: pytest.CaptureFixture[str]) -> None:
    logs.configure("info", {})
    logs.configure("info", {})
    logging.getLogger("skind").info("once")
    assert capsys.readouterr().err == "INFO skind: once\n"


def test_bad_environment_level_is_one_clear_error() -> None:
    with pytest.raises(SkindError) as e:
        logs.configure(None, {logs.ENV_VAR: "loud"})
    assert str(e.value) == "SKIND_LOG_LEVEL='loud': expected one of debug, info, warning, error"


def test_journal_stream_prefixes_every_line_with_its_priority(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "journal"
    with path.open("w") as stream:
        st = os.fstat(stream.fileno())
        monkeypatch.setattr(sys, "stderr", stream)
        logs.configure("debug", {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"})
        emit_all()
        try:
            raise ValueError("boom")
        except ValueError:
            logging.getLogger("skind").exception("fault")
    lines = path.read_text().splitlines()
    assert lines[:5] == [
        "<7>DEBUG skind.api.server: d",
        "<6>INFO skind.runtime.daemon: goal g1 accepted",
        "<4>WARNING hal.skin: w",
        "<3>ERROR drivers.skin_can.reader: e",
        "<2>CRITICAL skind: c",
    ]
    assert lines[5] == "<3>ERROR skind: fault"
    assert len(lines) > 7 and all(line.startswith("<3>") for line in lines[5:])
    assert lines[-1] == "<3>ValueError: boom"


def test_journal_stream_of_another_file_is_ignored(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    other = os.stat(tmp_path)
    path = tmp_path / "redirected"
    with path.open("w") as stream:
        monkeypatch.setattr(sys, "stderr", stream)
        assert not logs.journal_stream({"JOURNAL_STREAM": f"{other.st_dev}:{other.st_ino}"}, stream)
        logs.configure("info", {"JOURNAL_STREAM": f"{other.st_dev}:{other.st_ino}"})
        logging.getLogger("skind").warning("plain")
    assert path.read_text() == "WARNING skind: plain\n"
    assert not logs.journal_stream({"JOURNAL_STREAM": "garbage"}, sys.__stderr__ or stream)


def test_cli_configures_logging_before_the_command(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(logs.ENV_VAR, raising=False)
    config = str(ROOT / "config" / "sim.toml")
    assert main(["check-config", config]) == 0
    logging.getLogger("skind.api.server").info("goal refused: x")
    logging.getLogger("skind.api.server").debug("hidden")
    assert capsys.readouterr().err == "INFO skind.api.server: goal refused: x\n"
    assert main(["check-config", config, "--log-level", "debug"]) == 0
    logging.getLogger("skind.api.server").debug("shown")
    assert capsys.readouterr().err == "DEBUG skind.api.server: shown\n"
    assert main(["--log-level", "error", "check-config", config]) == 0
    logging.getLogger("skind").warning("hidden")
    assert capsys.readouterr().err == ""
    monkeypatch.setenv(logs.ENV_VAR, "loud")
    assert main(["check-config", config]) == 2
    assert "SKIND_LOG_LEVEL='loud'" in capsys.readouterr().err


def test_version_prints_the_package_version() -> None:
    res = subprocess.run(
        [sys.executable, "-m", "skind", "--version"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout == f"skind {importlib.metadata.version('skind')}\n"
