"""Scripted policies as TensorDict modules: the VMAS scenarios' built-in heuristics (a baseline and a
demo policy) and a pursuit rule for the MPE ``simple_tag`` predators (a fixed delay-free policy whose
input the delay hurts; see :class:`MPEChasePolicy`)."""

from __future__ import annotations

import importlib

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["MPEChasePolicy", "VmasHeuristicPolicy", "build_chase_policy", "ship_chase_policy"]


class VmasHeuristicPolicy(TensorDictModuleBase):
    """Apply ``vmas.scenarios.<scenario>.HeuristicPolicy`` to every agent of a batched VMAS env.

    The heuristic reads each agent's observation and writes its action; agents are folded into the
    batch, so one call serves any number of envs and agents.

    Example:
        >>> from torchrl_delay.envs import make_env
        >>> env = make_env("vmas/balance", num_envs=4, seed=0)
        >>> policy = VmasHeuristicPolicy("balance")
        >>> td = env.rollout(5, policy)
        >>> td["agents", "action"].shape
        torch.Size([4, 5, 3, 2])
    """

    def __init__(
        self,
        scenario: str,
        u_range: float = 1.0,
        obs_key: NestedKey = ("agents", "observation"),
        action_key: NestedKey = ("agents", "action"),
    ) -> None:
        super().__init__()
        module = importlib.import_module(f"vmas.scenarios.{scenario}")
        if not hasattr(module, "HeuristicPolicy"):
            raise ValueError(f"VMAS scenario {scenario!r} has no HeuristicPolicy.")
        self.heuristic = module.HeuristicPolicy(continuous_action=True)
        self.u_range = float(u_range)
        self.in_keys, self.out_keys = [obs_key], [action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.in_keys[0])
        flat = obs.reshape(-1, obs.shape[-1])
        with torch.no_grad():
            action = self.heuristic.compute_action(flat, u_range=self.u_range)
        tensordict.set(self.out_keys[0], action.reshape(*obs.shape[:-1], action.shape[-1]))
        return tensordict


class MPEChasePolicy(TensorDictModuleBase):
    """Pursuit with lead for MPE ``simple_tag`` predators: each moves towards where the prey will be.

    The desired direction of every predator is ``prey_pos + lead * prey_vel`` (its observation's relative
    prey position and the prey's velocity, found by block name in the task layout), and the discrete
    move (1 left, 2 right, 3 down, 4 up) best aligned with it is taken. *Decision*: the shipped QMIX
    policy barely catches the scripted prey (issue 5), so its returns show no delay cost; this rule is
    a second fixed, delay-free policy for Tag whose every action depends on the delayed prey blocks, so
    the delay experiments measure something there. It is shipped as a checkpoint without weights
    (``algorithm: "chase"``) and loads through :func:`~torchrl_delay.policies.load_policy` like the
    learned ones.

    Example:
        >>> from torchrl_delay.envs import make_env
        >>> env = make_env("mpe/simple_tag_v3", num_envs=2, seed=0, max_steps=5)
        >>> td = env.rollout(5, MPEChasePolicy())
        >>> td["adversary", "action"].shape, bool((td["adversary", "action"] > 0).all())
        (torch.Size([2, 5, 3]), True)
    """

    def __init__(
        self, task: str = "mpe/simple_tag_v3", group: str = "adversary", lead: float = 0.5
    ):
        super().__init__()
        from torchrl_delay.envs import task_layout

        layout = task_layout(task)[group]
        blocks = {b.name: b.features for b in layout.blocks}
        for name in ("prey_pos", "prey_vel"):
            if name not in blocks:
                raise ValueError(
                    f"{task!r} group {group!r} has no {name!r} block: {sorted(blocks)}."
                )
        # non-persistent: the shipped checkpoint has no weights, only its config
        self.register_buffer("pos_index", torch.tensor(blocks["prey_pos"]), persistent=False)
        self.register_buffer("vel_index", torch.tensor(blocks["prey_vel"]), persistent=False)
        moves = torch.tensor([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
        self.register_buffer("moves", moves, persistent=False)
        self.lead = float(lead)
        self.in_keys, self.out_keys = [(group, "observation")], [(group, "action")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.in_keys[0])
        direction = obs.index_select(-1, self.pos_index) + self.lead * obs.index_select(
            -1, self.vel_index
        )
        action = (direction @ self.moves.T).argmax(-1) + 1
        tensordict.set(self.out_keys[0], action)
        return tensordict


def build_chase_policy(config: dict, env) -> MPEChasePolicy:
    """The ``"chase"`` builder of :func:`~torchrl_delay.policies.load_policy`."""
    return MPEChasePolicy(config["task"], config.get("group", "adversary"), config.get("lead", 0.5))


def ship_chase_policy(config: dict, out_dir) -> dict:
    """Evaluate the chase rule of ``config`` on held-out seeds and ship it as a weightless checkpoint.

    ``config`` (``configs/chase_mpe_simple_tag_v3.yaml``): ``task``, ``name``, ``group``, ``lead``,
    ``env`` (``max_steps``), ``final_eval_episodes``, ``eval_seed`` (evaluated on ``eval_seed + 1``, as
    the trained policies' shipped numbers). Returns a summary dict like the trainers'.
    """
    import time
    from pathlib import Path

    from torchrl_delay.envs import make_env
    from torchrl_delay.policies.checkpoint import group_dims, save_policy
    from torchrl_delay.policies.qmix import evaluate_group_policy

    config = {"group": "adversary", "lead": 0.5, "env": {"max_steps": 25}, **config}
    task, group = config["task"], config["group"]
    policy = build_chase_policy(config, None)
    n, seed = int(config.get("final_eval_episodes", 500)), int(config.get("eval_seed", 10_000)) + 1
    start = time.perf_counter()
    rets = evaluate_group_policy(policy, task, n, seed, config["env"], group=group)
    rand = evaluate_group_policy(None, task, n, seed, config["env"], group=group)
    env = make_env(task, num_envs=1, seed=0, **config["env"])
    path = Path(out_dir) / f"{config['name']}.pt"
    save_policy(
        policy,
        path,
        {
            "task": task,
            "algorithm": "chase",
            "config": config,
            "group": group,
            "dims": {group: group_dims(env, group)},
            "frames": 0,
            "wall_time_s": round(time.perf_counter() - start, 1),
            "eval_return_mean": float(rets.mean()),
            "eval_return_std": float(rets.std()),
            "eval_episodes": int(rets.numel()),
            "eval_seed": seed,
            "eval_kind": "final (held-out seed)",
            "eval_max_steps": int(config["env"]["max_steps"]),
            "random_return_mean": float(rand.mean()),
            "random_return_std": float(rand.std()),
        },
    )
    return {
        "policy": str(path),
        "eval_return_mean": float(rets.mean()),
        "random": float(rand.mean()),
    }
