"""The experiment runner: methods × delay settings × seeds × episodes for one env, one policy.

The env is a registered task or your own (see :mod:`torchrl_delay.experiments.config`): an env
factory, a layout, a policy and world models, named in the config (``"module:function"``, registered
names, checkpoint paths) or passed to :func:`run_experiment` as Python objects. A registered task is
the same path with its factory (:func:`~torchrl_delay.envs.make_env`), its layout and its shipped
checkpoints filled in.

Every evaluation is one batched rollout: ``episodes`` environments (the factory's batch: VMAS
vectorised, ``SerialEnv`` otherwise) behind the method's transforms, the policy acting
deterministically on the (delayed, possibly filtered) observation it was trained on, one episode
each. With ``seed_batch`` above 1 the seeds of one (method, setting) share one rollout, in groups
of ``seed_batch``, where the env can be seeded by segments
(:func:`~torchrl_delay.seeding.seed_segments`: the mpe and mamujoco tasks, any
:class:`~torchrl_delay.envs.batched.MultiAgentBatchEnv`): ``seed_batch x episodes`` environments,
each seed's segment seeded as that seed's own run, so the fixed cost of each step of the policy,
the filter and the channel is paid once for all of them. *Decision*: ``seed_batch`` defaults to 1
and is part of each result's fingerprint, because a batched result equals the seed's own run only
up to float rounding (the filter's model steps run on the streams that need one, and a matrix
product over a few rows may round differently from one over many). Over short episodes that is
invisible (Tag: equal returns); Walker2d's dynamics amplify it over 1000 steps into different
episode returns. Seeds set both the env and the channel (``env.set_seed`` of a
:class:`~torchrl_delay.seeding.SeededTransformedEnv`), so a
(method, setting, seed) triple gives the same number on every machine and backend, and every method
of a seed faces the same delay and loss draws in every env (per-env streams: an episode that ends
early in one env does not shift the draws of the others).

Outputs in ``out_dir``: ``results.csv`` (one row per task, method, setting, seed: mean and std of the
episode return and the episode count), ``settings.json`` (the full config), ``table.md`` (mean over
seeds ± std, and the recovery ratio ρ = (R − R_stale) / (R_undelayed − R_stale) for the compensating
methods), ``return_vs_delay.png`` (fixed-delay settings). Scalars also go through a torchrl
``CSVLogger`` (and ``WandbLogger`` in offline mode with ``wandb: true``).

Resuming (:mod:`torchrl_delay.experiments.cells`): each job's result is stored as it finishes, one
small JSON file per job in ``cells_dir`` (default ``<out_dir>/cells``), keyed by a fingerprint of
everything its number depends on (the config fields that change numbers, the job, the package's
code, the checkpoints and other files it reads). A run of the same config finds the jobs it has
already done there and runs only the others, so a grid interrupted at any moment (a failing job, a
kill, a lost machine) resumes where it stopped, and the outputs are those of an uninterrupted run;
``resume: false`` runs every job again. The progress bar counts the reused jobs as done and its
remaining time from the jobs it runs. The undelayed baseline does not depend on the delay setting
(its env has no channel model, no noise, no command delay), so it is one job per seed, listed
under the setting ``none``, whatever the settings; ``torchrl-delay-paper`` shares one store between
the experiments of a task, so there it is evaluated once per seed for all of them.

Backends (``backend``, see :mod:`torchrl_delay.experiments.backends`): the jobs (method, setting,
seed) are independent, so their batches run ``sequential`` (default), in a local ``process`` pool of ``workers``
processes, or as ``ray`` tasks (``ray_address``: ``None`` starts a local instance with ``workers``
CPUs, ``"auto"`` joins a running cluster). Only the config travels: each worker builds the experiment's
context (policy, world model, calibration rollout) once, on its first job, and caches it for the rest
of the run, so every backend computes the same numbers from the same seeds.

World models (``world_model``): one checkpoint path, used for every group of the layout (the model of
the checkpoint's group), or a mapping ``{group: path}`` with a path for each group of the layout
(tasks with several controlled groups, e.g. MaMuJoCo Reacher-2x1's ``agent_0`` and ``agent_1``); each
checkpoint is checked against its group's layout.

Returns: the episode return is the sum over steps of the mean reward over all agents of all groups of
the layout (:mod:`torchrl_delay.envs.evaluate`).

The config is an :class:`~torchrl_delay.experiments.config.ExperimentConfig`. *Decision*: the jobs
receive it as a plain dict (:func:`~torchrl_delay.config.config_to_dict`), the form
``settings.json`` stores and :func:`merge_runs` compares, so a worker needs nothing but JSON-like
values.

Example (a YAML file of the same fields runs the same way)::

    from torchrl_delay.config import load_config
    from torchrl_delay.experiments import ExperimentConfig, run_experiment

    rows = run_experiment(load_config(ExperimentConfig, "configs/quickstart.yaml", ["seeds=[0]"]))
"""

from __future__ import annotations

import csv
import functools
import json
import math
import os
import re
import statistics
import time
import uuid
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

import torch
from torchrl.envs import Compose, EnvBase, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_delay._utils import key_tuple
from torchrl_delay.channel import ActionDelay, DelayChannel, ObservationNoise
from torchrl_delay.config import config_to_dict, load_config
from torchrl_delay.envs import resolve_env_factory, resolve_layout, returns_from_rollout
from torchrl_delay.envs.resolve import callable_label, is_callable_spec, resolve_callable
from torchrl_delay.experiments.backends import map_jobs
from torchrl_delay.experiments.cells import CellStore, run_fingerprint
from torchrl_delay.experiments.config import (
    EXECUTION_FIELDS,
    SHIPPED_CHECKPOINTS,
    ExperimentConfig,
    experiment_label,
    filter_kwargs,
)
from torchrl_delay.experiments.published import published_reference
from torchrl_delay.experiments.settings import (
    METHODS,
    DelaySetting,
    parse_method,
    parse_setting,
    uses_world_model,
)
from torchrl_delay.filtering import BeliefFilter, DampedKinematic, ZeroOrderHold, one_step_error
from torchrl_delay.filtering.models import action_classes, known_inputs_of
from torchrl_delay.filtering.selection import choose_from_errors, open_loop_errors, rollout_data
from torchrl_delay.layouts import GroupLayout, ObservationLayout
from torchrl_delay.policies import load_policy, policy_input_transforms
from torchrl_delay.seeding import SeededTransformedEnv, seed_segments, supports_seed_segments
from torchrl_delay.world_model import load_world_model

__all__ = [
    "gap_noise",
    "merge_runs",
    "paired_difference",
    "paired_verdict",
    "recovery",
    "recovery_interval",
    "resolve_policy",
    "rewrite_outputs",
    "run_experiment",
    "run_grid",
]


