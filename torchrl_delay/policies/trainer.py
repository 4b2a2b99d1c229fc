"""One training loop for every policy algorithm: :class:`Trainer` runs an :class:`Algorithm`.

The :class:`Trainer` owns everything that is the same whatever is learnt:

* the training env (``num_envs`` batched envs of ``task`` with a :class:`~torchrl.envs.RewardSum`
  per group; with ``delay_training``, behind the randomised delay channel and the policy's
  history/age inputs, :mod:`~torchrl_delay.policies.delay_aware`) and the
  :class:`~torchrl.collectors.Collector` over it;
* the bookkeeping of each iteration (frames, wall and CPU time, one row of the training curve);
* periodic **deterministic evaluation** (every ``eval_every`` iterations and at the last one, on
  ``eval_episodes`` episodes of seed ``eval_seed``) and **model selection**: every new best is
  shipped with :func:`~torchrl_delay.policies.checkpoint.save_policy`, with its metadata (config,
  dims, frames, wall and CPU time, git commit);
* optionally a larger **curve evaluation** at each of them (``curve_episodes`` episodes of seed
  ``eval_seed + 2``, ``curve_return`` in the curve; it takes no part in model selection and its time
  is not counted as training). *Decision*: a second evaluation rather than a larger selection one,
  because the curve is where a collapse must show while selection only needs to rank checkpoints:
  at 100 episodes the selection evaluation's standard error (about 0.4 on MPE Spread, 6 on Tag)
  is as large as the fall a collapse criterion looks for, and the maximum of hundreds of such
  evaluations sits several standard errors above the plateau, so only a larger evaluation tells a
  falling policy from a noisy number; and selection stays as it was, so a run with the curve
  evaluation trains and ships exactly what the same run without it does;
* optionally an **averaged policy** (``averaged_policy_decay`` > 0): an exponential moving average
  of the actor's weights (torch's :class:`~torch.optim.swa_utils.AveragedModel`), updated after
  every iteration, is what every evaluation measures, what model selection compares and what ships;
  collection and learning use the online weights, so the training trajectory is the same as without
  it. *Decision*: an option of the loop rather than of one algorithm, and an average in weight
  space rather than a smoothed curve, because what varies between evaluations of a greedy
  value-based policy is the policy itself (near-tied Q values flip their argmax from one gradient
  step to the next), not the evaluation; the average is a policy that varies less, one that can be
  shipped and measured like any other, and a smoothed curve would only describe policies that were
  never shipped;
* the **resume state** ``<name>_train_state.pt`` (the algorithm's state, RNG, counters, curve and
  best so far), written with each evaluation and at the end;
* the training curve ``<name>_curve.csv`` and ``.png`` and torchrl
  :class:`~torchrl.record.loggers.csv.CSVLogger` scalars in ``<name>_logs/``;
* the **final held-out evaluation**: the selected policy is loaded back and re-evaluated on
  ``final_eval_episodes`` episodes of seed ``eval_seed + 1`` beside the random policy
  (:func:`~torchrl_delay.policies.evaluation.held_out_evaluation`): the shipped number.

An :class:`Algorithm` (:class:`~torchrl_delay.policies.mappo.MAPPO`,
:class:`~torchrl_delay.policies.qmix.QMIX`) says only what differs: its networks and loss
(:meth:`Algorithm.setup`), what it learns from one collected batch (:meth:`Algorithm.update`), its
state for resuming and its extra metadata. Every config derives from :class:`TrainConfig`, whose
fields are the loop's.

*Decision*: a loop object driving a small algorithm object, as BenchMARL's ``Experiment`` drives its
algorithms, rather than one training function per algorithm, because resume, evaluation, model
selection, saving and logging are where training code drifts apart when it is written twice; an
algorithm that keeps only its networks, loss and update reads top to bottom in one short file.

Outputs go to ``out_dir`` (default :data:`DEFAULT_OUT`, ``outputs/policies``); shipping a policy
into ``artifacts/policies/`` is an explicit ``--out``.
"""

from __future__ import annotations

import abc
import contextlib
import csv
import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import torch
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from torchrl.collectors import Collector
from torchrl.envs import Compose, EnvBase, RewardSum
from torchrl.record.loggers.csv import CSVLogger

from torchrl_delay.config import config_to_dict
from torchrl_delay.envs import make_env
from torchrl_delay.policies.checkpoint import (
    git_info,
    group_dims,
    load_policy,
    read_meta,
    save_policy,
)
from torchrl_delay.policies.configs import (
    DEFAULT_OUT,
    PolicyConfig,
    TrainConfig,
    as_config,
    require,
    require_range,
)
from torchrl_delay.policies.delay_aware import (
    DelayInputs,
    training_transforms,
)
from torchrl_delay.policies.evaluation import FINAL_EVAL_KIND, evaluate_policy, held_out_evaluation
from torchrl_delay.policies.inputs import add_policy_inputs
from torchrl_delay.seeding import SeededTransformedEnv

