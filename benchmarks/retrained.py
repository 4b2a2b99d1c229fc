"""Delay-aware retraining side by side with the plug-in filter: same envs, seeds, delays, runner.

A *study* is one delay-free policy, the policies retrained from it (``configs/retrained/*.yaml``,
written by ``benchmarks/retrained_configs.py``) and the settings they are all evaluated on by the
experiment runner with the paper config of that policy (its seeds, episodes and world model).
Every retrained variant runs ``undelayed`` and ``stale`` (it reads the delayed view as trained); the
DR variants also behind the plug-in GRU-Kalman filter. Variants: DR (the randomised channel), DR + H
(+ 9 delayed observations and the block ages), DR + H + KD (+ distillation from the delay-free
policy). *Decision*: the filter goes in front of the DR variants only, because they read the plain
view that the filter replaces; the H variants read a window of delayed views and the block ages,
which an estimate of the present would contradict.

* ``mpe_simple_spread_v3_qmix_rnn_averaged``, ``mpe_simple_tag_v3_pretrained_prey_qmix_rnn_averaged``
  (the averaged policies of RDC's recipe, ``averaged_policy_decay``; their retrained variants are
  distilled from them and shipped as averaged policies too) and ``mpe_simple_spread_v3_qmix_rnn``,
  ``mpe_simple_tag_v3_pretrained_prey_qmix_rnn`` (the online weights of the same recipe): the
  recurrent QMIX policies, 8 seeds x 160 episodes (RDC's test size); variants trained on
  RDC's training distribution (``_rdc3_9``: RDC's draws on [3, 9]) and on U[0, 12], DR + H + KD on
  ``rdc3_9`` also at twice the budget; settings fixed 0, 2, ..., 12 and RDC's ``rdc:3:9`` and
  ``rdc:6:12``.
* ``mpe_simple_spread_v3``, ``mpe_simple_tag_v3``, ``vmas_balance``: the first, weaker policies
  (an appendix), 8 seeds x 50 episodes; variants on U[0, 12], on U[0, 6] (``_max6``) and at twice the
  budget (``_2x``); settings fixed 0, 2, ..., 12, uniform [3, 9] and [6, 12], 30 % bursty loss and
  10 % noise at delay 6.

The recovery ratio of every row uses the *delay-free policy's* stale and undelayed returns,
ρ = (R − R_stale) / (R_undelayed − R_stale), so the rows compare on one scale; a retrained
policy's "undelayed" column is its own delay-free return.

Usage::

    python benchmarks/retrained.py --study vmas_balance --policy mappo_vmas_balance_dr
    python benchmarks/retrained.py --study vmas_balance --all     # every row of the study
    python benchmarks/retrained.py --summary                      # results/retrained/summary.md

Outputs: ``results/retrained/<study>/<policy>/`` (the runner's ``results.csv``, ``table.md``,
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
from dataclasses import dataclass
from pathlib import Path

import torch

from torchrl_delay.config import load_config
from torchrl_delay.experiments import ExperimentConfig, run_experiment
from torchrl_delay.experiments.runner import gap_noise, recovery
from torchrl_delay.policies.evaluation import FINAL_EVAL_KIND

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path("results/retrained")
COST = RESULTS / "inference_cost.json"
RETRAINED = "artifacts/policies/retrained"

VARIANTS = ["dr", "dr_h", "dr_h_kd"]
LABELS = {"dr": "DR", "dr_h": "DR+H", "dr_h_kd": "DR+H+KD"}
FIXED = tuple(f"fixed:{d}" for d in range(0, 13, 2))


@dataclass(frozen=True)
class Training:
    """One training distribution (or budget) of a study's retrained variants."""

    suffix: str  # of the policy names: <stem>_<variant><suffix>
    label: str  # appended to the variant's column label
    variants: tuple[str, ...] = tuple(VARIANTS)
    filtered: bool = False  # the DR variant also behind the plug-in filter
    outside: tuple[str, ...] = ()  # the settings outside this training's delays


