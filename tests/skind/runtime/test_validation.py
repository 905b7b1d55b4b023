"""validate(cfg, path): the checks run and check-config share, in process."""

from __future__ import annotations

from pathlib import Path

import pytest

from skind.config import CONFIG_DIR, SkindConfig, load_config, parse_config
from skind.errors import ConfigError
from skind.runtime.validation import validate


@pytest.mark.parametrize("name", ["sim.toml", "franka-sim.toml"])
def test_the_shipped_configurations_pass(name: str) -> None:
    path = CONFIG_DIR / name
    validate(load_config(path), path)


def test_the_defaults_pass() -> None:
    validate(SkindConfig())


@pytest.mark.parametrize(
    ("data", "key", "problem"),
    [
        ({"loop": {"rate_hz": 3.0}}, "loop.rate_hz", "a rate above 4 Hz"),
        (
            {"workspace": {"box_min": [0.0, -0.9, 0.0], "box_max": [0.0, 0.9, 1.0]}},
            "workspace.box_min[0]",
            "empty along x",
        ),
        ({"workspace": {"min_reach": 0.5, "max_reach": 0.5}}, "workspace.min_reach", "empty"),
        ({"skin": {"stale_after": 0.019}}, "skin.stale_after", "0.02 s (50 Hz"),
        ({"robot": {"tool": {"link": "x"}}}, "robot.tool.link", "link 'x' is not in"),
        ({"hal": {"backend": "x"}}, "hal.backend", "known backends: franka, pybullet, replay"),
        ({"zenoh": {"listen": ["tcp/127.0.0.1:1", "tcp/x"]}}, "zenoh.listen[1]", "<host>:<port>"),
    ],
)
def test_a_refusal_names_the_file_and_the_key(
    data: dict[str, object], key: str, problem: str
) -> None:
    cfg = parse_config(data)
    with pytest.raises(ConfigError) as info:
        validate(cfg, "bad.toml")
    assert (info.value.path, info.value.key) == ("bad.toml", key)
    assert problem in info.value.problem
    assert str(info.value).startswith(f"bad.toml: {key}: ")


def test_the_slowest_ring_sets_the_staleness_floor() -> None:
    """A ring's own PROX rate counts: 10 Hz needs stale_after >= 0.1 s, whatever the default."""
    base = SkindConfig().skin.model_dump(mode="json")
    base["rings"][2]["prox_rate_hz"] = 10.0
    cfg = parse_config({"skin": {**base, "stale_after": 0.09}})
    with pytest.raises(
        ConfigError, match=r"skin\.stale_after: 0\.09 s .* 0\.1 s \(10 Hz, skin\.rings\[2\]\)"
    ):
        validate(cfg, Path("f.toml"))
    validate(parse_config({"skin": {**base, "stale_after": 0.1}}), "f.toml")


def test_a_too_fast_damper_gain_is_blamed_on_xi() -> None:
    """At 1 kHz with d_i - d_s = 0.25 m, xi must stay below 250 m/s; the rate is not at fault."""
    cfg = parse_config({"controller": {"qp": {"xi": 300.0}}})
    with pytest.raises(ConfigError, match=r"^f\.toml: controller\.qp\.xi: .* xi below 250 m/s"):
        validate(cfg, "f.toml")
    validate(parse_config({"controller": {"qp": {"xi": 200.0}}}))


def test_a_slower_damper_allows_a_slower_loop() -> None:
    """The rate floor is xi / (d_i - d_s); other controllers have none."""
    slow = {"loop": {"rate_hz": 3.0}}
    validate(parse_config({**slow, "controller": {"kind": "none"}}))
    validate(parse_config({**slow, "controller": {"qp": {"xi": 0.5}}}))
