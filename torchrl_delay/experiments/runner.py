"""The experiment runner: methods × delay settings × seeds × episodes for one task, one policy.

Every evaluation is one batched rollout: ``episodes`` environments of the task (VMAS vectorised,
``SerialEnv`` otherwise) behind the method's transforms, the shipped policy acting deterministically on
the (delayed, possibly filtered) observation it was trained on, one episode each. Seeds set both the env
and the channel (``env.set_seed``), so a (method, setting, seed) triple gives the same number on every
machine and backend, and every method of a seed faces the same delay and loss draws.

Outputs in ``out_dir``: ``results.csv`` (one row per task, method, setting, seed: mean and std of the
episode return and the episode count), ``settings.json`` (the full config), ``table.md`` (mean over
seeds ± std, and the recovery ratio ρ = (R − R_stale) / (R_undelayed − R_stale) for the compensating
methods), ``return_vs_delay.png`` (fixed-delay settings). Scalars also go through a torchrl
``CSVLogger`` (and ``WandbLogger`` in offline mode with ``wandb: true``).

Example:
    >>> from torchrl_delay.experiments.runner import default_config
    >>> config = default_config()
    >>> config["methods"]
    ['undelayed', 'stale', 'kinematic', 'gru_alone', 'gru_kalman']
"""

from __future__ import annotations

import csv
import json
import math
import os
import statistics
import time
from collections.abc import Iterable

import torch
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm

from torchrl_delay.channel import DelayChannel, ObservationNoise
from torchrl_delay.envs import make_env, task_layout
from torchrl_delay.experiments.evaluate import returns_from_rollout
from torchrl_delay.experiments.settings import METHODS, DelaySetting, parse_setting
from torchrl_delay.filtering import BeliefFilter, DampedKinematic, one_step_error

__all__ = ["default_config", "run_experiment"]


def default_config() -> dict:
    return {
        "task": "vmas/balance",
        "policy": "results/policies/mappo_vmas_balance.pt",
        "world_model": "results/world_models/vmas_balance.pt",
        "methods": list(METHODS),
        "settings": [f"fixed:{d}" for d in range(13)],
        "seeds": [0, 1],
        "episodes": 32,
        "max_steps": 100,
        "gamma_kinematic": 0.5,
        "calibration_seed": 10_000,
        "out_dir": "outputs/quickstart",
        "wandb": False,
        "progress": True,
    }


class _Context:
    """What is shared by all evaluations of one experiment: policy, models, Q, noise scale."""

    def __init__(self, config: dict) -> None:
        from torchrl_delay.policies import load_policy

        self.config = config
        self.task = config["task"]
        self.layout = task_layout(self.task)
        self.policy = load_policy(config["policy"], task=self.task)
        self.kinematic = DampedKinematic(config["gamma_kinematic"])
        self.world_model = None
        needs_gru = any(m.startswith("gru") for m in config["methods"])
        if needs_gru:
            from torchrl_delay.world_model import load_world_model

            self.world_model = load_world_model(config["world_model"], task=self.task)
        # delay-free calibration rollout of the policy: Q of the kinematic model, noise scales
        env = TransformedEnv(
            make_env(
                self.task,
                num_envs=config["episodes"],
                seed=config["calibration_seed"],
                max_steps=config["max_steps"],
            ),
            DelayChannel(self.layout, emit_packets=False),
        )
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            td = env.rollout(config["max_steps"], self.policy, break_when_any_done=False)
        done = td["next", "done"].reshape(*td.shape, -1).any(-1)
        self.q_kinematic = {
            g.group: one_step_error(
                self.kinematic, g, td.get(("next", *_tuple(g.key("true_observation")))), done
            )
            for g in self.layout.groups
        }
        self.noise_scale = {
            g.group: td.get(("next", *_tuple(g.obs_key))).reshape(-1, g.obs_dim).std(0)
            for g in self.layout.groups
        }

    def transforms(self, method: str, setting: DelaySetting) -> list:
        if method == "undelayed":
            return [DelayChannel(self.layout, emit_packets=False)]
        out = []
        if setting.noise > 0:
            out.append(ObservationNoise(self.layout, setting.noise, scale=self.noise_scale))
        delay, loss = setting.channel_models()
        filtered = method != "stale"
        out.append(
            DelayChannel(
                self.layout, delay, loss, max_delay=setting.max_delay, emit_packets=filtered
            )
        )
        if method == "kinematic":
            out.append(BeliefFilter(self.layout, self.kinematic, process_noise=self.q_kinematic))
        elif method in ("gru_alone", "gru_kalman"):
            mode = "standalone" if method == "gru_alone" else "kalman"
            out.append(BeliefFilter(self.layout, self.world_model, mode=mode))
        elif method != "stale":
            raise ValueError(f"unknown method {method!r}; choose from {METHODS}.")
        return out

    def evaluate(self, method: str, setting: DelaySetting, seed: int) -> torch.Tensor:
        c = self.config
        env = TransformedEnv(
            make_env(self.task, num_envs=c["episodes"], seed=seed, max_steps=c["max_steps"]),
            Compose(*self.transforms(method, setting)),
        )
        env.set_seed(seed)
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            td = env.rollout(c["max_steps"], self.policy, break_when_any_done=False)
        reward_key = self.layout.groups[0].key("reward")
        return returns_from_rollout(td, reward_key)


