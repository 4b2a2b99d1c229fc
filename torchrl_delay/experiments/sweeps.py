"""The paper's experiments as named sweeps over the runner, and the cross-task summary table.

Each experiment is a set of runner settings (and methods) applied to a task config
(``configs/paper/<task>.yaml``: task, policy, world model, episode length, seeds, episodes):

=====================  ==================================================================  ===========
experiment             settings                                                            methods
=====================  ==================================================================  ===========
``a_fixed_delay``      fixed delay 0..12 (the cross-domain figure)                         all five
``b_random_loss``      uniform [3, 9] (in distribution), [6, 12] (out of distribution);    all five
                       fixed 6 + 10 % and 30 % Gilbert–Elliott loss, mean burst 4 steps
``c_noise``            fixed 6 and 12 with 0 %, 10 %, 20 % observation noise               undelayed,
                                                                                           stale, GRU
                                                                                           alone, GRU–
                                                                                           Kalman
``d_horizon``          fixed 6 and 12; GRU–Kalman with prediction horizon h = 0, 1, 2, 3,   undelayed,
                       4, 6, 9 and unbounded (MPE tasks: the history-window analysis)      stale, GRU–
                                                                                           Kalman (h)
``e_action_delay``     delayed commands, fixed 1..8 (observations not delayed); asked for  undelayed,
                       explicitly                                                          stale, look-
                                                                                           ahead a=cmd
=====================  ==================================================================  ===========

``d_horizon``'s "window" is the filter's prediction horizon (``BeliefFilter(horizon=h)``: at most ``h``
steps extrapolated past the newest packet), the execution-time counterpart of RDC's history window
``k`` (how many past delayed observations its compensator reads); :func:`horizon_table` shows ρ per
``h`` with RDC's published ρ (its window ``k = 9``; :mod:`~torchrl_delay.experiments.published`)
beside. :data:`PAPER_SCOPE` names the experiments the paper ran on a subset of tasks only
(``d_horizon``: MPE).

Outputs go to ``<out_root>/<run>/<experiment>/`` (the runner's CSV, JSON, Markdown, PNG), ``<run>`` the
task config's ``run`` (a second policy on the same task, e.g. ``mpe_simple_tag_v3_chase``) or the task
with ``/`` → ``_``; the tables label a run by its task, and by ``task [run]`` when the names differ.
All runs under one ``out_root`` share one store of finished jobs, ``<out_root>/cells/``
(:mod:`~torchrl_delay.experiments.cells`): a job two experiments both list (the undelayed baseline of
a seed, ``stale`` at fixed delay 6) is evaluated once, so is a job two runs of a task share (the
``undelayed``, ``stale`` and ``kinematic`` jobs of a ``*_per_block`` config and the task's default,
which differ only in the world model), and a re-run skips every job already done.
:func:`summary_table` reads every ``a_fixed_delay/results.csv`` below ``out_root`` and gives, per
task, the recovery ratio ρ = (R − R_stale)/(R_undelayed − R_stale) at delays 6 and 12 for GRU–Kalman,
the damped kinematic Kalman filter and GRU alone, and ρ averaged over delays 2..12 (delays whose cost is
within the paired noise of :func:`~torchrl_delay.experiments.runner.gap_noise` are left out of the
mean, as in the runner's table).

Example:
    >>> sorted(EXPERIMENTS)
    ['a_fixed_delay', 'b_random_loss', 'c_noise', 'd_horizon', 'e_action_delay']
    >>> default_experiments("vmas/balance")
    ['a_fixed_delay', 'b_random_loss', 'c_noise']
    >>> config = experiment_config(ExperimentConfig("vmas/balance"), "c_noise", "outputs/paper")
    >>> config.out_dir, config.cells_dir
    ('outputs/paper/vmas_balance/c_noise', 'outputs/paper/cells')
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import statistics
from collections.abc import Iterable
from pathlib import Path

from torchrl_delay.config import config_to_dict, load_config
from torchrl_delay.experiments.config import ExperimentConfig, experiment_label
from torchrl_delay.experiments.published import PublishedReference, published_reference

__all__ = [
    "EXPERIMENTS",
    "HORIZONS",
    "PAPER_SCOPE",
    "default_experiments",
    "experiment_config",
    "horizon_table",
    "recovery_by_delay",
    "summary_table",
]

_ALL = ["undelayed", "stale", "kinematic", "gru_alone", "gru_kalman"]

EXPERIMENTS: dict[str, dict] = {
    "a_fixed_delay": {"settings": [f"fixed:{d}" for d in range(13)], "methods": _ALL},
    "b_random_loss": {
        "settings": ["uniform:3:9", "uniform:6:12", "fixed:6+ge:0.1:4", "fixed:6+ge:0.3:4"],
        "methods": _ALL,
    },
    "c_noise": {
        "settings": [
            "fixed:6",
            "fixed:6+noise:0.1",
            "fixed:6+noise:0.2",
            "fixed:12",
            "fixed:12+noise:0.1",
            "fixed:12+noise:0.2",
        ],
        "methods": ["undelayed", "stale", "gru_alone", "gru_kalman"],
    },
}

#: Prediction horizons of ``d_horizon`` (``None``: unbounded, the full method).
HORIZONS: tuple[int | None, ...] = (0, 1, 2, 3, 4, 6, 9, None)
EXPERIMENTS["d_horizon"] = {
    "settings": ["fixed:6", "fixed:12"],
    "methods": ["undelayed", "stale"]
    + [f"gru_kalman:h={h}" if h is not None else "gru_kalman" for h in HORIZONS],
}

#: Delayed commands (:class:`~torchrl_delay.channel.ActionDelay`) of 1..8 steps, the observations
#: not delayed: the stale view (no compensation) against the look-ahead prediction ``a=cmd``.
EXPERIMENTS["e_action_delay"] = {
    "settings": [f"action:fixed:{d}" for d in range(1, 9)],
    "methods": ["undelayed", "stale", "kinematic:a=cmd", "gru_kalman", "gru_kalman:a=cmd"],
}

#: Experiments run on some tasks only (task-name prefixes; none: only when asked for); the others
#: run on every task.
PAPER_SCOPE: dict[str, tuple[str, ...]] = {"d_horizon": ("mpe/",), "e_action_delay": ()}


def default_experiments(task: str | None) -> list[str]:
    """The experiments the paper ran on ``task`` (all but those :data:`PAPER_SCOPE` keeps elsewhere;
    every unscoped experiment for your own env, ``task`` ``None`` or a label)."""
    task = task or ""
    return [
        name
        for name in sorted(EXPERIMENTS)
        if name not in PAPER_SCOPE or task.startswith(PAPER_SCOPE[name])
    ]


def experiment_config(
    task_config: ExperimentConfig, experiment: str, out_root: str, overrides: Iterable[str] = ()
) -> ExperimentConfig:
    """The runner config of ``experiment`` for a task config; ``key=value`` ``overrides`` win.

    The experiment sets ``settings`` and ``methods``; ``out_dir`` is
    ``<out_root>/<run>/<experiment>`` (``run``: the task config's, or the task, or your env's
    factory, with every character other than letters, digits, ``.``, ``_`` and ``-`` → ``_``);
    ``cells_dir``, unless the task config names one, is ``<out_root>/cells``, one store for all
    runs under ``out_root`` (a job's fingerprint holds everything its number depends on, so runs
    share exactly the jobs that give the same numbers).
    """
    if experiment not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {experiment!r}; choose from {sorted(EXPERIMENTS)}.")
    overrides = list(overrides)
    if overrides:  # an override of run (or task, env, cells_dir) also names the folders
        task_config = load_config(ExperimentConfig, config_to_dict(task_config), overrides)
    slug = re.sub(r"[^A-Za-z0-9._-]", "_", task_config.run or experiment_label(task_config))
    config = {
        **config_to_dict(task_config),
        **EXPERIMENTS[experiment],
        "out_dir": os.path.join(out_root, slug, experiment),
    }
    if config["cells_dir"] is None:
        config["cells_dir"] = os.path.join(out_root, "cells")
    return load_config(ExperimentConfig, config, overrides)


def _rows(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def recovery_by_delay(rows: list[dict]) -> dict[str, dict[int, float]]:
    """``{method: {delay: ρ}}`` from the rows of a fixed-delay sweep (means over seeds).

    ρ is NaN where the delay's cost ``R_undelayed − R_stale`` is within the paired noise of
    :func:`~torchrl_delay.experiments.runner.gap_noise` (two standard errors of the per-seed gap).
    """
    # the runner imports torchrl: imported here, so the sweeps' names load without it
    from torchrl_delay.experiments.runner import gap_noise, recovery

    by: dict[tuple[str, str], dict] = {}
    for r in rows:
        by.setdefault((r["method"], r["setting"]), {})[r.get("seed")] = float(r["mean_return"])
    und = by.get(("undelayed", "none"))
    if not und:
        return {}
    r_und = statistics.fmean(und.values())
    out: dict[str, dict[int, float]] = {}
    for (method, setting), values in by.items():
        if method in ("undelayed", "stale") or not setting.startswith("fixed:"):
            continue
        if "+" in setting:
            continue
        d = int(setting.split(":")[1])
        stale = by.get(("stale", setting))
        if not stale:
            continue
        r_stale, r = statistics.fmean(stale.values()), statistics.fmean(values.values())
        out.setdefault(method, {})[d] = recovery(r, r_stale, r_und, gap_noise(und, stale))
    return out


def _label(rows: list[dict], path: Path) -> str:
    """A results folder's label: its task, with the run name when that is not the task's slug."""
    run = path.parts[-3]
    task = rows[0]["task"] if rows else run
    return task if run == task.replace("/", "_") else f"{task} [{run}]"


def _scale(path: Path) -> str:
    """``seeds × episodes`` of a results folder, from the runner's ``settings.json`` beside it."""
    try:
        with open(path.parent / "settings.json") as f:
            config = json.load(f)
        return f"{len(config['seeds'])} × {config['episodes']}"
    except (OSError, KeyError, ValueError):
        return "?"


