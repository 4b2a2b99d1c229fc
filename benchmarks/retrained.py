"""Delay-aware retraining side by side with the plug-in filter: same envs, seeds, delays, runner.

Every row is one policy evaluated by the experiment runner with the task's paper config
(``configs/paper/<task>.yaml``: seeds 0-7, 50 episodes, the task's default world model) on the same
settings: fixed delays 0, 2, ..., 12; uniform [3, 9] and [6, 12]; 30 % bursty (Gilbert-Elliott)
loss at delay 6; 10 % observation noise at delay 6. Policies and methods:

=====================  =======================================================  =================
row                    policy                                                   methods
=====================  =======================================================  =================
undelayed, stale,      the task's delay-free policy                             undelayed, stale,
GRU-Kalman                                                                      gru_kalman
DR, GRU-Kalman + DR    retrained with delays U[0, 12], the delay-unaware view   undelayed, stale,
                                                                                gru_kalman
DR + H, DR + H + KD    + 9 delayed observations and block ages (+ distillation)  undelayed, stale
``*_max6``, ``*_2x``   trained with delays U[0, 6] only; twice the frames        undelayed, stale
=====================  =======================================================  =================

(``configs/retrained/*.yaml`` hold every retraining run and its command; ``benchmarks/
retrained_configs.py`` writes them.) The recovery ratio of every row uses the *delay-free policy's*
stale and undelayed returns, ρ = (R − R_stale) / (R_undelayed − R_stale), so the rows compare on one
scale; a retrained policy's "undelayed" column is its own delay-free return.

Usage::

    python benchmarks/retrained.py --task vmas/balance --policy mappo_vmas_balance_dr
    python benchmarks/retrained.py --task vmas/balance --all      # every row of the task
    python benchmarks/retrained.py --summary                      # results/retrained/summary.md

Outputs: ``results/retrained/<task>/<policy>/`` (the runner's ``results.csv``, ``table.md``,
``settings.json``) and ``results/retrained/summary.md``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

import torch

from torchrl_delay.config import load_config
from torchrl_delay.experiments import ExperimentConfig, run_experiment
from torchrl_delay.experiments.runner import gap_noise, recovery

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path("results/retrained")
COST = RESULTS / "inference_cost.json"
RETRAINED = "artifacts/policies/retrained"

SETTINGS = [
    *(f"fixed:{d}" for d in range(0, 13, 2)),
    "uniform:3:9",
    "uniform:6:12",
    "fixed:6+ge:0.3:4",
    "fixed:6+noise:0.1",
]
#: settings outside the ``_max6`` policies' training delays (the train/test shift)
SHIFT = ["fixed:8", "fixed:10", "fixed:12"]

#: task -> (delay-free policy, stem of the retrained policies, the task's paper config)
TASKS = {
    "mpe/simple_spread_v3": (
        "qmix_mpe_simple_spread_v3",
        "qmix_mpe_simple_spread_v3",
        "configs/paper/mpe_simple_spread_v3.yaml",
    ),
    # the scripted chase predators (the learned Tag QMIX barely catches the prey); the retrained
    # policies are QMIX students
    "mpe/simple_tag_v3": (
        "chase_mpe_simple_tag_v3",
        "qmix_mpe_simple_tag_v3",
        "configs/paper/mpe_simple_tag_v3_chase.yaml",
    ),
    "vmas/balance": ("mappo_vmas_balance", "mappo_vmas_balance", "configs/paper/vmas_balance.yaml"),
}

VARIANTS = ["dr", "dr_h", "dr_h_kd"]
LABELS = {"dr": "DR", "dr_h": "DR+H", "dr_h_kd": "DR+H+KD"}


def policies(task: str) -> dict[str, tuple[str, list[str]]]:
    """``{policy name: (checkpoint, methods)}`` of every row of ``task``."""
    base, stem, _ = TASKS[task]
    out = {base: (f"artifacts/policies/{base}.pt", ["undelayed", "stale", "gru_kalman"])}
    for v in VARIANTS:
        methods = ["undelayed", "stale", "gru_kalman"] if v == "dr" else ["undelayed", "stale"]
        out[f"{stem}_{v}"] = (f"{RETRAINED}/{stem}_{v}.pt", methods)
        for suffix in ("_max6", "_2x"):
            out[f"{stem}_{v}{suffix}"] = (
                f"{RETRAINED}/{stem}_{v}{suffix}.pt",
                ["undelayed", "stale"],
            )
    return out


def task_dir(task: str) -> Path:
    return RESULTS / task.replace("/", "_")


def run(task: str, name: str, workers: int | None, seeds: list[int] | None, episodes: int | None):
    path, methods = policies(task)[name]
    if not (ROOT / path).exists():
        print(f"skip {name}: no checkpoint {path} (train it: configs/retrained/{name}.yaml)")
        return
    overrides = [
        f"policy={path}",
        f"methods={json.dumps(methods)}",
        f"settings={json.dumps(SETTINGS)}",
        f"out_dir={task_dir(task) / name}",
        "progress=false",
    ]
    if workers:
        overrides += ["backend=process", f"workers={workers}"]
    if seeds:
        overrides.append(f"seeds={json.dumps(seeds)}")
    if episodes:
        overrides.append(f"episodes={episodes}")
    cfg = load_config(ExperimentConfig, ROOT / TASKS[task][2], overrides)
    t0 = time.time()
    run_experiment(cfg)
    print(f"{task} {name}: {time.time() - t0:.0f} s -> {cfg.out_dir}")


def _rows(path: Path) -> dict[tuple[str, str], dict[int, float]]:
    """``{(method, setting): {seed: mean return}}`` of a finished run (``{}`` if none)."""
    out: dict[tuple[str, str], dict[int, float]] = {}
    f = path / "results.csv"
    if not f.exists():
        return out
    with open(f) as fh:
        for r in csv.DictReader(fh):
            out.setdefault((r["method"], r["setting"]), {})[int(r["seed"])] = float(
                r["mean_return"]
            )
    return out


def _mean(by_seed: dict[int, float] | None) -> float:
    return statistics.fmean(by_seed.values()) if by_seed else math.nan


def _fmt(x: float, digits: int = 2) -> str:
    return "-" if math.isnan(x) else f"{x:.{digits}f}"


def _cost(name: str, policy: str) -> tuple[float, str]:
    """CPU-minutes of the training run that produced ``policy`` (its curve's last row)."""
    curve = ROOT / Path(policy).with_name(f"{name}_curve.csv")
    if not curve.exists():
        return math.nan, ""
    with open(curve) as f:
        last = list(csv.DictReader(f))[-1]
    return float(last["cpu_time_s"]) / 60, last["frames"]


def _world_model_cost(task: str) -> float:
    """CPU-minutes (single-threaded wall) to collect the default world model's data and train it."""
    cfg = load_config(ExperimentConfig, ROOT / TASKS[task][2])
    paths = cfg.world_model if isinstance(cfg.world_model, dict) else {"": cfg.world_model}
    total = 0.0
    for p in paths.values():
        curves = ROOT / Path(p).with_name(Path(p).stem + "_curves.json")
        meta = json.loads(curves.read_text())
        total += float(meta.get("collect_s", 0.0)) + float(meta["wall_time_s"])
    return total / 60


def task_table(task: str) -> str:
    base, stem, _ = TASKS[task]
    d = task_dir(task)
    ref = _rows(d / base)
    if not ref:
        return f"## {task}\n\nnot run: python benchmarks/retrained.py --task {task} --all\n"
    undelayed = ref[("undelayed", "none")]
    columns = [("stale", base, "stale"), ("GRU-K", base, "gru_kalman")]
    for v in VARIANTS:
        columns.append((LABELS[v], f"{stem}_{v}", "stale"))
    columns.append(("GRU-K+DR", f"{stem}_dr", "gru_kalman"))
    for v in VARIANTS:
        columns.append((LABELS[v] + " 2x", f"{stem}_{v}_2x", "stale"))
    for v in VARIANTS:
        columns.append((LABELS[v] + " 0-6", f"{stem}_{v}_max6", "stale"))
    runs = {name: _rows(d / name) for _, name, _ in columns}
    columns = [c for c in columns if runs[c[1]]]
    lines = [f"## {task}", ""]
    lines.append(
        f"8 seeds x 50 episodes per cell; delay-free policy `artifacts/policies/{base}.pt`, "
        f"undelayed return {_mean(undelayed):.2f}. Returns (mean over seeds), then ρ against the "
        "delay-free policy's stale and undelayed returns (nan: the delay's cost is within the "
        "paired noise). 0-6: trained with delays U[0, 6] only (8-12 are outside its training)."
    )
    lines.append("")
    head = (
        "| setting | "
        + " | ".join(c[0] for c in columns)
        + " | "
        + " | ".join(f"ρ {c[0]}" for c in columns[1:])
        + " |"
    )
    lines += [head, "|" + "---|" * (1 + 2 * len(columns) - 1)]
    undel_row = ["delay-free return"] + [
        _fmt(_mean(undelayed))
        if name == base
        else _fmt(_mean(runs[name].get(("undelayed", "none"))))
        for _, name, _ in columns
    ]
    lines.append("| " + " | ".join(undel_row + [""] * (len(columns) - 1)) + " |")
    for s in SETTINGS:
        stale = ref.get(("stale", s))
        if stale is None:
            continue
        vals = [_mean(runs[name].get((m, s))) for _, name, m in columns]
        rhos = [_rho(runs, name, m, s, ref) for _, name, m in columns[1:]]
        label = s + (" *" if s in SHIFT else "")
        lines.append("| " + " | ".join([label, *map(_fmt, vals), *map(_fmt, rhos)]) + " |")
    lines += [
        "",
        "Cost (minutes of one core: training runs' CPU time from their curves; the world "
        "model's collection and training wall time, single-threaded, from its curves file):",
        "",
    ]
    lines += ["| what | minutes | frames |", "|---|---|---|"]
    lines.append(f"| world model (collect + train), plug-in | {_world_model_cost(task):.1f} | |")
    for name, (path, _) in policies(task).items():
        if name == base or not (ROOT / path).exists():
            continue
        minutes, frames = _cost(name, path)
        lines.append(f"| retrain {name.removeprefix(stem + '_')} | {minutes:.1f} | {frames} |")
    minutes, frames = _cost(base, f"artifacts/policies/{base}.pt")
    own = "scripted, no training" if math.isnan(minutes) else f"{minutes:.1f}"
    lines.append(f"| (the delay-free policy's own training) | {own} | {frames} |")
    if (ROOT / COST).exists():
        costs = json.loads((ROOT / COST).read_text())
        per_step = costs.get(task, {})
        lines += [
            "",
            "Inference, ms per control step (one env, delay 6, env step included; "
            f"`--cost`, load average {costs['load_average']:.1f}): "
            + ", ".join(f"{k} {v:.1f}" for k, v in per_step.items()),
        ]
    lines += ["", "Commands:", ""]
    for name in [base, *(n for n in policies(task) if n != base)]:
        if (d / name / "results.csv").exists():
            lines.append(f"- `python benchmarks/retrained.py --task {task} --policy {name}`")
    return "\n".join(lines) + "\n"


def inference_cost(task: str, steps: int = 100, repeats: int = 5) -> dict[str, float]:
    """ms per control step (one env, delay 6) of the delay-free policy on the stale view, behind the
    GRU-Kalman filter, and of the DR + H policy behind its history transforms: the median of
    ``repeats`` interleaved roll-outs of ``steps`` steps (env step included in each)."""
    from torchrl.envs import Compose
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from torchrl_delay.config import config_to_dict
    from torchrl_delay.experiments.runner import _Context
    from torchrl_delay.experiments.settings import parse_setting
    from torchrl_delay.seeding import SeededTransformedEnv

    base, stem, paper = TASKS[task]
    cfg = config_to_dict(load_config(ExperimentConfig, ROOT / paper, ["episodes=2"]))
    cases = {}
    for label, policy, method in (
        ("stale", f"artifacts/policies/{base}.pt", "stale"),
        ("gru_kalman", f"artifacts/policies/{base}.pt", "gru_kalman"),
        ("dr_h", f"{RETRAINED}/{stem}_dr_h.pt", "stale"),
    ):
        if not (ROOT / policy).exists():
            continue
        ctx = _Context({**cfg, "policy": policy, "methods": [method]})
        env = SeededTransformedEnv(
            ctx.make_base(num_envs=1, seed=0, max_steps=cfg["max_steps"]),
            Compose(*ctx.transforms(method, parse_setting("fixed:6"))),
        )
        env.set_seed(0)
        cases[label] = (env, ctx.policy)
    times: dict[str, list[float]] = {k: [] for k in cases}
    with torch.inference_mode(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(repeats):
            for label, (env, policy) in cases.items():
                t0 = time.perf_counter()
                env.rollout(steps, policy, break_when_any_done=False)
                times[label].append((time.perf_counter() - t0) / steps)
    return {k: 1000 * statistics.median(v) for k, v in times.items()}


def _rho(runs: dict, name: str, method: str, setting: str, ref: dict) -> float:
    """ρ of ``name``'s ``method`` at ``setting`` against the delay-free policy's runs ``ref``."""
    undelayed, stale = ref[("undelayed", "none")], ref.get(("stale", setting))
    value = runs.get(name, {}).get((method, setting))
    if stale is None or value is None:
        return math.nan
    return recovery(_mean(value), _mean(stale), _mean(undelayed), gap_noise(undelayed, stale))


def headline() -> str:
    """One row per task: the plug-in filter against the best retrained variant at d = 6 and 12,
    the U[0, 6]-trained variants outside their training delays (mean of d = 8, 10, 12), the
    delay-free returns and the costs."""
    lines = [
        "| task | plug-in GRU-K ρ d=6 / d=12 | best retrained ρ d=6 / d=12 | retrained on U[0, 6], "
        "ρ at d = 8-12: best / plug-in | delay-free return: policy / best retrained | "
        "minutes: world model / best retraining |",
        "|---|---|---|---|---|---|",
    ]
    for task in TASKS:
        base, stem, _ = TASKS[task]
        d = task_dir(task)
        ref = _rows(d / base)
        if not ref:
            continue
        names = [f"{stem}_{v}" for v in VARIANTS] + [f"{stem}_{v}_2x" for v in VARIANTS]
        runs = {n: _rows(d / n) for n in [base, *names, *(f"{stem}_{v}_max6" for v in VARIANTS)]}
        done = [n for n in names if runs[n]]
        if not done:
            continue
        best = max(done, key=lambda n: _rho(runs, n, "stale", "fixed:6", ref))
        label = LABELS[best.removeprefix(stem + "_").removesuffix("_2x")]
        label += " 2x" if best.endswith("_2x") else ""
        max6 = [f"{stem}_{v}_max6" for v in VARIANTS if runs[f"{stem}_{v}_max6"]]

        def mean_rho(name, method, ref=ref, runs=runs):
            return statistics.fmean(_rho(runs, name, method, s, ref) for s in SHIFT)

        shift_text = "-"
        if max6:
            best6 = max(max6, key=lambda n: mean_rho(n, "stale"))
            shift_text = f"{_fmt(mean_rho(best6, 'stale'))} / {_fmt(mean_rho(base, 'gru_kalman'))}"
        minutes, _ = _cost(best, policies(task)[best][0])
        lines.append(
            f"| {task} | {_fmt(_rho(runs, base, 'gru_kalman', 'fixed:6', ref))} / "
            f"{_fmt(_rho(runs, base, 'gru_kalman', 'fixed:12', ref))} | "
            f"{_fmt(_rho(runs, best, 'stale', 'fixed:6', ref))} / "
            f"{_fmt(_rho(runs, best, 'stale', 'fixed:12', ref))} ({label}) | {shift_text} | "
            f"{_fmt(_mean(ref[('undelayed', 'none')]))} / "
            f"{_fmt(_mean(runs[best].get(('undelayed', 'none'))))} | "
            f"{_world_model_cost(task):.1f} / {minutes:.1f} |"
        )
    return "\n".join(lines) + "\n"


def summary() -> str:
    parts = [
        "# Delay-aware retraining vs the plug-in filter",
        "",
        "Written by `python benchmarks/retrained.py --summary` from `results/retrained/<task>/`.",
        "",
        headline(),
    ]
    for task in TASKS:
        parts.append(task_table(task))
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=sorted(TASKS), help="the task whose rows to evaluate")
    parser.add_argument("--policy", help="one row's policy name (see policies())")
    parser.add_argument("--all", action="store_true", help="every row of --task")
    parser.add_argument("--workers", type=int, default=None, help="process-pool workers")
    parser.add_argument("--seeds", type=int, nargs="*", default=None, help="override the seeds")
    parser.add_argument("--episodes", type=int, default=None, help="override the episodes")
    parser.add_argument("--summary", action="store_true", help="write results/retrained/summary.md")
    parser.add_argument(
        "--cost", action="store_true", help="print ms per control step of each kind"
    )
    args = parser.parse_args(argv)
    if args.task:
        names = list(policies(args.task)) if args.all else [args.policy]
        if names == [None]:
            parser.error("give --policy NAME or --all with --task")
        for name in names:
            if name not in policies(args.task):
                parser.error(f"unknown policy {name!r}; choose from {sorted(policies(args.task))}")
            run(args.task, name, args.workers, args.seeds, args.episodes)
    if args.summary:
        text = summary()
        (ROOT / RESULTS).mkdir(parents=True, exist_ok=True)
        (ROOT / RESULTS / "summary.md").write_text(text)
        print(text)
    if args.cost:
        costs = {task: inference_cost(task) for task in TASKS}
        costs["load_average"] = os.getloadavg()[0]
        (ROOT / RESULTS).mkdir(parents=True, exist_ok=True)
        (ROOT / COST).write_text(json.dumps(costs, indent=2) + "\n")
        print(json.dumps(costs, indent=2))
    if not (args.task or args.summary or args.cost):
        parser.error("nothing to do: give --task, --summary or --cost")
    return 0


if __name__ == "__main__":
    sys.exit(main())