@dataclass(frozen=True)
class Study:
    """A delay-free policy, the policies retrained from it and the settings of the comparison."""

    task: str
    base: str  # the delay-free policy, artifacts/policies/<base>.pt
    stem: str  # the retrained policies, artifacts/policies/retrained/<stem>_<variant><suffix>.pt
    paper: str  # the paper config of the base policy: seeds, episodes, world model
    trainings: tuple[Training, ...]
    settings: tuple[str, ...]
    headline: tuple[str, ...] = ("fixed:6", "fixed:12")  # settings of the summary's first table
    appendix: bool = False  # a study of the first, weaker policies


#: the shift of the U[0, 6]-trained variants: delays 8-12
MAX6_OUTSIDE = ("fixed:8", "fixed:10", "fixed:12")
#: the delayed settings outside RDC's training delays [3, 9] (rdc:6:12 reaches beyond them)
RDC_OUTSIDE = ("fixed:2", "fixed:10", "fixed:12", "rdc:6:12")
WEAK_SETTINGS = (*FIXED, "uniform:3:9", "uniform:6:12", "fixed:6+ge:0.3:4", "fixed:6+noise:0.1")
WEAK_TRAININGS = (
    Training("", "", filtered=True),
    Training("_2x", " 2x"),
    Training("_max6", " 0-6", outside=MAX6_OUTSIDE),
)
RDC_SETTINGS = (*FIXED, "rdc:3:9", "rdc:6:12")
RDC_TRAININGS = (
    Training("_rdc3_9", " rdc", filtered=True, outside=RDC_OUTSIDE),
    Training("_rdc3_9_2x", " rdc 2x", variants=("dr_h_kd",), outside=RDC_OUTSIDE),
    Training("", " 0-12", filtered=True),
)
RDC_HEADLINE = ("fixed:6", "fixed:12", "rdc:3:9", "rdc:6:12")

STUDIES = {
    "mpe_simple_spread_v3_qmix_rnn_averaged": Study(
        "mpe/simple_spread_v3 (averaged policy)",
        "qmix_rnn_mpe_simple_spread_v3_averaged",
        "qmix_rnn_mpe_simple_spread_v3_averaged",
        "configs/paper/mpe_simple_spread_v3_qmix_rnn_averaged.yaml",
        RDC_TRAININGS,
        RDC_SETTINGS,
        RDC_HEADLINE,
    ),
    "mpe_simple_tag_v3_pretrained_prey_qmix_rnn_averaged": Study(
        "mpe/simple_tag_v3 (pretrained prey, averaged policy)",
        "qmix_rnn_mpe_simple_tag_v3_pretrained_prey_averaged",
        "qmix_rnn_mpe_simple_tag_v3_pretrained_prey_averaged",
        "configs/paper/mpe_simple_tag_v3_pretrained_prey_qmix_rnn_averaged.yaml",
        RDC_TRAININGS,
        RDC_SETTINGS,
        RDC_HEADLINE,
    ),
    "mpe_simple_spread_v3_qmix_rnn": Study(
        "mpe/simple_spread_v3",
        "qmix_rnn_mpe_simple_spread_v3",
        "qmix_rnn_mpe_simple_spread_v3",
        "configs/paper/mpe_simple_spread_v3_qmix_rnn.yaml",
        RDC_TRAININGS,
        RDC_SETTINGS,
        RDC_HEADLINE,
    ),
    "mpe_simple_tag_v3_pretrained_prey_qmix_rnn": Study(
        "mpe/simple_tag_v3 (pretrained prey)",
        "qmix_rnn_mpe_simple_tag_v3_pretrained_prey",
        "qmix_rnn_mpe_simple_tag_v3_pretrained_prey",
        "configs/paper/mpe_simple_tag_v3_pretrained_prey_qmix_rnn.yaml",
        RDC_TRAININGS,
        RDC_SETTINGS,
        RDC_HEADLINE,
    ),
    "mpe_simple_spread_v3": Study(
        "mpe/simple_spread_v3",
        "qmix_mpe_simple_spread_v3",
        "qmix_mpe_simple_spread_v3",
        "configs/paper/mpe_simple_spread_v3.yaml",
        WEAK_TRAININGS,
        WEAK_SETTINGS,
        appendix=True,
    ),
    # the scripted chase predators (the first learned Tag QMIX barely caught the scripted prey); the
    # retrained policies are QMIX students
    "mpe_simple_tag_v3": Study(
        "mpe/simple_tag_v3 (scripted prey)",
        "chase_mpe_simple_tag_v3",
        "qmix_mpe_simple_tag_v3",
        "configs/paper/mpe_simple_tag_v3_chase.yaml",
        WEAK_TRAININGS[:1],
        WEAK_SETTINGS,
        appendix=True,
    ),
    "vmas_balance": Study(
        "vmas/balance",
        "mappo_vmas_balance",
        "mappo_vmas_balance",
        "configs/paper/vmas_balance.yaml",
        WEAK_TRAININGS,
        WEAK_SETTINGS,
        appendix=True,
    ),
}


