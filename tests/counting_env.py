"""A tiny batched multi-agent env whose observation is its episode step, for exact channel tests."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase


class CountingMarlEnv(EnvBase):
    """``obs[b, a, f] = t_b * scale[f] + offset[a, f]``, ``t_b`` the episode step of env ``b``.

    Episodes end at random with probability ``done_prob`` per step (own seeded generator), which
    exercises partial resets. ``n_agents=None`` builds a single-agent env (root ``observation``).
    """

    def __init__(
        self,
        batch: int = 4,
        n_agents: int | None = 2,
        obs_dim: int = 4,
        done_prob: float = 0.0,
        seed: int = 0,
        device="cpu",
        signal=None,
    ):
        super().__init__(batch_size=torch.Size([batch]), device=device)
        self.n_agents, self.obs_dim, self.done_prob = n_agents, obs_dim, done_prob
        self.signal = (
            signal  # optional t -> value map applied to the step count (default: identity)
        )
        self._gen = torch.Generator().manual_seed(seed)
        a = 1 if n_agents is None else n_agents
        self.offset = torch.zeros(a, obs_dim)
        self.t = torch.zeros(batch, dtype=torch.long)
        self.received_actions: list[torch.Tensor] = []  # what the env executed, step by step
        if n_agents is None:
            self.observation_spec = Composite(
                observation=Unbounded((batch, obs_dim)), shape=(batch,)
            )
            self.action_spec = Bounded(-1.0, 1.0, (batch, 1))
            self.reward_spec = Unbounded((batch, 1))
        else:
            self.observation_spec = Composite(
                agents=Composite(
                    observation=Unbounded((batch, n_agents, obs_dim)), shape=(batch, n_agents)
                ),
                shape=(batch,),
            )
            self.action_spec = Composite(
                agents=Composite(
                    action=Bounded(-1.0, 1.0, (batch, n_agents, 1)), shape=(batch, n_agents)
                ),
                shape=(batch,),
            )
            self.reward_spec = Composite(
                agents=Composite(reward=Unbounded((batch, n_agents, 1)), shape=(batch, n_agents)),
                shape=(batch,),
            )
        self.done_spec = Composite(
            done=Categorical(2, (batch, 1), dtype=torch.bool),
            terminated=Categorical(2, (batch, 1), dtype=torch.bool),
            shape=(batch,),
        )

    def _obs(self) -> torch.Tensor:
        a = 1 if self.n_agents is None else self.n_agents
        t = self.t.float() if self.signal is None else self.signal(self.t.float())
        obs = t.view(-1, 1, 1).expand(-1, a, self.obs_dim) + self.offset
        return obs[:, 0] if self.n_agents is None else obs

    def _pack(self, done: torch.Tensor) -> TensorDictBase:
        obs = self._obs()
        b = self.batch_size[0]
        if self.n_agents is None:
            td = {"observation": obs, "reward": torch.zeros(b, 1)}
        else:
            td = {
                "agents": TensorDict(
                    {"observation": obs, "reward": torch.zeros(b, self.n_agents, 1)},
                    batch_size=(b, self.n_agents),
                )
            }
        td.update(done=done.view(b, 1), terminated=done.view(b, 1))
        return TensorDict(td, batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = torch.ones(self.batch_size[0], dtype=torch.bool)
        if tensordict is not None and tensordict.get("_reset", None) is not None:
            mask = tensordict["_reset"].view(-1)
        self.t = self.t.masked_fill(mask, 0)
        out = self._pack(torch.zeros_like(mask))
        if self.n_agents is None:
            out.pop("reward")
        else:
            out["agents"].pop("reward")
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        key = "action" if self.n_agents is None else ("agents", "action")
        self.received_actions.append(tensordict.get(key).clone())
        self.t = self.t + 1
        done = torch.rand(self.batch_size[0], generator=self._gen) < self.done_prob
        return self._pack(done)

    def _set_seed(self, seed: int | None) -> None:
        self._gen.manual_seed(0 if seed is None else seed)
