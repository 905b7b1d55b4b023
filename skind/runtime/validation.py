"""Checks of a loaded configuration the schema cannot make; `run` and `check-config` share them.

The schema (:mod:`skind.config`) checks each value and each section on its own. What needs the
robot model, the HAL registry, python-can, Zenoh or several sections at once is checked here,
before anything is built, so ``check-config`` refuses exactly what ``run`` would refuse and
``run`` fails before it builds a simulation. Every refusal is a
:class:`~skind.errors.ConfigError` naming the file, the dotted key and what was expected. Nothing
is opened: no CAN bus, no Zenoh session, no robot (a robot that is not up is found by ``run``).
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from xml.etree import ElementTree

import can
import pinocchio as pin

from hal.errors import HardwareInitError
from hal.registry import is_registered, known_backends
from skind.api.keys import Keys
from skind.api.session import build_zenoh_config
from skind.config import QpConfig, SkindConfig
from skind.errors import ConfigError
from skind.model.kinematics import Kinematics, resolve_urdf
from skind.perception.layout import resolve_layout
from skind.runtime.simulation import emulator_mode

__all__ = ["validate"]


def validate(cfg: SkindConfig, path: Path | str | None = None) -> None:
    """Refuse what the daemon would refuse at start, as one ConfigError naming ``path``.

    Loads the URDF (pinocchio) and expands the skin layout; opens nothing.

    Raises:
        ConfigError: the first problem found, located at its dotted key.

    """
    _check_cross_fields(cfg, path)
    _check_backend(cfg, path)
    links = _check_robot(cfg, path)
    resolve_layout(cfg.skin, path, links=links)
    _check_buses(cfg, path)
    _check_zenoh(cfg, path)


def _check_cross_fields(cfg: SkindConfig, path: Path | str | None) -> None:
    """Values that are each valid but make no sense together."""
    ws = cfg.workspace
    for i, axis in enumerate("xyz"):
        if not ws.box_min[i] < ws.box_max[i]:
            raise ConfigError(
                path,
                f"workspace.box_min[{i}]",
                f"{ws.box_min[i]} m must be below box_max[{i}] {ws.box_max[i]} m "
                f"(the box is empty along {axis})",
            )
    if not ws.min_reach < ws.max_reach:
        raise ConfigError(
            path,
            "workspace.min_reach",
            f"{ws.min_reach} m must be below max_reach {ws.max_reach} m (the reach shell is empty)",
        )
    skin = cfg.skin
    default_hz = skin.rates.prox_rate_hz
    rates = [(r.prox_rate_hz or default_hz, f"skin.rings[{i}]") for i, r in enumerate(skin.rings)]
    rates += [(u.prox_rate_hz or default_hz, f"skin.units[{i}]") for i, u in enumerate(skin.units)]
    slowest_hz, where = min(rates)
    if skin.stale_after < 1.0 / slowest_hz:
        raise ConfigError(
            path,
            "skin.stale_after",
            f"{skin.stale_after} s is shorter than the slowest proximity period "
            f"{1.0 / slowest_hz:.4g} s ({slowest_hz:g} Hz, {where}): every reading would be "
            "stale before the next one; expected at least that period (3 periods is usual)",
        )
    if cfg.controller.kind == "qp":
        _check_damper_rate(cfg, path)


def _check_damper_rate(cfg: SkindConfig, path: Path | str | None) -> None:
    """The QP's discrete-time velocity damper needs xi T / (d_i - d_s) < 1.

    The product has two causes; it is blamed on ``controller.qp.xi`` when a gain above its
    default is what breaks it at the configured rate, else on ``loop.rate_hz`` (a period of
    1000 s is a rate error, not a gain error).
    """
    qp = cfg.controller.qp
    gap = qp.d_influence - qp.d_safe
    rate = cfg.loop.rate_hz
    if qp.xi / gap < rate:
        return
    default_xi = QpConfig.model_fields["xi"].default
    where = f"(d_i {qp.d_influence} m, d_s {qp.d_safe} m)"
    if qp.xi > default_xi and default_xi / gap < rate:
        raise ConfigError(
            path,
            "controller.qp.xi",
            f"{qp.xi} m/s is too fast for the damper at {rate:g} Hz: xi T / (d_i - d_s) must "
            f"be below 1, i.e. xi below {rate * gap:g} m/s {where}",
        )
    raise ConfigError(
        path,
        "loop.rate_hz",
        f"{rate:g} Hz is too slow for the qp controller: its damper needs "
        f"xi T / (d_i - d_s) < 1, i.e. a rate above {qp.xi / gap:g} Hz (xi {qp.xi} m/s, "
        f"{where[1:]}",
    )


def _check_backend(cfg: SkindConfig, path: Path | str | None) -> None:
    """The backend is registered and a replay's session readable.

    The backend is not imported (pybullet prints on import); one whose package is missing is
    refused by ``run`` when it imports it.
    """
    name = cfg.hal.backend
    if not is_registered(name):
        raise ConfigError(
            path,
            "hal.backend",
            f"unknown HAL backend {name!r}; known backends: {', '.join(known_backends())}",
        )
    if name == "replay":
        from hal.backends.replay import load_session

        session = cfg.hal.replay.path
        if not session:
            raise ConfigError(path, "hal.replay.path", "no session path configured")
        try:
            load_session(session)
        except HardwareInitError as exc:
            raise ConfigError(path, "hal.replay.path", str(exc)) from None


def _urdf_file(ref: str, key: str, path: Path | str | None) -> str:
    """The file a URDF reference names, refused unless it exists."""
    try:
        file = resolve_urdf(ref)
    except ModuleNotFoundError as exc:
        raise ConfigError(path, key, f"{ref!r} needs the package {exc.name!r}") from None
    if not os.path.isfile(file):
        raise ConfigError(path, key, f"URDF not found: {file}")
    # parsed here first: urdfdom prints its parse errors to stderr, a second line
    try:
        root = ElementTree.parse(file).getroot()
    except (ElementTree.ParseError, OSError) as exc:
        raise ConfigError(path, key, f"{file} is not a URDF: {exc}") from None
    if root.tag != "robot":
        raise ConfigError(path, key, f"{file} is not a URDF: its root is <{root.tag}>, not <robot>")
    return file


def _check_robot(cfg: SkindConfig, path: Path | str | None) -> list[str]:
    """The URDFs exist; joints, tool link and capsule links are in the model; its frame names."""
    r = cfg.robot
    file = _urdf_file(r.urdf, "robot.urdf", path)
    if cfg.hal.backend == "pybullet" or emulator_mode(cfg) != "off":
        try:
            _urdf_file(r.sim_urdf, "robot.sim_urdf", path)
        except ConfigError as exc:
            if "needs the package" not in exc.problem:  # the simulator says so when it starts
                raise
    try:
        full = pin.buildModelFromUrdf(file)
    except (RuntimeError, ValueError) as exc:
        raise ConfigError(path, "robot.urdf", f"{file} is not a usable URDF: {exc}") from None
    for i, joint in enumerate(r.joints):
        if not full.existJointName(joint):
            raise ConfigError(path, f"robot.joints[{i}]", f"joint {joint!r} is not in {file}")
    if not full.existFrame(r.tool.link):
        raise ConfigError(path, "robot.tool.link", f"link {r.tool.link!r} is not in {file}")
    for i, cap in enumerate(r.body.capsules):
        if not full.existFrame(cap.link):
            raise ConfigError(
                path, f"robot.body.capsules[{i}].link", f"link {cap.link!r} is not in {file}"
            )
    try:
        kin = Kinematics(r.urdf, r.joints, r.tool.link, r.tool.xyz, r.tool.rpy)
    except ValueError as exc:  # the joints are not the chain's order
        raise ConfigError(path, "robot.joints", str(exc)) from None
    return [f.name for f in kin.model.frames]


def _check_buses(cfg: SkindConfig, path: Path | str | None) -> None:
    """Every skin bus names a python-can interface."""
    known = sorted(can.interfaces.VALID_INTERFACES)
    for i, bus in enumerate(cfg.skin.buses):
        if bus.interface not in known:
            raise ConfigError(
                path,
                f"skin.buses[{i}].interface",
                f"unknown python-can interface {bus.interface!r}; known: {', '.join(known)}",
            )


def _check_zenoh(cfg: SkindConfig, path: Path | str | None) -> None:
    """The key prefix, the endpoints and the Zenoh file are what Zenoh accepts."""
    try:
        Keys.for_robot(cfg.zenoh.prefix, cfg.robot.name)
    except ConfigError as exc:  # Zenoh appends its Rust source location: not for a user
        problem = re.sub(r" at /\S+:\d+\.?$", "", exc.problem)
        raise ConfigError(path, exc.key, problem) from None
    build_zenoh_config(cfg.zenoh, path)
