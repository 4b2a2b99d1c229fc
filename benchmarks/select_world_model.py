"""Choose a task's default world model by its recovery ratio on validation seeds.

Each candidate checkpoint (per-block, receiver context, joint receiver, ...) runs the fixed-delay
sweep of the task config (``undelayed``, ``stale``, ``gru_kalman``) on seeds disjoint from the
reported ones (the paper runs use seeds 0-7; the default here is 100-107), and the candidate with the
best mean ρ over the delays wins. Ties within ``--tie`` (default 0.02) go to the earlier candidate,
so list the cheaper model first. Prints a markdown table and writes it with ``--out``::

    python benchmarks/select_world_model.py --task-config configs/paper/mpe_simple_tag_v3_chase.yaml \
        --candidates per-block=artifacts/world_models/mpe_simple_tag_v3_chase.pt \
                     joint=artifacts/world_models/mpe_simple_tag_v3_chase_joint.pt \
        --out results/world_models/selection/mpe_simple_tag_v3_chase.md

``KEY=VALUE`` overrides any field of the task config (``episodes=25``, ``max_steps=...``).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from pathlib import Path

from torchrl_delay.config import load_config
from torchrl_delay.experiments import ExperimentConfig
from torchrl_delay.experiments.runner import run_experiment
from torchrl_delay.experiments.sweeps import recovery_by_delay


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task-config", required=True, help="configs/paper/<task>.yaml")
    parser.add_argument(
        "--candidates", nargs="+", required=True, help="name=checkpoint (a path, or a YAML map)"
    )
    parser.add_argument("--seeds", default="100-107", help="validation seeds, a-b or a,b,c")
    parser.add_argument("--delays", default="2,4,6,8,10,12", help="fixed delays of the sweep")
    parser.add_argument("--tie", type=float, default=0.02, help="mean-ρ margin counted as a tie")
    parser.add_argument("--out", default=None, help="write the table to this markdown file")
    parser.add_argument("--work", default="outputs/selection", help="folder of the runs")
    parser.add_argument("overrides", nargs="*", help="KEY=VALUE overrides of the task config")
    args = parser.parse_args(argv)
    if "-" in args.seeds:
        lo, hi = (int(v) for v in args.seeds.split("-"))
        seeds = list(range(lo, hi + 1))
    else:
        seeds = [int(v) for v in args.seeds.split(",")]
    delays = [int(v) for v in args.delays.split(",")]
    settings = "[" + ",".join(["fixed:0"] + [f"fixed:{d}" for d in delays]) + "]"
    results = []
    base = load_config(ExperimentConfig, args.task_config)
    run = base.run or (base.task or "task").replace("/", "_")
    for spec in args.candidates:
        name, _, path = spec.partition("=")
        if not path:
            parser.error(f"candidate {spec!r}: write name=checkpoint")
        cfg = load_config(
            ExperimentConfig,
            args.task_config,
            overrides=[
                *args.overrides,
                f"world_model={path}",
                "methods=[undelayed,stale,gru_kalman]",
                f"settings={settings}",
                f"seeds=[{','.join(map(str, seeds))}]",
                f"out_dir={Path(args.work) / run / name}",
                "progress=false",
            ],
        )
        rho = recovery_by_delay(run_experiment(cfg)).get("gru_kalman", {})
        values = [rho.get(d, math.nan) for d in delays]
        finite = [v for v in values if not math.isnan(v)]
        mean = statistics.fmean(finite) if finite else math.nan
        results.append((name, path, values, mean, cfg.episodes))
    best = None
    for i, (_, _, _, mean, _) in enumerate(results):
        if math.isnan(mean):
            continue
        if best is None or mean > results[best][3] + args.tie:
            best = i
    episodes = results[0][4]
    lines = [
        f"World-model selection for `{args.task_config}`: ρ of GRU–Kalman on validation seeds "
        f"{seeds[0]}..{seeds[-1]} × {episodes} episodes (disjoint from the reported seeds); the "
        f"best mean ρ wins, a margin under {args.tie} counts as a tie (the earlier candidate). "
        "Command: `python benchmarks/select_world_model.py " + " ".join(argv or sys.argv[1:]) + "`",
        "",
        "| candidate | checkpoint | " + " | ".join(f"ρ d={d}" for d in delays) + " | mean | |",
        "|---|---|" + "---|" * (len(delays) + 2),
    ]
    for i, (name, path, values, mean, _) in enumerate(results):
        cells = " | ".join(f"{v:.2f}" for v in values)
        lines.append(
            f"| {name} | `{path}` | {cells} | {mean:.2f} | {'**chosen**' if i == best else ''} |"
        )
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    return text


if __name__ == "__main__":
    main()
