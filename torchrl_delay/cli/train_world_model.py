"""``torchrl-delay-train-world-model``: collect delay-free rollouts of an env, train its GRU world model.

Examples::

    torchrl-delay-train-world-model --config configs/world_model/vmas_balance.yaml
    torchrl-delay-train-world-model --config configs/world_model/vmas_balance.yaml \\
        data.frames=20000 train.epochs=3 out_dir=outputs/wm_quick
    torchrl-delay-train-world-model env=examples.gym_single_agent:make_env \\
        layout=examples.gym_single_agent:make_layout policy=examples.gym_single_agent:make_policy \\
        task=own/pendulum

The env is a registered ``task`` (``make_env(task)`` and ``get_layout(task)``), or any TorchRL env
given by ``env``, a ``"module:function"`` that returns it, with its ``layout`` (a registered name or a
``"module:function"`` returning an ``ObservationLayout``/``GroupLayout``); ``task`` is then only the
label stored in the checkpoints. ``configs/world_model/<name>.yaml`` holds the exact settings of each
shipped model in ``artifacts/world_models/``. The data-collecting ``policy`` is ``random``,
``heuristic`` (the VMAS scenario's heuristic on the true observation), a policy checkpoint (acting
with its own stochastic actions, like the training data the paper uses) or a ``"module:function"``
returning a TensorDict module. Outputs in ``out_dir``, per modelled group (``<name>_<group>`` for a
layout with several groups, such as MaMuJoCo Reacher):

* ``<name>.pt``: the checkpoint, for :func:`~torchrl_delay.world_model.load_world_model` and the
  experiment configs' ``world_model``;
* ``<name>_curves.json``: per-epoch train/validation normalised MSE, ``Q``, timings, and ``job``
  (the full config of the run);
* ``<name>_convergence.png``: the convergence plot;
* ``csv/<name>/``: the torchrl ``CSVLogger`` scalars.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from torchrl_delay.config import add_config_arguments, config_from_args, config_to_dict, option
from torchrl_delay.envs.factory import TASKS
from torchrl_delay.world_model.configs import StreamDataConfig, WorldModelTrainConfig

if TYPE_CHECKING:
    from tensordict.nn import TensorDictModuleBase
    from torchrl.envs import EnvBase

    from torchrl_delay.layouts import GroupLayout, ObservationLayout

# The modules that import torch and torchrl are imported in the functions that use them, so that
# --help and usage errors answer without them (seconds of import time).

__all__ = ["WorldModelJobConfig", "main", "resolve_job", "train_group"]

PROG = "torchrl-delay-train-world-model"


@dataclass
class WorldModelJobConfig:
    """One world-model training job: env, layout, data-collecting policy, data, training, outputs.

    Example:
        >>> from torchrl_delay.config import load_config
        >>> cfg = load_config(
        ...     WorldModelJobConfig, overrides=["task=vmas/balance", "train.epochs=3"]
        ... )
        >>> cfg.train.epochs, cfg.data.frames, cfg.out_dir
        (3, 120000, 'outputs/world_models')
    """

    task: str | None = option(
        None,
        help="a registered task (torchrl_delay.envs.make_env and get_layout); with env, only the "
        "label stored in the checkpoints (null: the layout's task)",
    )
    env: str | None = option(
        None,
        help="'module:function' returning the env, called as f(num_envs=, seed=, max_steps=); "
        "null: make_env(task)",
    )
    layout: str | None = option(
        None,
        help="the env's layout: a registered name or 'module:function' returning an "
        "ObservationLayout or GroupLayout; null: get_layout(task)",
    )
    policy: str = option(
        "random",
        help="data-collecting policy: random, heuristic (VMAS tasks), a policy checkpoint "
        "(e.g. artifacts/policies/mappo_vmas_balance.pt), or 'module:function' returning a "
        "TensorDict module, called as f(env=env)",
    )
    groups: list[str] | None = option(
        None, help="layout groups to model, one checkpoint each; null: every group of the layout"
    )
    name: str | None = option(
        None,
        help="file stem of the outputs (null: the task with / replaced by _); a layout with several "
        "groups appends _<group>",
    )
    out_dir: str = option("outputs/world_models", help="output directory")
    threads: int = option(1, help="torch threads")
    data: StreamDataConfig = option(
        default_factory=StreamDataConfig, help="delay-free data collection (collect_streams)"
    )
    train: WorldModelTrainConfig = option(
        default_factory=WorldModelTrainConfig, help="training hyperparameters (train_world_model)"
    )

    def __post_init__(self) -> None:
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")
        if self.policy == "heuristic" and (
            self.env is not None or not (self.task or "").startswith("vmas/")
        ):
            raise ValueError(
                f"policy: heuristic exists for the registered VMAS tasks only, not "
                f"{self.env or self.task!r}; use random, a policy checkpoint or 'module:function'"
            )


@dataclass
class Job:
    """What a :class:`WorldModelJobConfig` names, resolved: the env factory, layout and label."""

    factory: Callable[..., EnvBase]
    layout: ObservationLayout
    task: str | None


def resolve_job(cfg: WorldModelJobConfig) -> Job:
    """The env factory, the layout (as an ``ObservationLayout``) and the task label of ``cfg``.

    Raises:
        ValueError: neither ``task`` nor ``env`` is given, the task is not registered and there is
            no ``env``, or ``env`` is given without a layout (the message says which field to set).
    """
    if cfg.env is None and cfg.task is None:
        raise ValueError(
            f"give task (a registered task: {', '.join(TASKS)}) or env ('module:function' "
            "returning your env) with its layout"
        )
    if cfg.env is None and cfg.task not in TASKS:
        raise ValueError(
            f"task {cfg.task!r} is not registered (known: {', '.join(TASKS)}); for your own env "
            "give env='module:function' and layout (task is then only a label)"
        )
    if cfg.layout is None and cfg.task not in TASKS:
        raise ValueError(
            f"env {cfg.env!r} needs its layout: set layout to a registered name or to "
            "'module:function' returning the env's ObservationLayout or GroupLayout"
        )
    from torchrl_delay.envs.resolve import resolve_env_factory, resolve_layout

    factory = resolve_env_factory(cfg.env or cfg.task)
    layout = resolve_layout(cfg.layout or cfg.task)
    return Job(factory, layout, cfg.task or layout.task)


def collecting_policy(
    cfg: WorldModelJobConfig, job: Job, group: GroupLayout
) -> TensorDictModuleBase | None:
    """The data-collecting policy of ``cfg`` for ``group`` (``None``: random actions).

    A checkpoint of a registered task is checked against the task; a checkpoint for your own env,
    or a policy factory (called as ``factory(env=env)``), gets a one-env instance of the env.
    """
    from torchrl_delay.envs.resolve import is_callable_spec
    from torchrl_delay.experiments.runner import resolve_policy
    from torchrl_delay.policies import VmasHeuristicPolicy, load_policy

    if cfg.policy == "random":
        return None
    if cfg.policy == "heuristic":
        return VmasHeuristicPolicy(
            cfg.task.split("/", 1)[1],
            obs_key=group.key("true_observation"),
            action_key=group.key("action"),
        )
    if cfg.env is None and not is_callable_spec(cfg.policy):
        return load_policy(cfg.policy, task=cfg.task)
    env = job.factory(num_envs=1, seed=cfg.data.seed, max_steps=cfg.data.max_steps)
    try:
        return resolve_policy(cfg.policy, env, None)
    finally:
        env.close(raise_if_closed=False)


def build_parser() -> argparse.ArgumentParser:
    """The command's parser: ``[--config FILE] [KEY=VALUE ...]`` over :class:`WorldModelJobConfig`."""
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    return add_config_arguments(parser, WorldModelJobConfig)


