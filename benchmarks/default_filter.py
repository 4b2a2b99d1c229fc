"""The default filter on the shipped tasks: is ``gru_kalman`` no worse than the GRU alone, and no
worse than the better of the damped kinematic filter and the GRU alone, at zero observation noise?

For every shipped task (its config under ``configs/paper/``) the experiment runner evaluates
``undelayed, stale, kinematic, gru_alone, gru_kalman`` at fixed delays 2, 4, ..., 12 with every
filter option at its default (``filter: {}``: ``R`` from the channel, which is its floor here as
the channel adds no noise, and the model of each block chosen by evidence,
``block_models: best_per_block``), whatever the paper config pins. *Decision*: the defaults, not
the paper configs' ``filter:`` line (``R = 0.4 Q``, the world model on every block), because the
question is what a user gets without setting anything; the paper tables keep their own line so
that they reproduce. The report gives the mean returns, the recovery ratio
ρ = (R − R_stale) / (R_undelayed − R_stale) (``nan`` where the delay costs nothing measurable, the
runner's rule), and two differences paired over the seeds (mean ± two standard errors of the
per-seed differences; inside its ±, or within 1 % of the undelayed return, is a tie:
:func:`~torchrl_delay.experiments.runner.paired_verdict`): ``gru_kalman`` − ``gru_alone``, and ``gru_kalman``
− the better of ``kinematic`` and ``gru_alone`` (by mean return at that delay), with the model
that ``gru_kalman`` chose for each block at each delay (the runner's ``model_choice.json``).

*Decision*: eight seeds at each config's episode count, except 25 episodes per seed on
Walker2d (1000-step episodes) and buzz_wire, which cost ten to twenty times the other tasks per
episode; ``--episodes`` sets one count for every task. The runner's job store in ``--work-dir``
keeps finished jobs, so an interrupted run resumes.

Run from the repository root (3351 s of wall time on one core; ``--workers 2`` spreads the jobs over
two processes)::

    python benchmarks/default_filter.py --out results/benchmarks/default_filter.md

Example (one task, small)::

    python benchmarks/default_filter.py --configs configs/paper/vmas_balance.yaml --seeds 0 1 \\
        --episodes 4 --delays 2 6
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from torchrl_delay.config import config_to_dict, load_config
from torchrl_delay.experiments import ExperimentConfig, run_experiment
from torchrl_delay.experiments.config import experiment_label
from torchrl_delay.experiments.runner import (
    gap_noise,
    paired_difference,
    paired_verdict,
    recovery,
)

# the shipped tasks' configs and their episodes per seed (None: the config's own)
CONFIGS: dict[str, int | None] = {
    "configs/paper/vmas_balance.yaml": None,
    "configs/paper/vmas_buzz_wire.yaml": 25,
    "configs/paper/mpe_simple_spread_v3_qmix_rnn.yaml": None,
    "configs/paper/mpe_simple_tag_v3_pretrained_prey_qmix_rnn.yaml": None,
    "configs/paper/mamujoco_reacher_2x1.yaml": None,
    "configs/paper/mamujoco_walker2d_2x3.yaml": 25,
    "configs/paper/mujoco_inverted_pendulum.yaml": None,
}
METHODS = ["undelayed", "stale", "kinematic", "gru_alone", "gru_kalman"]
COMPARED = ("kinematic", "gru_alone", "gru_kalman")


def _mean(values: dict[int, float]) -> float:
    return statistics.fmean(values.values())


def evaluate(path: str, episodes: int | None, args) -> tuple[dict, dict]:
    """One task: ``(method, setting) → {seed: mean return}`` and the run's facts."""
    cfg = config_to_dict(load_config(ExperimentConfig, path))
    label = experiment_label(cfg)
    out_dir = Path(args.work_dir) / label.replace("/", "_")
    config = {
        **cfg,
        "methods": METHODS,
        "settings": [f"fixed:{d}" for d in args.delays],
        "seeds": args.seeds,
        "episodes": cfg["episodes"] if episodes is None else episodes,
        "filter": {},
        "out_dir": str(out_dir),
        "progress": False,
    }
    if args.workers > 1:
        config.update(backend="process", workers=args.workers)
    start = time.perf_counter()
    table: dict[tuple[str, str], dict[int, float]] = {}
    for row in run_experiment(config):
        table.setdefault((row["method"], row["setting"]), {})[int(row["seed"])] = float(
            row["mean_return"]
        )
    choice_path = out_dir / "model_choice.json"
    facts = {
        "label": label,
        "path": path,
        "episodes": config["episodes"],
        "max_steps": cfg["max_steps"],
        "settings": config["settings"],
        "seconds": time.perf_counter() - start,
        "choice": json.loads(choice_path.read_text()) if choice_path.exists() else {},
    }
    return table, facts


