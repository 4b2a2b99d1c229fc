"""``torchrl-delay-paper``: the paper's experiments of one or more tasks, merging runs, the summary.

A task config names a registered task, or your own env (``task: null``, ``env``, ``layout``,
``policy``, ``world_model``: the fields of ``torchrl-delay-experiment``'s config).

Examples::

    torchrl-delay-paper --task-config configs/paper/vmas_balance.yaml
    torchrl-delay-paper --task-config configs/paper/mpe_simple_tag_v3.yaml \\
        --experiments a_fixed_delay,b_random_loss seeds=[0,1] episodes=16
    torchrl-delay-paper --task-config configs/paper/vmas_balance.yaml backend=ray
    torchrl-delay-paper --task-config configs/paper/vmas_balance.yaml \\
        --task-config configs/paper/mpe_simple_spread_v3.yaml backend=process workers=2
    torchrl-delay-paper --summary                      # outputs/paper/summary.md
    torchrl-delay-paper --merge outputs/paper/vmas_balance/a_fixed_delay \\
        outputs/more/vmas_balance/a_fixed_delay

Experiments (:data:`torchrl_delay.experiments.sweeps.EXPERIMENTS`): ``a_fixed_delay`` (fixed delay
0..12), ``b_random_loss`` (uniform [3, 9] / [6, 12], 10 % / 30 % bursty loss at delay 6), ``c_noise``
(0 / 10 / 20 % observation noise at delays 6 and 12), ``d_horizon`` (MPE: the prediction-horizon /
history-window analysis at delays 6 and 12, RDC's ρ beside), ``e_action_delay`` (delayed commands
1..8 against the look-ahead prediction; only when asked for). By default a task runs the
experiments the paper ran on it (``d_horizon`` on MPE only), with the task config's seeds and
episodes. Each experiment writes ``<out>/<run>/<experiment>/``: the runner's ``results.csv``,
``settings.json`` (the exact config), ``table.md``, a plot, and ``command.txt`` (the command that
made it). ``KEY=VALUE`` overrides apply to every experiment's config. ``--task-config`` may be
given several times: the experiments of every task then run as one grid, as a single task's
experiments always do (:func:`~torchrl_delay.experiments.runner.run_grid`: every job not done yet
in one pool of the ``backend``, ``process`` with ``workers=2`` for two cores or ``ray`` for a
cluster, one progress bar and remaining time for the whole grid). All runs under ``--out`` share
``<out>/cells/``, each finished job's result keyed by a fingerprint of its config, code and
checkpoints (:mod:`torchrl_delay.experiments.cells`): a job two experiments or two runs share (a
``*_per_block`` config's jobs without the world model, beside the task's default) runs once, and the
same command run again (after an interruption, or with more seeds) runs only the jobs not done yet
(``resume=false``: all of them).

``--merge RUN OTHER...`` joins runs of one experiment split over seeds or settings
(:func:`~torchrl_delay.experiments.runner.merge_runs`: same config otherwise, jobs computed twice
must agree exactly) into ``RUN`` and appends the other runs' commands to its ``command.txt``.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path

from torchrl_delay.config import add_config_arguments, load_config
from torchrl_delay.experiments.config import ExperimentConfig
from torchrl_delay.experiments.sweeps import (
    EXPERIMENTS,
    default_experiments,
    experiment_config,
    horizon_table,
    summary_table,
)

__all__ = ["main"]

PROG = "torchrl-delay-paper"


def build_parser() -> argparse.ArgumentParser:
    """The command's parser (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--experiments",
        default=None,
        help=f"comma-separated, from {','.join(sorted(EXPERIMENTS))} (default: those the paper ran "
        "on the task)",
    )
    parser.add_argument("--out", default="outputs/paper", help="root of the runs' folders")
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
    return add_config_arguments(parser, ExperimentConfig, flag="--task-config", many=True)


def main(argv: list[str] | None = None) -> None:
    """Parse ``argv`` (default ``sys.argv[1:]``) and run, merge or summarise."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args = parser.parse_intermixed_args(argv)
    command = " ".join([PROG, *(shlex.quote(a) for a in argv)])
    # imported after parsing: --help and usage errors answer without importing torchrl
    import torch

    from torchrl_delay.experiments.runner import rewrite_outputs, run_grid

    torch.set_num_threads(1)
    if args.merge:
        _merge(parser, args.merge, command)
        return
    if not args.summary:
        if not args.config:
            parser.error("--task-config is required (or --summary, or --merge)")
        configs = []
        try:
            for path in args.config:
                task_config = load_config(ExperimentConfig, path)
                names = (
                    [n for n in args.experiments.split(",") if n]
                    if args.experiments
                    else default_experiments(task_config.task)
                )
                unknown = sorted(set(names) - set(EXPERIMENTS))
                if unknown:
                    parser.error(
                        f"unknown experiments {unknown}; choose from {sorted(EXPERIMENTS)}"
                    )
                configs += [
                    experiment_config(task_config, n, args.out, args.overrides) for n in names
                ]
        except ValueError as e:
            parser.error(str(e))
        for config in configs:
            os.makedirs(config.out_dir, exist_ok=True)
            Path(config.out_dir, "command.txt").write_text(command + "\n")
        print(
            f"{len(configs)} experiments of {len(args.config)} task config(s) in one grid: "
            + ", ".join(c.out_dir for c in configs)
        )
        run_grid(configs)
    else:  # the per-run tables follow the current ρ rule too
        for csv_path in sorted(Path(args.out).glob("*/*/results.csv")):
            rewrite_outputs(csv_path.parent)
    _write_summary(args.out)


def _merge(parser: argparse.ArgumentParser, runs: list[str], command: str) -> None:
    if len(runs) < 2:
        parser.error("--merge needs the run to merge into and at least one other run")
    from torchrl_delay.experiments.runner import merge_runs

    target, others = runs[0], runs[1:]
    rows = merge_runs(target, *others)
    commands = [Path(target, "command.txt").read_text().strip()]
    commands += [Path(o, "command.txt").read_text().strip() for o in others]
    commands.append(
        f"# merged (runner.merge_runs: seeds and settings joined, shared jobs identical): {command}"
    )
    Path(target, "command.txt").write_text("\n".join(commands) + "\n")
    print(f"{target}: {len(rows)} rows from {len(runs)} runs")
    print(Path(target, "table.md").read_text())


def _write_summary(out: str) -> None:
    text = summary_table(out)
    horizons = horizon_table(out)
    print("\n" + text + "\n\n" + horizons)
    os.makedirs(out, exist_ok=True)
    Path(out, "summary.md").write_text(
        "Recovery ratio ρ = (R − R_stale)/(R_undelayed − R_stale) from each task's "
        f"`a_fixed_delay/results.csv` (`{PROG} --summary`); "
        "– where the delay's cost is not measurable (`experiments.runner.gap_noise`: not "
        "positive, within two standard errors of its paired per-seed mean, or below 1 % of "
        "|R_undelayed|).\n\n" + text + "\n\n"
        "History window (`d_horizon`, MPE): ρ of GRU–Kalman when at most h steps are predicted "
        "past the newest packet (h = ∞ is the full method); RDC's ρ from its published returns "
        "(best compensator, window k = 9).\n\n" + horizons + "\n"
    )


if __name__ == "__main__":
    main()
