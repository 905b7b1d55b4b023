"""Run the scenario suite with every controller and write the results table (Markdown).

    python benchmarks/results_table.py [--out docs/results.md] [--jobs N] [DIR_OR_FILE ...]

Each controller's run is exactly ``skind bench DIR --controller C --json F``; the table puts the
three side by side per scenario.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

CONTROLLERS = ("qp", "flacco", "none")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("paths", nargs="*", default=["benchmarks/scenarios"])
    ap.add_argument("--out", type=Path, default=Path("docs/results.md"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--work", type=Path, default=Path("bench-out"))
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, dict[str, Any]]] = {}
    summaries: dict[str, str] = {}
    commands: list[str] = []
    for c in CONTROLLERS:
        js = args.work / f"results-{c}.json"
        cmd = [
            sys.executable,
            "-m",
            "skind",
            "bench",
            *args.paths,
            "--controller",
            c,
            "--json",
            str(js),
            "--out",
            str(args.work / "plots"),
            "--jobs",
            str(args.jobs),
        ]
        commands.append("skind " + " ".join(cmd[3:]))
        t0 = time.perf_counter()
        run = subprocess.run(cmd, capture_output=True, text=True, check=True)
        summaries[c] = run.stdout.strip().splitlines()[-1] + f" [{time.perf_counter() - t0:.0f} s]"
        for r in json.loads(js.read_text()):
            results.setdefault(r["name"], {})[c] = r
    lines = [
        "# Benchmark results",
        "",
        f"Produced by `python benchmarks/results_table.py` on {time.strftime('%Y-%m-%d')} "
        f"({platform.machine()}, {platform.python_version()}), which ran:",
        "",
        *[f"    {c}" for c in commands],
        "",
        "Per scenario and controller: reached (R) or not (-), minimum clearance from the "
        "simulator's geometry (cm), cycles in contact, final end-effector error (cm), and the "
        "largest commanded velocity/acceleration/jerk ratio. Blocked scenarios expect `-` with "
        "no contact.",
        "",
        "| scenario | " + " | ".join(CONTROLLERS) + " |",
        "|---|" + "---|" * len(CONTROLLERS),
    ]
    for name in sorted(results):
        cells = []
        for c in CONTROLLERS:
            r = results[name].get(c)
            if r is None:
                cells.append("n/a")
                continue
            ratio = max(r["max_velocity_ratio"], r["max_acceleration_ratio"], r["max_jerk_ratio"])
            cells.append(
                f"{'R' if r['reached'] else '-'} clear {100 * r['min_clearance']:.1f} "
                f"coll {r['collisions']} err {100 * r['final_error']:.1f} ratio {ratio:.2f}"
            )
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "Run summaries:", ""] + [f"- {c}: {s}" for c, s in summaries.items()]
    lines += [
        "",
        f"Cycle compute times per scenario are in the JSON files (`{args.work}/results-*.json`).",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
