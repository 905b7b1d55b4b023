"""``skind layout``, ``skind replay`` and ``skind record``: the skin's layout, logs and sessions."""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path
from typing import Any

from skind.config.skin import BITS_PER_FRAME, SkinConfig
from skind.errors import ConfigError, SkindError
from skind.perception.layout import ResolvedLayout, resolve_layout
from skind.perception.layout_io import layout_json, load_skin_config
from skind.perception.source import unit_specs


def register(sub: Any) -> None:
    """Add the skin subcommands."""
    p = sub.add_parser("layout", help="print the skin layout: buses, loads, units")
    p.add_argument("--config", help="TOML file (default: the built-in layout)")
    p.add_argument("--json", action="store_true", help="print the layout as JSON")
    p.set_defaults(func=cmd_layout)

    p = sub.add_parser(
        "replay", help="decode a recorded skin CAN log and print the driver's counters as JSON"
    )
    p.add_argument(
        "canlog", metavar="CANLOG", help="log in any python-can format (.log, .blf, ...)"
    )
    p.add_argument("--config", help="TOML file whose [skin] layout gives the units")
    p.add_argument(
        "--bus",
        help="decode every frame of the log as this bus (default: the only bus, or each bus's "
        "frames by channel)",
    )
    p.add_argument("--json", metavar="OUT", help="also write the JSON to OUT")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("record", help="run the daemon and record a session (CAN + joints)")
    p.add_argument("out", metavar="OUT", help="session directory to create")
    p.add_argument("--config", help="TOML file (default: config/sim.toml)")
    p.add_argument("--duration", type=float, help="stop after S seconds of loop time")
    p.set_defaults(func=cmd_record)


def skin_config(path: str | None) -> SkinConfig:
    """Load a file's skin configuration: ``cfg.skin`` once skind's config has it, else ``[skin]``.

    Without a file: the default configuration's skin if it has one, else the built-in layout.
    """
    from skind.config import SkindConfig, load_config

    if "skin" in SkindConfig.model_fields:
        skin = load_config(path).skin
        if isinstance(skin, SkinConfig):
            return skin
    if path is None:
        return SkinConfig()
    return load_skin_config(path)


def cmd_layout(args: argparse.Namespace) -> int:
    """Print the resolved layout (computing every bus's load; over 70 % is refused)."""
    resolved = resolve_layout(skin_config(args.config), path=args.config)
    if args.json:
        print(json.dumps(layout_json(resolved), indent=2))
        return 0
    print(_layout_text(resolved))
    return 0


def _layout_text(r: ResolvedLayout) -> str:
    lines = [
        f"{r.n_sensors} sensors, {len(r.units)} units, {len(r.buses)} buses "
        f"(load at {BITS_PER_FRAME} bit/frame; stale after {1000 * r.stale_after:.0f} ms)"
    ]
    for b in r.buses:
        lines.append(
            f"bus {b.name}: {b.interface} {b.channel} {b.bitrate} bit/s, {len(b.units)} units, "
            f"{b.frames_per_s:.0f} frames/s, load {100 * b.load:.1f} % "
            f"({100 * b.load_imu:.1f} % with IMU streaming)"
        )
        for ui in b.units:
            u = r.units[ui]
            lines.append(
                f"  unit {u.unit_id:3d} {u.link:14s} {u.n_sensors:2d} sensors "
                f"(global {u.first_index}..{u.first_index + u.n_sensors - 1})"
            )
    return "\n".join(lines)


def cmd_replay(args: argparse.Namespace) -> int:
    """Decode CANLOG through the daemon's driver; print (and optionally write) the counters."""
    from hal.skin import Counters, replay_log

    resolved = resolve_layout(skin_config(args.config), path=args.config)
    log = Path(args.canlog)
    if args.bus is not None:
        try:
            b = resolved.bus_index(args.bus)
        except KeyError as exc:
            raise ConfigError(args.config, "--bus", str(exc.args[0])) from None
        plan: list[tuple[int, object]] = [(b, None)]
    elif len(resolved.buses) == 1:
        plan = [(0, None)]
    else:
        plan = [(bus.index, bus.channel) for bus in resolved.buses]
    total = Counters()
    sensors = units = 0
    for b, channel in plan:
        try:
            res = replay_log(log, unit_specs(resolved, b), resolved.stale_after, channel=channel)
        except FileNotFoundError as exc:
            raise SkindError(str(exc)) from None
        except ValueError as exc:
            raise SkindError(str(exc)) from None
        total.add(res.counters)
        sensors += res.sensors_seen
        units += res.units_seen
    if len(plan) > 1 and total.frames == 0:
        raise ConfigError(
            args.config,
            "skin.buses",
            f"no frame of {log} is on a channel of the layout "
            f"({', '.join(repr(bus.channel) for bus in resolved.buses)}); choose one with --bus",
        )
    doc = {"counters": total.as_dict(), "sensors_seen": sensors, "units_seen": units}
    text = json.dumps(doc)
    print(text)
    if args.json:
        try:
            Path(args.json).write_text(text + "\n", encoding="utf-8")
        except OSError as exc:
            raise SkindError(f"cannot write {args.json}: {exc.strerror}") from None
    return 0


def _daemon_config(path: str | None) -> Any:
    """Load the daemon's configuration.

    Until skind's configuration has a ``skin`` section, a ``[skin]`` table in the file is left
    out here and read by :func:`skin_config`.
    """
    from skind.config import SkindConfig, load_config, parse_config

    if path is None or "skin" in SkindConfig.model_fields:
        return load_config(path)
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError):
        return load_config(path)  # reports the problem as a ConfigError
    data.pop("skin", None)
    return parse_config(data, path)


def cmd_record(args: argparse.Namespace) -> int:
    """Run the daemon with a :class:`~skind.tools.recording.Recorder` on every skin bus."""
    from skind.perception.source import source_buses
    from skind.tools.recording import Recorder

    try:
        from skind.runtime.daemon import run_daemon
    except ImportError as exc:  # pragma: no cover - the daemon module is part of skind
        print(f"skind record: error: the daemon is not available: {exc}", file=sys.stderr)
        return 2
    cfg = _daemon_config(args.config)
    skin = getattr(cfg, "skin", None)
    if not isinstance(skin, SkinConfig):
        skin = skin_config(args.config)
    resolved = resolve_layout(skin, path=args.config)
    backend = cfg.hal.backend
    recorder = Recorder(
        args.out,
        source_buses(resolved),
        cfg.robot.joints,
        frame_clock="loop" if backend in ("pybullet", "replay") else "host",
        clock="sim"
        if backend == "replay" or (backend == "pybullet" and cfg.hal.pybullet.pacing == "lockstep")
        else ("host" if backend == "pybullet" else "hal"),
        manifest={"config": cfg.model_dump(mode="json"), "backend": backend},
    )
    try:
        status = run_daemon(cfg, duration=args.duration, recorder=recorder)
    finally:
        recorder.close()
    print(f"skind record: session written to {args.out} ({recorder.samples} joint samples)")
    return status