class _Context:
    """What is shared by all evaluations of one experiment: env factory, layout, policy, models, Q,
    noise scale. ``objects`` holds what the caller passed as Python objects (``env``, ``layout``,
    ``policy``, ``world_model``); they take the place of the config's fields of the same names."""

    def __init__(self, config: dict, objects: Mapping | None = None) -> None:
        objects = dict(objects or {})
        self.config = config
        task = _registered_task(config)
        self.make_base = objects.get("env") or resolve_env_factory(config["env"] or task)
        self.layout = resolve_layout(objects.get("layout") or config["layout"] or task)
        self.kinematic = DampedKinematic(config["gamma_kinematic"])
        spec = objects.get("policy") or config["policy"]
        # A registered task's checkpoint is loaded first, on its own one-env instance: building an
        # env may seed the global RNG (VMAS), so this order keeps the calibration rollout's draws.
        self.policy = resolve_policy(spec, None, task) if _loads_alone(spec, task) else None
        # delay-free calibration rollout of the policy: Q of the kinematic model, noise scales
        env = _with_transform(
            self.make_base(
                num_envs=config["episodes"],
                seed=config["calibration_seed"],
                max_steps=config["max_steps"],
            ),
            DelayChannel(self.layout, emit_packets=False),
        )
        if self.policy is None:  # a factory, or a checkpoint checked against your env's specs
            self.policy = resolve_policy(spec, env, task)
        for t in policy_input_transforms(self.policy, self.layout):  # a delay-trained policy's
            env.append_transform(t)
        self.world_model = None
        if any(uses_world_model(m) for m in config["methods"]):
            self.world_model = objects.get("world_model") or _load_world_models(
                config["world_model"], task, self.layout
            )
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            td = env.rollout(config["max_steps"], self.policy, break_when_any_done=False)
        done = td["next", "done"].reshape(*td.shape, -1).any(-1)
        self._blocks, self._choices = self._measure_blocks(td, env), {}
        # whether seeds can share one env (seed_segments): the factory's env, seen here once
        self._segments_ok = supports_seed_segments(env)
        self.q_kinematic = {
            g.group: one_step_error(
                self.kinematic, g, td.get(("next", *key_tuple(g.key("true_observation")))), done
            )
            for g in self.layout.groups
        }
        self.noise_scale = {
            g.group: td.get(("next", *key_tuple(g.key("true_observation"))))
            .reshape(-1, g.obs_dim)
            .std(0)
            for g in self.layout.groups
        }

    def _measure_blocks(self, td, env) -> dict | None:
        """Per group, what ``gru_kalman``'s per-block choice needs (``filter.block_models:
        best_per_block``): the candidates (the world model, the damped kinematic, the hold), their
        process noise and their open-loop errors on this calibration roll-out, steps 1 to
        ``filter.selection_horizon``; ``None`` for the world model on every block."""
        options = self.config["filter"]
        if self.world_model is None or options["block_models"] == "world_model":
            return None
        out = {}
        for g in self.layout.groups:
            wm = self.world_model
            wm = wm[g.group] if isinstance(wm, dict) else wm
            reads_actions = "action" in known_inputs_of(wm)
            classes = None
            if reads_actions:
                classes = action_classes(env.full_action_spec[g.key("action")])
            obs, done, actions = rollout_data(td, g, classes, reads_actions)
            hold = ZeroOrderHold()
            candidates = {"world_model": wm, "kinematic": self.kinematic, "hold": hold}
            noise = [
                None,
                one_step_error(self.kinematic, g, obs, done),
                one_step_error(hold, g, obs, done),
            ]
            errors = open_loop_errors(
                g, candidates, obs, done, options["selection_horizon"], actions
            )
            out[g.group] = (candidates, noise, errors)
        return out

    def filter_models(self, setting: DelaySetting):
        """``gru_kalman``'s transition model per group for ``setting``: the world model, or per
        block the candidate with the lowest open-loop error over the predictions this setting asks
        for (steps 1 to its largest delay, at most ``filter.selection_horizon``)."""
        if self._blocks is None:
            return self.world_model
        horizon = min(max(1, setting.max_delay), self.config["filter"]["selection_horizon"])
        if horizon not in self._choices:
            self._choices[horizon] = {
                group: choose_from_errors(
                    next(g for g in self.layout.groups if g.group == group),
                    candidates,
                    errors,
                    horizon,
                    noise,
                )
                for group, (candidates, noise, errors) in self._blocks.items()
            }
        return self._choices[horizon]

    def transforms(self, method: str, setting: DelaySetting) -> list:
        """The method's transforms, then the inputs a delay-trained policy reads (history, ages)."""
        inputs = policy_input_transforms(self.policy, self.layout)
        return [*self._method_transforms(method, setting), *inputs]

    def _method_transforms(self, method: str, setting: DelaySetting) -> list:
        spec = parse_method(method)
        method, horizon, lookahead = spec.base, spec.horizon, spec.lookahead
        if lookahead == "cmd":
            lookahead = setting.typical_action_delay()
        if method == "undelayed":
            return [DelayChannel(self.layout, emit_packets=False)]
        out = []
        command_delay = setting.action_delay()
        if command_delay is not None:  # delayed commands, per (env, agent) of every group
            keys = [g.key("action") for g in self.layout.groups]
            out.append(ActionDelay(keys, command_delay))
        if setting.noise > 0:
            out.append(ObservationNoise(self.layout, setting.noise, scale=self.noise_scale))
        delay, loss = setting.channel_models(self.layout)
        filtered = method != "stale"
        out.append(
            DelayChannel(
                self.layout, delay, loss, emit_packets=filtered, **setting.channel_kwargs()
            )
        )
        options = {
            **filter_kwargs(self.config["filter"]),
            "horizon": horizon,
            "lookahead": lookahead,
        }
        if method == "kinematic":
            out.append(
                BeliefFilter(self.layout, self.kinematic, process_noise=self.q_kinematic, **options)
            )
        elif method in ("gru_alone", "gru_kalman"):
            if method == "gru_alone":
                out.append(
                    BeliefFilter(self.layout, self.world_model, mode="standalone", **options)
                )
            else:
                out.append(BeliefFilter(self.layout, self.filter_models(setting), **options))
        elif method != "stale":
            raise ValueError(f"unknown method {method!r}; choose from {METHODS}.")
        return out

    def evaluate(self, method: str, setting: DelaySetting, seed: int) -> torch.Tensor:
        """Episode returns ``[episodes]`` of one job: a function of (config, method, setting, seed).

        The global torch RNG is also seeded from ``seed`` (in a forked RNG state, the caller's is
        untouched), so that anything drawing from it gives the same draws whichever jobs a worker
        ran before: the env and the channel have their own seeded generators already.
        """
        return self._rollout_returns(method, setting, [seed])[0]

    def evaluate_seeds(
        self, method: str, setting: DelaySetting, seeds: list[int]
    ) -> list[torch.Tensor]:
        """:meth:`evaluate` of each seed, in one batched roll-out where the env allows it.

        An env whose base can be seeded by segments (:func:`~torchrl_delay.seeding.seed_segments`:
        the mpe and mamujoco tasks) runs every seed's ``episodes`` in one env of
        ``len(seeds) * episodes`` instances, segment ``k`` seeded as seed ``k``'s own run, so each
        seed's returns are the ones :meth:`evaluate` gives (checked in the tests); any other env
        (VMAS draws its resets from torch's global RNG for the whole batch) runs them one by one.
        """
        if len(seeds) == 1 or not self._segments_ok:
            return [self.evaluate(method, setting, seed) for seed in seeds]
        return self._rollout_returns(method, setting, seeds)

    def _rollout_returns(
        self, method: str, setting: DelaySetting, seeds: list[int]
    ) -> list[torch.Tensor]:
        """Episode returns of each seed, from one roll-out of ``len(seeds)`` segments of envs."""
        c = self.config
        episodes = c["episodes"]
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seeds[0])
            env = SeededTransformedEnv(
                self.make_base(
                    num_envs=episodes * len(seeds), seed=seeds[0], max_steps=c["max_steps"]
                ),
                Compose(*self.transforms(method, setting)),
            )
            if len(seeds) == 1:  # the base env and the channel's (and noise's) per-env streams
                env.set_seed(seeds[0])
            else:
                seed_segments(env, seeds)
            with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
                td = env.rollout(c["max_steps"], self.policy, break_when_any_done=False)
        returns = returns_from_rollout(td, self.layout)  # mean over all agents of all groups
        return list(returns.split(episodes))