def report(table: dict, facts: dict) -> tuple[list[str], list[str]]:
    """The task's markdown section and its findings (one line per delay)."""
    undelayed = table[("undelayed", "none")]
    lines = [
        f"### {facts['label']}",
        "",
        f"`{facts['path']}` with `filter: {{}}`; {len(undelayed)} seeds × {facts['episodes']} "
        f"episodes of at most {facts['max_steps']} steps; undelayed return "
        f"{_mean(undelayed):.3f}; {facts['seconds']:.0f} s.",
        "",
        "| delay | stale | kinematic | GRU alone | GRU-K | ρ kinematic | ρ GRU alone | ρ GRU-K | "
        "GRU-K − GRU alone | GRU-K − best of kinematic, GRU alone |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    findings = []
    floor = 0.01 * abs(_mean(undelayed))  # the runner's floor under a delay's cost
    for setting in facts["settings"]:
        stale = table[("stale", setting)]
        noise = gap_noise(undelayed, stale)
        per = {m: table[(m, setting)] for m in COMPARED}
        rho = [recovery(_mean(v), _mean(stale), _mean(undelayed), noise) for v in per.values()]
        best = max(("kinematic", "gru_alone"), key=lambda m: _mean(per[m]))
        d_alone, e_alone = paired_difference(per["gru_kalman"], per["gru_alone"])
        d_best, e_best = paired_difference(per["gru_kalman"], per[best])
        lines.append(
            f"| {setting} | {_mean(stale):.3f} | "
            + " | ".join(f"{_mean(v):.3f}" for v in per.values())
            + " | "
            + " | ".join(f"{r:.2f}" for r in rho)
            + f" | {d_alone:+.3f} ± {e_alone:.3f} | {d_best:+.3f} ± {e_best:.3f} (vs {best}) |"
        )
        findings.append(
            f"{facts['label']} {setting}: GRU-K − GRU alone {d_alone:+.3f} ± {e_alone:.3f} "
            f"({paired_verdict(d_alone, e_alone, floor)}); GRU-K − {best} {d_best:+.3f} ± "
            f"{e_best:.3f} ({paired_verdict(d_best, e_best, floor)})"
        )
    lines.append("")
    for group, rep in facts["choice"].items():
        horizons = list(rep["choice_by_horizon"])
        lines += [
            f"Model of each block in `gru_kalman` (group `{group}`), chosen on the open-loop error "
            f"over steps 1 to the delay, at d = {' / '.join(horizons)}:",
            "",
        ]
        for block in rep["open_loop_error_by_step"]:
            chosen = " / ".join(rep["choice_by_horizon"][h][block] for h in horizons)
            lines.append(f"* {block}: {chosen}")
        lines.append("")
    return lines, findings


def main(argv: list[str] | None = None) -> list[str]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS))
    parser.add_argument("--delays", nargs="+", type=int, default=[2, 4, 6, 8, 10, 12])
    parser.add_argument("--seeds", nargs="+", type=int, default=list(range(8)))
    parser.add_argument(
        "--episodes", type=int, default=None, help="episodes per seed on every task"
    )
    parser.add_argument("--workers", type=int, default=1, help="runner worker processes")
    parser.add_argument("--work-dir", default="outputs/benchmarks/default_filter")
    parser.add_argument("--out", default=None, help="markdown file of the report")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    sections, findings = [], []
    for path in args.configs:
        episodes = args.episodes if args.episodes is not None else CONFIGS.get(path)
        lines, found = report(*evaluate(path, episodes, args))
        print("\n".join(lines), flush=True)
        sections += lines
        findings += found
    worse_alone = [f.split(": ")[0] for f in findings if "(worse);" in f]
    worse_best = [f.split(": ")[0] for f in findings if f.endswith("(worse)")]
    command = "python benchmarks/default_filter.py " + " ".join(
        sys.argv[1:] if argv is None else argv
    )
    header = [
        "# The default filter on the shipped tasks, without observation noise",
        "",
        f"`{command.strip()}`: {time.perf_counter() - start:.0f} s of wall time (jobs loaded "
        f"from the work directory count the seconds they took when they ran).",
        "",
        f"Methods {', '.join(METHODS)}; fixed delays {', '.join(map(str, args.delays))}; seeds "
        f"{args.seeds}; every filter option at its default (`filter: {{}}`). The differences are "
        "paired over the seeds: mean ± two standard errors of the per-seed differences; a "
        "difference inside its ± or within 1 % of the task's undelayed return is a tie (the "
        "runner's floor under a delay's cost); 'best' is the better of `kinematic` and "
        "`gru_alone` by mean return at that delay.",
        "",
        "GRU-K loses to the GRU alone beyond the paired noise at: "
        + (", ".join(worse_alone) or "none")
        + ".",
        "",
        "GRU-K loses to the better of the kinematic filter and the GRU alone beyond the paired "
        "noise at: " + (", ".join(worse_best) or "none") + ".",
        "",
        "Paired verdicts:",
        "",
        *[f"* {f}" for f in findings],
        "",
    ]
    text = "\n".join(header + sections)
    print("\n".join(header), flush=True)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    return findings


if __name__ == "__main__":
    main()
