"""``skind run``, ``skind demo`` and ``skind check-config``."""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from typing import Any

from skind.config import SkindConfig, load_config
from skind.errors import SkindError

#: goals the demo client cycles through (m, base frame): around the front of the Panda
DEMO_GOALS: tuple[tuple[float, float, float], ...] = (
    (0.45, 0.25, 0.40),
    (0.40, -0.25, 0.30),
    (0.55, 0.00, 0.55),
    (0.30, 0.00, 0.49),
)


def register(sub: Any) -> None:
    """Add the daemon subcommands."""
    p = sub.add_parser("run", help="run the daemon until SIGINT/SIGTERM (or --duration)")
    p.add_argument("--config", help="TOML file (default: config/sim.toml)")
    p.add_argument("--duration", type=float, help="stop after S seconds of loop time")
    p.add_argument("--quiet", action="store_true", help="no status lines")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("demo", help="the daemon on the embedded default plus a goal client")
    p.add_argument("--config", help="TOML file (default: config/sim.toml)")
    p.add_argument("--forever", action="store_true", help="cycle the goals until SIGINT")
    p.add_argument(
        "--wait",
        type=float,
        default=180.0,
        metavar="S",
        help="how long the client waits for the daemon to become ready (s, default 180)",
    )
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("check-config", help="validate a file and print the resolved config")
    p.add_argument("file")
    p.add_argument(
        "--build",
        action="store_true",
        help="also build every stage (compiles the numba kernels into the cache; opens nothing)",
    )
    p.set_defaults(func=cmd_check_config)


def checked_config(path: str | None) -> SkindConfig:
    """Load ``path`` (None: the embedded default) and run every check ``run`` depends on.

    Raises:
        ConfigError: the schema or a semantic check (:func:`skind.runtime.validation.validate`)
            refuses the file; the message names it, the dotted key and what was expected.
    """
    from skind.runtime.validation import validate

    cfg = load_config(path)
    validate(cfg, path)
    return cfg


def cmd_run(args: argparse.Namespace) -> int:
    """Run the daemon."""
    from skind.runtime.daemon import run_daemon

    cfg = checked_config(args.config)
    return run_daemon(cfg, duration=args.duration, status_lines=not args.quiet)


def cmd_check_config(args: argparse.Namespace) -> int:
    """Validate a configuration file and print it resolved (defaults filled in) as JSON.

    It refuses what ``run`` refuses before opening anything (:func:`checked_config`).
    """
    cfg = checked_config(args.file)
    print(json.dumps(cfg.model_dump(mode="json"), indent=2))
    if args.build:
        from skind.runtime.builder import build_components

        build_components(cfg).close()
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """Run the daemon with a client thread that sends goals over Zenoh and waits for each."""
    from skind.runtime.daemon import run_daemon

    cfg = checked_config(args.config)
    stop = threading.Event()
    result: dict[str, Any] = {"reached": 0, "sent": 0}

    def client_goals() -> None:
        from skind.api.client import send_goal, wait_for_daemon, wait_for_state
        from skind.errors import GoalError

        endpoint = (cfg.zenoh.listen or ("tcp/127.0.0.1:7447",))[0]

        def waiting() -> None:
            print(
                f"demo: waiting for skind on {endpoint} (a first start compiles the numba "
                f"kernels, up to a minute; giving up after {args.wait:g} s)",
                flush=True,
            )

        session = wait_for_daemon(
            endpoint, cfg.zenoh.prefix, cfg.robot.name, args.wait, on_wait=waiting
        )
        with session:
            while not stop.is_set():
                for goal in DEMO_GOALS:
                    if stop.is_set():
                        return
                    try:
                        reply = send_goal(session, cfg.zenoh.prefix, cfg.robot.name, goal)
                    except GoalError as exc:
                        print(f"demo: goal {goal} refused: {exc}", flush=True)
                        time.sleep(1.0)
                        continue
                    result["sent"] += 1
                    print(f"demo: sent goal {goal} -> {reply}", flush=True)
                    gid = reply.get("id")

                    def done(s: dict[str, Any], gid: Any = gid) -> bool:
                        return s.get("goal_id") == gid and s.get("mode") in (
                            "reached",
                            "stopped",
                            "fault",
                        )

                    state = wait_for_state(
                        session, cfg.zenoh.prefix, cfg.robot.name, done, timeout=15.0
                    )
                    mode = None if state is None else state.get("mode")
                    print(f"demo: goal {goal} ended in mode {mode}", flush=True)
                    if mode == "reached":
                        result["reached"] += 1
                    time.sleep(0.5)
                if not args.forever:
                    break

    def client() -> None:
        """The goal client; whatever ends it (its last goal, an error) ends the demo."""
        try:
            client_goals()
        except SkindError as exc:
            print(f"demo: error: {exc}", flush=True)
            result["error"] = str(exc)
        finally:
            stop.set()

    th = threading.Thread(target=client, name="skind-demo-client", daemon=True)

    def watcher() -> None:
        stop.wait()
        import os
        import signal

        os.kill(os.getpid(), signal.SIGINT)

    th.start()
    threading.Thread(target=watcher, name="skind-demo-watch", daemon=True).start()
    status = run_daemon(cfg)
    stop.set()
    th.join(timeout=5.0)
    print(f"demo: {result['reached']} of {result['sent']} goals reached", flush=True)
    if "error" in result or result["reached"] == 0:
        print("demo: no goal was reached", file=sys.stderr)
        return 1
    return status