def _with_transform(base: EnvBase, transform) -> TransformedEnv:
    """``base`` (a fresh env from the factory) with ``transform`` last.

    *Decision*: a factory's ``TransformedEnv`` (a ``StepCounter`` episode limit, a task's own
    transforms) gets the transform appended rather than a second ``TransformedEnv`` around it,
    because torchrl unwraps such nesting anyway, with a warning on every run; the env is the one the
    factory just built, so appending changes nothing the caller holds.
    """
    if type(base) is TransformedEnv:
        base.append_transform(transform)
        return base
    return TransformedEnv(base, transform)


def _world_model_paths(spec: str | Mapping[str, str], layout) -> str | dict[str, str]:
    """Validate the ``world_model`` option: one path, or a ``{group: path}`` covering the layout."""
    if isinstance(spec, (str, os.PathLike)):
        return os.fspath(spec)
    if not isinstance(spec, Mapping):
        raise TypeError(
            f"world_model must be a path or a {{group: path}} mapping, got {type(spec).__name__}."
        )
    groups = [g.group for g in layout.groups]
    missing = [g for g in groups if g not in spec]
    extra = [g for g in spec if g not in groups]
    if missing or extra:
        raise ValueError(
            f"world_model mapping {dict(spec)}: the layout of {layout.task!r} has groups {groups}"
            + (f"; no path for {missing}" if missing else "")
            + (f"; unknown groups {extra}" if extra else "")
            + "."
        )
    return {g: os.fspath(spec[g]) for g in groups}


def _load_world_models(spec, task: str | None, layout):
    """One model for all groups (a path) or ``{group: model}`` (a mapping), for :class:`BeliefFilter`.

    A path is the single-group case: the checkpoint's model serves every group. In a mapping each
    path is loaded for its group and checked against that group's layout (a checkpoint records the
    group it was trained for), so a wrong file fails here with the checkpoint loader's message rather
    than as a shape error mid-rollout. ``task`` (a registered task, or ``None`` for your own env) is
    checked against the checkpoint's task when given.
    """
    paths = _world_model_paths(spec, layout)
    if isinstance(paths, str):
        return load_world_model(paths, task=task, layout=None if task else layout)
    return {
        group: load_world_model(path, task=task, layout=layout[group])
        for group, path in paths.items()
    }


def _loads_alone(spec, task: str | None) -> bool:
    """Whether the policy ``spec`` needs no env: a module, or a checkpoint of a registered task."""
    return isinstance(spec, torch.nn.Module) or (
        task is not None and isinstance(spec, str) and not is_callable_spec(spec)
    )


def resolve_policy(spec, env, task: str | None):
    """The policy of ``spec``: a TensorDict module, a checkpoint path or a policy factory.

    A factory (a ``"module:function"`` string or a function) is called as ``factory(env=env)``; a
    checkpoint is loaded by :func:`~torchrl_delay.policies.load_policy`, checked against ``task``
    (a registered task) or against ``env``'s specs (your own env).
    """
    if isinstance(spec, torch.nn.Module):
        return spec
    if isinstance(spec, str) and not is_callable_spec(spec):
        return load_policy(spec, task=task) if task else load_policy(spec, env=env)
    policy = resolve_callable(spec)(env=env)
    if not callable(policy):
        raise TypeError(
            f"policy factory {spec!r} returned a {type(policy).__name__}; it must return a "
            "TensorDict module (tensordict.nn.TensorDictModule or any td -> td callable)"
        )
    return policy


def _jobs(config: dict) -> Iterable[tuple[str, DelaySetting, int]]:
    settings = [parse_setting(s) for s in config["settings"]]
    for seed in config["seeds"]:
        if "undelayed" in config["methods"]:
            yield "undelayed", parse_setting("none"), seed
        for setting in settings:
            for method in config["methods"]:
                if method != "undelayed":
                    yield method, setting, seed


#: The per-process context cache: ``{key: _Context}``, at most one entry (a worker serves one run).
_CONTEXTS: dict[str, _Context] = {}


def _context(key: str, config: dict, objects: Mapping | None = None) -> _Context:
    """The experiment's context in this process, built on the first job of a run and then reused.

    *Decision*: the policy, world model and calibration are rebuilt in each worker from the config
    (a few seconds once per worker) instead of being pickled to it with every job. The key is the
    run's config plus a per-run token, so a long-lived worker (a Ray worker serves every task of the
    Ray driver for as long as it runs) never reuses a context of another config or of an earlier
    run, whose checkpoint files may have changed since.
    """
    ctx = _CONTEXTS.get(key)
    if ctx is None:
        _CONTEXTS.clear()  # one context per process: drop the previous run's models
        ctx = _CONTEXTS[key] = _Context(config, objects)
    return ctx


