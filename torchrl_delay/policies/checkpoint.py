"""Shipped policies: a small state-dict file ``<name>.pt`` plus its metadata ``<name>.json``.

The ``.pt`` file holds only the actor's ``state_dict`` (tensors), so it loads with
``torch.load(weights_only=True)``. The ``.json`` file says how to rebuild the actor: ``task``,
``algorithm``, the full training ``config``, the agent ``dims`` of every group the policy acts for
(``n_agents``, ``obs_dim``, ``action_dim``), and how good it is (``frames``, ``wall_time_s``,
``eval_return_mean`` ± ``eval_return_std`` over ``eval_episodes`` deterministic episodes,
``eval_max_steps``), plus the ``git_commit`` it was trained at.

:func:`load_policy` looks up the checkpoint's ``algorithm`` in a registry
(:func:`register_policy_builder`; ``"mappo"``, ``"qmix"`` and ``"chase"`` register themselves when
:mod:`torchrl_delay.policies` is imported), reads the stored config through the algorithm's config
dataclass (so it is validated and missing fields take their defaults) and calls
``builder(config, env)`` with an env of the checkpoint's task. The loaded policy reads
``(group, "observation")`` and writes ``(group, "action")``: the belief filter or the delay channel
sits between env and policy without renaming anything.

Every failure to load a checkpoint (a missing, empty or unreadable file, a bad sidecar, an unknown
algorithm, a config the algorithm rejects, another task or other dims, NaN or infinite weights,
weights that do not fit in shape or dtype) raises :class:`PolicyCheckpointError`, whose message names
the file and says what to do.

Example:
    >>> import tempfile, torch
    >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
    >>> from torchrl_delay.envs import make_env
    >>> from torchrl_delay.policies.mappo import build_actor
    >>> env = make_env("vmas/balance", num_envs=2, seed=0, max_steps=10)
    >>> config = {"task": "vmas/balance", "env": {"max_steps": 10}, "actor": {"num_cells": [16]}}
    >>> actor = build_actor(config, env)
    >>> path = tempfile.mkdtemp() + "/demo.pt"
    >>> _ = save_policy(actor, path, {"task": "vmas/balance", "algorithm": "mappo", "config": config})
    >>> policy = load_policy(path)
    >>> td = env.reset()
    >>> with set_exploration_type(ExplorationType.DETERMINISTIC):
    ...     same = torch.equal(policy(td.clone())["agents", "action"], actor(td.clone())["agents", "action"])
    >>> same
    True
"""

from __future__ import annotations

import datetime
import importlib
import json
import subprocess
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
import torchrl
from tensordict.nn import TensorDictModule
from torchrl.envs import Compose, EnvBase, TransformedEnv

from torchrl_delay._utils import check_state_values
from torchrl_delay.channel import DelayChannel
from torchrl_delay.config import ConfigError, config_to_dict, load_config
from torchrl_delay.envs import make_env
from torchrl_delay.layouts import get_layout
from torchrl_delay.policies.delay_aware import DelayInputs, input_transforms
from torchrl_delay.policies.inputs import add_policy_inputs

__all__ = [
    "PolicyCheckpointError",
    "git_info",
    "group_dims",
    "group_keys",
    "load_policy",
    "policy_paths",
    "read_meta",
    "register_policy_builder",
    "save_policy",
]

Builder = Callable[[Any, EnvBase], TensorDictModule]

#: algorithm -> (builder ``(config, env) -> module``, config dataclass or ``None`` for a plain dict)
_BUILDERS: dict[str, tuple[Builder, type | None]] = {}

#: the package's own builders, registered by their modules (imported on first need, so that
#: importing the package does not import every trainer)
_BUILTIN_BUILDERS = {
    "mappo": "torchrl_delay.policies.mappo",
    "qmix": "torchrl_delay.policies.qmix",
    "chase": "torchrl_delay.policies.heuristic",
}

_REQUIRED_META = ("task", "algorithm", "config")


class PolicyCheckpointError(ValueError):
    """A policy checkpoint that cannot be loaded as asked; the message names the file and the fix."""