__all__ = [
    "DEFAULT_OUT",
    "Algorithm",
    "PolicyConfig",
    "TrainConfig",
    "Trainer",
    "as_config",
    "plot_curve",
    "require",
    "require_range",
    "write_curve",
]


class Algorithm(abc.ABC):
    """What one algorithm adds to the :class:`Trainer` loop.

    :meth:`setup` builds :attr:`loss` (a torchrl loss module holding every trained network),
    :attr:`optim`, :attr:`actor` (the deterministic module that ships and that
    :func:`~torchrl_delay.policies.load_policy` rebuilds) and :attr:`collector_policy` (what
    collects, e.g. the actor with exploration).

    Args:
        config: a :attr:`config_class` instance, or a mapping read into one.
    """

    #: the algorithm's config dataclass
    config_class: ClassVar[type[TrainConfig]]
    #: curve title
    title: ClassVar[str] = ""
    #: the collector's ``postproc`` (``None``: none)
    postproc: Any = None

    def __init__(self, config: TrainConfig | Mapping) -> None:
        self.config = as_config(self.config_class, config)
        self.loss: torch.nn.Module | None = None
        self.optim: torch.optim.Optimizer | None = None
        self.actor: torch.nn.Module | None = None
        self.collector_policy: torch.nn.Module | None = None

    def train(self, out_dir=None, resume=None, verbose: bool = True) -> dict:
        """Run the :class:`Trainer` on this algorithm (arguments and summary are the trainer's)."""
        return Trainer(self, out_dir, resume=resume, verbose=verbose).run()

    @property
    @abc.abstractmethod
    def frames_per_batch(self) -> int:
        """Env frames of one collected batch (one iteration)."""

    def train_env_kwargs(self) -> dict:
        """Kwargs of the training env (default: the config's ``env``)."""
        return dict(self.config.env)

    def env_transforms(self) -> list:
        """Transforms the algorithm's actor reads through, appended to every env it acts in
        (default: none; a recurrent agent's state, :class:`~torchrl_delay.policies.inputs.RecurrentState`)."""
        return []

    @abc.abstractmethod
    def setup(self, env: EnvBase) -> None:
        """Build the networks, loss and optimiser for the training ``env``."""

    def context(self) -> contextlib.AbstractContextManager:
        """A context the whole run executes in (default: none)."""
        return contextlib.nullcontext()

    def begin(self, frames: int) -> None:  # noqa: B027  (an optional hook)
        """Called once before collection starts, after ``frames`` frames (0, or those resumed)."""

    @abc.abstractmethod
    def update(self, batch, frames: int) -> dict[str, float]:
        """Learn from one collected ``batch`` (``frames``: env frames before it).

        Returns the algorithm's columns of the curve row (losses, counters).
        """

    def state_dict(self) -> dict:
        """Everything :meth:`load_state_dict` needs to continue training (default: loss, optimiser)."""
        return {"loss": self.loss.state_dict(), "optim": self.optim.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`'s output.

        *Decision*: the config's learning rate (``lr``) replaces the one stored with the optimiser
        state, because resuming is how a run continues with changed settings (``--resume lr=1e-4``)
        and torch's ``Optimizer.load_state_dict`` would otherwise bring the old rate back silently.
        Adam's moment estimates are kept. A rate annealed by the algorithm is set again at its next
        update.
        """
        self.loss.load_state_dict(state["loss"])
        self.optim.load_state_dict(state["optim"])
        lr = getattr(self.config, "lr", None)
        if lr is not None:
            for group in self.optim.param_groups:
                group["lr"] = lr

    def checkpoint_meta(self) -> dict:
        """Extra metadata of every shipped checkpoint and of the summary (e.g. update counts)."""
        return {}

    def final_meta(self, final: dict) -> dict:
        """Extra metadata from the final held-out evaluation ``final``."""
        return {}

    def describe(self, row: dict) -> str:
        """The algorithm's part of the one-line progress report of ``row``."""
        return ""


class Trainer:
    """Train ``algorithm`` and ship its best deterministic policy to ``out_dir/<name>.pt|.json``.

    Args:
        algorithm: the algorithm, holding its :class:`TrainConfig`.
        out_dir: where the policy, ``<name>_curve.csv``/``.png``, ``<name>_logs/`` and
            ``<name>_train_state.pt`` go (``None``: :data:`DEFAULT_OUT`).
        resume: a training state written by an earlier run (``True``: the default path in
            ``out_dir``); training continues from its iteration (algorithm state, RNG, curve,
            best so far, averaged policy) towards ``total_frames`` of the given config. A state
            written without averaging starts the average at its weights.
        verbose: print one line per iteration.

    :meth:`run` sets ``torch.set_num_threads(config.num_threads)`` for the process and returns a
    summary dict (paths, frames, iterations, wall and CPU time, best and final evaluation).
    """

    def __init__(
        self, algorithm: Algorithm, out_dir=None, resume=None, verbose: bool = True
    ) -> None:
        self.algorithm = algorithm
        self.config = algorithm.config
        self.out_dir = Path(DEFAULT_OUT if out_dir is None else out_dir)
        self.resume = resume
        self.verbose = verbose
        name = self.config.name
        self.policy_path = self.out_dir / f"{name}.pt"
        self.state_path = self.out_dir / f"{name}_train_state.pt"
        self.curve_path = self.out_dir / f"{name}_curve.csv"

    def _log(self, text: str) -> None:
        if self.verbose:
            print(text, flush=True)

    def eval_transforms(self):
        """What every evaluation runs behind: the training channel and inputs of a delay-trained
        policy (model selection and the shipped number are under its training delays) and the
        algorithm's :meth:`Algorithm.env_transforms` (a recurrent state); ``None`` if nothing."""
        cfg, algo = self.config, self.algorithm
        if cfg.delay_training is None and not algo.env_transforms():
            return None

        def make() -> list:
            delay = cfg.delay_training
            channel = [] if delay is None else training_transforms(delay, cfg.task, cfg.groups)
            return [*channel, *algo.env_transforms()]

        return make

    def _make_env(self) -> EnvBase:
        cfg = self.config
        base = make_env(
            cfg.task, num_envs=cfg.num_envs, seed=cfg.seed, **self.algorithm.train_env_kwargs()
        )
        make = self.eval_transforms()
        env = SeededTransformedEnv(
            base,
            Compose(
                *(make() if make is not None else []),
                RewardSum(
                    in_keys=[(g, "reward") for g in cfg.groups],
                    out_keys=[(g, "episode_reward") for g in cfg.groups],
                ),
            ),
        )
        if make is not None:
            env.set_seed(cfg.seed)  # the channel's random streams (the base env is seeded already)
        return env

    def _load_state(self, env: EnvBase) -> None:
        path = self.state_path if self.resume is True else Path(self.resume)
        if not path.is_file():
            raise FileNotFoundError(
                f"No training state {path} to resume from; train without resume first (it "
                f"writes <name>_train_state.pt into the output folder)."
            )
        state = torch.load(path, weights_only=False)  # our own file: optimiser + RNG state
        stored = state["config"]
        for key in ("task", "algorithm"):
            if stored[key] != getattr(self.config, key):
                raise ValueError(
                    f"Cannot resume {self.config.algorithm} on {self.config.task!r} from {path}, "
                    f"a {stored['algorithm']} state of {stored['task']!r}."
                )
        self.algorithm.load_state_dict(state["algorithm"])
        torch.set_rng_state(state["rng"])
        self.it, self.frames = state["iteration"], state["frames"]
        self.wall, self.cpu0 = state["wall_time_s"], state["cpu_time_s"]
        self.history, self.best = state["history"], state["best"]
        if self.averaged is not None and state.get("averaged") is not None:
            self.averaged.load_state_dict(state["averaged"])
        env.set_seed(self.config.seed + 7919 * self.it)  # fresh env randomness after the break
        self._log(f"resumed {path} at iteration {self.it}, {self.frames} frames")

    def _save_state(self) -> None:
        torch.save(
            {
                "config": config_to_dict(self.config),
                "algorithm": self.algorithm.state_dict(),
                "rng": torch.get_rng_state(),
                "iteration": self.it,
                "frames": self.frames,
                "wall_time_s": self.wall,
                "cpu_time_s": self.cpu(),
                "history": self.history,
                "best": self.best,
                "averaged": None if self.averaged is None else self.averaged.state_dict(),
            },
            self.state_path,
        )

    def cpu(self) -> float:
        """CPU seconds of training (this process), across resumes."""
        return self.cpu0 + time.process_time() - self.p_start

    def _ship(self, returns: torch.Tensor) -> None:
        cfg = self.config
        save_policy(
            self.policy,
            self.policy_path,
            {
                "task": cfg.task,
                "algorithm": cfg.algorithm,
                "config": cfg,
                "group": cfg.group,
                "dims": self.dims,
                "frames": self.frames,
                "iteration": self.it,
                "wall_time_s": round(self.wall, 1),
                "cpu_time_s": round(self.cpu(), 1),
                "eval_return_mean": float(returns.mean()),
                "eval_return_std": float(returns.std()),
                "eval_episodes": int(returns.numel()),
                "eval_seed": cfg.eval_seed,
                "eval_kind": "model selection",
                "eval_max_steps": cfg.max_steps,
                "return_definition": "sum over the episode of the mean over the agents of the "
                f"groups {cfg.groups} of their reward",
                "git_commit": self.commit,
                "git_dirty": self.dirty,
                **self.algorithm.checkpoint_meta(),
            },
        )

    def _iteration(self, batch, t_collect: float) -> bool:
        """Learn from ``batch``, evaluate when due; returns whether this was the last iteration."""
        cfg, algo = self.config, self.algorithm
        t0 = time.perf_counter()
        stats = algo.update(batch, self.frames)
        if self.averaged is not None:
            self.averaged.update_parameters(algo.actor)
        self.collector.update_policy_weights_()
        t_train = time.perf_counter() - t0
        self.it += 1
        self.frames += batch.numel()
        shape = batch.shape
        done = batch["next", "done"].reshape(*shape, -1).any(-1)
        episode = torch.cat(
            [batch["next", g, "episode_reward"].reshape(*shape, -1) for g in cfg.groups], -1
        ).mean(-1)[done]
        row = {
            "iteration": self.it,
            "frames": self.frames,
            "train_episode_reward": float(episode.mean()) if episode.numel() else float("nan"),
            "train_episodes": int(done.sum()),
            **stats,
            "time_collect_s": round(t_collect, 2),
            "time_train_s": round(t_train, 2),
        }
        self.wall += t_collect + t_train
        last = self.frames + algo.frames_per_batch > cfg.total_frames
        if self.it % cfg.eval_every == 0 or last:
            self._evaluate(row)
        row["wall_time_s"] = round(self.wall, 1)
        row["cpu_time_s"] = round(self.cpu(), 1)
        self.history.append(row)
        for k, v in row.items():
            if k != "iteration":
                self.logger.log_scalar(k, v, step=self.it)
        write_curve(self.history, self.curve_path)
        if "eval_return" in row or last:
            self._save_state()
        ev = f" eval {row['eval_return']:7.2f}" if "eval_return" in row else ""
        self._log(
            f"it {self.it:4d} frames {self.frames:8d} reward {row['train_episode_reward']:7.2f}{ev}"
            f" | {algo.describe(row)} | collect {t_collect:.1f}s train {t_train:.1f}s"
            f" wall {self.wall:.0f}s cpu {self.cpu():.0f}s"
        )
        return last

    @property
    def policy(self) -> torch.nn.Module:
        """What is evaluated and shipped: the averaged actor, or the online one without averaging."""
        return self.algorithm.actor if self.averaged is None else self.averaged.module

    def _evaluate(self, row: dict) -> None:
        """The model-selection evaluation into ``row`` (a new best is shipped), then the curve's
        own evaluation (``curve_episodes``), whose time is left out of the run's wall and CPU
        time so that runs with and without it cost the same."""
        cfg = self.config
        t0 = time.perf_counter()
        rets = evaluate_policy(
            self.policy,
            cfg.task,
            cfg.eval_episodes,
            cfg.eval_seed,
            cfg.env,
            transforms=self.eval_transforms(),
        )
        row["eval_return"] = float(rets.mean())
        row["eval_return_std"] = float(rets.std())
        self.wall += time.perf_counter() - t0
        if row["eval_return"] > self.best["eval_return"]:
            self.best = {"eval_return": row["eval_return"], "iteration": self.it}
            self.best["frames"] = self.frames
            self._ship(rets)
        if cfg.curve_episodes:
            c0 = time.process_time()
            rets = evaluate_policy(
                self.policy,
                cfg.task,
                cfg.curve_episodes,
                cfg.eval_seed + 2,
                cfg.env,
                transforms=self.eval_transforms(),
            )
            row["curve_return"] = float(rets.mean())
            row["curve_return_std"] = float(rets.std())
            self.cpu0 -= time.process_time() - c0

    def _final_evaluation(self) -> dict:
        """Re-evaluate the shipped policy on held-out seeds (once) and return its final numbers."""
        cfg = self.config
        meta = read_meta(self.policy_path)
        if meta.get("eval_kind") != FINAL_EVAL_KIND:
            policy = load_policy(self.policy_path)
            final = held_out_evaluation(
                policy,
                cfg.task,
                cfg.final_eval_episodes,
                cfg.eval_seed + 1,
                cfg.env,
                transforms=self.eval_transforms(),
            )
            meta.update(
                selection_eval_return_mean=meta["eval_return_mean"],
                selection_eval_episodes=meta["eval_episodes"],
                **final,
                **self.algorithm.final_meta(final),
            )
            save_policy(policy, self.policy_path, meta)
        keys = ("eval_return_mean", "eval_return_std", "eval_episodes", "random_return_mean")
        return {k: meta.get(k) for k in keys}

    def run(self) -> dict:
        """Train, then evaluate the selected policy on held-out seeds; returns the summary."""
        with self.algorithm.context():
            return self._run()

    def _run(self) -> dict:
        cfg, algo = self.config, self.algorithm
        torch.set_num_threads(cfg.num_threads)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(cfg.seed)
        env = self._make_env()
        algo.setup(env)
        if cfg.delay_training is not None and cfg.delay_training.has_inputs:
            add_policy_inputs(algo.actor, DelayInputs(cfg.delay_training, tuple(cfg.groups)))
        decay = cfg.averaged_policy_decay
        self.averaged = (
            AveragedModel(algo.actor, multi_avg_fn=get_ema_multi_avg_fn(decay)) if decay else None
        )
        self.dims = {g: group_dims(env, g) for g in cfg.groups}
        self.it, self.frames, self.wall, self.cpu0, self.history = 0, 0, 0.0, 0.0, []
        self.best: dict = {"eval_return": -math.inf, "iteration": None, "frames": None}
        if self.resume:
            self._load_state(env)
        self.commit, self.dirty = git_info()
        self.logger = CSVLogger(exp_name=f"{cfg.name}_logs", log_dir=str(self.out_dir))
        fpb = algo.frames_per_batch
        remaining = cfg.total_frames - self.frames
        self.p_start = time.process_time()
        algo.begin(self.frames)
        if remaining < fpb:
            self._log(f"nothing to do: {self.frames} of {cfg.total_frames} frames done")
        else:
            self.collector = Collector(
                env,
                algo.collector_policy,
                frames_per_batch=fpb,
                total_frames=remaining - remaining % fpb,
                postproc=algo.postproc,
                auto_register_policy_transforms=False,  # feed-forward policies: no InitTracker
            )
            t_last = time.perf_counter()
            for batch in self.collector:
                if self._iteration(batch, time.perf_counter() - t_last):
                    break
                t_last = time.perf_counter()
            self.collector.shutdown()
        summary = {
            "policy": str(self.policy_path),
            "curve": str(self.curve_path),
            "state": str(self.state_path),
            "frames": self.frames,
            "iterations": self.it,
            "wall_time_s": round(self.wall, 1),
            "cpu_time_s": round(self.cpu(), 1),
            "best": self.best,
            **algo.checkpoint_meta(),
        }
        if self.policy_path.exists():
            summary["final_eval"] = self._final_evaluation()
            try:
                plot_curve(self.curve_path, self.out_dir / f"{cfg.name}_curve.png", algo.title)
            except Exception as err:  # plotting is a convenience
                self._log(f"could not plot the curve: {err}")
        self._log(f"summary: {summary}")
        return summary


def write_curve(history: list[dict], path: Path) -> None:
    """The training curve as CSV: one row per iteration, ``iteration`` first, columns sorted."""
    fields = sorted({k for row in history for k in row}, key=lambda k: (k != "iteration", k))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(history)


def plot_curve(curve_csv: Path, png: Path, title: str = "") -> None:
    """Training curve (mean episode reward per iteration, deterministic evaluations) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(curve_csv) as f:
        rows = list(csv.DictReader(f))
    frames = [float(r["frames"]) for r in rows]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    train = [(x, float(r["train_episode_reward"])) for x, r in zip(frames, rows)]
    train = [(x, y) for x, y in train if not math.isnan(y)]
    if train:
        ax.plot(*zip(*train), label="train (stochastic)", lw=1)
    ev = [(x, float(r["eval_return"])) for x, r in zip(frames, rows) if r.get("eval_return")]
    if ev:
        ax.plot(*zip(*ev), "o-", label="eval (deterministic)", ms=3)
    curve = [(x, float(r["curve_return"])) for x, r in zip(frames, rows) if r.get("curve_return")]
    if curve:
        ax.plot(*zip(*curve), "-", label="curve evaluation (deterministic, larger)", lw=1.5)
    ax.set_xlabel("frames")
    ax.set_ylabel("mean episode return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)
