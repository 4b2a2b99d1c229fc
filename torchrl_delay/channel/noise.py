"""Observation noise: Gaussian, scaled per feature, on communicated blocks and/or local features.

The noise is a *measurement* noise: it is added where the observation is produced, so this transform
goes **before** the :class:`~torchrl_delay.channel.DelayChannel`. A packet then carries the noise of the
moment it was measured, and a held packet keeps it (adding noise after the channel would redraw it
every step for a packet that did not change). The clean observation is written under
``true_observation`` (the channel keeps an existing truth key), so metrics compare against the truth.

``std[f] = level * scale[f]``. *Decision*: the paper's "10 % / 20 % observation noise" is read as
``level = 0.1 / 0.2`` with ``scale`` the per-feature standard deviation of delay-free data
(:func:`feature_scale` measures it on a rollout; a world model's normalisation statistics serve too).
A feature with zero spread (a constant) gets no noise.

Example:
    >>> import torch
    >>> from torchrl.envs import Compose, TransformedEnv
    >>> from torchrl.envs.libs.vmas import VmasEnv
    >>> from torchrl_delay.channel import DelayChannel, FixedDelay, ObservationNoise
    >>> from torchrl_delay.layouts import get_layout
    >>> layout = get_layout("vmas/balance")
    >>> env = TransformedEnv(
    ...     VmasEnv("balance", num_envs=2, continuous_actions=True, seed=0),
    ...     Compose(ObservationNoise(layout, 0.1, scale=1.0), DelayChannel(layout, FixedDelay(2))),
    ... )
    >>> td = env.reset()
    >>> noisy, clean = td["agents", "observation"], td["agents", "true_observation"]
    >>> bool((noisy[..., 4:] != clean[..., 4:]).all()), bool((noisy[..., :4] == clean[..., :4]).all())
    (True, True)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Literal

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite
from torchrl.envs import EnvBase

from torchrl_delay._utils import env_reset_mask
from torchrl_delay.channel.random import StreamRandom, seeded_streams
from torchrl_delay.layouts.base import GroupLayout, ObservationLayout
from torchrl_delay.seeding import SeededTransform

__all__ = ["ObservationNoise", "feature_scale"]

Target = Literal["blocks", "local", "all"]


class ObservationNoise(SeededTransform):
    """Add ``N(0, (level * scale)^2)`` noise to the chosen features of each group's observation.

    Args:
        layout: the task layout (tells blocks from local features).
        level: relative noise level (``0.1`` for the paper's 10 %).
        scale: per-feature scale, a float, a tensor ``[F]``, or a mapping group → tensor.
        apply_to: ``"blocks"`` (communicated features, default), ``"local"`` or ``"all"``.
        true_key: where the clean observation goes (beside the observation, in the group).
        seed: seed of the noise (:func:`~torchrl_delay.seeding.seed_transforms` re-seeds it).

    The noise of each environment is its own counter-based stream
    (:class:`~torchrl_delay.channel.random.StreamRandom`): it depends on the seed, the env's episode
    and step only, never on other envs' resets. Applied outside an env (``transform(td)``), the
    leading dims are the streams and each call is one step.
    """

    seed_salt = 0x401535

    def __init__(
        self,
        layout: ObservationLayout | GroupLayout,
        level: float,
        scale: float | torch.Tensor | Mapping[str, torch.Tensor] = 1.0,
        *,
        apply_to: Target = "blocks",
        true_key: str = "true_observation",
        seed: int | None = None,
    ) -> None:
        if isinstance(layout, GroupLayout):
            layout = ObservationLayout("custom", (layout,))
        if not isinstance(level, (int, float)) or not math.isfinite(level) or level < 0:
            raise ValueError(
                f"ObservationNoise: level must be a finite number >= 0, got {level!r}."
            )
        if apply_to not in ("blocks", "local", "all"):
            raise ValueError(f"apply_to must be 'blocks', 'local' or 'all', got {apply_to!r}.")
        keys = [g.obs_key for g in layout.groups]
        super().__init__(in_keys=keys, out_keys=keys, seed=seed)
        self.layout, self.level, self.apply_to, self.true_key = (
            layout,
            float(level),
            apply_to,
            true_key,
        )
        self._std: dict[str | None, torch.Tensor] = {}
        # per group: (streams, episode step of each env)
        self._rng: dict[str | None, tuple[StreamRandom, torch.Tensor]] = {}
        for g in layout.groups:
            s = scale[g.group] if isinstance(scale, Mapping) else scale
            s = torch.as_tensor(s, dtype=torch.float32)
            if s.ndim > 1 or (s.ndim == 1 and s.numel() not in (1, g.obs_dim)):
                raise ValueError(
                    f"ObservationNoise: scale of shape {tuple(s.shape)} does not fit group "
                    f"{g.group!r}: give a float or one value per feature [{g.obs_dim}]."
                )
            s = s.expand(g.obs_dim).clone()
            if not torch.isfinite(s).all() or (s < 0).any():
                raise ValueError(
                    f"ObservationNoise: scale must be finite and >= 0 (group {g.group!r}), got "
                    f"{s.tolist()}."
                )
            blocks = g.feature_block >= 0
            target = {"blocks": blocks, "local": ~blocks, "all": torch.ones_like(blocks)}[apply_to]
            self._std[g.group] = self.level * s * target

    def variance(self, group: str | None) -> torch.Tensor:
        """The noise variance ``(level * scale)^2`` of each observation feature of ``group``
        ``[F]`` (0 where no noise is added): what a filter after the channel takes as its
        measurement noise."""
        return self._std[group] ** 2

    def _streams(self, g: GroupLayout, n: int, device, reset: torch.Tensor | None) -> StreamRandom:
        """The group's streams keyed for this call (``reset``: the envs starting an episode)."""
        rng, step = self._rng.get(g.group, (None, None))
        index = [h.group for h in self.layout.groups].index(g.group)
        fresh = seeded_streams(rng, self, index, n, device)
        if fresh is not rng:
            rng, step = fresh, torch.full((n,), -1, dtype=torch.long, device=device)
            if reset is None:  # outside an env: every call is one step of one episode
                rng.new_episode(torch.ones(n, dtype=torch.bool, device=device))
        if reset is None:
            step = step + 1
        else:
            rng.new_episode(reset)
            step = torch.where(reset, 0, step)
        self._rng[g.group] = (rng, step)
        rng.begin(step)
        return rng

    def _noisy(self, td: TensorDictBase, reset_td: TensorDictBase | None = None) -> TensorDictBase:
        for g in self.layout.groups:
            obs = td.get(g.obs_key)
            td.set(g.key(self.true_key), obs.clone())
            std = self._std[g.group].to(obs.device, obs.dtype)
            lead = obs.shape[:-1] if g.n_agents is None else obs.shape[:-2]
            n = math.prod(lead)
            reset = None
            if reset_td is not None:
                keys = list(self.parent.reset_keys) if self.parent is not None else ["_reset"]
                reset = env_reset_mask(reset_td, keys, n, obs.device)
            rng = self._streams(g, n, obs.device, reset)
            noise = rng.randn((n, obs.numel() // max(n, 1))).view(obs.shape)
            td.set(g.obs_key, obs + noise.to(obs.dtype) * std)
        return td

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._noisy(next_tensordict)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._noisy(tensordict_reset, tensordict)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._noisy(next_tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        self.layout.validate(observation_spec)
        for g in self.layout.groups:
            observation_spec[g.key(self.true_key)] = observation_spec[g.obs_key].clone()
        return observation_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}(level={self.level}, apply_to={self.apply_to!r})"


def feature_scale(
    env: EnvBase, layout: ObservationLayout, steps: int = 200, policy=None
) -> dict[str | None, torch.Tensor]:
    """Per-feature standard deviation of each group's observation over a rollout of ``env``.

    Pass the policy whose data the noise should be relative to (random actions by default).
    """
    td = env.rollout(steps, policy=policy, break_when_any_done=False)
    out = {}
    for g in layout.groups:
        obs = td.get(("next", *g.obs_key) if isinstance(g.obs_key, tuple) else ("next", g.obs_key))
        out[g.group] = obs.reshape(-1, g.obs_dim).float().std(0)
    return out