def register_policy_builder(
    algorithm: str, builder: Builder, config_cls: type | None = None
) -> None:
    """Register how to rebuild the actor of ``algorithm`` for :func:`load_policy`.

    Args:
        algorithm: the ``algorithm`` a checkpoint's metadata names.
        builder: ``builder(config, env) -> TensorDictModule``.
        config_cls: the algorithm's config dataclass: the stored config is read through it
            (:func:`~torchrl_delay.config.load_config`) before it reaches ``builder``; ``None``
            passes the stored dict as it is.
    """
    _BUILDERS[algorithm] = (builder, config_cls)


def group_keys(group: str, **entries: str) -> dict[str, tuple[str, str]]:
    """``{name: (group, entry)}``: the nested keys of one agent group's entries.

    Example:
        >>> group_keys("agents", obs="observation", value="state_value")
        {'obs': ('agents', 'observation'), 'value': ('agents', 'state_value')}
    """
    return {name: (group, entry) for name, entry in entries.items()}


def group_dims(env: EnvBase, group: str) -> dict:
    """``{"n_agents", "obs_dim", "action_dim"}`` of ``group`` in ``env``.

    ``action_dim`` is the last action dim for continuous actions and the number of actions for
    discrete (categorical or one-hot) ones.
    """
    try:
        obs_spec = env.observation_spec[group, "observation"]
        act_spec = env.full_action_spec_unbatched[group, "action"]
    except KeyError as err:
        raise PolicyCheckpointError(
            f"The env has no ({group!r}, 'observation') / ({group!r}, 'action') entries."
        ) from err
    space = getattr(act_spec, "space", None)
    n = getattr(space, "n", None)
    return {
        "n_agents": int(obs_spec.shape[-2]),
        "obs_dim": int(obs_spec.shape[-1]),
        "action_dim": int(n) if n is not None else int(act_spec.shape[-1]),
    }


def policy_paths(path) -> tuple[Path, Path]:
    """``(<name>.pt, <name>.json)`` for ``path`` given as either file or the bare stem."""
    path = Path(path)
    stem = path.with_suffix("") if path.suffix in (".pt", ".json") else path
    return stem.with_name(stem.name + ".pt"), stem.with_name(stem.name + ".json")


def git_info() -> tuple[str | None, bool | None]:
    """``(commit, dirty)`` of the git checkout holding this package; ``(None, None)`` outside one.

    ``dirty`` is whether tracked files differ from the commit (untracked files do not count).
    """
    here = Path(__file__).resolve().parent

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", *args], cwd=here, capture_output=True, text=True, check=True
        ).stdout.strip()

    try:
        return git("rev-parse", "HEAD"), bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.CalledProcessError):
        return None, None


def save_policy(actor: TensorDictModule, path, meta: dict) -> tuple[Path, Path]:
    """Write ``actor.state_dict()`` to ``<name>.pt`` and ``meta`` (+ versions, commit) to ``<name>.json``.

    ``meta`` must hold ``task``, ``algorithm`` and ``config`` (a dict or a config dataclass: what
    :func:`load_policy` rebuilds from); the evaluation fields are the caller's
    (``eval_return_mean``, ``eval_return_std``, ``eval_episodes``, ``frames``, ``wall_time_s`` ...).
    ``git_commit`` / ``git_dirty`` default to :func:`git_info`. Returns the two paths.
    """
    missing = [k for k in _REQUIRED_META if k not in meta]
    if missing:
        raise ValueError(f"save_policy: meta lacks {missing} (needed to rebuild the policy).")
    pt, js = policy_paths(path)
    pt.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()}
    torch.save(state, pt)
    meta = dict(meta)
    if not isinstance(meta["config"], Mapping):
        meta["config"] = config_to_dict(meta["config"])
    if "git_commit" not in meta:
        meta["git_commit"], meta["git_dirty"] = git_info()
    meta.update(
        weights=pt.name,
        num_parameters=int(sum(v.numel() for v in state.values() if v.is_floating_point())),
        torch_version=torch.__version__,
        torchrl_version=torchrl.__version__,
        saved_at=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    )
    with open(js, "w") as f:
        json.dump(meta, f, indent=2, default=str)
    return pt, js


_RESAVE = "re-download it or save it again with save_policy / torchrl-delay-train-policy"