@dataclass(frozen=True)
class Row:
    """One evaluated policy of a study."""

    name: str
    checkpoint: str
    methods: tuple[str, ...]
    variant: str | None = None  # None: the delay-free policy
    training: Training | None = None


def policies(study: str) -> dict[str, Row]:
    """``{policy name: row}`` of every policy of ``study``, the delay-free one first."""
    st = STUDIES[study]
    both = ("undelayed", "stale", "gru_kalman")
    out = {st.base: Row(st.base, f"artifacts/policies/{st.base}.pt", both)}
    for tr in st.trainings:
        for v in tr.variants:
            name = f"{st.stem}_{v}{tr.suffix}"
            methods = both if tr.filtered and v == "dr" else ("undelayed", "stale")
            out[name] = Row(name, f"{RETRAINED}/{name}.pt", methods, v, tr)
    return out


def study_dir(study: str) -> Path:
    return RESULTS / study


def run(study: str, name: str, workers: int | None, seeds: list[int] | None, episodes: int | None):
    st, row = STUDIES[study], policies(study)[name]
    if not (ROOT / row.checkpoint).exists():
        print(
            f"skip {name}: no checkpoint {row.checkpoint} (train it: configs/retrained/{name}.yaml)"
        )
        return
    if _training(row.checkpoint):
        print(f"skip {name}: its training run is unfinished (resume it, then evaluate)")
        return
    overrides = [
        f"policy={row.checkpoint}",
        f"methods={json.dumps(list(row.methods))}",
        f"settings={json.dumps(list(st.settings))}",
        f"out_dir={study_dir(study) / name}",
        "progress=false",
    ]
    if workers:
        overrides += ["backend=process", f"workers={workers}"]
    if seeds:
        overrides.append(f"seeds={json.dumps(seeds)}")
    if episodes:
        overrides.append(f"episodes={episodes}")
    cfg = load_config(ExperimentConfig, ROOT / st.paper, overrides)
    t0 = time.time()
    run_experiment(cfg)
    print(f"{study} {name}: {time.time() - t0:.0f} s -> {cfg.out_dir}")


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


def _training(policy: str) -> bool:
    """Whether the training run of ``policy`` is unfinished: its metadata holds a model-selection
    evaluation, not the final held-out one the trainer writes at the end (the resume state is
    written at the end too, so it does not tell)."""
    meta = (ROOT / policy).with_suffix(".json")
    return not meta.exists() or json.loads(meta.read_text()).get("eval_kind") != FINAL_EVAL_KIND