def _seed_groups(config: dict) -> list[tuple[int, ...]]:
    """The seeds in order, in groups of ``seed_batch``: the seeds of one roll-out."""
    seeds, size = list(config["seeds"]), config["seed_batch"]
    return [tuple(seeds[i : i + size]) for i in range(0, len(seeds), size)]


def _batches(jobs: list[tuple[str, DelaySetting, int]], config: dict) -> list[list[int]]:
    """The positions in ``jobs`` of each batch, the runner's unit of work
    (:meth:`_Context.evaluate_seeds`): the jobs of one (method, setting) whose seeds are in one
    of :func:`_seed_groups`, in the order of each batch's first job.

    *Decision*: the groups are the config's seeds in order, whatever is already done, because a
    batched result's float rounding depends on the seeds it ran with (they are in its
    fingerprint): a resumed run re-runs a group with a missing job as a whole.
    """
    group = {seed: k for k, members in enumerate(_seed_groups(config)) for seed in members}
    batches: dict[tuple[str, str, int], list[int]] = {}
    for i, job in enumerate(jobs):
        batches.setdefault((job[0], job[1].name, group[job[2]]), []).append(i)
    return sorted(batches.values(), key=lambda batch: batch[0])


def _run_batch(run: tuple[str, dict, dict, str], batch: tuple[tuple, ...]) -> list[dict]:
    """One batch of a run (jobs of one method and setting), on any backend: the results row of
    each of its (method, setting, seed) jobs.

    ``run`` is ``(cache key, config, objects, label)`` (``objects``: what the caller passed as
    Python objects, pickled to the workers of the process and Ray backends; ``label``: the
    experiment's name in the rows, :func:`~torchrl_delay.experiments.config.experiment_label`);
    the rows hold plain floats, so they pickle back small and the same on every backend.
    """
    key, config, objects, label = run
    method, setting = batch[0][0], batch[0][1]
    seeds = [job[2] for job in batch]
    returns = _context(key, config, objects).evaluate_seeds(method, setting, seeds)
    return [
        _row(
            label,
            job,
            {
                "mean_return": r.mean().item(),
                "std_return": r.std().item() if r.numel() > 1 else 0.0,
                "episodes": r.numel(),
            },
        )
        for job, r in zip(batch, returns, strict=True)
    ]


def _describe_batch(batch: tuple[tuple, ...], rows: list[dict]) -> str:
    """The progress bar's note on a finished batch."""
    seeds = ",".join(str(row["seed"]) for row in rows)
    mean = statistics.fmean(row["mean_return"] for row in rows)
    return f"{rows[0]['task']} {rows[0]['method']} {rows[0]['setting']} seeds {seeds}: {mean:.2f}"


def _row(label: str, job: tuple[str, DelaySetting, int], result: Mapping) -> dict:
    """The results row of ``job`` from its numbers (computed now, or a stored cell's)."""
    method, setting, seed = job
    return {
        "task": label,
        "method": method,
        "setting": setting.name,
        "seed": seed,
        "mean_return": result["mean_return"],
        "std_return": result["std_return"],
        "episodes": result["episodes"],
    }


def _cell_store(config: dict, objects: Mapping) -> CellStore | None:
    """The run's store of finished jobs (:mod:`~torchrl_delay.experiments.cells`), or ``None``
    when an object passed to the runner has no fingerprint (then nothing is stored or reused)."""
    base = run_fingerprint(config, objects)
    if base is None:
        return None
    return CellStore(
        config["cells_dir"] or os.path.join(config["out_dir"], "cells"), base, _seed_groups(config)
    )


@dataclass(frozen=True)
class _Run:
    """One experiment made ready to run: its checked config (a dict), the objects passed for its
    fields, its label, its jobs, its store of finished jobs, the workers' context key and the
    config fields that change numbers."""

    config: dict
    objects: dict
    label: str
    jobs: list
    store: CellStore | None
    key: str
    numeric: dict

    @property
    def spec(self) -> tuple[str, dict, dict, str]:
        """What :func:`_run_batch` needs besides the batch."""
        return self.key, self.numeric, self.objects, self.label


def _prepare(config, objects: dict) -> _Run:
    """Check ``config`` (with the objects' labels in their fields) and list its jobs."""
    fields = config_to_dict(config) if isinstance(config, ExperimentConfig) else dict(config or {})
    fields.update({name: _label(obj) for name, obj in objects.items()})
    config = config_to_dict(load_config(ExperimentConfig, fields))
    config = _with_task_defaults(config)
    if any(m.startswith("gru") for m in config["methods"]) and "world_model" not in objects:
        # fail here, not in every worker
        _world_model_paths(
            config["world_model"],
            resolve_layout(objects.get("layout") or config["layout"] or _registered_task(config)),
        )
    numeric = {k: v for k, v in config.items() if k not in EXECUTION_FIELDS}
    key = json.dumps(numeric, sort_keys=True, default=str) + "#" + uuid.uuid4().hex
    return _Run(
        config,
        objects,
        experiment_label(config),
        list(_jobs(config)),
        _cell_store(config, objects),
        key,
        numeric,
    )


def _pool_kwargs(config: dict) -> dict:
    """:func:`~torchrl_delay.experiments.backends.map_jobs`'s arguments for where a config's jobs
    run (its :data:`GRID_FIELDS`)."""
    runtime_env = config["ray_runtime_env"]
    return {
        "backend": config["backend"],
        "workers": config["workers"],
        "ray_address": config["ray_address"],
        "ray_init_kwargs": {"runtime_env": runtime_env} if runtime_env else None,
        "progress": config["progress"],
    }


#: The fields every experiment of one :func:`run_grid` call must agree on: they say where its one
#: pool of jobs runs.
GRID_FIELDS = ("backend", "workers", "ray_address", "ray_runtime_env", "progress")


def _run_grid_batch(item: tuple[int, tuple, tuple]) -> list[dict]:
    """A batch of :func:`run_grid`'s pool: ``(experiment index, its run spec, batch)``."""
    _, spec, batch = item
    return _run_batch(spec, batch)