def main(argv: list[str] | None = None) -> None:
    """Parse ``argv`` (default ``sys.argv[1:]``) and train one model per group."""
    parser = build_parser()
    cfg = config_from_args(WorldModelJobConfig, parser.parse_intermixed_args(argv), parser)
    import torch

    torch.set_num_threads(cfg.threads)
    try:
        job = resolve_job(cfg)
    except (ValueError, TypeError, KeyError, ImportError, AttributeError) as err:
        parser.error(str(err))
    layout = job.layout
    groups = cfg.groups or [g.group for g in layout.groups]
    unknown = sorted(set(groups) - {g.group for g in layout.groups}, key=str)
    if unknown:
        known = [g.group for g in layout.groups]
        parser.error(f"groups {unknown} are not in the layout; its groups: {known}")
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = cfg.name or (job.task or "world_model").replace("/", "_")
    for group in groups:
        name = stem if len(layout.groups) == 1 else f"{stem}_{group}"
        train_group(cfg, job, group, out, name)


def train_group(
    cfg: WorldModelJobConfig, job: Job, group: str | None, out: Path, name: str
) -> Path:
    """Collect the streams of ``group``, train its model, write ``<name>.pt|_curves.json|.png``."""
    from torchrl_delay.policies import with_policy_inputs
    from torchrl_delay.world_model import collect_streams, save_world_model, train_world_model

    layout = job.layout
    t0 = time.perf_counter()
    policy = collecting_policy(cfg, job, layout[group])
    buffer = collect_streams(
        with_policy_inputs(job.factory, policy, layout),
        policy=policy,
        num_envs=cfg.data.num_envs,
        frames=cfg.data.frames,
        seed=cfg.data.seed,
        max_steps=cfg.data.max_steps,
        layout=layout,
        group=group,
        keep_last_fraction=cfg.data.keep_last_fraction,
        context=cfg.train.context,
        actions=cfg.train.actions,
        joint=cfg.train.joint,
        progress=True,
    )
    collect_s = time.perf_counter() - t0
    print(
        f"collected {len(buffer)} stream transitions of group {group!r} in {collect_s:.1f} s "
        f"({cfg.policy} policy)"
    )
    shutil.rmtree(out / "csv" / name, ignore_errors=True)  # the CSV logger appends: start afresh
    model, history = train_world_model(
        buffer, layout, cfg.train, group=group, log_dir=str(out / "csv"), exp_name=name
    )
    history.update(
        task=job.task, group=group, policy=cfg.policy, job=config_to_dict(cfg), collect_s=collect_s
    )
    summary = {
        k: history[k]
        for k in (
            "best_epoch",
            "best_val_nmse",
            "best_val_open_loop_rmse",
            "epochs_run",
            "n_train",
            "n_val",
            "wall_time_s",
        )
    }
    path = out / f"{name}.pt"
    save_world_model(model, path, layout, task=job.task, group=group, metadata=summary)
    with open(out / f"{name}_curves.json", "w") as f:
        json.dump(history, f, indent=2)
    plot_convergence(history, f"{job.task or name} ({group})", out / f"{name}_convergence.png")
    i = history["best_epoch"] - 1
    print(
        f"\n{job.task or name}: best epoch {history['best_epoch']}/{history['epochs_run']}, normalised MSE "
        f"train {history['train_nmse'][i]:.4f}, validation {history['val_nmse'][i]:.4f}; "
        f"validation open-loop RMSE at {history['config']['open_loop_horizon']} steps "
        f"{history['val_open_loop_rmse'][i]:.4f}; "
        f"training {history['wall_time_s']:.0f} s, collection {collect_s:.0f} s"
    )
    print(
        "per-component validation nMSE:",
        [[round(v, 4) for v in r] for r in history["val_nmse_components"]],
    )
    print("Q (one-step MSE, absolute units):", [[f"{v:.2e}" for v in r] for r in history["q"]])
    print(f"wrote {path}, {name}_curves.json, {name}_convergence.png")
    return path


def plot_convergence(history: dict, title: str, path: Path) -> None:
    """Train and validation normalised MSE per epoch (log scale), best epoch, open-loop RMSE."""
    import matplotlib  # imported when plotting, to select the file backend first

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    ax.plot(history["epoch"], history["train_nmse"], "o-", label="train")
    ax.plot(history["epoch"], history["val_nmse"], "s-", label="validation")
    ax.axvline(history["best_epoch"], color="grey", ls=":", lw=1, label="best epoch")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("normalised MSE (one step)")
    ax.set_title(f"GRU world model: {title}")
    ax.grid(alpha=0.3, which="both")
    ol = history.get("val_open_loop_rmse")
    lines, labels = ax.get_legend_handles_labels()
    if ol:
        ax2 = ax.twinx()
        horizon = history["config"]["open_loop_horizon"]
        ax2.plot(
            history["epoch"], ol, "^--", color="tab:green", label=f"val. open-loop RMSE @{horizon}"
        )
        ax2.set_ylabel(f"open-loop RMSE after {horizon} steps")
        more = ax2.get_legend_handles_labels()
        lines, labels = lines + more[0], labels + more[1]
    ax.legend(lines, labels, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