def _world_model_cost(study: str) -> float:
    """CPU-minutes (single-threaded wall) to collect the default world model's data and train it."""
    cfg = load_config(ExperimentConfig, ROOT / STUDIES[study].paper)
    paths = cfg.world_model if isinstance(cfg.world_model, dict) else {"": cfg.world_model}
    total = 0.0
    for p in paths.values():
        curves = ROOT / Path(p).with_name(Path(p).stem + "_curves.json")
        meta = json.loads(curves.read_text())
        total += float(meta.get("collect_s", 0.0)) + float(meta["wall_time_s"])
    return total / 60


def _columns(study: str) -> list[tuple[str, str, str]]:
    """``(label, policy name, method)`` of every column of a study's table, in order."""
    st = STUDIES[study]
    cols = [("stale", st.base, "stale"), ("GRU-K", st.base, "gru_kalman")]
    for tr in st.trainings:
        cols += [(LABELS[v] + tr.label, f"{st.stem}_{v}{tr.suffix}", "stale") for v in tr.variants]
        if tr.filtered and "dr" in tr.variants:
            cols.append(("GRU-K+DR" + tr.label, f"{st.stem}_dr{tr.suffix}", "gru_kalman"))
    return cols


def study_table(study: str) -> str:
    st = STUDIES[study]
    d = study_dir(study)
    ref = _rows(d / st.base)
    if not ref:
        return f"## {st.task}\n\nnot run: python benchmarks/retrained.py --study {study} --all\n"
    undelayed = ref[("undelayed", "none")]
    rows = policies(study)
    runs = {name: _rows(d / name) for name in rows}
    columns = [c for c in _columns(study) if runs[c[1]]]
    cfg = load_config(ExperimentConfig, ROOT / st.paper)
    outside = sorted({s for tr in st.trainings for s in tr.outside}, key=st.settings.index)
    lines = [f"## {st.task}", ""]
    lines.append(
        f"{len(cfg.seeds)} seeds x {cfg.episodes} episodes per cell (`{st.paper}`); delay-free "
        f"policy `artifacts/policies/{st.base}.pt`, undelayed return {_mean(undelayed):.2f}. "
        "Returns (mean over seeds), then ρ against the delay-free policy's stale and undelayed "
        "returns (nan: the delay's cost is within the paired noise). Column suffixes name the "
        "training delays: "
        + "; ".join(
            f"'{tr.label.strip()}' "
            + (f"`*{tr.suffix}`" if tr.suffix else "(no suffix)")
            + (f" (outside: {', '.join(tr.outside)})" if tr.outside else "")
            for tr in st.trainings
            if tr.label
        )
        + (
            f". * marks a setting outside some variant's training delays ({', '.join(outside)})."
            if outside
            else "."
        )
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
        if name == st.base
        else _fmt(_mean(runs[name].get(("undelayed", "none"))))
        for _, name, _ in columns
    ]
    lines.append("| " + " | ".join(undel_row + [""] * (len(columns) - 1)) + " |")
    for s in st.settings:
        if ref.get(("stale", s)) is None:
            continue
        vals = [_mean(runs[name].get((m, s))) for _, name, m in columns]
        rhos = [_rho(runs, name, m, s, ref) for _, name, m in columns[1:]]
        label = s + (" *" if s in outside else "")
        lines.append("| " + " | ".join([label, *map(_fmt, vals), *map(_fmt, rhos)]) + " |")
    lines += [
        "",
        "Cost (minutes of one core: training runs' CPU time from their curves; the world "
        "model's collection and training wall time, single-threaded, from its curves file):",
        "",
    ]
    lines += ["| what | minutes | frames |", "|---|---|---|"]
    lines.append(f"| world model (collect + train), plug-in | {_world_model_cost(study):.1f} | |")
    for name, row in rows.items():
        if name == st.base or not (ROOT / row.checkpoint).exists():
            continue
        if _training(row.checkpoint):
            lines.append(f"| retrain {name.removeprefix(st.stem + '_')} | still training | |")
            continue
        minutes, frames = _cost(name, row.checkpoint)
        lines.append(f"| retrain {name.removeprefix(st.stem + '_')} | {minutes:.1f} | {frames} |")
    minutes, frames = _cost(st.base, rows[st.base].checkpoint)
    own = "scripted, no training" if math.isnan(minutes) else f"{minutes:.1f}"
    lines.append(f"| (the delay-free policy's own training) | {own} | {frames} |")
    if (ROOT / COST).exists():
        costs = json.loads((ROOT / COST).read_text())
        per_step = costs.get(study, {})
        if per_step:
            lines += [
                "",
                "Inference, ms per control step (one env, delay 6, env step included; "
                f"`--cost`, load average {costs['load_average']:.1f}): "
                + ", ".join(f"{k} {v:.1f}" for k, v in per_step.items()),
            ]
    lines += ["", "Commands:", ""]
    for name in rows:
        if (d / name / "results.csv").exists():
            lines.append(f"- `python benchmarks/retrained.py --study {study} --policy {name}`")
    return "\n".join(lines) + "\n"


