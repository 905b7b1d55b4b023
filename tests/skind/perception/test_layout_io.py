"""The layout's I/O: the ``skind layout --json`` document, exactly, and the CLI that prints it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from skind.config.skin import SkinConfig
from skind.perception.layout import resolve_layout
from skind.perception.layout_io import layout_json
from tests.support import ROOT


def test_layout_json_shape_exactly() -> None:
    doc = layout_json(resolve_layout(SkinConfig()))
    assert set(doc) == {"buses"}
    total = 0
    for bus in doc["buses"]:
        assert set(bus) == {"interface", "channel", "load", "units"}
        assert bus["interface"] == "virtual"
        assert isinstance(bus["load"], float) and 0.0 < bus["load"] < 0.7
        for unit in bus["units"]:
            assert set(unit) == {"id", "link", "sensors"}
            assert isinstance(unit["id"], int) and isinstance(unit["sensors"], int)
            total += unit["sensors"]
    assert total == 162
    json.dumps(doc)


def test_cli_layout_json(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-m", "skind", "layout", "--json"],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=60,
        check=True,
    )
    doc = json.loads(out.stdout)
    assert doc == layout_json(resolve_layout(SkinConfig()))
    # an overloaded file is refused with exit status 2 and a message naming bus and load
    cfg = tmp_path / "over.toml"
    cfg.write_text(
        '[skin]\nrings = []\nbuses = [{name = "b0", channel = "c0", bitrate = 125000}]\n'
        'units = [{id = 1, bus = "b0", link = "panda_link3", mount = {xyz = [0.06, 0, -0.1]},'
        " sensors = " + "[" + ", ".join(["{}"] * 48) + "]}]\n"
    )
    res = subprocess.run(
        [sys.executable, "-m", "skind", "layout", "--config", str(cfg), "--json"],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=60,
    )
    assert res.returncode == 2
    # 16 banks x 50 + 10 = 810 frames/s x 130 bit at 125 kbit/s = 84.2 %
    assert "skin.buses[0]" in res.stderr and "'b0'" in res.stderr and "84.2 %" in res.stderr