def _tuple(key) -> tuple:
    return (key,) if isinstance(key, str) else tuple(key)


def _jobs(config: dict) -> Iterable[tuple[str, DelaySetting, int]]:
    settings = [parse_setting(s) for s in config["settings"]]
    for seed in config["seeds"]:
        if "undelayed" in config["methods"]:
            yield "undelayed", parse_setting("none"), seed
        for setting in settings:
            for method in config["methods"]:
                if method != "undelayed":
                    yield method, setting, seed


def run_experiment(config: dict) -> list[dict]:
    """Run the experiment described by ``config`` (see :func:`default_config`) and write its outputs."""
    config = {**default_config(), **config}
    unknown = set(config["methods"]) - set(METHODS)
    if unknown:
        raise ValueError(f"unknown methods {sorted(unknown)}; choose from {METHODS}.")
    out_dir = config["out_dir"]
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "settings.json"), "w") as f:
        json.dump(config, f, indent=2)
    logger = _logger(config, out_dir)
    ctx = _Context(config)
    jobs = list(_jobs(config))
    rows = []
    start = time.perf_counter()
    bar = tqdm(jobs, disable=not config["progress"], desc=config["task"])
    for method, setting, seed in bar:
        returns = ctx.evaluate(method, setting, seed)
        row = {
            "task": config["task"],
            "method": method,
            "setting": setting.name,
            "seed": seed,
            "mean_return": returns.mean().item(),
            "std_return": returns.std().item() if returns.numel() > 1 else 0.0,
            "episodes": returns.numel(),
        }
        rows.append(row)
        bar.set_postfix_str(f"{method} {setting.name} seed {seed}: {row['mean_return']:.2f}")
        if logger is not None:  # one scalar series per (method, setting), one point per seed
            slug = "".join(ch if ch.isalnum() or ch in "._-" else "_" for ch in setting.name)
            logger.log_scalar(f"return/{method}/{slug}", row["mean_return"], step=seed)
    elapsed = time.perf_counter() - start
    _write_outputs(config, rows, out_dir, elapsed)
    return rows


def _logger(config, out_dir):
    from torchrl.record.loggers.csv import CSVLogger

    if config.get("wandb"):
        from torchrl.record.loggers.wandb import WandbLogger

        return WandbLogger(exp_name=os.path.basename(out_dir), save_dir=out_dir, offline=True)
    return CSVLogger(exp_name="log", log_dir=out_dir)


def summarise(rows: list[dict]) -> dict[tuple[str, str], tuple[float, float, int]]:
    """(method, setting) → (mean over seeds, std over seeds, seeds). ``undelayed`` is under ``none``."""
    groups: dict[tuple[str, str], list[float]] = {}
    for r in rows:
        groups.setdefault((r["method"], r["setting"]), []).append(r["mean_return"])
    return {
        k: (statistics.fmean(v), statistics.stdev(v) if len(v) > 1 else 0.0, len(v))
        for k, v in groups.items()
    }