def run_grid(configs: Iterable[ExperimentConfig | Mapping]) -> list[list[dict]]:
    """Run several experiments as one grid: every job not done yet in one pool, then each
    experiment's outputs; returns each experiment's rows.

    The jobs of all experiments are listed first, a job two experiments share (the same cell of one
    store, e.g. a task's undelayed baseline of a seed in all its paper experiments) once, and run in
    a single :func:`~torchrl_delay.experiments.backends.map_jobs` call on the experiments'
    backend, grouped by experiment (a worker builds each experiment's context once per stretch of
    its jobs). Each result goes to its experiment's store as it finishes, so an interrupted grid
    resumes with what is left, and the progress bar and its remaining time cover the whole grid.
    Then :func:`run_experiment` of each config writes its outputs from the stored cells.

    *Decision*: one pool over every experiment, not one pool per experiment, because a pool per
    experiment leaves workers idle at the end of each one (on two cores, half of a long task's last
    job); the outputs are written by :func:`run_experiment` itself, so a grid writes exactly what
    running the experiments one by one writes. The experiments must agree on
    :data:`GRID_FIELDS` (where the pool runs); an experiment whose results cannot be stored (an
    object without a fingerprint) runs in its own :func:`run_experiment` after the pool.

    Example::

        configs = [experiment_config(task, name, "outputs/paper") for name in ("a_fixed_delay",
                   "b_random_loss")]
        rows_a, rows_b = run_grid(configs)
    """
    runs = [_prepare(c, {}) for c in configs]
    if not runs:
        return []
    first = runs[0].config
    for run in runs[1:]:
        differ = [f for f in GRID_FIELDS if run.config[f] != first[f]]
        if differ:
            raise ValueError(
                f"run_grid: the experiments run in one pool, so they must agree on {differ}; "
                f"{run.label} ({run.config['out_dir']}) differs from {runs[0].label}"
            )
    items, seen, done = [], set(), 0
    for index, run in enumerate(runs):
        if run.store is None:
            continue
        for batch in _batches(run.jobs, run.config):
            jobs = [run.jobs[i] for i in batch]
            paths = [run.store.path(job) for job in jobs]
            if all(path in seen for path in paths):
                continue
            seen.update(paths)
            if run.config["resume"] and all(run.store.load(job) is not None for job in jobs):
                done += len(jobs)
                continue
            items.append((index, run.spec, tuple(jobs)))
    last = [time.perf_counter()]

    def finished(item, rows: list[dict]) -> None:  # as in run_experiment
        now = time.perf_counter()
        for job, row in zip(item[2], rows, strict=True):
            runs[item[0]].store.store(job, row, seconds=(now - last[0]) / len(rows))
        last[0] = now

    try:
        map_jobs(
            _run_grid_batch,
            items,
            **_pool_kwargs(first),
            desc=f"grid of {len(runs)} experiments",
            describe=lambda item, rows: _describe_batch(item[2], rows),
            on_result=finished,
            initial=done,
            size=lambda item: len(item[2]),
        )
    finally:
        for run in runs:
            _CONTEXTS.pop(run.key, None)
    # the pool stored every job: each experiment now reads its cells and writes its outputs
    return [
        run_experiment({**run.config, "resume": run.config["resume"] or run.store is not None})
        for run in runs
    ]


def run_experiment(
    config: ExperimentConfig | Mapping | None = None,
    *,
    env: Callable[..., EnvBase] | None = None,
    layout: ObservationLayout | GroupLayout | None = None,
    policy: Callable | None = None,
    world_model: torch.nn.Module | Mapping[str, torch.nn.Module] | None = None,
) -> list[dict]:
    """Run the experiment ``config`` and write its outputs; returns the results rows.

    Args:
        config: an :class:`~torchrl_delay.experiments.config.ExperimentConfig`, or a mapping of
            some of its fields (checked by :func:`~torchrl_delay.config.load_config`; the others
            keep their defaults); ``None``: the defaults.

    Keyword Args:
        env (callable): your env factory, ``env(num_envs=, seed=, max_steps=)`` (see
            :mod:`torchrl_delay.envs.resolve`), in place of the config's ``env``.
        layout (ObservationLayout or GroupLayout): in place of the config's ``layout``.
        policy (TensorDict module or callable): the policy itself (an ``nn.Module``), or a factory
            called as ``policy(env=env)``, in place of the config's ``policy``.
        world_model (module or {group: module}): the transition model(s) of the ``gru_*``
            methods (e.g. a :class:`~torchrl_delay.world_model.GRUWorldModel`), in place of the
            config's ``world_model``.

    An object given here is recorded in ``settings.json`` under its field by a label (a
    function's ``module:qualname``, or ``path/to/script.py:qualname`` for a function of the
    script run as ``__main__``; a layout's name; a module's class). With the ``process`` and
    ``ray`` backends the objects are pickled to the workers (define factories at module level).
    The jobs run on ``config.backend`` (see the module docstring); the rows come back in job order
    on every backend, and scalars are logged in that order once all jobs are done.

    Example (your own env, policy and layout as objects; the README's "Your own env and policy"
    and ``examples/`` show it end to end)::

        rows = run_experiment(
            {"task": None, "methods": ["undelayed", "stale", "kinematic"], "seeds": [0]},
            env=make_env, layout=layout, policy=policy,
        )
    """
    objects = {
        name: obj
        for name, obj in (
            ("env", env),
            ("layout", layout),
            ("policy", policy),
            ("world_model", world_model),
        )
        if obj is not None
    }
    run = _prepare(config, objects)
    config, label, jobs, store, key, numeric = (
        run.config,
        run.label,
        run.jobs,
        run.store,
        run.key,
        run.numeric,
    )
    out_dir = config["out_dir"]
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "settings.json"), "w") as f:
        json.dump(config, f, indent=2)
    logger = _logger(config, out_dir)
    start = time.perf_counter()
    rows: list[dict | None] = [None] * len(jobs)
    reused = 0.0  # the seconds the reused jobs took when they ran
    if store is not None and config["resume"]:
        for i, job in enumerate(jobs):
            cell = store.load(job)
            if cell is not None:
                rows[i] = _row(label, job, cell["result"])
                reused += cell["seconds"]
    batches = [b for b in _batches(jobs, config) if any(rows[i] is None for i in b)]
    last = [time.perf_counter()]

    def finished(batch: tuple[tuple, ...], batch_rows: list[dict]) -> None:
        # a job's seconds: its share of this process's wall time since the previous batch
        # finished, so that the seconds of a grid's jobs add up to its wall time on every backend
        now = time.perf_counter()
        if store is not None:
            for job, row in zip(batch, batch_rows, strict=True):
                store.store(job, row, seconds=(now - last[0]) / len(batch_rows))
        last[0] = now

    try:
        computed = map_jobs(
            functools.partial(_run_batch, (key, numeric, objects, label)),
            [tuple(jobs[i] for i in batch) for batch in batches],
            **_pool_kwargs(config),
            desc=label,
            describe=_describe_batch,
            on_result=finished,
            initial=len(jobs) - sum(len(b) for b in batches),
            size=len,
        )
        _write_model_choice(key, numeric, objects, out_dir)
    finally:
        _CONTEXTS.pop(key, None)  # the sequential backend's context: free its models
    for batch, batch_rows in zip(batches, computed, strict=True):
        for i, row in zip(batch, batch_rows, strict=True):
            rows[i] = row
    # a resumed run reports the time its results cost: this run's and the reused jobs' own
    elapsed = time.perf_counter() - start + reused
    if logger is not None:  # one scalar series per (method, setting), one point per seed
        for row in rows:
            slug = "".join(ch if ch.isalnum() or ch in "._-" else "_" for ch in row["setting"])
            logger.log_scalar(
                f"return/{row['method']}/{slug}", row["mean_return"], step=row["seed"]
            )
    _write_outputs(config, rows, out_dir, elapsed)
    return rows


