"""A corpus of bad configuration files, each refused in one line by ``check-config`` and ``run``.

Every file runs through ``skind check-config FILE`` and ``skind run --config FILE --duration
0.5`` as processes, as a user runs them: both must exit 2 with one line on stderr that names the
file and the dotted key, and no traceback. The processes of the whole corpus run a few at a time
in one module fixture; each case then checks its own outcome.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.support import ROOT

#: processes of the corpus that run at once (each mostly imports; the machine has few cores).
PARALLEL = 4
#: the Panda's joints 2..7, after a case's first joint name.
JOINTS_REST = ", ".join(f'"panda_joint{i}"' for i in range(2, 8))
#: one skin bus; a case adds its rings or units (and empties the other default list).
BUS = '\n[[skin.buses]]\nname = "skin0"\nchannel = "corpus"\n'
UNIT = (
    BUS
    + """
[[skin.units]]
id = 1
bus = "skin0"
link = "{link}"
mount = {{ xyz = [0.0, 0.0, 0.1] }}
"""
)
RING = (
    BUS
    + """
[[skin.rings]]
link = "{link}"
bus = "skin0"
count = 4
r = 0.05
z = 0.1
"""
)


@dataclass(frozen=True)
class Case:
    """One bad file: its text (``{listen}`` is a free endpoint) and the key its error names."""

    name: str
    text: str | bytes
    key: str


CASES: tuple[Case, ...] = (
    # -- the schema: syntax, types, ranges, unknown keys
    Case("toml_syntax", "[loop\nrate_hz = 1\n", "<toml>"),
    Case("non_utf8", b"\xff\xfe[loop]\nrate_hz = 1000.0\n", "<file>"),
    Case("unknown_key", "[loop]\nfoo = 1\n", "loop.foo"),
    Case("negative_rate", "[loop]\nrate_hz = -5\n", "loop.rate_hz"),
    Case("rate_not_a_number", '[loop]\nrate_hz = "fast"\n', "loop.rate_hz"),
    Case("rate_nan", "[loop]\nrate_hz = nan\n", "loop.rate_hz"),
    Case("controller_kind", '[controller]\nkind = "pid"\n', "controller.kind"),
    Case("qp_d_safe", "[controller.qp]\nd_safe = 0.5\n", "controller.qp"),
    Case("too_few_limits", "[robot.limits]\ndq_max = [1.0, 1.0]\n", "robot.limits.dq_max"),
    Case("robot_name", '[robot]\nname = "a b"\n', "robot.name"),
    Case("pacing", '[hal.pybullet]\npacing = "sometimes"\n', "hal.pybullet.pacing"),
    Case("skin_emulator", '[hal]\nskin_emulator = "maybe"\n', "hal.skin_emulator"),
    Case("zenoh_mode", '[zenoh]\nmode = "hub"\nlisten = [{listen}]\n', "zenoh.mode"),
    Case("sensor_axis", "[skin.sensor]\naxis = [1.0, 1.0, 0.0]\n", "skin.sensor"),
    Case("max_bus_load", "[skin]\nmax_bus_load = 1.5\n", "skin.max_bus_load"),
    # -- the robot model: files, joints and links (issue 12: tracebacks under run)
    Case("missing_urdf", '[robot]\nurdf = "/nonexistent/arm.urdf"\n', "robot.urdf"),
    Case("missing_sim_urdf", '[robot]\nsim_urdf = "/nonexistent/arm.urdf"\n', "robot.sim_urdf"),
    Case("urdf_not_urdf", '[robot]\nurdf = "{here}"\n', "robot.urdf"),
    Case(
        "wrong_joint_names",
        f'[robot]\njoints = ["shoulder", {JOINTS_REST}]\n',
        "robot.joints[0]",
    ),
    Case(
        "joints_out_of_order",
        '[robot]\njoints = ["panda_joint2", "panda_joint1", '
        + ", ".join(f'"panda_joint{i}"' for i in range(3, 8))
        + "]\n",
        "robot.joints",
    ),
    Case("tool_link", '[robot.tool]\nlink = "gripper_tip"\n', "robot.tool.link"),
    Case(
        "capsule_link",
        "[[robot.body.capsules]]\n"
        'link = "nolink"\na = [0.0, 0.0, 0.0]\nb = [0.0, 0.0, 0.1]\nradius = 0.05\n',
        "robot.body.capsules[0].link",
    ),
    # -- backends and their options
    Case("unknown_backend", '[hal]\nbackend = "nope"\n', "hal.backend"),
    Case("replay_no_path", '[hal]\nbackend = "replay"\n', "hal.replay.path"),
    Case(
        "replay_missing_path",
        '[hal]\nbackend = "replay"\n[hal.replay]\npath = "/nonexistent/session"\n',
        "hal.replay.path",
    ),
    # -- the skin: links, buses, load
    Case("ring_link", "[skin]\nunits = []\n" + RING.format(link="nolink"), "skin.rings[0].link"),
    Case("unit_link", "[skin]\nrings = []\n" + UNIT.format(link="nolink"), "skin.units[0].link"),
    Case(
        "can_interface",
        '[[skin.buses]]\nname = "skin0"\ninterface = "nocan"\nchannel = "a"\n'
        '[[skin.buses]]\nname = "skin1"\nchannel = "b"\n',
        "skin.buses[0].interface",
    ),
    Case("bus_load", "[skin.rates]\nprox_rate_hz = 1000.0\n", "skin.buses[0]"),
    # -- Zenoh: prefix, endpoints, its own configuration file
    Case("bad_prefix", '[zenoh]\nprefix = "a//b"\nlisten = [{listen}]\n', "zenoh.prefix"),
    Case("bad_listen", '[zenoh]\nlisten = ["nonsense"]\n', "zenoh.listen[0]"),
    Case(
        "bad_connect_port",
        '[zenoh]\nlisten = [{listen}]\nconnect = ["tcp/127.0.0.1:99999"]\n',
        "zenoh.connect[0]",
    ),
    Case(
        "missing_zenoh_file",
        '[zenoh]\nlisten = [{listen}]\nconfig_file = "/nonexistent/zenoh.json5"\n',
        "zenoh.config_file",
    ),
    Case(
        "invalid_zenoh_file",
        '[zenoh]\nlisten = [{listen}]\nconfig_file = "{here}"\n',
        "zenoh.config_file",
    ),
    # -- cross-field nonsense (issue 12: accepted, then every goal refused)
    Case("rate_too_slow", "[loop]\nrate_hz = 0.001\n", "loop.rate_hz"),
    Case(
        "inverted_box",
        "[workspace]\nbox_min = [-0.9, -0.9, 1.0]\nbox_max = [0.9, 0.9, 0.5]\n",
        "workspace.box_min[2]",
    ),
    Case("reach_shell", "[workspace]\nmin_reach = 0.9\nmax_reach = 0.5\n", "workspace.min_reach"),
    Case("stale_after", "[skin]\nstale_after = 0.01\n", "skin.stale_after"),
)


def free_endpoint() -> str:
    """A Zenoh TCP endpoint on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def write_case(case: Case, folder: Path) -> Path:
    """Write ``case`` to ``folder/<name>.toml``; its Zenoh listens on a free port."""
    path = folder / f"{case.name}.toml"
    if isinstance(case.text, bytes):
        path.write_bytes(case.text)
        return path
    listen = f'"{free_endpoint()}"'
    # "{here}" is a file that exists but is no URDF and no Zenoh configuration: this test file
    text = case.text.replace("{listen}", listen).replace("{here}", Path(__file__).as_posix())
    if "[zenoh]" not in text:
        text += f"\n[zenoh]\nlisten = [{listen}]\n"
    path.write_text(text, encoding="utf-8")
    return path


