"""VMAS scenarios' built-in heuristic policies as TensorDict modules (a baseline and a demo policy)."""

from __future__ import annotations

import importlib

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["VmasHeuristicPolicy"]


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
