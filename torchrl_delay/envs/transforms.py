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

from torchrl_delay._utils import env_reset_mask

__all__ = ["ActionSmoothing", "ShareAgentFeatures", "others_index"]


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


class ActionSmoothing(Transform):
    """Execute an exponential moving average of the policy's actions: ``u_t = α u_{t-1} + (1 - α) a_t``.

    The MuJoCo tasks need it so that a world model learns the dynamics rather than high-frequency
    control jitter (the paper's actuation smoothing). It is an *inverse* transform: the env executes
    ``u_t`` while the rollout keeps the policy's own ``a_t`` (so PPO log-probabilities stay correct).
    At an episode start the first action passes unchanged (``u_0 = a_0``); a partial reset restarts only
    the environments asked. State lives on the transform, one row per environment.

    Args:
        action_keys: the action entries to smooth (e.g. ``[("agent", "action")]``).
        alpha: the EMA factor in ``[0, 1)``; ``0`` disables smoothing.

    Example:
        >>> import torch
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl.envs.libs.vmas import VmasEnv
        >>> from torchrl_delay.envs.transforms import ActionSmoothing
        >>> env = TransformedEnv(
        ...     VmasEnv("balance", num_envs=2, continuous_actions=True, seed=0),
        ...     ActionSmoothing([("agents", "action")], alpha=0.5),
        ... )
        >>> td = env.reset()
        >>> td["agents", "action"] = torch.ones(2, 3, 2)
        >>> _ = env.step(td)
        >>> td["agents", "action"] = torch.zeros(2, 3, 2)
        >>> env.transform.smooth(td.clone())["agents", "action"][0, 0].tolist()
        [0.5, 0.5]
    """

    def __init__(self, action_keys: list[NestedKey], alpha: float = 0.5) -> None:
        if not 0.0 <= alpha < 1.0:
            raise ValueError(f"alpha must be in [0, 1), got {alpha}.")
        action_keys = list(action_keys)
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=action_keys, out_keys_inv=action_keys)
        self.alpha = float(alpha)
        self._previous: dict = {}
        self._fresh: torch.Tensor | None = None
        self._batch_dims = 0

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        n = int(tensordict_reset.batch_size.numel())
        self._batch_dims = tensordict_reset.batch_dims
        keys = list(self.parent.reset_keys) if self.parent is not None else ["_reset"]
        mask = env_reset_mask(tensordict, keys, n, tensordict_reset.device or "cpu")
        if self._fresh is None or self._fresh.shape[0] != n:
            self._fresh = torch.ones(n, dtype=torch.bool, device=mask.device)
        self._fresh = self._fresh | mask
        return tensordict_reset

    def smooth(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Replace each action by its running average (what the env executes) and advance the state."""
        if self._fresh is None:
            raise RuntimeError("ActionSmoothing: reset the env before stepping it.")
        fresh = self._fresh
        for key in self.in_keys_inv:
            action = tensordict.get(key)
            flat = action.reshape(fresh.shape[0], -1)
            prev = self._previous.get(key)
            if prev is None or prev.shape != flat.shape:
                prev = flat
            mixed = torch.where(
                fresh.unsqueeze(-1), flat, self.alpha * prev + (1 - self.alpha) * flat
            )
            self._previous[key] = mixed
            tensordict.set(key, mixed.reshape(action.shape))
        self._fresh = torch.zeros_like(fresh)
        return tensordict

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.smooth(tensordict)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(keys={self.in_keys_inv}, alpha={self.alpha})"
