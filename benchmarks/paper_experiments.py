"""The paper's experiments a–c for one task, and the cross-task summary (README's headline table).

python benchmarks/paper_experiments.py --task-config configs/paper/vmas_balance.yaml
python benchmarks/paper_experiments.py --task-config configs/paper/mpe_simple_tag_v3.yaml \\
    --experiments a_fixed_delay,b_random_loss seeds=[0,1] episodes=16   # a quick run (key=value overrides)
python benchmarks/paper_experiments.py --task-config configs/paper/vmas_balance.yaml --backend ray
python benchmarks/paper_experiments.py --summary                # results/paper/summary.md
python benchmarks/paper_experiments.py --merge results/paper/vmas_balance/a_fixed_delay /tmp/more/vmas_balance/a_fixed_delay

Experiments (``torchrl_delay.experiments.sweeps.EXPERIMENTS``): ``a_fixed_delay`` (fixed delay 0..12),
``b_random_loss`` (uniform [3, 9] / [6, 12], 10 % / 30 % bursty loss at delay 6), ``c_noise`` (0 / 10 /
20 % observation noise at delays 6 and 12), ``d_horizon`` (MPE: the prediction-horizon / history-window
analysis at delays 6 and 12, RDC's ρ beside). By default a task runs the experiments the paper ran on
it (``d_horizon`` on MPE only). Defaults as in the paper: the task config's seeds and
episodes (8 seeds x 50 episodes). Each experiment writes ``<out>/<task>/<experiment>/`` with the
runner's ``results.csv``, ``settings.json`` (the exact config), ``table.md`` and a PNG, and a
``command.txt`` with the command line that made it.

``--merge RUN OTHER...`` joins runs of one experiment that were split over seeds or settings (see
``torchrl_delay.experiments.runner.merge_runs``: same config otherwise, jobs computed twice must agree
exactly) into ``RUN`` and appends the other runs' commands to its ``command.txt``.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path

import torch
import yaml

from torchrl_delay.experiments.backends import BACKENDS
from torchrl_delay.experiments.sweeps import (
    EXPERIMENTS,
    default_experiments,
    experiment_config,
    horizon_table,
    summary_table,
)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--task-config", help="configs/paper/<task>.yaml")
    parser.add_argument(
        "--experiments",
        default=None,
        help=f"comma-separated, from {','.join(sorted(EXPERIMENTS))} (default: those the paper ran "
        "on the task)",
    )
    parser.add_argument("--out", default="results/paper")
    parser.add_argument(
        "--summary",
        action="store_true",
        help="only write <out>/summary.md (and re-write every run's table.md and plot from its CSV)",
    )
    parser.add_argument(
        "--merge",
        nargs="+",
        metavar="RUN",
        help="merge the runs after the first into the first (runner.merge_runs), then exit",
    )
    parser.add_argument("--backend", choices=BACKENDS, default=None)
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--ray-address", default=None)
    parser.add_argument(
        "overrides", nargs="*", help="key=value (YAML values) for the runner config"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.merge:
        from torchrl_delay.experiments.runner import merge_runs

        if len(args.merge) < 2:
            parser.error("--merge needs the run to merge into and at least one other run")
        target, others = args.merge[0], args.merge[1:]
        rows = merge_runs(target, *others)
        commands = [Path(target, "command.txt").read_text().strip()]
        commands += [Path(o, "command.txt").read_text().strip() for o in others]
        commands.append(
            "# merged (runner.merge_runs: seeds and settings joined, shared jobs identical): "
            "python " + " ".join(shlex.quote(a) for a in sys.argv)
        )
        Path(target, "command.txt").write_text("\n".join(commands) + "\n")
        print(f"{target}: {len(rows)} rows from {len(args.merge)} runs")
        print(Path(target, "table.md").read_text())
        return
    if not args.summary:
        if not args.task_config:
            parser.error("--task-config is required (or --summary)")
        from torchrl_delay.experiments.runner import run_experiment

        with open(args.task_config) as f:
            task_config = yaml.safe_load(f)
        overrides = {}
        for item in args.overrides:
            key, sep, value = item.partition("=")
            if not sep:
                parser.error(f"override {item!r} is not key=value")
            overrides[key] = yaml.safe_load(value)
        for key in ("backend", "workers", "ray_address"):
            if getattr(args, key) is not None:
                overrides[key] = getattr(args, key)
        command = "python " + " ".join(shlex.quote(a) for a in sys.argv)
        names = (
            [n for n in args.experiments.split(",") if n]
            if args.experiments
            else default_experiments(task_config["task"])
        )
        unknown = sorted(set(names) - set(EXPERIMENTS))
        if unknown:
            parser.error(f"unknown experiments {unknown}; choose from {sorted(EXPERIMENTS)}")
        for name in names:
            config = experiment_config(task_config, name, args.out, **overrides)
            os.makedirs(config["out_dir"], exist_ok=True)
            with open(os.path.join(config["out_dir"], "command.txt"), "w") as f:
                f.write(command + "\n")
            print(f"\n=== {task_config['task']}: {name} -> {config['out_dir']}")
            run_experiment(config)
    if args.summary:  # the per-run tables follow the current ρ rule too
        from torchrl_delay.experiments.runner import rewrite_outputs

        for csv_path in sorted(Path(args.out).glob("*/*/results.csv")):
            rewrite_outputs(csv_path.parent)
    text = summary_table(args.out)
    horizons = horizon_table(args.out)
    print("\n" + text + "\n\n" + horizons)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "summary.md"), "w") as f:
        f.write(
            "Recovery ratio ρ = (R − R_stale)/(R_undelayed − R_stale) from each task's "
            "`a_fixed_delay/results.csv` (`python benchmarks/paper_experiments.py --summary`); "
            "– where the delay's cost is not measurable (`experiments.runner.gap_noise`: not "
            "positive, within two standard errors of its paired per-seed mean, or below 1 % of "
            "|R_undelayed|).\n\n" + text + "\n\n"
            "History window (`d_horizon`, MPE): ρ of GRU–Kalman when at most h steps are predicted "
            "past the newest packet (h = ∞ is the full method); RDC's ρ from its published returns "
            "(best compensator, window k = 9).\n\n" + horizons + "\n"
        )


if __name__ == "__main__":
    main()
