"""ρ with its seed-bootstrap interval for every compensating method and delay setting of finished runs.

Reads each run folder's ``results.csv`` (the runner's per-seed rows) and prints, per setting and
method, ρ of the seed means and its paired seed-bootstrap interval
(:func:`~torchrl_delay.experiments.runner.recovery_interval`), with the stale and undelayed returns
the ratio is taken between. ``--out`` also writes the table as markdown::

    python benchmarks/recovery_intervals.py results/paper/mpe_simple_tag_v3_pretrained_prey_chase/a_fixed_delay
    python benchmarks/recovery_intervals.py RUN [RUN ...] --level 0.9 --settings fixed:6 fixed:12 --out t.md
"""

from __future__ import annotations

import argparse
import csv
import math
import statistics
from pathlib import Path

from torchrl_delay.experiments.runner import recovery_interval

SKIP = ("undelayed", "stale")


def _fmt(x: float) -> str:
    return (
        "–" if math.isnan(x) else "∞" if x == math.inf else "-∞" if x == -math.inf else f"{x:.2f}"
    )


def interval_rows(run: Path, level: float, settings: list[str] | None) -> list[str]:
    """Markdown rows ``| run | setting | method | stale | undelayed | ρ [low, high] |``."""
    by: dict[tuple[str, str], dict[int, float]] = {}
    with open(run / "results.csv", newline="") as f:
        for r in csv.DictReader(f):
            by.setdefault((r["method"], r["setting"]), {})[int(r["seed"])] = float(r["mean_return"])
    undelayed = by.get(("undelayed", "none"))
    if not undelayed:
        raise SystemExit(f"{run}: no undelayed rows in results.csv (not a runner's output?)")
    rows = []
    for (method, setting), values in sorted(by.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        if method in SKIP or (settings and setting not in settings):
            continue
        stale = by.get(("stale", setting))
        if not stale:
            continue
        rho, low, high = recovery_interval(values, stale, undelayed, level=level)
        rows.append(
            f"| {run} | {setting} | {method} | {statistics.fmean(stale.values()):.2f} | "
            f"{statistics.fmean(undelayed.values()):.2f} | {_fmt(rho)} [{_fmt(low)}, {_fmt(high)}] |"
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders with a results.csv")
    parser.add_argument("--level", type=float, default=0.9, help="interval level (default 0.9)")
    parser.add_argument("--settings", nargs="*", default=None, help="only these settings")
    parser.add_argument("--out", type=Path, default=None, help="also write the markdown table")
    args = parser.parse_args()
    lines = [
        f"| run | setting | method | stale | undelayed | ρ [{100 * args.level:.0f} % seed bootstrap] |",
        "|---|---|---|---|---|---|",
    ]
    for run in args.runs:
        lines += interval_rows(run, args.level, args.settings)
    text = "\n".join(lines)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
