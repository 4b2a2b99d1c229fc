"""GRU-Kalman against the GRU alone under the filter's measurement noise R, paired over seeds.

For each task config, the same jobs (stale, GRU alone, GRU-Kalman; fixed delays and observation
noise) run twice through the experiment runner: with the filter's default ``R`` (from the channel:
the variance of the observation noise, floored at ``10⁻³ Q``) and with the reference code's
``R = 0.4 Q`` (``filter.measurement_ratio=0.4``), both with the world model for every block
(``filter.block_models=world_model``). The table gives each method's mean return and the
paired difference GRU-Kalman − GRU alone per seed (mean ± two standard errors of the per-seed
differences): a difference inside its ± is noise.

Run (about 25 minutes on one core)::

    python benchmarks/measurement_noise.py --out results/benchmarks/measurement_noise.md

Example (the defaults, smaller)::

    python benchmarks/measurement_noise.py --configs configs/paper/vmas_balance.yaml --seeds 0 1 \\
        --episodes 8 --settings fixed:6
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from torchrl_delay.config import config_to_dict, load_config
from torchrl_delay.experiments import ExperimentConfig, run_experiment
from torchrl_delay.experiments.config import experiment_label
from torchrl_delay.experiments.runner import paired_difference

CONFIGS = [
    "configs/paper/vmas_balance.yaml",
    "configs/paper/mpe_simple_tag_v3_pretrained_prey_chase.yaml",
    "configs/paper/mpe_simple_spread_v3.yaml",
]
SETTINGS = [f"fixed:{d}" for d in (2, 4, 6, 8, 10, 12)] + [
    "fixed:6+noise:0.1",
    "fixed:6+noise:0.2",
]
# the world model for every block, so that the two runs differ in R only
FILTERS = {
    "R from the channel": {"block_models": "world_model"},
    "R = 0.4 Q": {"measurement_ratio": 0.4, "block_models": "world_model"},
}


def paired(a: dict[int, float], b: dict[int, float]) -> str:
    """Mean ± two standard errors of the per-seed differences ``a - b``."""
    mean, err = paired_difference(a, b)
    return f"{mean:+.3f} ± {err:.3f}"


def run(config_path: str, args, out_root: Path) -> list[str]:
    cfg = config_to_dict(load_config(ExperimentConfig, config_path))
    label = experiment_label(cfg)
    per_seed: dict[str, dict[tuple[str, str], dict[int, float]]] = {}
    for name, options in FILTERS.items():
        config = {
            **cfg,
            "methods": ["stale", "gru_alone", "gru_kalman"],
            "settings": args.settings,
            "seeds": args.seeds,
            "episodes": args.episodes,
            "filter": options,
            "out_dir": str(out_root / label.replace("/", "_") / name.replace(" ", "_")),
            "progress": False,
        }
        table: dict[tuple[str, str], dict[int, float]] = {}
        for row in run_experiment(config):
            table.setdefault((row["method"], row["setting"]), {})[int(row["seed"])] = float(
                row["mean_return"]
            )
        per_seed[name] = table
    lines = [
        f"### {label}",
        "",
        f"{len(args.seeds)} seeds × {args.episodes} episodes (seeds {args.seeds}); `{config_path}`",
        "",
        "| setting | stale | GRU alone | GRU-K, R from the channel | GRU-K, R = 0.4 Q | "
        "GRU-K − alone (channel R) | GRU-K − alone (0.4 Q) |",
        "|---|---|---|---|---|---|---|",
    ]
    default, ratio = per_seed["R from the channel"], per_seed["R = 0.4 Q"]
    for setting in args.settings:
        alone = default[("gru_alone", setting)]

        def mean(table, method, setting=setting):
            return f"{statistics.fmean(table[(method, setting)].values()):.3f}"

        lines.append(
            f"| {setting} | {mean(default, 'stale')} | {mean(default, 'gru_alone')} | "
            f"{mean(default, 'gru_kalman')} | {mean(ratio, 'gru_kalman')} | "
            f"{paired(default[('gru_kalman', setting)], alone)} | "
            f"{paired(ratio[('gru_kalman', setting)], alone)} |"
        )
    return [*lines, ""]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--configs", nargs="+", default=CONFIGS)
    parser.add_argument("--settings", nargs="+", default=SETTINGS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    parser.add_argument("--episodes", type=int, default=32)
    parser.add_argument("--work-dir", default="outputs/measurement_noise")
    parser.add_argument("--out", default=None, help="markdown file of the tables")
    args = parser.parse_args()
    start = time.time()
    lines = [
        "# GRU-Kalman against the GRU alone: the measurement noise R",
        "",
        "`python benchmarks/measurement_noise.py` ("
        + " ".join(f"`{c}`" for c in args.configs)
        + "). Mean returns on each task's own scale; the last two columns are paired over seeds "
        "(mean ± two standard errors of the per-seed differences).",
        "",
    ]
    for path in args.configs:
        lines += run(path, args, Path(args.work_dir))
        print("\n".join(lines[-(len(args.settings) + 7) :]), flush=True)
    lines.append(f"Total: {time.time() - start:.0f} s on one torch thread.")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