def skind(*args: str) -> subprocess.CompletedProcess[str]:
    """``python -m skind ARGS`` with this tree first on the path."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "skind", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=120,
        check=False,
    )


@pytest.fixture(scope="module")
def outcomes(
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[dict[tuple[str, str], tuple[Path, subprocess.CompletedProcess[str]]]]:
    """Both commands' outcome per case, keyed ``(case, command)``."""
    folder = tmp_path_factory.mktemp("corpus")
    jobs: dict[tuple[str, str], tuple[Path, tuple[str, ...]]] = {}
    for case in CASES:
        path = write_case(case, folder)
        jobs[case.name, "check-config"] = (path, ("check-config", str(path)))
        jobs[case.name, "run"] = (path, ("run", "--config", str(path), "--duration", "0.5"))
    with ThreadPoolExecutor(PARALLEL) as pool:
        futures = {k: pool.submit(skind, *argv) for k, (_, argv) in jobs.items()}
        yield {k: (jobs[k][0], f.result()) for k, f in futures.items()}


def test_the_corpus_is_large_enough() -> None:
    assert len(CASES) >= 30
    assert len({c.name for c in CASES}) == len(CASES)


@pytest.mark.parametrize("command", ["check-config", "run"])
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_a_bad_file_is_refused_in_one_line(
    case: Case,
    command: str,
    outcomes: dict[tuple[str, str], tuple[Path, subprocess.CompletedProcess[str]]],
) -> None:
    path, proc = outcomes[case.name, command]
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    prefix = f"skind {command}: error: {path}: {case.key}: "
    assert lines[0].startswith(prefix), (prefix, lines[0])
    assert len(lines[0]) > len(prefix)  # and says what was expected


def test_a_robot_that_is_not_up_is_one_line_naming_backend_and_address(tmp_path: Path) -> None:
    """Not a configuration error (check-config passes), but run still says it in one line."""
    pytest.importorskip("pylibfranka")
    from tests.franka_sim import unused_loopback_ip

    ip = unused_loopback_ip()
    path = tmp_path / "franka.toml"
    path.write_text(
        f'[hal]\nbackend = "franka"\nskin_emulator = "off"\n'
        f'[hal.franka]\nip = "{ip}"\nrealtime = "ignore"\n'
        f'[zenoh]\nlisten = ["{free_endpoint()}"]\n',
        encoding="utf-8",
    )
    assert skind("check-config", str(path)).returncode == 0
    proc = skind("run", "--config", str(path), "--duration", "0.5")
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"skind run: error: franka: cannot connect to the robot at {ip}: ")
