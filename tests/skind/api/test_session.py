"""build_zenoh_config's refusals name the skind file and the endpoint's index."""

from __future__ import annotations

from pathlib import Path

import pytest

from skind.api.session import build_zenoh_config
from skind.config import ZenohConfig
from skind.errors import ConfigError


@pytest.mark.parametrize(
    ("zenoh", "key"),
    [
        (ZenohConfig(listen=("tcp/127.0.0.1:7447", "nonsense")), "zenoh.listen[1]"),
        (ZenohConfig(connect=("tcp/127.0.0.1:70000",)), "zenoh.connect[0]"),
        (ZenohConfig(listen=("udp/localhost",)), "zenoh.listen[0]"),
    ],
)
def test_a_bad_endpoint_is_located_at_its_index(zenoh: ZenohConfig, key: str) -> None:
    with pytest.raises(ConfigError) as info:
        build_zenoh_config(zenoh, "skind.toml")
    assert (info.value.path, info.value.key) == ("skind.toml", key)
    assert " at /" not in info.value.problem  # no Rust source locations


def test_good_endpoints_pass() -> None:
    build_zenoh_config(ZenohConfig(listen=("tcp/[::1]:7447", "tcp/localhost:0"), connect=()))


def test_a_bad_zenoh_file_names_the_skind_file_and_the_zenoh_file(tmp_path: Path) -> None:
    bad = tmp_path / "z.json5"
    bad.write_text("{ not json", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        build_zenoh_config(ZenohConfig(config_file=str(bad)), "skind.toml")
    assert (info.value.path, info.value.key) == ("skind.toml", "zenoh.config_file")
    assert info.value.problem.startswith(f"{bad}: not a usable Zenoh configuration: ")