def read_meta(path) -> dict:
    """The metadata of a shipped policy (``path``: ``.pt``, ``.json`` or the stem).

    Raises:
        PolicyCheckpointError: the ``.json`` sidecar is missing, not valid JSON, or lacks
            ``task`` / ``algorithm`` / ``config``.
    """
    _, js = policy_paths(path)
    if not js.is_file():
        raise PolicyCheckpointError(
            f"No policy metadata {js}: a policy ships as <name>.pt + <name>.json; check the path "
            f"(policies live in artifacts/policies/ or the --out folder of the training run)."
        )
    try:
        meta = json.loads(js.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise PolicyCheckpointError(
            f"The policy metadata {js} is not valid JSON ({err}); {_RESAVE}."
        ) from None
    if not isinstance(meta, dict):
        raise PolicyCheckpointError(
            f"The policy metadata {js} holds a {type(meta).__name__}, not an object; {_RESAVE}."
        )
    missing = [k for k in _REQUIRED_META if k not in meta]
    if missing:
        raise PolicyCheckpointError(
            f"The policy metadata {js} lacks {missing} (needed to rebuild the policy); {_RESAVE}."
        )
    return meta


def _read_weights(pt: Path, device) -> dict:
    if not pt.is_file():
        raise PolicyCheckpointError(
            f"No policy weights {pt} beside its metadata; copy <name>.pt next to <name>.json."
        )
    if pt.stat().st_size == 0:
        raise PolicyCheckpointError(
            f"The policy weights {pt} are empty (0 bytes): the file was not written completely "
            f"(an interrupted save, copy or download); {_RESAVE}."
        )
    try:
        state = torch.load(pt, weights_only=True, map_location=device)
    except Exception as err:  # torch raises many kinds (zip, unpickling, index) for a bad file
        head = pt.read_bytes()[:64]
        what = (
            "a Git LFS pointer (run `git lfs pull`)"
            if head.startswith(b"version https://git-lfs")
            else "a text file"
            if head.isascii() and not head.startswith(b"PK")
            else "truncated or corrupt"
        )
        raise PolicyCheckpointError(
            f"The policy weights {pt} are not a readable torch file: {what} "
            f"({type(err).__name__}: {err}); {_RESAVE}."
        ) from None
    if not isinstance(state, dict):
        raise PolicyCheckpointError(
            f"The policy weights {pt} hold a {type(state).__name__}, not a state dict; {_RESAVE}."
        )
    _check_values(pt, state)
    return state


def _check_values(pt: Path, state: dict, reference: dict | None = None) -> None:
    """Refuse non-tensor entries, NaN or infinite weights and (with the actor's ``reference`` state
    dict) weights whose dtype the actor cannot take exactly (see :func:`load_policy`)."""
    problems = check_state_values(state, reference)
    if problems:
        raise PolicyCheckpointError(
            f"The policy weights {pt} cannot be used: " + "; ".join(problems) + ". The checkpoint "
            f"is corrupt, its training diverged or it was saved from another model; {_RESAVE}."
        )


def _describe(dims: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in dims.items())


def _check_dims(env: EnvBase, meta: dict, pt: Path) -> None:
    ck_task = meta["task"]
    for group, want in meta.get("dims", {}).items():
        try:
            have = group_dims(env, group)
        except PolicyCheckpointError as err:
            raise PolicyCheckpointError(
                f"Checkpoint {pt} (task {ck_task!r}) acts for group {group!r}, "
                f"which the env lacks: {err}"
            ) from None
        diff = {k: (want[k], have.get(k)) for k in want if want[k] != have.get(k)}
        if diff:
            what = "; ".join(f"{k}: checkpoint {a}, env {b}" for k, (a, b) in diff.items())
            raise PolicyCheckpointError(
                f"Checkpoint {pt} was trained on task {ck_task!r} (group {group!r}: "
                f"{_describe(want)}) and does not fit this env (group {group!r}: {_describe(have)}). "
                f"Differs: {what}."
            )


def load_policy(
    path, device="cpu", *, env: EnvBase | None = None, task: str | None = None
) -> TensorDictModule:
    """Rebuild a shipped actor and load its weights.

    Args:
        path: ``<name>.pt``, ``<name>.json`` or ``<name>``.
        device: where the policy lives.
        env: the env the policy will act in (a delay channel / belief filter on top is fine). Its
            groups' agent, observation and action dims must match the checkpoint's. Defaults to a
            one-env instance of the checkpoint's task, built with the training env kwargs.
        task: the task the caller expects; a checkpoint of another task raises.

    Returns:
        the actor (eval mode, no gradients): ``(group, "observation")`` → ``(group, "action")``;
        deterministic under ``set_exploration_type(ExplorationType.DETERMINISTIC)``.

    Raises:
        PolicyCheckpointError: a file is missing, empty or unreadable, the checkpoint's algorithm
            has no registered builder, its config is invalid, its task or dims differ from
            ``task``/``env``, a weight is NaN or infinite, or the weights do not fit: other shapes,
            integer or boolean values for floating weights, or a precision the actor cannot hold
            exactly (the message names the file, the tensor and the fix).

    *Decision*: weights of another floating precision are loaded when the actor's dtype holds them
    exactly (float64 weights of a float32 actor saved after ``.double()``, float16 weights) and
    refused otherwise, because an inexact cast would silently give another policy than the one that
    was evaluated; integer and boolean values for floating weights are always refused, because the
    cast would turn almost every weight into 0 or 1. The world-model loader applies the same rules.
    """
    pt, js = policy_paths(path)
    meta = read_meta(path)
    ck_task, algorithm = meta["task"], meta["algorithm"]
    if task is not None and task != ck_task:
        raise PolicyCheckpointError(
            f"Checkpoint {pt} is a policy for task {ck_task!r}, not {task!r}; pass a checkpoint "
            f"of {task!r} (see artifacts/policies/*.json)."
        )
    if algorithm not in _BUILDERS and algorithm in _BUILTIN_BUILDERS:
        importlib.import_module(_BUILTIN_BUILDERS[algorithm])  # registers its builder
    if algorithm not in _BUILDERS:
        raise PolicyCheckpointError(
            f"Checkpoint {js} names algorithm {algorithm!r}, which has no policy builder; known: "
            f"{sorted(_BUILDERS)}. Register one with torchrl_delay.policies.register_policy_builder."
        )
    builder, config_cls = _BUILDERS[algorithm]
    config = meta["config"]
    if config_cls is not None:
        try:
            config = load_config(config_cls, config)
        except ConfigError as err:
            raise PolicyCheckpointError(
                f"The config stored in {js} is not a valid {config_cls.__name__}: {err}; {_RESAVE}."
            ) from None
    state = _read_weights(pt, device)
    if env is None:
        env_kwargs = config.env if config_cls is not None else config.get("env", {})
        env = make_env(ck_task, num_envs=1, seed=0, device=device, **env_kwargs)
    delay = getattr(config, "delay_training", None)
    inputs = delay is not None and delay.has_inputs
    if inputs:  # the policy reads history/ages: check and build it behind its input transforms
        env = _behind_inputs(env, delay, ck_task, config.groups)
    _check_dims(env, meta, pt)
    actor = builder(config, env)
    _check_values(pt, state, actor.state_dict())
    try:
        actor.load_state_dict(state)
    except RuntimeError as err:
        raise PolicyCheckpointError(
            f"The weights of {pt} do not fit the {algorithm!r} actor rebuilt from its config for "
            f"task {ck_task!r}: {err}; {_RESAVE}."
        ) from err
    actor = actor.to(device).eval()
    for p in actor.parameters():
        p.requires_grad_(False)
    if inputs:
        add_policy_inputs(actor, DelayInputs(delay, tuple(config.groups)))
    return actor


def _behind_inputs(env: EnvBase, delay, task: str, groups) -> EnvBase:
    """``env`` with a delay-trained policy's input transforms (and a delay-free channel first
    where ``env`` has none, for the ``block_age`` they read)."""
    layout = get_layout(task)
    transforms = input_transforms(delay, layout, groups)
    if any(t.key("block_age") not in env.observation_spec.keys(True) for t in layout.groups):
        transforms.insert(0, DelayChannel(layout, emit_packets=False))
    return TransformedEnv(env, Compose(*transforms), auto_unwrap=False)
