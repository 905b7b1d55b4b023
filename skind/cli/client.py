"""Client subcommands: ``skind goal``, ``skind stop``, ``skind recover`` and ``skind state``.

They talk to a running daemon over Zenoh (``shared/spec/zenoh-api.md``) and print the replies
as JSON lines on stdout. Exit status: 0 when the request was accepted (with ``goal --wait``:
the goal was reached), 1 when the daemon refused it (or the goal ended without being reached),
2 when no daemon answered. Each first waits (``--ready-timeout``) for the daemon's liveliness
token, which it declares once its loop runs and its skin has reported.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import Any

import zenoh

from skind.api.client import (
    DEFAULT_ENDPOINT,
    DaemonError,
    StateTimeoutError,
    send_goal,
    send_recover,
    send_stop,
    wait_for_daemon,
    wait_for_state,
)
from skind.errors import GoalError

#: modes in which a goal's motion has ended, one way or the other.
_GOAL_ENDED = ("reached", "stopped", "idle")


def _print(doc: dict[str, Any]) -> None:
    print(json.dumps(doc), flush=True)


def _common(timeout: float) -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    group = common.add_argument_group("connection")
    group.add_argument(
        "--endpoint",
        default=DEFAULT_ENDPOINT,
        help=f"Zenoh locator of the daemon or a router (default {DEFAULT_ENDPOINT})",
    )
    group.add_argument("--robot", default="panda", help="robot name in the keys (default panda)")
    group.add_argument("--prefix", default="skind", help="key prefix (default skind)")
    group.add_argument(
        "--timeout",
        type=float,
        default=timeout,
        metavar="S",
        help=f"seconds to wait for the daemon's answer (default {timeout:g})",
    )
    group.add_argument(
        "--ready-timeout",
        type=float,
        default=30.0,
        metavar="S",
        help="seconds to wait for the daemon to be ready, i.e. its liveliness token "
        "(a first start compiles kernels; default 30)",
    )
    return common


def _session(args: argparse.Namespace) -> zenoh.Session:
    """A session to a ready daemon: one that has declared ``<prefix>/<robot>/alive``."""

    def waiting() -> None:
        print(
            f"skind {args.command}: waiting for skind on {args.endpoint} "
            f"(up to {args.ready_timeout:g} s; a first start compiles kernels)",
            file=sys.stderr,
            flush=True,
        )

    return wait_for_daemon(
        args.endpoint, args.prefix, args.robot, args.ready_timeout, on_wait=waiting
    )


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the client subcommands to the ``skind`` parser."""
    p = subparsers.add_parser(
        "goal",
        parents=[_common(5.0)],
        help="send an end-effector goal to the daemon",
        description="Send a goal (position in m, base frame) and print the reply as JSON.",
    )
    for axis in "xyz":
        p.add_argument(axis.upper(), type=float, help=f"target {axis} (m)")
    p.add_argument(
        "--orientation",
        type=float,
        nargs=4,
        metavar=("QX", "QY", "QZ", "QW"),
        help="target quaternion [x, y, z, w]; position-only goal without it",
    )
    p.add_argument("--max-speed", type=float, metavar="V", help="end-effector speed limit (m/s)")
    p.add_argument("--id", dest="goal_id", metavar="ID", help="goal id (default: generated)")
    p.add_argument(
        "--wait",
        action="store_true",
        help="wait until the goal is reached (or stopped, replaced, faulted); print that state",
    )
    p.add_argument(
        "--wait-timeout",
        type=float,
        default=120.0,
        metavar="S",
        help="seconds --wait waits for the motion to end (default 120)",
    )
    p.set_defaults(func=_goal)

    p = subparsers.add_parser(
        "stop",
        parents=[_common(5.0)],
        help="stop the robot in a controlled way and hold",
        description="Ask the daemon for a controlled stop and print the reply as JSON.",
    )
    p.set_defaults(func=_stop)

    p = subparsers.add_parser(
        "recover",
        parents=[_common(30.0)],
        help="clear a fault once its cause is gone",
        description="Ask the daemon to clear a fault; print the resulting mode as JSON.",
    )
    p.set_defaults(func=_recover)

    p = subparsers.add_parser(
        "state",
        parents=[_common(5.0)],
        help="print one state sample",
        description="Wait for one state sample from the daemon and print it as JSON.",
    )
    p.set_defaults(func=_state)


def _goal(args: argparse.Namespace) -> int:
    with _session(args) as session:
        try:
            reply = send_goal(
                session,
                args.prefix,
                args.robot,
                (args.X, args.Y, args.Z),
                orientation=args.orientation,
                max_speed=args.max_speed,
                goal_id=args.goal_id,
                timeout=args.timeout,
            )
        except GoalError as exc:
            _print({"accepted": False, "error": str(exc)})
            print(f"skind goal: refused: {exc}", file=sys.stderr)
            return 1
        _print(reply)
        if not args.wait:
            return 0
        goal_id = reply.get("id")
        seen = False

        def ended(state: dict[str, Any]) -> bool:
            nonlocal seen
            if state.get("mode") == "fault":
                return True
            if state.get("goal_id") == goal_id:
                seen = True
                return state.get("mode") in _GOAL_ENDED
            return seen  # the loop had our goal, now another one: ours was replaced

        try:
            final = wait_for_state(session, args.prefix, args.robot, ended, args.wait_timeout)
        except StateTimeoutError as exc:
            _print(exc.last)
            print(f"skind goal: {exc}", file=sys.stderr)
            return 1
        _print(final)
        return 0 if final.get("mode") == "reached" and final.get("goal_id") == goal_id else 1


def _command(args: argparse.Namespace, send: Callable[..., dict[str, Any]]) -> int:
    with _session(args) as session:
        try:
            reply = send(session, args.prefix, args.robot, timeout=args.timeout)
        except DaemonError as exc:
            _print(exc.reply)
            print(f"skind {args.command}: {exc}", file=sys.stderr)
            return 1
    _print(reply)
    return 0


def _stop(args: argparse.Namespace) -> int:
    return _command(args, send_stop)


def _recover(args: argparse.Namespace) -> int:
    return _command(args, send_recover)


def _state(args: argparse.Namespace) -> int:
    with _session(args) as session:
        state = wait_for_state(session, args.prefix, args.robot, lambda _s: True, args.timeout)
    _print(state)
    return 0
