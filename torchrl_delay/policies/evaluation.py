"""Deterministic evaluation of a policy on fresh episodes of its task: model selection and the
shipped numbers of every policy (trained or scripted).

The return of an episode is the project's one definition
(:func:`~torchrl_delay.envs.evaluate.episode_returns`): the sum over the episode of the mean over
all agents of the task layout's groups of their reward.

Example:
    >>> evaluate_policy(None, "mpe/simple_spread_v3", 4, seed=0, env_kwargs={"max_steps": 5}).shape
    torch.Size([4])
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torchrl.envs import Compose, Transform
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_delay.envs import make_env
from torchrl_delay.envs.evaluate import episode_returns
from torchrl_delay.layouts import get_layout
from torchrl_delay.policies.inputs import policy_input_transforms
from torchrl_delay.seeding import SeededTransformedEnv

__all__ = ["FINAL_EVAL_KIND", "evaluate_policy", "held_out_evaluation"]

#: the ``eval_kind`` of a checkpoint whose numbers come from :func:`held_out_evaluation`
FINAL_EVAL_KIND = "final (held-out seed)"


def evaluate_policy(
    policy,
    task: str,
    num_episodes: int,
    seed: int,
    env_kwargs: dict,
    deterministic: bool = True,
    transforms: Callable[[], Sequence[Transform]] | None = None,
) -> torch.Tensor:
    """Returns of ``num_episodes`` episodes, one per env of a batched env: ``[num_episodes]``.

    Args:
        policy: the policy (``None``: uniform random actions from the spec).
        task: the task whose env is built (:func:`~torchrl_delay.envs.make_env`).
        num_episodes: episodes (at least 2: one batched env for every backend).
        seed: seeds the env and a private RNG stream, so the result is reproducible and the
            caller's RNG state is left as it was.
        env_kwargs: env kwargs; ``max_steps`` is the episode length and is required.
        deterministic: ``ExplorationType.DETERMINISTIC`` (else ``RANDOM``).
        transforms: builds the transforms the episodes run behind (e.g. a delay-trained policy's
            training channel and input transforms), seeded from ``seed`` too; ``None``: the
            policy's own input transforms
            (:func:`~torchrl_delay.policies.inputs.policy_input_transforms`: a recurrent agent's
            state; none for most policies).

    *Decision*: given ``transforms`` are used as they are (they include the policy's inputs, as the
    trainer's do), and only their absence falls back to the policy's own, because a shipped
    recurrent policy must evaluate with the call a feed-forward one takes, and appending its inputs
    to a list that already has them would run them twice.
    """
    if "max_steps" not in env_kwargs:
        raise ValueError(
            f"evaluate_policy needs env_kwargs['max_steps'] (the episode length), got {env_kwargs}."
        )
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    with torch.random.fork_rng(devices=[]), set_exploration_type(mode):
        torch.manual_seed(seed)
        env = make_env(task, num_envs=max(2, int(num_episodes)), seed=seed, **env_kwargs)
        if transforms is None:
            inputs = policy_input_transforms(policy, get_layout(task))
        else:
            inputs = list(transforms())
        if inputs:
            env = SeededTransformedEnv(env, Compose(*inputs))
            env.set_seed(seed)
        try:
            return episode_returns(
                env, policy, int(env_kwargs["max_steps"]), reward_key=get_layout(task)
            )
        finally:
            env.close()


def held_out_evaluation(
    policy,
    task: str,
    num_episodes: int,
    seed: int,
    env_kwargs: dict,
    transforms: Callable[[], Sequence[Transform]] | None = None,
) -> dict[str, float | int | str]:
    """The shipped numbers of ``policy``: its return and the random policy's on the same episodes.

    Returns the metadata fields ``eval_return_mean``, ``eval_return_std``, ``eval_episodes``,
    ``eval_seed``, ``eval_kind`` (:data:`FINAL_EVAL_KIND`), ``eval_max_steps``,
    ``random_return_mean`` and ``random_return_std`` (``transforms`` as in :func:`evaluate_policy`).
    """
    rets = evaluate_policy(policy, task, num_episodes, seed, env_kwargs, transforms=transforms)
    rand = evaluate_policy(None, task, num_episodes, seed, env_kwargs, transforms=transforms)
    return {
        "eval_return_mean": float(rets.mean()),
        "eval_return_std": float(rets.std()),
        "eval_episodes": int(rets.numel()),
        "eval_seed": int(seed),
        "eval_kind": FINAL_EVAL_KIND,
        "eval_max_steps": int(env_kwargs["max_steps"]),
        "random_return_mean": float(rand.mean()),
        "random_return_std": float(rand.std()),
    }