def inference_cost(study: str, steps: int = 100, repeats: int = 5) -> dict[str, float]:
    """ms per control step (one env, delay 6) of the delay-free policy on the stale view, behind the
    GRU-Kalman filter, and of the DR + H policy behind its history transforms: the median of
    ``repeats`` interleaved roll-outs of ``steps`` steps (env step included in each)."""
    from torchrl.envs import Compose
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from torchrl_delay.config import config_to_dict
    from torchrl_delay.experiments.runner import _Context
    from torchrl_delay.experiments.settings import parse_setting
    from torchrl_delay.seeding import SeededTransformedEnv

    st = STUDIES[study]
    cfg = config_to_dict(load_config(ExperimentConfig, ROOT / st.paper, ["episodes=2"]))
    dr_h = next(r for r in policies(study).values() if r.variant == "dr_h")
    cases = {}
    for label, policy, method in (
        ("stale", f"artifacts/policies/{st.base}.pt", "stale"),
        ("gru_kalman", f"artifacts/policies/{st.base}.pt", "gru_kalman"),
        ("dr_h", dr_h.checkpoint, "stale"),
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


def headline(appendix: bool) -> str:
    """One row per study: the plug-in filter against the best retrained variant of the same budget
    at each headline setting, the variants outside their training delays (mean ρ over those
    settings: the best variant / the plug-in filter), the delay-free returns and the costs."""
    lines = [
        "| study | settings | plug-in GRU-K ρ | best retrained ρ, same budget (variant) | outside "
        "the training delays, mean ρ: best retrained / plug-in | delay-free return: policy / best "
        "retrained | minutes: world model / best retraining |",
        "|---|---|---|---|---|---|---|",
    ]
    for study, st in STUDIES.items():
        if st.appendix != appendix:
            continue
        d = study_dir(study)
        ref = _rows(d / st.base)
        rows = policies(study)
        runs = {n: _rows(d / n) for n in rows}
        same = [
            r for r in rows.values() if r.variant and "2x" not in r.training.suffix and runs[r.name]
        ]
        if not ref or not same:
            continue
        best = {
            s: max(same, key=lambda r, s=s: _rho(runs, r.name, "stale", s, ref))
            for s in st.headline
        }

        def label(r: Row) -> str:
            return LABELS[r.variant] + r.training.label

        def mean_rho(name: str, method: str, settings, ref=ref, runs=runs) -> float:
            """Mean ρ over ``settings`` where it is defined (NaN where the cost is noise)."""
            values = [_rho(runs, name, method, s, ref) for s in settings]
            finite = [v for v in values if not math.isnan(v)]
            return statistics.fmean(finite) if finite else math.nan

        shifted = []
        for tr in st.trainings:
            done = [r for r in rows.values() if r.training is tr and runs[r.name]]
            if tr.outside and done:
                top = max(done, key=lambda r, tr=tr: mean_rho(r.name, "stale", tr.outside))
                shifted.append(
                    f"{label(top)}: {_fmt(mean_rho(top.name, 'stale', tr.outside))} / "
                    f"{_fmt(mean_rho(st.base, 'gru_kalman', tr.outside))}"
                )
        top = best[st.headline[0]]
        minutes, _ = _cost(top.name, top.checkpoint)
        lines.append(
            f"| {study} | {' / '.join(st.headline)} | "
            + " / ".join(_fmt(_rho(runs, st.base, "gru_kalman", s, ref)) for s in st.headline)
            + " | "
            + " / ".join(
                f"{_fmt(_rho(runs, best[s].name, 'stale', s, ref))} ({label(best[s])})"
                for s in st.headline
            )
            + f" | {'; '.join(shifted) or '-'} | "
            f"{_fmt(_mean(ref[('undelayed', 'none')]))} / "
            f"{_fmt(_mean(runs[top.name].get(('undelayed', 'none'))))} | "
            f"{_world_model_cost(study):.1f} / {minutes:.1f} |"
        )
    return "\n".join(lines) + "\n"


def summary() -> str:
    main_studies = [k for k, st in STUDIES.items() if not st.appendix]
    weak = [k for k, st in STUDIES.items() if st.appendix]
    parts = [
        "# Delay-aware retraining vs the plug-in filter",
        "",
        "Written by `python benchmarks/retrained.py --summary` from `results/retrained/<study>/`.",
        "The recurrent QMIX policies of RDC's recipe (published strength) first; the first, weaker",
        "policies in the appendix. Best retrained: the best variant at each setting among those",
        "trained with the delay-free policy's budget (the 2x runs are in the tables).",
        "",
        headline(appendix=False),
    ]
    parts += [study_table(k) for k in main_studies]
    parts += [
        "# Appendix: the first, weaker policies",
        "",
        "Policies that lose little to delay (a recovery ratio on them is mostly noise); kept for",
        "the comparison's history of measurements, not as evidence about the method.",
        "",
        headline(appendix=True),
    ]
    parts += [study_table(k) for k in weak]
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--study", choices=sorted(STUDIES), help="the study whose rows to evaluate")
    parser.add_argument("--policy", help="one row's policy name (see policies())")
    parser.add_argument("--all", action="store_true", help="every row of --study")
    parser.add_argument("--workers", type=int, default=None, help="process-pool workers")
    parser.add_argument("--seeds", type=int, nargs="*", default=None, help="override the seeds")
    parser.add_argument("--episodes", type=int, default=None, help="override the episodes")
    parser.add_argument("--summary", action="store_true", help="write results/retrained/summary.md")
    parser.add_argument(
        "--cost", action="store_true", help="print ms per control step of each kind"
    )
    args = parser.parse_args(argv)
    if args.study:
        names = list(policies(args.study)) if args.all else [args.policy]
        if names == [None]:
            parser.error("give --policy NAME or --all with --study")
        for name in names:
            if name not in policies(args.study):
                parser.error(f"unknown policy {name!r}; choose from {sorted(policies(args.study))}")
            run(args.study, name, args.workers, args.seeds, args.episodes)
    if args.summary:
        text = summary()
        (ROOT / RESULTS).mkdir(parents=True, exist_ok=True)
        (ROOT / RESULTS / "summary.md").write_text(text)
        print(text)
    if args.cost:
        costs = {study: inference_cost(study) for study in STUDIES}
        costs["load_average"] = os.getloadavg()[0]
        (ROOT / RESULTS).mkdir(parents=True, exist_ok=True)
        (ROOT / COST).write_text(json.dumps(costs, indent=2) + "\n")
        print(json.dumps(costs, indent=2))
    if not (args.study or args.summary or args.cost):
        parser.error("nothing to do: give --study, --summary or --cost")
    return 0


if __name__ == "__main__":
    sys.exit(main())