def _write_model_choice(key: str, config: dict, objects, out_dir) -> None:
    """``model_choice.json``: per group, the open-loop error of each candidate per block and step,
    and ``gru_kalman``'s model per block for each horizon the settings ask for
    (``filter.block_models: best_per_block``). The context of the sequential backend is this
    process's; for the other backends it is built here once more (a calibration roll-out)."""
    if config["filter"]["block_models"] != "best_per_block" or not any(
        parse_method(m).base == "gru_kalman" for m in config["methods"]
    ):
        return
    ctx = _context(key, config, objects)
    if ctx._blocks is None:
        return
    report = {}
    for group, (_, _, errors) in ctx._blocks.items():
        g = next(h for h in ctx.layout.groups if h.group == group)
        by_horizon = {}
        for name in config["settings"]:
            models = ctx.filter_models(parse_setting(name))[group]
            by_horizon[str(models.report["horizon"])] = models.choice
        report[str(group)] = {
            "choice_by_horizon": by_horizon,
            "open_loop_error_by_step": {
                b.name: {n: [round(float(v), 6) for v in e[:, k]] for n, e in errors.items()}
                for k, b in enumerate(g.blocks)
            },
        }
    with open(os.path.join(out_dir, "model_choice.json"), "w") as f:
        json.dump(report, f, indent=1)


def _label(obj) -> str:
    """How ``settings.json`` names an object passed to :func:`run_experiment`.

    A function is named so that a config can load it again
    (:func:`~torchrl_delay.envs.resolve.callable_label`): ``"module:function"``, or
    ``"path/to/script.py:function"`` for a function of the script run as ``__main__``; one with no
    importable name (the interactive interpreter, a nested function) is named with a note saying so.
    """
    if isinstance(obj, ObservationLayout):
        return obj.task
    if isinstance(obj, GroupLayout):
        return obj.group or "observation"
    if isinstance(obj, Mapping):
        return f"{{{', '.join(f'{k}: {_label(v)}' for k, v in obj.items())}}}"
    if isinstance(obj, torch.nn.Module):
        return f"<{type(obj).__name__}>"
    label = callable_label(obj)  # "module:function", or "script.py:function" for __main__
    if label is not None:
        return label
    qualname = getattr(obj, "__qualname__", None)
    if qualname is not None:
        return (
            f"{obj.__module__}:{qualname} (not importable: name it by 'module:function' or "
            "'file.py:function' to run this config again)"
        )
    return f"<{type(obj).__name__}>"


def _registered_task(config: dict) -> str | None:
    """The registered task whose env the experiment runs, or ``None`` for your own env."""
    return config["task"] if config["env"] is None else None


def _with_task_defaults(config: dict) -> dict:
    """``config`` with a registered task's shipped checkpoints in place of a null policy / world
    model (the world model only where a ``gru_*`` method runs), so ``settings.json`` names them."""
    task = _registered_task(config)
    if task is None or task not in SHIPPED_CHECKPOINTS:
        if config["env"] is None and config["policy"] is None:
            raise ValueError(
                f"task {task!r} has no shipped checkpoints (those of "
                f"{', '.join(SHIPPED_CHECKPOINTS)}); give policy (and world_model for the gru_* "
                "methods)"
            )
        return config
    policy, world_model = SHIPPED_CHECKPOINTS[task]
    config = dict(config)
    if config["policy"] is None:
        config["policy"] = policy
    if config["world_model"] is None and any(m.startswith("gru") for m in config["methods"]):
        config["world_model"] = world_model
    return config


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


def gap_noise(undelayed: Mapping, stale: Mapping) -> float:
    """The noise level below which a delay's cost ``R_undelayed − R_stale`` is not measurable.

    ``undelayed`` and ``stale`` map seed → mean return. *Decision*: a paired criterion. Every method of
    a seed faces the same episodes (same env seeds, same draws), so the per-seed gaps
    ``g_s = R_undelayed[s] − R_stale[s]`` do not carry the episode-to-episode spread that the returns
    do; the threshold is two standard errors of their mean, ``2 std(g) / sqrt(n)`` (about a 95 %
    two-sided test). With fewer than two common seeds it falls back to the undelayed return's std over
    seeds (the earlier, much more conservative rule). A gap below 1 % of ``|R_undelayed|`` is never
    counted as a cost: with identical episodes per seed a difference of a few thousandths can be
    statistically clear and still mean nothing (VMAS buzz_wire: 0.840 vs 0.845).
    """
    values = list(undelayed.values())
    floor = 0.01 * abs(statistics.fmean(values)) if values else 0.0
    seeds = sorted(set(undelayed) & set(stale))
    if len(seeds) >= 2:
        gaps = [undelayed[s] - stale[s] for s in seeds]
        return max(2.0 * statistics.stdev(gaps) / math.sqrt(len(gaps)), floor)
    return max(statistics.stdev(values) if len(values) > 1 else 0.0, floor)


def paired_difference(a: Mapping, b: Mapping) -> tuple[float, float]:
    """Mean and two standard errors of the per-seed differences ``a[s] - b[s]``.

    ``a`` and ``b`` map seed → mean return of two methods run on the same seeds (the same episodes
    and draws: the runner's seeds guarantee it), so the difference carries no episode-to-episode
    spread. The error is ``nan`` with fewer than two common seeds; a seed missing from either side
    is an error, not skipped.

    Example:
        >>> mean, err = paired_difference({0: 2.0, 1: 3.0, 2: 4.0}, {0: 1.0, 1: 2.5, 2: 3.0})
        >>> round(mean, 3), round(err, 3)
        (0.833, 0.333)
    """
    if set(a) != set(b):
        raise ValueError(
            f"paired_difference needs the same seeds on both sides, got {sorted(a)} and {sorted(b)}."
        )
    diffs = [a[s] - b[s] for s in sorted(a)]
    if not diffs:
        raise ValueError("paired_difference needs at least one seed.")
    se = statistics.stdev(diffs) / math.sqrt(len(diffs)) if len(diffs) > 1 else math.nan
    return statistics.fmean(diffs), 2.0 * se


