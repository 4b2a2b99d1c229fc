"""The GRU world model: module, data, training, checkpoints.

* :class:`GRUWorldModel`: a residual GRU transition model over streams, a
  :class:`~torchrl_delay.filtering.TransitionModel` for the :class:`~torchrl_delay.filtering.BeliefFilter`.
* :func:`collect_streams` (sizes in :class:`StreamDataConfig`): delay-free rollouts of any env (a
  registered task, an env factory or an env, with its layout) and policy → per-stream transitions in
  a replay buffer; :func:`rollout_to_streams` makes the same from data you collected (a rollout,
  collector batches, a replay buffer's content, or a delayed env's ``true_observation``).
* :func:`train_world_model` (hyperparameters in :class:`WorldModelTrainConfig`): slices from a
  ``SliceSampler``, early stopping, normalised MSE curves, ``Q``.
* :func:`save_world_model` / :func:`load_world_model`: one validated checkpoint file, saved and
  loaded with the layout (the task is a label).

Example:
    >>> from torchrl_delay.world_model import GRUWorldModel
    >>> GRUWorldModel((6, 6)).hidden_dim
    64
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from torchrl_delay.world_model.checkpoint import (
        WorldModelCheckpointError,
        load_world_model,
        save_world_model,
    )
    from torchrl_delay.world_model.data import (
        StreamDataConfig,
        collect_streams,
        make_stream_buffer,
        rollout_to_streams,
        sequences_to_streams,
        unwrap_episodes,
    )
    from torchrl_delay.world_model.model import GRUWorldModel
    from torchrl_delay.world_model.train import (
        WorldModelTrainConfig,
        evaluate_world_model,
        open_loop_by_block,
        open_loop_error,
        split_by_trajectory,
        train_world_model,
    )

__all__ = [
    "GRUWorldModel",
    "StreamDataConfig",
    "WorldModelCheckpointError",
    "WorldModelTrainConfig",
    "collect_streams",
    "evaluate_world_model",
    "load_world_model",
    "make_stream_buffer",
    "open_loop_by_block",
    "open_loop_error",
    "rollout_to_streams",
    "save_world_model",
    "sequences_to_streams",
    "split_by_trajectory",
    "train_world_model",
    "unwrap_episodes",
]

#: public name -> (module, attribute), imported on first use (see the package root)
_LAZY = {
    "WorldModelCheckpointError": (
        "torchrl_delay.world_model.checkpoint",
        "WorldModelCheckpointError",
    ),
    "load_world_model": ("torchrl_delay.world_model.checkpoint", "load_world_model"),
    "save_world_model": ("torchrl_delay.world_model.checkpoint", "save_world_model"),
    "StreamDataConfig": ("torchrl_delay.world_model.data", "StreamDataConfig"),
    "collect_streams": ("torchrl_delay.world_model.data", "collect_streams"),
    "make_stream_buffer": ("torchrl_delay.world_model.data", "make_stream_buffer"),
    "rollout_to_streams": ("torchrl_delay.world_model.data", "rollout_to_streams"),
    "sequences_to_streams": ("torchrl_delay.world_model.data", "sequences_to_streams"),
    "unwrap_episodes": ("torchrl_delay.world_model.data", "unwrap_episodes"),
    "GRUWorldModel": ("torchrl_delay.world_model.model", "GRUWorldModel"),
    "WorldModelTrainConfig": ("torchrl_delay.world_model.train", "WorldModelTrainConfig"),
    "evaluate_world_model": ("torchrl_delay.world_model.train", "evaluate_world_model"),
    "open_loop_by_block": ("torchrl_delay.world_model.train", "open_loop_by_block"),
    "open_loop_error": ("torchrl_delay.world_model.train", "open_loop_error"),
    "split_by_trajectory": ("torchrl_delay.world_model.train", "split_by_trajectory"),
    "train_world_model": ("torchrl_delay.world_model.train", "train_world_model"),
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
    elif not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}"):  # a submodule
        value = importlib.import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
