"""Task transforms that shape the base (delay-free) observation a policy sees.

:class:`ShareAgentFeatures` appends teammates' features to each agent's observation. It is how
``vmas/buzz_wire`` gets something to communicate (see :mod:`torchrl_delay.layouts.vmas`).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite, TensorSpec, Unbounded
from torchrl.envs.transforms import Transform
from torchrl.envs.transforms.utils import _set_missing_tolerance

__all__ = ["ShareAgentFeatures", "others_index"]


def others_index(n_agents: int, device: torch.device | str | None = None) -> torch.Tensor:
    """``[n_agents * (n_agents - 1)]`` indices: for each agent ``i`` in order, every ``j != i`` in order.

    Example:
        >>> others_index(3)
        tensor([1, 2, 0, 2, 0, 1])
    """
    idx = torch.arange(n_agents, device=device)
    grid = idx.expand(n_agents, n_agents)
    return grid[grid != idx.unsqueeze(-1)]


class ShareAgentFeatures(Transform):
    """Append every teammate's features ``obs[..., j, start:stop]`` to each agent's observation.

    For a group of ``n`` agents with observations ``obs`` of shape ``[*batch, n, F]``, agent ``i``'s
    new observation is ``obs[..., i, :]`` followed by ``obs[..., j, start:stop]`` for every ``j != i``
    in increasing index order, i.e. shape ``[*batch, n, F + (n - 1) * (stop - start)]``. It is one
    precomputed gather (no loop over envs or agents), applied at reset and at every step, and the
    observation spec is updated accordingly (bounds are gathered the same way for a bounded spec).

    Args:
        group: the agent group holding the observation (``"agents"`` in VMAS).
        features: ``(start, stop)``: the slice of each agent's own observation its teammates receive.
        obs_key: the observation entry inside the group.

    Example:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl.envs.libs.vmas import VmasEnv
        >>> from torchrl.envs.utils import check_env_specs
        >>> from torchrl_delay.envs.transforms import ShareAgentFeatures
        >>> base = VmasEnv("buzz_wire", num_envs=4, continuous_actions=True, seed=0)
        >>> env = TransformedEnv(base, ShareAgentFeatures(group="agents", features=(0, 4)))
        >>> env.observation_spec["agents", "observation"].shape
        torch.Size([4, 2, 10])
        >>> check_env_specs(env)
        >>> td = env.reset()
        >>> obs = td["agents", "observation"]
        >>> bool((obs[:, 0, 6:10] == obs[:, 1, 0:4]).all())
        True
    """

    def __init__(
        self,
        group: str = "agents",
        features: tuple[int, int] = (0, 4),
        obs_key: str = "observation",
    ) -> None:
        start, stop = int(features[0]), int(features[1])
        if not 0 <= start < stop:
            raise ValueError(
                f"features must be (start, stop) with 0 <= start < stop, got {features}."
            )
        key: NestedKey = (group, obs_key)
        super().__init__(in_keys=[key], out_keys=[key])
        self.group = group
        self.obs_key = obs_key
        self.features = (start, stop)
        self._index_cache: dict[tuple[int, torch.device], torch.Tensor] = {}

    def _index(self, n_agents: int, device: torch.device) -> torch.Tensor:
        index = self._index_cache.get((n_agents, device))
        if index is None:
            index = others_index(n_agents, device)
            self._index_cache[(n_agents, device)] = index
        return index

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        start, stop = self.features
        if obs.ndim < 2 or obs.shape[-1] < stop:
            raise ValueError(
                f"{type(self).__name__}: observation {self.in_keys[0]!r} has shape {tuple(obs.shape)}; "
                f"need [..., n_agents, F] with F >= {stop}."
            )
        n_agents = obs.shape[-2]
        shared = obs[..., start:stop].index_select(-2, self._index(n_agents, obs.device))
        shared = shared.reshape(*obs.shape[:-1], (n_agents - 1) * (stop - start))
        return torch.cat([obs, shared], dim=-1)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        with _set_missing_tolerance(self, True):
            return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        key = self.in_keys[0]
        spec: TensorSpec = observation_spec[key]
        start, stop = self.features
        shape = spec.shape
        if len(shape) < 2 or shape[-1] < stop:
            raise ValueError(
                f"{type(self).__name__}: observation spec {key!r} has shape {tuple(shape)}; "
                f"need [..., n_agents, F] with F >= {stop}."
            )
        new_shape = torch.Size(
            (*shape[:-1], shape[-1] + (shape[-2] - 1) * (stop - start)),
        )
        if isinstance(spec, Bounded):
            new_spec = Bounded(
                low=self._apply_transform(spec.space.low),
                high=self._apply_transform(spec.space.high),
                shape=new_shape,
                dtype=spec.dtype,
                device=spec.device,
            )
        else:
            new_spec = Unbounded(shape=new_shape, dtype=spec.dtype, device=spec.device)
        observation_spec[key] = new_spec
        return observation_spec

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(group={self.group!r}, features={self.features}, "
            f"obs_key={self.obs_key!r})"
        )