def paired_verdict(difference: float, error: float, floor: float = 0.0) -> str:
    """``"better"``, ``"worse"`` or ``"tie"`` for a paired :func:`paired_difference` of a method
    against another: a tie inside its ``error``, without an error, or not above ``floor``.

    ``floor`` is the smallest difference that means something on the task's scale. *Decision*: the
    callers pass 1 % of the undelayed return's magnitude, the floor :func:`gap_noise` puts under a
    delay's cost, because on identical episodes a difference of a millionth of the return can be
    many standard errors wide and still mean nothing.

    Example:
        >>> paired_verdict(-0.5, 0.2), paired_verdict(0.1, 0.2), paired_verdict(0.3, float("nan"))
        ('worse', 'tie', 'tie')
        >>> paired_verdict(-1e-5, 1e-6), paired_verdict(-1e-5, 1e-6, floor=0.4)
        ('worse', 'tie')
    """
    if math.isnan(error) or abs(difference) <= max(error, floor):
        return "tie"
    return "worse" if difference < 0 else "better"


def recovery(r_method: float, r_stale: float, r_undelayed: float, noise: float = 0.0) -> float:
    """ρ = (R_method − R_stale) / (R_undelayed − R_stale).

    NaN when the delay costs nothing measurable: a gap ``R_undelayed − R_stale`` not larger than
    ``noise`` (the runner passes :func:`gap_noise`), where ρ would be noise, and where the delay-unaware
    policy does *better* than the undelayed one (a negative gap is no cost to recover).
    """
    gap = r_undelayed - r_stale
    return (r_method - r_stale) / gap if gap > max(noise, 1e-9) else math.nan


def recovery_interval(
    method: Mapping,
    stale: Mapping,
    undelayed: Mapping,
    level: float = 0.9,
    n_boot: int = 4000,
    seed: int = 0,
) -> tuple[float, float, float]:
    """ρ of seed means and its seed-bootstrap interval: ``(ρ, low, high)``.

    ``method``, ``stale`` and ``undelayed`` map seed → mean return. Each resample draws the seeds
    with replacement and recomputes ρ from the three means over the drawn seeds, *paired*: every
    method keeps the episodes and draws of the seeds drawn (what the runner's seeds guarantee), so
    the interval carries the between-seed spread of the delay's cost and of the recovery together.
    ``low``/``high`` are the ``(1 ∓ level) / 2`` quantiles of the resamples whose delay cost is
    positive. *Decision*: a resample whose gap ``R_undelayed − R_stale`` is not positive has no ρ
    and is left out; when more than ``1 − level`` of them are, the interval is ``(-inf, inf)``,
    because the data then cannot tell a recovery from noise. ρ itself is :func:`recovery` with the
    paired :func:`gap_noise` (NaN where the cost is not measurable, and the interval NaN too).

    Example:
        >>> und = {0: 10.0, 1: 12.0, 2: 11.0, 3: 9.0}
        >>> stale = {0: 2.0, 1: 4.0, 2: 3.0, 3: 1.0}
        >>> filt = {0: 8.0, 1: 8.0, 2: 7.0, 3: 7.0}
        >>> rho, low, high = recovery_interval(filt, stale, und)
        >>> round(rho, 3), round(low, 3), round(high, 3)
        (0.625, 0.5, 0.75)
    """
    seeds = sorted(set(method) & set(stale) & set(undelayed))
    if not seeds:
        raise ValueError("recovery_interval needs at least one seed common to the three runs")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    table = torch.tensor(
        [[method[s], stale[s], undelayed[s]] for s in seeds], dtype=torch.float64
    )  # [seed, (method, stale, undelayed)]
    mean = table.mean(0)
    rho = recovery(
        float(mean[0]),
        float(mean[1]),
        float(mean[2]),
        gap_noise({s: undelayed[s] for s in seeds}, {s: stale[s] for s in seeds}),
    )
    if math.isnan(rho):
        return rho, math.nan, math.nan
    generator = torch.Generator().manual_seed(seed)
    draws = torch.randint(len(seeds), (n_boot, len(seeds)), generator=generator)
    m = table[draws].mean(1)  # [n_boot, 3]
    gap = m[:, 2] - m[:, 1]
    valid = gap > 0
    if valid.double().mean() < level:
        return rho, -math.inf, math.inf
    boot = ((m[:, 0] - m[:, 1]) / gap)[valid]
    low, high = torch.quantile(
        boot, torch.tensor([(1 - level) / 2, (1 + level) / 2], dtype=boot.dtype)
    )
    return rho, float(low), float(high)


def rewrite_outputs(out_dir) -> None:
    """Re-write ``table.md`` and the plot of a finished run from its ``results.csv`` and
    ``settings.json`` (e.g. after a change of the ρ rule); the CSV and the numbers are not touched."""
    config, rows, elapsed = _read_run(out_dir)
    _write_tables(config, rows, out_dir, elapsed, echo=False)


#: Config keys two runs may differ in and still be merged (the grid axes and the execution keys).
_MERGE_AXES = frozenset({"seeds", "settings"})
#: Result columns that must agree exactly where two merged runs computed the same job.
_RESULT_FIELDS = ("mean_return", "std_return", "episodes")


