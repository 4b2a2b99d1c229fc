"""PettingZoo helpers for wrapping third-party parallel envs with TorchRL's ``PettingZooWrapper``."""

from __future__ import annotations

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

__all__ = ["DropInfosFloat32"]


class DropInfosFloat32(BaseParallelWrapper):
    """Drop per-agent infos and cast observations to ``float32``.

    Why: TorchRL 0.15's ``PettingZooWrapper`` builds its info spec from the infos of the first
    ``reset()`` and then writes every key returned by ``step()`` into it. MaMuJoCo's ``step()`` returns
    keys that ``reset()`` does not (``reward_forward``, ``reward_ctrl``, ...), which crashes it with
    ``TypeError: 'NoneType' object does not support item assignment``. Returning empty infos makes the
    wrapper build no info entry at all. MaMuJoCo also emits ``float64`` observations; policies here are
    ``float32`` networks, so the observation spaces and values are cast once, at the source.
    """

    def __init__(self, env) -> None:
        super().__init__(env)
        self._obs_spaces = {}
        for agent in env.possible_agents:
            space = env.observation_space(agent)
            self._obs_spaces[agent] = type(space)(
                low=space.low.astype(np.float32),
                high=space.high.astype(np.float32),
                shape=space.shape,
                dtype=np.float32,
            )

    def observation_space(self, agent):
        return self._obs_spaces[agent]

    @staticmethod
    def _cast(observations: dict) -> dict:
        return {a: np.asarray(o, dtype=np.float32) for a, o in observations.items()}

    def reset(self, seed=None, options=None):
        observations, _ = self.env.reset(seed=seed, options=options)
        return self._cast(observations), {a: {} for a in observations}

    def step(self, actions):
        observations, rewards, terminations, truncations, _ = self.env.step(actions)
        return (
            self._cast(observations),
            rewards,
            terminations,
            truncations,
            {a: {} for a in observations},
        )
