"""The Panda's default skin is package data: it loads into exactly the layout the literals gave.

The golden files under tests/data were written from the Python literals the data replaced
(``default_skin_config.json``: the buses, rings and units as ``model_dump(mode="json")``;
``default_skin_layout.npz``: the resolved per-sensor and per-unit arrays).
"""

from __future__ import annotations

import json

import numpy as np

from skind.config.skin import (
    DEFAULT_BUSES,
    DEFAULT_RINGS,
    DEFAULT_UNITS,
    SkinConfig,
    default_skin_data,
)
from skind.perception.layout import resolve_layout
from skind.perception.layout_io import parse_skin_config
from tests.support import DATA


def test_the_shipped_skin_equals_the_literals_it_replaced() -> None:
    golden = json.loads((DATA / "default_skin_config.json").read_text(encoding="utf-8"))
    assert [b.model_dump(mode="json") for b in DEFAULT_BUSES] == golden["buses"]
    assert [r.model_dump(mode="json") for r in DEFAULT_RINGS] == golden["rings"]
    assert [u.model_dump(mode="json") for u in DEFAULT_UNITS] == golden["units"]


def test_the_shipped_skin_is_a_skin_table_and_the_schemas_default() -> None:
    cfg = parse_skin_config(default_skin_data())
    assert cfg == SkinConfig()
    assert (cfg.buses, cfg.rings, cfg.units) == (DEFAULT_BUSES, DEFAULT_RINGS, DEFAULT_UNITS)


def test_the_default_layout_resolves_bit_for_bit_as_before() -> None:
    layout = resolve_layout(SkinConfig())
    assert layout.n_sensors == 162 and len(layout.units) == 24 and len(layout.buses) == 2
    golden = np.load(DATA / "default_skin_layout.npz")
    for name in ("sensor_mount", "sensor_axis", "sensor_unit", "sensor_slot", "sensor_bus"):
        np.testing.assert_array_equal(getattr(layout, name), golden[name], err_msg=name)
    np.testing.assert_array_equal(np.array([u.mount for u in layout.units]), golden["unit_mount"])
    np.testing.assert_array_equal([u.unit_id for u in layout.units], golden["unit_id"])