def merge_runs(out_dir, *others) -> list[dict]:
    """Merge finished runs of one experiment into ``out_dir``: seeds and settings are joined.

    A sweep can be split over seeds or settings (over machines or over time: every job is a
    deterministic function of its (method, setting, seed), see the module docstring) and merged
    afterwards. Every run must have the same config except the grid axes (``seeds``, ``settings``)
    and the execution keys; a job that two runs both computed (e.g. ``undelayed`` of a seed, which
    every run of that seed evaluates) must give exactly the same numbers, a check that the runs are
    the same computation. The merged grid must be complete (every method × setting × seed). The
    settings keep the order they are first seen in (``out_dir``'s first), except that a sweep of plain
    fixed delays is sorted by delay.
    ``results.csv``, ``settings.json``, ``table.md`` (elapsed time: the sum of the runs') and the
    plot of ``out_dir`` are re-written; ``others`` are not touched. Returns the merged rows.

    Example (a sweep split over seeds, then merged)::

        torchrl-delay-paper --task-config configs/paper/vmas_balance.yaml \\
            --experiments a_fixed_delay 'seeds=[0,1,2,3]'
        torchrl-delay-paper --task-config configs/paper/vmas_balance.yaml \\
            --experiments a_fixed_delay 'seeds=[4,5,6,7]' --out outputs/more
        torchrl-delay-paper --merge outputs/paper/vmas_balance/a_fixed_delay \\
            outputs/more/vmas_balance/a_fixed_delay
    """
    if not others:
        raise ValueError("merge_runs needs at least one run to merge into out_dir.")
    runs = [_read_run(d) for d in (out_dir, *others)]
    base = runs[0][0]
    skip = EXECUTION_FIELDS | _MERGE_AXES
    for directory, (config, _, _) in zip((out_dir, *others), runs, strict=True):
        for key in sorted((set(base) | set(config)) - skip):
            if base.get(key) != config.get(key):
                raise ValueError(
                    f"cannot merge {directory} into {out_dir}: {key!r} differs "
                    f"({config.get(key)!r} vs {base.get(key)!r}); only seeds and settings may."
                )
    merged: dict[tuple, dict] = {}
    for directory, (_, rows, _) in zip((out_dir, *others), runs, strict=True):
        for r in rows:
            key = (r["task"], r["method"], r["setting"], r["seed"])
            if key in merged and any(float(merged[key][f]) != float(r[f]) for f in _RESULT_FIELDS):
                raise ValueError(
                    f"cannot merge {directory}: job {key} gives {[r[f] for f in _RESULT_FIELDS]} "
                    f"there and {[merged[key][f] for f in _RESULT_FIELDS]} before; the runs are not "
                    "the same computation (different code or checkpoints?)."
                )
            merged.setdefault(key, r)
    seen: list[str] = []
    for config, _, _ in runs:
        seen += [s for s in config["settings"] if s not in seen]
    settings = seen
    if all(parse_setting(s).fixed_delay is not None for s in seen):  # a delay sweep: by delay
        settings = sorted(seen, key=lambda s: parse_setting(s).fixed_delay)
    seeds = sorted({int(s) for config, _, _ in runs for s in config["seeds"]})
    config = {**base, "settings": settings, "seeds": seeds}
    grid = [(experiment_label(config), m, setting.name, seed) for m, setting, seed in _jobs(config)]
    missing = [job for job in grid if job not in merged]
    if missing:
        raise ValueError(
            f"the merged grid is incomplete: {len(missing)} (task, method, setting, seed) jobs "
            f"missing, e.g. {missing[:3]}; merge the runs that computed them as well."
        )
    rows = [merged[job] for job in grid]  # job order, as a single run of the merged grid writes
    with open(os.path.join(out_dir, "settings.json"), "w") as f:
        json.dump(config, f, indent=2)
    _write_outputs(config, rows, out_dir, sum(elapsed for _, _, elapsed in runs), echo=False)
    return rows


def _read_run(out_dir) -> tuple[dict, list[dict], float]:
    """``settings.json``, the ``results.csv`` rows (seed an int, mean_return a float) and the elapsed
    seconds in ``table.md`` (0 if absent) of a finished run."""
    with open(os.path.join(out_dir, "settings.json")) as f:
        config = json.load(f)
    with open(os.path.join(out_dir, "results.csv")) as f:
        rows = [
            {**r, "seed": int(r["seed"]), "mean_return": float(r["mean_return"])}
            for r in csv.DictReader(f)
        ]
    elapsed = 0.0
    try:
        with open(os.path.join(out_dir, "table.md")) as f:
            found = re.search(r"\((\d+(?:\.\d+)?) s\)", f.readline())
        elapsed = float(found.group(1)) if found else 0.0
    except OSError:
        pass
    return config, rows, elapsed


def _write_outputs(config, rows, out_dir, elapsed, echo: bool = True) -> None:
    with open(os.path.join(out_dir, "results.csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    _write_tables(config, rows, out_dir, elapsed, echo)


def _write_tables(config, rows, out_dir, elapsed, echo: bool = True) -> None:
    summary = summarise(rows)
    by_seed: dict[tuple[str, str], dict] = {}
    for r in rows:
        by_seed.setdefault((r["method"], r["setting"]), {})[r["seed"]] = r["mean_return"]
    methods = [m for m in config["methods"] if m != "undelayed"]
    undelayed = summary.get(("undelayed", "none"))
    ref = published_reference(config)

    def cell(mean: float, se: float) -> str:  # ours, and on the reference's scale beside it
        text = f"{mean:.2f} ± {se:.2f}"
        return text if ref is None else f"{text} ({ref.return_scale * mean:.1f})"

    lines = [
        f"**{experiment_label(config)}**: {len(config['seeds'])} seeds x {config['episodes']} episodes, "
        f"{config['max_steps']} steps; policy `{config['policy']}` ({elapsed:.0f} s)",
        "",
    ]
    if undelayed is not None:
        lines += [
            f"undelayed (ceiling): {cell(*undelayed[:2])}; ρ is nan where the delay's cost "
            "is within two standard errors of its paired (per-seed) mean",
            "",
        ]
    if ref is not None:
        lines += [
            f"In parentheses: the return on {ref.label}'s scale ({ref.return_scale:g} × ours: "
            f"{ref.label} sums the team reward over the agents, this project averages it). "
            f"{ref.label}'s published returns on its scale (delay-free {ref.undelayed:g}) are in the "
            f"last columns: trained without delay and tested with it (oracle), its best method "
            f"({ref.best_method}), and its ρ from them; – where it publishes none "
            "(torchrl_delay.experiments.published).",
            "",
        ]
    header = "| setting | " + " | ".join(methods) + " |"
    # a ρ column per method compared with stale (none when stale is the only delayed method)
    comp = (
        [m for m in methods if m != "stale"] if undelayed is not None and "stale" in methods else []
    )
    if comp:
        header += " " + " | ".join(f"ρ {m}" for m in comp) + " |"
    if ref is not None:
        header += f" {ref.label} oracle | {ref.label} best | ρ {ref.label} |"
    lines += [header, "|" + "---|" * (header.count("|") - 1)]
    for s in config["settings"]:
        name = parse_setting(s).name
        cells = [cell(*summary[(m, name)][:2]) for m in methods]
        line = f"| {name} | " + " | ".join(cells) + " |"
        if comp:
            stale = summary[("stale", name)][0]
            noise = gap_noise(by_seed[("undelayed", "none")], by_seed[("stale", name)])
            line += (
                " "
                + " | ".join(
                    f"{recovery(summary[(m, name)][0], stale, undelayed[0], noise):.2f}"
                    for m in comp
                )
                + " |"
            )
        if ref is not None:
            published = [ref.stale.get(name, math.nan), ref.best.get(name, math.nan)]
            published.append(ref.recovery(name))
            line += " " + " | ".join("–" if math.isnan(v) else f"{v:.2f}" for v in published) + " |"
        lines.append(line)
    text = "\n".join(lines)
    if echo:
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
    ax.set_title(f"{experiment_label(config)}: return vs delay")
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
    ax.set_title(f"{experiment_label(config)}: return per setting")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "return_by_setting.png"), dpi=120)
    plt.close(fig)
