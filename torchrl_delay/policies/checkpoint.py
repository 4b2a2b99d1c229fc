"""Shipped policies: a small state-dict file ``<name>.pt`` plus its metadata ``<name>.json``.

The ``.pt`` file holds only the actor's ``state_dict`` (tensors), so it loads with
``torch.load(weights_only=True)``. The ``.json`` file says how to rebuild the actor: ``task``,
``algorithm``, the full training ``config``, the agent ``dims`` of every group the policy acts for
(``n_agents``, ``obs_dim``, ``action_dim``), and how good it is (``frames``, ``wall_time_s``,
``eval_return_mean`` ± ``eval_return_std`` over ``eval_episodes`` deterministic episodes,
``eval_max_steps``), plus the ``git_commit`` it was trained at.

:func:`load_policy` looks up the actor builder of the checkpoint's ``algorithm`` in a registry
(:func:`register_policy_builder`; ``"mappo"`` is built in) and calls ``builder(config, env)`` with an env
of the checkpoint's task, so QMIX or MaMuJoCo policies plug in by registering their own builder. The
loaded policy reads ``(group, "observation")`` and writes ``(group, "action")``: the belief filter or
the delay channel sits between env and policy without renaming anything.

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
from collections.abc import Callable
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from torchrl.envs import EnvBase

from torchrl_delay.envs import make_env

__all__ = [
    "PolicyCheckpointError",
    "group_dims",
    "load_policy",
    "policy_paths",
    "read_meta",
    "register_policy_builder",
    "save_policy",
]

#: algorithm -> builder ``(config, env) -> TensorDictModule``, or ``"module:function"`` imported lazily.
_BUILDERS: dict[str, str | Callable[[dict, EnvBase], TensorDictModule]] = {
    "mappo": "torchrl_delay.policies.mappo:build_actor",
    "qmix": "torchrl_delay.policies.qmix:build_actor",
    "chase": "torchrl_delay.policies.heuristic:build_chase_policy",
}

_REQUIRED_META = ("task", "algorithm", "config")


class PolicyCheckpointError(ValueError):
    """A checkpoint that cannot be loaded as asked (wrong task, other dims, unknown algorithm...)."""


def register_policy_builder(
    algorithm: str, builder: str | Callable[[dict, EnvBase], TensorDictModule]
) -> None:
    """Register the actor builder of ``algorithm`` (a callable or ``"module:function"``)."""
    _BUILDERS[algorithm] = builder


def _builder(algorithm: str) -> Callable[[dict, EnvBase], TensorDictModule]:
    if algorithm not in _BUILDERS:
        raise PolicyCheckpointError(
            f"No policy builder registered for algorithm {algorithm!r}; known: {sorted(_BUILDERS)}. "
            "Register one with torchrl_delay.policies.register_policy_builder."
        )
    builder = _BUILDERS[algorithm]
    if isinstance(builder, str):
        module, fn = builder.split(":")
        builder = getattr(importlib.import_module(module), fn)
    return builder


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


def _git_commit() -> str | None:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def save_policy(actor: TensorDictModule, path, meta: dict) -> tuple[Path, Path]:
    """Write ``actor.state_dict()`` to ``<name>.pt`` and ``meta`` (+ versions, commit) to ``<name>.json``.

    ``meta`` must hold ``task``, ``algorithm`` and ``config`` (what :func:`load_policy` rebuilds from);
    the evaluation fields are the caller's (``eval_return_mean``, ``eval_return_std``,
    ``eval_episodes``, ``frames``, ``wall_time_s`` ...). Returns the two paths.
    """
    missing = [k for k in _REQUIRED_META if k not in meta]
    if missing:
        raise ValueError(f"save_policy: meta lacks {missing} (needed to rebuild the policy).")
    pt, js = policy_paths(path)
    pt.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()}
    torch.save(state, pt)
    import torchrl

    meta = dict(meta)
    meta.setdefault("git_commit", _git_commit())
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


def read_meta(path) -> dict:
    """The metadata of a shipped policy (``path``: ``.pt``, ``.json`` or the stem)."""
    _, js = policy_paths(path)
    if not js.exists():
        raise FileNotFoundError(
            f"No policy metadata {js} (a policy ships as <name>.pt + <name>.json)."
        )
    with open(js) as f:
        return json.load(f)


def _describe(dims: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in dims.items())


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
        PolicyCheckpointError: the checkpoint's task or dims differ from ``task``/``env`` (the message
            says what differs), its algorithm has no registered builder, or the weights do not fit.
    """
    pt, _ = policy_paths(path)
    meta = read_meta(path)
    ck_task, config = meta["task"], meta["config"]
    if task is not None and task != ck_task:
        raise PolicyCheckpointError(
            f"Checkpoint {pt.name} is a policy for task {ck_task!r}, not {task!r}."
        )
    builder = _builder(meta["algorithm"])
    if env is None:
        env = make_env(ck_task, num_envs=1, seed=0, device=device, **config.get("env", {}))
    for group, want in meta.get("dims", {}).items():
        try:
            have = group_dims(env, group)
        except PolicyCheckpointError as err:
            raise PolicyCheckpointError(
                f"Checkpoint {pt.name} (task {ck_task!r}) acts for group {group!r}, "
                f"which the env lacks: {err}"
            ) from None
        diff = {k: (want[k], have.get(k)) for k in want if want[k] != have.get(k)}
        if diff:
            what = "; ".join(f"{k}: checkpoint {a}, env {b}" for k, (a, b) in diff.items())
            raise PolicyCheckpointError(
                f"Checkpoint {pt.name} was trained on task {ck_task!r} (group {group!r}: "
                f"{_describe(want)}) and does not fit this env (group {group!r}: {_describe(have)}). "
                f"Differs: {what}."
            )
    actor = builder(config, env)
    state = torch.load(pt, weights_only=True, map_location=device)
    try:
        actor.load_state_dict(state)
    except RuntimeError as err:
        raise PolicyCheckpointError(
            f"The weights of {pt.name} do not fit the {meta['algorithm']!r} actor rebuilt from its "
            f"config for task {ck_task!r}: {err}"
        ) from err
    actor = actor.to(device).eval()
    for p in actor.parameters():
        p.requires_grad_(False)
    return actor