def _reference(rows: list[dict], path: Path) -> PublishedReference | None:
    """The published reference of a results folder: by its task, or for a user's env (a label as
    task) by the registered layout it ran with (``settings.json``), e.g. Tag with another prey
    (``torchrl_delay.envs.prey:make_tag_env``) is compared with Tag's figures."""
    task = rows[0]["task"] if rows else path.parts[-3]
    try:
        with open(path.parent / "settings.json") as f:
            layout = json.load(f).get("layout")
    except (OSError, ValueError):
        layout = None
    return published_reference({"task": task, "layout": layout})


def _fmt(x: float) -> str:
    return "–" if x is None or math.isnan(x) else f"{x:.2f}"


def summary_table(out_root: str) -> str:
    """Markdown: per task, ρ at delays 6 / 12 and mean ρ over delays 2..12, for the three methods,
    and a published method's ρ at delays 6 / 12 where one exists for the task
    (:mod:`~torchrl_delay.experiments.published`; RDC on MPE)."""
    methods = [
        ("gru_kalman", "GRU–Kalman"),
        ("kinematic", "damped kinematic"),
        ("gru_alone", "GRU alone"),
    ]
    head = (
        "| task | seeds × episodes | "
        + " | ".join(f"ρ {n} d=6 / d=12 / mean 2..12" for _, n in methods)
        + " | published ρ d=6 / d=12 |"
    )
    lines = [head, "|---|---|" + "---|" * (len(methods) + 1)]
    for path in sorted(Path(out_root).glob("*/a_fixed_delay/results.csv")):
        rows = _rows(path)
        rho = recovery_by_delay(rows)
        task = _label(rows, path)
        cells = []
        ran = {r["method"] for r in rows}
        for m, _ in methods:
            if m not in ran:  # a run without this method (e.g. a world-model ablation)
                cells.append("n/a")
                continue
            r = rho.get(m, {})
            mean = [v for d, v in r.items() if 2 <= d <= 12 and not math.isnan(v)]
            cells.append(
                f"{_fmt(r.get(6, math.nan))} / {_fmt(r.get(12, math.nan))} / "
                f"{_fmt(statistics.fmean(mean) if mean else math.nan)}"
            )
        ref = _reference(rows, path)
        cells.append(
            "–"
            if ref is None
            else f"{ref.label} {_fmt(ref.recovery('fixed:6'))} / {_fmt(ref.recovery('fixed:12'))}"
        )
        lines.append(f"| {task} | {_scale(path)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def horizon_table(out_root: str) -> str:
    """Markdown: per MPE task and delay, ρ of GRU–Kalman at each prediction horizon (``d_horizon``),
    with RDC's published ρ (window k = 9) beside."""
    names = ["h=∞" if h is None else f"h={h}" for h in HORIZONS]
    lines = [
        "| task | delay | " + " | ".join(f"ρ {n}" for n in names) + " | RDC ρ (k = 9) |",
        "|---|---|" + "---|" * (len(names) + 1),
    ]
    for path in sorted(Path(out_root).glob("*/d_horizon/results.csv")):
        rows = _rows(path)
        rho = recovery_by_delay(rows)
        task = _label(rows, path)
        for d in (6, 12):
            cells = [
                _fmt(
                    rho.get("gru_kalman" if h is None else f"gru_kalman:h={h}", {}).get(d, math.nan)
                )
                for h in HORIZONS
            ]
            ref = _reference(rows, path)
            rdc = _fmt(ref.recovery(f"fixed:{d}") if ref is not None else math.nan)
            lines.append(f"| {task} | {d} | " + " | ".join(cells) + f" | {rdc} |")
    return "\n".join(lines)