def recovery(r_method: float, r_stale: float, r_undelayed: float, noise: float = 0.0) -> float:
    """ρ = (R_method − R_stale) / (R_undelayed − R_stale).

    NaN when the delay costs nothing measurable: a gap ``R_undelayed − R_stale`` not larger than
    ``noise`` (the runner passes the undelayed return's std over seeds), where ρ would be noise.
    """
    gap = r_undelayed - r_stale
    return (r_method - r_stale) / gap if abs(gap) > max(noise, 1e-9) else math.nan


def _write_outputs(config, rows, out_dir, elapsed) -> None:
    with open(os.path.join(out_dir, "results.csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    summary = summarise(rows)
    methods = [m for m in config["methods"] if m != "undelayed"]
    undelayed = summary.get(("undelayed", "none"))
    lines = [
        f"**{config['task']}**: {len(config['seeds'])} seeds x {config['episodes']} episodes, "
        f"{config['max_steps']} steps; policy `{config['policy']}` ({elapsed:.0f} s)",
        "",
    ]
    if undelayed is not None:
        lines += [
            f"undelayed (ceiling): {undelayed[0]:.2f} ± {undelayed[1]:.2f}; ρ is nan where the delay's cost "
            "is within that std over seeds",
            "",
        ]
    header = "| setting | " + " | ".join(methods) + " |"
    if undelayed is not None and "stale" in methods:
        comp = [m for m in methods if m != "stale"]
        header += " " + " | ".join(f"ρ {m}" for m in comp) + " |"
    lines += [header, "|" + "---|" * (header.count("|") - 1)]
    for s in config["settings"]:
        name = parse_setting(s).name
        cells = [f"{summary[(m, name)][0]:.2f} ± {summary[(m, name)][1]:.2f}" for m in methods]
        line = f"| {name} | " + " | ".join(cells) + " |"
        if undelayed is not None and "stale" in methods:
            stale = summary[("stale", name)][0]
            line += (
                " "
                + " | ".join(
                    f"{recovery(summary[(m, name)][0], stale, undelayed[0], undelayed[1]):.2f}"
                    for m in methods
                    if m != "stale"
                )
                + " |"
            )
        lines.append(line)
    text = "\n".join(lines)
    print("\n" + text)
    with open(os.path.join(out_dir, "table.md"), "w") as f:
        f.write(text + "\n")
    _plot(config, summary, methods, undelayed, out_dir)


def _plot(config, summary, methods, undelayed, out_dir) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fixed = [(parse_setting(s).fixed_delay, parse_setting(s).name) for s in config["settings"]]
    fixed = [(d, n) for d, n in fixed if d is not None]
    if len(fixed) < len(config["settings"]) or len(fixed) < 2:
        return _bar_plot(config, summary, methods, undelayed, out_dir)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    xs = [d for d, _ in fixed]
    for m in methods:
        ys = [summary[(m, n)][0] for _, n in fixed]
        es = [summary[(m, n)][1] for _, n in fixed]
        ax.errorbar(xs, ys, yerr=es, marker="o", markersize=3, capsize=2, label=m)
    if undelayed is not None:
        ax.axhline(undelayed[0], color="black", linestyle="--", linewidth=1, label="undelayed")
    ax.set_xlabel("fixed delay (control steps)")
    ax.set_ylabel("mean episode return")
    ax.set_title(f"{config['task']}: return vs delay")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "return_vs_delay.png"), dpi=120)
    plt.close(fig)


def _bar_plot(config, summary, methods, undelayed, out_dir) -> None:
    """Settings that are not a fixed-delay sweep: grouped bars, one group per setting."""
    import matplotlib.pyplot as plt

    names = [parse_setting(s).name for s in config["settings"]]
    width = 0.8 / max(len(methods), 1)
    fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(names)), 3.6))
    for j, m in enumerate(methods):
        xs = [i + (j - (len(methods) - 1) / 2) * width for i in range(len(names))]
        ax.bar(
            xs,
            [summary[(m, n)][0] for n in names],
            width,
            yerr=[summary[(m, n)][1] for n in names],
            capsize=2,
            label=m,
        )
    if undelayed is not None:
        ax.axhline(undelayed[0], color="black", linestyle="--", linewidth=1, label="undelayed")
    ax.set_xticks(range(len(names)), names, rotation=20, fontsize=7)
    ax.set_ylabel("mean episode return")
    ax.set_title(f"{config['task']}: return per setting")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "return_by_setting.png"), dpi=120)
    plt.close(fig)
