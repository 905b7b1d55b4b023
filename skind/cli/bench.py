"""``skind bench``: benchmark scenarios on ground truth."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from skind.config import load_config


def register(sub: Any) -> None:
    """Add the bench subcommand."""
    p = sub.add_parser(
        "bench", help="run benchmark scenarios in lockstep simulation (see shared/spec/scenario.md)"
    )
    p.add_argument("paths", nargs="+", metavar="FILE_OR_DIR")
    p.add_argument("--controller", choices=("qp", "flacco", "none"), default="qp")
    p.add_argument("--json", type=Path, help="write the results as a JSON list")
    p.add_argument(
        "--out",
        type=Path,
        default=Path("bench-out"),
        help="folder for the plots (one PNG per scenario; default bench-out)",
    )
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--config", help="base configuration (default: config/sim.toml)")
    p.add_argument(
        "--jobs",
        type=int,
        default=os.cpu_count() or 1,
        help="scenarios run in parallel, one process each (default: CPU count)",
    )
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    """Validate every scenario first, then run them; 0 when all ran."""
    from skind.tools.bench import run_bench
    from skind.tools.scenario import collect_scenarios

    scenarios = collect_scenarios(args.paths)
    base = load_config(args.config)
    run_bench(
        scenarios,
        base,
        args.controller,
        args.json,
        None if args.no_plots else args.out,
        jobs=max(1, args.jobs),
    )
    return 0
