"""Where a paper grid's wall time went, per task config, from the cells it stored.

Every cell of a ``torchrl-delay-paper`` run holds the seconds its job took as a share of the
grid's wall time (the time since the previous batch finished, split over the batch's jobs), so the
cells of one grid add up to its wall time whatever the backend. This script reads the cells under
``<out>/cells/`` written by one code version (``--package``: the package digest of the newest cell
unless given), attributes each to the first task config in ``--configs`` whose fields it matches
(task or env, policy, episodes, episode length, seed batch; a job that runs the world model also
its world model), and writes per config the jobs, their instance-steps (an upper bound: episodes
that end early take fewer) and seconds, with the total beside the wall time measured around the
command (``--wall``). A job without the world model that two configs of a task share (a
``*_per_block`` config beside the task's default) counts once, for the config listed first.

Run::

    python benchmarks/grid_time.py --out outputs/paper --wall 4321 \\
        --command "torchrl-delay-paper --task-config ... backend=process workers=2" \\
        --configs configs/paper/mamujoco_walker2d_2x3.yaml configs/paper/mamujoco_walker2d_2x3_per_block.yaml \\
        --write results/paper/grid_time.md
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from importlib.metadata import version
from pathlib import Path

from torchrl_delay.config import config_to_dict, load_config
from torchrl_delay.experiments.config import ExperimentConfig
from torchrl_delay.experiments.runner import _with_task_defaults

#: the config fields a cell is matched on (besides the world model of a GRU job)
MATCHED = ("task", "env", "policy", "episodes", "max_steps", "seed_batch")


def _cells(out: Path, package: str | None) -> list[dict]:
    files = sorted((out / "cells").glob("*.json"), key=lambda p: p.stat().st_mtime)
    cells = []
    for path in files:
        try:
            cells.append(json.loads(path.read_text()))
        except (OSError, ValueError):
            continue
    if not cells:
        raise SystemExit(f"no cells under {out / 'cells'}")
    package = package or cells[-1]["fingerprint"]["package"]
    return [c for c in cells if c["fingerprint"]["package"] == package]


def _matches(cell: dict, config: dict) -> bool:
    fp = cell["fingerprint"]
    if any(fp["config"].get(k) != config.get(k) for k in MATCHED):
        return False
    model = fp.get("world_model", {}).get("field")
    return model is None or model == config["world_model"]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="outputs/paper", help="the grid's --out")
    parser.add_argument("--configs", nargs="+", required=True, help="the grid's task configs")
    parser.add_argument("--command", required=True, help="the grid's command, as run")
    parser.add_argument("--wall", type=float, required=True, help="its measured wall seconds")
    parser.add_argument("--package", default=None, help="package digest of the grid's cells")
    parser.add_argument("--write", default=None, help="write the Markdown here")
    args = parser.parse_args(argv)
    cells = _cells(Path(args.out), args.package)
    configs = [
        (path, _with_task_defaults(config_to_dict(load_config(ExperimentConfig, path))))
        for path in args.configs
    ]
    rows, claimed = [], set()
    for path, config in configs:
        mine = [c for c in cells if c["key"] not in claimed and _matches(c, config)]
        claimed.update(c["key"] for c in mine)
        steps = len(mine) * config["episodes"] * config["max_steps"]
        seconds = sum(c["seconds"] for c in mine)
        rows.append((path, config, len(mine), steps, seconds))
    total = sum(r[4] for r in rows)
    lines = [
        "# The paper grid's wall time",
        "",
        f"Machine: {os.cpu_count()} CPU cores, {platform.machine()}, torch {version('torch')}. "
        "Each job's seconds are its share of the grid's wall time (the time since the previous "
        "batch of jobs finished, split over the batch), so the rows add up to the wall time "
        "whatever the backend; a job that two configs of a task share (one without the world "
        "model) counts for the config listed first.",
        "",
        "| task config | seeds x episodes x steps | jobs | instance-steps (at most) | wall seconds "
        "| share |",
        "|---|---|---|---|---|---|",
    ]
    for path, config, jobs, steps, seconds in rows:
        scale = f"{len(config['seeds'])} x {config['episodes']} x {config['max_steps']}"
        share = seconds / total if total else 0.0
        lines.append(f"| `{path}` | {scale} | {jobs} | {steps:,} | {seconds:.0f} | {share:.0%} |")
    unclaimed = len(cells) - len(claimed)
    lines += [
        "",
        f"Cells' seconds in all: {total:.0f} s; wall time measured around the command: "
        f"{args.wall:.0f} s ({args.wall / 3600:.2f} h); cells of no listed config: {unclaimed}.",
        "",
        f"Command: `{args.command}`",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.write:
        Path(args.write).write_text(text)


if __name__ == "__main__":
    main()
