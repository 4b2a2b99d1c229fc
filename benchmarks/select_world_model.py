"""Choose a task's default world model by its recovery ratio on validation seeds.

Each candidate checkpoint (per-block, receiver context, joint receiver, ...) runs the fixed-delay
sweep of the task config (``undelayed``, ``stale``, ``gru_kalman``) on seeds disjoint from the
reported ones (the paper runs use seeds 0-7; the default here is 100-107), and the candidate with the
best *pooled* ρ wins: the return it wins back summed over the delays, over the delays' summed cost,
``Σ_d (R − R_stale) / Σ_d (R_undelayed − R_stale)``. *Decision*: pooled, not the mean of the
per-delay ρ, because ρ at a delay that costs little is mostly noise (Spread at d = 2: a cost of 0.07
against a per-seed spread of the gain ten times larger) and the mean would weigh it like the delays
that matter. Ties within ``--tie`` (default 0.02) go to the earlier candidate, so list the cheaper
model first. Prints a markdown table (per-delay ρ, their mean and the pooled ρ) and writes it with
``--out``::

    python benchmarks/select_world_model.py --task-config configs/paper/mpe_simple_tag_v3_chase.yaml \
        --candidates per-block=artifacts/world_models/mpe_simple_tag_v3_chase.pt \
                     joint=artifacts/world_models/mpe_simple_tag_v3_chase_joint.pt \
        --out results/world_models/selection/mpe_simple_tag_v3_chase.md

``KEY=VALUE`` overrides any field of the task config (``episodes=25``, ``max_steps=...``).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import json
import math
import shlex
import statistics
import sys
from pathlib import Path

import yaml

from torchrl_delay.config import config_to_dict, load_config
from torchrl_delay.experiments import ExperimentConfig
from torchrl_delay.experiments.config import EXECUTION_FIELDS
from torchrl_delay.experiments.runner import run_experiment, summarise
from torchrl_delay.experiments.sweeps import recovery_by_delay

FINGERPRINT = "world_model.sha256"  # beside a run's results: the weights it ran with
#: The config fields that do not change a run's numbers (where it runs, what it is called and
#: logs); every other field, the filter options included, must equal the finished run's, and the
#: world model is compared by its weights (:func:`fingerprint`).
NOT_RESULTS = (*sorted(EXECUTION_FIELDS), "world_model")


def reuse(cfg: ExperimentConfig) -> list[dict] | None:
    """The rows of a finished run of the same experiment in ``cfg.out_dir``, else ``None``
    (a candidate added to a selection does not re-run the others)."""
    folder = Path(cfg.out_dir)
    try:
        weights = (folder / FINGERPRINT).read_text().strip()
        recorded = json.loads((folder / "settings.json").read_text())
        with open(folder / "results.csv") as f:
            rows = list(csv.DictReader(f))
    except (OSError, ValueError):
        return None
    wanted = config_to_dict(cfg)
    keys = (set(recorded) | set(wanted)) - set(NOT_RESULTS)
    same = all(recorded.get(k) == wanted.get(k) for k in keys)
    if not (same and rows and weights == fingerprint(cfg.world_model)):
        return None
    for row in rows:
        row["mean_return"] = float(row["mean_return"])
    return rows


def fingerprint(world_model) -> str:
    """SHA-256 of a checkpoint's bytes (of each group's, for a ``{group: path}`` map): a run is
    reused only for the same weights, wherever they are stored."""
    if isinstance(world_model, dict):
        return hashlib.sha256(
            "".join(f"{k}:{fingerprint(v)}" for k, v in sorted(world_model.items())).encode()
        ).hexdigest()
    return hashlib.sha256(Path(world_model).read_bytes()).hexdigest()


def pooled(rows: list[dict], delays: list[int], method: str = "gru_kalman") -> float:
    """``Σ_d (R − R_stale) / Σ_d (R_undelayed − R_stale)`` over ``delays`` (seed means); NaN
    when the delays cost nothing in total."""
    means = {key: value[0] for key, value in summarise(rows).items()}
    undelayed = means[("undelayed", "none")]
    gain = sum(means[(method, f"fixed:{d}")] - means[("stale", f"fixed:{d}")] for d in delays)
    cost = sum(undelayed - means[("stale", f"fixed:{d}")] for d in delays)
    return gain / cost if cost > 0 else math.nan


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
                "methods=[undelayed,stale,gru_kalman]",
                f"settings={settings}",
                f"seeds=[{','.join(map(str, seeds))}]",
                f"out_dir={Path(args.work) / run / name}",
                "progress=false",
            ],
        )
        cfg = dataclasses.replace(cfg, world_model=yaml.safe_load(path))
        rows = reuse(cfg)
        if rows is None:
            rows = run_experiment(cfg)
            (Path(cfg.out_dir) / FINGERPRINT).write_text(fingerprint(cfg.world_model) + "\n")
        rho = recovery_by_delay(rows).get("gru_kalman", {})
        values = [rho.get(d, math.nan) for d in delays]
        finite = [v for v in values if not math.isnan(v)]
        mean = statistics.fmean(finite) if finite else math.nan
        results.append((name, path, values, mean, pooled(rows, delays), cfg.episodes))
    best = None
    for i, result in enumerate(results):
        if math.isnan(result[4]):
            continue
        if best is None or result[4] > results[best][4] + args.tie:
            best = i
    episodes = results[0][5]
    lines = [
        f"World-model selection for `{args.task_config}`: ρ of GRU–Kalman on validation seeds "
        f"{seeds[0]}..{seeds[-1]} × {episodes} episodes (disjoint from the reported seeds); the "
        f"best pooled ρ (summed gain over summed cost of the delays) wins, a margin under "
        f"{args.tie} counts as a tie (the earlier candidate). Command: "
        "`python benchmarks/select_world_model.py " + shlex.join(argv or sys.argv[1:]) + "`",
        "",
        "| candidate | checkpoint | "
        + " | ".join(f"ρ d={d}" for d in delays)
        + " | mean ρ | pooled ρ | |",
        "|---|---|" + "---|" * (len(delays) + 3),
    ]
    for i, (name, path, values, mean, pool, _) in enumerate(results):
        cells = " | ".join(f"{v:.2f}" for v in values)
        lines.append(
            f"| {name} | `{path}` | {cells} | {mean:.2f} | {pool:.2f} | "
            f"{'**chosen**' if i == best else ''} |"
        )
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    return text


if __name__ == "__main__":
    main()
