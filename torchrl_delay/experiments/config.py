"""The experiment config: one env and policy, methods × delay settings × seeds.

The env is either a registered task (``task``: its env factory, layout and shipped checkpoints,
:data:`SHIPPED_CHECKPOINTS`) or your own (``env``: a ``"module:function"`` env factory, with
``layout``, ``policy`` and, for the ``gru_*`` methods, ``world_model``). Each of ``layout``,
``policy`` and ``world_model`` left null comes from the task. The env-factory contract is
:mod:`torchrl_delay.envs.resolve`'s: ``factory(num_envs=N, seed=s, max_steps=T)`` returns a
delay-free env of batch ``[N]``. A policy given as ``"module:function"`` is called as
``function(env=env)`` with the delay-free env of the calibration rollout (for its specs) and
returns a TensorDict module that reads the layout's observation keys and writes the action.

:class:`ExperimentConfig` is what :func:`~torchrl_delay.experiments.runner.run_experiment` runs and
what ``configs/quickstart.yaml``, ``configs/balance_random_loss_noise.yaml`` and
``configs/paper/*.yaml`` hold, field for field. Load one with
:func:`~torchrl_delay.config.load_config` (unknown keys, wrong types, unknown methods and malformed
settings fail there, before any job runs).

Example:
    >>> from torchrl_delay.config import load_config
    >>> cfg = load_config(ExperimentConfig, overrides=["seeds=[0]", "settings=[fixed:3]"])
    >>> cfg.methods
    ['undelayed', 'stale', 'kinematic', 'gru_alone', 'gru_kalman']
    >>> load_config(ExperimentConfig, {"methods": ["stale", "gru-kalman"]})  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    torchrl_delay.config.ConfigError: <mapping>: unknown method 'gru-kalman'; choose from ...
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Literal

from torchrl_delay._utils import check_number, check_seed
from torchrl_delay.config import option
from torchrl_delay.envs import TASKS
from torchrl_delay.experiments.settings import METHODS, parse_method, parse_setting

__all__ = [
    "EXECUTION_FIELDS",
    "SHIPPED_CHECKPOINTS",
    "ExperimentConfig",
    "FilterConfig",
    "experiment_label",
    "filter_kwargs",
]

#: The shipped (policy, world model) checkpoints of each registered task: what ``policy`` and
#: ``world_model`` default to when they are null. A world model is one path, or ``{group: path}``.
SHIPPED_CHECKPOINTS: dict[str, tuple[str, str | dict[str, str]]] = {
    "vmas/balance": (
        "artifacts/policies/mappo_vmas_balance.pt",
        "artifacts/world_models/vmas_balance.pt",
    ),
    "vmas/buzz_wire": (
        "artifacts/policies/mappo_vmas_buzz_wire.pt",
        "artifacts/world_models/vmas_buzz_wire.pt",
    ),
    "mpe/simple_spread_v3": (
        "artifacts/policies/qmix_mpe_simple_spread_v3.pt",
        "artifacts/world_models/mpe_simple_spread_v3_joint.pt",
    ),
    "mpe/simple_tag_v3": (
        "artifacts/policies/qmix_mpe_simple_tag_v3.pt",
        "artifacts/world_models/mpe_simple_tag_v3.pt",
    ),
    "mamujoco/Walker2d-2x3": (
        "artifacts/policies/mappo_mamujoco_walker2d_2x3.pt",
        "artifacts/world_models/mamujoco_Walker2d-2x3_context.pt",
    ),
    "mamujoco/Reacher-2x1": (
        "artifacts/policies/mappo_mamujoco_reacher_2x1.pt",
        {
            "agent_0": "artifacts/world_models/mamujoco_Reacher-2x1_context_agent_0.pt",
            "agent_1": "artifacts/world_models/mamujoco_Reacher-2x1_context_agent_1.pt",
        },
    ),
    "mujoco/InvertedPendulum-v5": (
        "artifacts/policies/mappo_mujoco_inverted_pendulum.pt",
        "artifacts/world_models/mujoco_InvertedPendulum-v5_actions.pt",
    ),
}


#: Fields that only say how the jobs are executed, labelled and written; they never change a number
#: (the per-worker cache key and :func:`~torchrl_delay.experiments.runner.merge_runs` ignore them).
EXECUTION_FIELDS = frozenset(
    {
        "run",
        "out_dir",
        "cells_dir",
        "resume",
        "wandb",
        "progress",
        "backend",
        "workers",
        "ray_address",
        "ray_runtime_env",
    }
)


@dataclass
class FilterConfig:
    """Options of the belief filter of the ``kinematic``, ``gru_alone`` and ``gru_kalman`` methods
    (:class:`~torchrl_delay.filtering.BeliefFilter`'s; the prediction horizon and the look-ahead
    are options of the method, ``gru_kalman:h=<H>``, ``gru_kalman:lookahead=<d>``)."""

    measurement_noise: Literal["channel"] | float = option(
        "channel",
        help="R: 'channel' (the variance of the setting's observation noise, floored at 1e-3 Q; "
        "torchrl_delay.filtering.noise) or a variance for every feature",
    )
    measurement_ratio: float | None = option(
        None,
        help="R = c Q instead of measurement_noise (the authors' reference code: 0.4); null: "
        "measurement_noise",
    )
    process_noise_scale: float = option(
        1.0, help="Q (the model's one-step error) is multiplied by this, >= 0"
    )
    rollout: Literal["exact", "propagated"] = option(
        "exact",
        help="exact (re-run the model from the verified state to now) or propagated (one model "
        "step per stream and control step); torchrl_delay.filtering.rollout",
    )
    covariance_cap: float = option(100.0, help="P <= R + covariance_cap Q, > 0")
    block_models: Literal["best_per_block", "world_model"] = option(
        "best_per_block",
        help="the transition model of gru_kalman: best_per_block (per block, the world model, the "
        "damped kinematic or the hold, whichever has the lowest open-loop error on the "
        "calibration roll-out over steps 1 to the setting's largest delay; "
        "torchrl_delay.filtering.selection) or world_model (the world model for every block); "
        "gru_alone always uses the world model",
    )
    selection_horizon: int = option(12, help="open-loop steps 1..H of best_per_block's error, >= 1")

    def __post_init__(self) -> None:
        if self.measurement_ratio is not None:
            if self.measurement_noise != "channel":
                raise ValueError(
                    "BeliefFilter: give measurement_noise (R itself) or measurement_ratio "
                    "(R = c · Q), not both."
                )
            check_number(self.measurement_ratio, "measurement_ratio", 0, False, "filter")
        if not isinstance(self.measurement_noise, str):
            check_number(self.measurement_noise, "measurement_noise", 0, False, "filter")
        check_number(self.process_noise_scale, "process_noise_scale", 0, False, "filter")
        check_number(self.covariance_cap, "covariance_cap", 0, True, "filter")
        if self.selection_horizon < 1:
            raise ValueError(f"selection_horizon must be >= 1, got {self.selection_horizon}")


#: The fields of :class:`FilterConfig` that are :class:`~torchrl_delay.filtering.BeliefFilter`
#: keyword arguments (``block_models`` and ``selection_horizon`` choose the model instead).
FILTER_KWARGS = (
    "measurement_noise",
    "measurement_ratio",
    "process_noise_scale",
    "rollout",
    "covariance_cap",
)


def filter_kwargs(options: dict) -> dict:
    """The :class:`~torchrl_delay.filtering.BeliefFilter` keyword arguments of a config's
    ``filter`` mapping."""
    return {k: options[k] for k in FILTER_KWARGS}


@dataclass
class ExperimentConfig:
    """Methods × delay settings × seeds × episodes of one env and one pre-trained policy."""

    task: str | None = option(
        "vmas/balance",
        help="a registered task (torchrl_delay.envs.TASKS): its env, layout and shipped "
        "checkpoints; with env set: null or a label of your env (not a registered name)",
    )
    run: str | None = option(
        None,
        help="label of the run: the paper sweeps write to <out_root>/<run>/<experiment>/ "
        "(null: the task with / replaced by _)",
    )
    env: str | None = option(
        None,
        help="your own env factory 'module:function', called as f(num_envs=, seed=, "
        "max_steps=) -> a delay-free TorchRL env of batch [num_envs]; null: the task's",
    )
    layout: str | None = option(
        None,
        help="a registered layout name or 'module:function' returning an ObservationLayout / "
        "GroupLayout; null: the task's",
    )
    policy: str | None = option(
        None,
        help="policy checkpoint (load_policy) or 'module:function' called as f(env=env) "
        "returning a TensorDict module; null: the task's shipped policy",
    )
    world_model: str | dict[str, str] | None = option(
        None,
        help="world-model checkpoint of the gru_* methods: one path for every group, or "
        "{group: path} with a path for each group of the layout; null: the task's shipped one "
        "(unused if no gru_* method runs)",
    )
    methods: list[str] = option(
        default_factory=lambda: list(METHODS),
        help=f"methods to compare: {', '.join(METHODS)}; gru_kalman:h=<H> bounds the prediction "
        "horizon",
    )
    settings: list[str] = option(
        default_factory=lambda: [f"fixed:{d}" for d in range(13)],
        help="delay settings, e.g. fixed:6, uniform:3:9, fixed:6+ge:0.1:4 (Gilbert-Elliott "
        "loss), fixed:6+noise:0.1 (observation noise); see torchrl_delay.experiments.settings",
    )
    seeds: list[int] = option(
        default_factory=lambda: [0, 1], help="seeds (env and channel), each in [0, 2**32 - 1]"
    )
    episodes: int = option(32, help="episodes per (method, setting, seed): the env batch size")
    max_steps: int = option(100, help="episode length in env steps")
    gamma_kinematic: float = option(
        0.5, help="velocity damping of the damped kinematic model (method kinematic), in [0, 1]"
    )
    calibration_seed: int = option(
        10_000, help="seed of the delay-free calibration rollout (kinematic Q, noise scales)"
    )
    filter: FilterConfig = option(
        default_factory=FilterConfig,
        help="options of the belief filter of the kinematic and gru_* methods",
    )
    out_dir: str = option("outputs/experiment", help="output directory")
    cells_dir: str | None = option(
        None,
        help="where each finished job's result is stored, keyed by a fingerprint of its inputs "
        "(torchrl_delay.experiments.cells); null: <out_dir>/cells",
    )
    resume: bool = option(
        True,
        help="skip the jobs whose result cells_dir holds under the same fingerprint (same config, "
        "code and checkpoints); false: run every job again (results are stored either way)",
    )
    wandb: bool = option(False, help="also log the scalars to Weights & Biases (offline mode)")
    progress: bool = option(True, help="show a progress bar over the jobs")
    backend: Literal["sequential", "process", "ray"] = option(
        "sequential",
        help="where the jobs run (never changes a number): sequential, process (a local pool) "
        "or ray",
    )
    workers: int | None = option(
        None, help="process pool size / local Ray CPUs; null: os.cpu_count()"
    )
    seed_batch: int = option(
        1,
        help="seeds of one (method, setting) run in one env of seed_batch x episodes instances "
        "where the env allows it (mpe, mamujoco; vmas runs them one by one): the seeds in order, "
        "in groups of seed_batch; faster, equal to one seed at a time up to float rounding "
        "(which chaotic tasks such as Walker2d amplify over long episodes), and part of each "
        "result's fingerprint",
    )
    ray_address: str | None = option(
        None, help="Ray cluster to join (auto, ray://head:10001); null: start a local instance"
    )
    ray_runtime_env: dict | None = option(
        None, help='passed to ray.init(runtime_env=...), e.g. {working_dir: "."}'
    )

    def __post_init__(self) -> None:
        if not self.methods:
            raise ValueError("methods is empty: name at least one method")
        for method in self.methods:
            parse_method(method)
        if not self.settings:
            raise ValueError("settings is empty: name at least one delay setting")
        for setting in self.settings:
            parse_setting(setting)
        if not self.seeds:
            raise ValueError("seeds is empty: name at least one seed")
        for i, seed in enumerate(self.seeds):
            check_seed(seed, f"seeds[{i}]")
        check_seed(self.calibration_seed, "calibration_seed")
        for name in ("methods", "settings", "seeds"):
            values = getattr(self, name)
            repeated = sorted({v for v in values if values.count(v) > 1}, key=values.index)
            if repeated:
                # *Decision*: refused, not deduplicated, because a repeated seed (or a job run twice)
                # would count as another sample in every mean and spread of the tables.
                raise ValueError(
                    f"{name} lists {repeated} more than once; give each once (a repeated entry "
                    "would be counted twice in every mean and ± of the tables)"
                )
        for name in ("episodes", "max_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.gamma_kinematic <= 1.0:
            raise ValueError(f"gamma_kinematic must be in [0, 1], got {self.gamma_kinematic}")
        if self.seed_batch < 1:
            raise ValueError(f"seed_batch must be >= 1, got {self.seed_batch}")
        if self.workers is not None and self.workers < 1:
            raise ValueError(f"workers must be >= 1 or null, got {self.workers}")
        if self.env is None and self.task is None:
            raise ValueError(
                "give task (a registered task) or env (your own 'module:function' env factory)"
            )
        # (a "module:function" task resolves as an env factory, like env)
        if self.env is None and self.task not in TASKS and ":" not in str(self.task):
            close = difflib.get_close_matches(str(self.task), TASKS, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(
                f"task {self.task!r} is not a registered task{hint}; the tasks are "
                f"{', '.join(TASKS)}. For your own env give env ('module:function') with layout "
                "and policy, and task null or a label"
            )
        if self.env is not None:
            if self.task in TASKS:
                raise ValueError(
                    f"task {self.task!r} is a registered task, and env {self.env!r} replaces its "
                    "env: set task to null (or to a label of your env) and give layout and policy"
                )
            missing = [name for name in ("layout", "policy") if getattr(self, name) is None]
            if any(m.startswith("gru") for m in self.methods) and self.world_model is None:
                missing.append("world_model")
            if missing:
                raise ValueError(
                    f"with your own env ({self.env!r}) give {' and '.join(missing)} as well (a "
                    "registered task's defaults do not apply to it)"
                )


def experiment_label(config: ExperimentConfig | dict) -> str:
    """The name of an experiment in its tables and rows: the task, else the run, else the env.

    Example:
        >>> experiment_label(ExperimentConfig())
        'vmas/balance'
        >>> experiment_label({"task": None, "run": None, "env": "examples.own_vmas:make_env"})
        'examples.own_vmas:make_env'
    """
    get = config.get if isinstance(config, dict) else lambda k: getattr(config, k)
    return get("task") or get("run") or get("env")
