"""The world-model configs: data collection (:class:`StreamDataConfig`) and training
(:class:`WorldModelTrainConfig`).

Both are importable from :mod:`torchrl_delay.world_model` and from the modules that use them
(:mod:`~torchrl_delay.world_model.data`, :mod:`~torchrl_delay.world_model.train`).

*Decision*: the configs live apart from the data and training code, in a module that imports
neither torch nor torchrl, because ``torchrl-delay-train-world-model --help`` builds its text from
them and answers in well under a second that way, while the training code needs torchrl, whose
import takes seconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from torchrl_delay.config import option

__all__ = ["StreamDataConfig", "WorldModelTrainConfig"]


@dataclass
class StreamDataConfig:
    """How much delay-free data :func:`~torchrl_delay.world_model.collect_streams` collects (``data:`` in
    ``configs/world_model/*.yaml``).

    Example:
        >>> StreamDataConfig(frames=1000, num_envs=10).max_steps
        100
    """

    num_envs: int = option(200, help="parallel envs (the VMAS batch, or mpe2/MaMuJoCo instances)")
    frames: int = option(
        120_000,
        help="env steps collected in total (summed over envs), rounded up to whole batches of "
        "num_envs * max_steps",
    )
    max_steps: int = option(100, help="episode length in env steps")
    keep_last_fraction: float = option(
        1.0, help="keep only this last fraction of the collected time steps, in (0, 1]"
    )
    seed: int = option(0, help="seed of the envs and of the torch RNG (random actions)")

    def __post_init__(self) -> None:
        for name in ("num_envs", "frames", "max_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.keep_last_fraction <= 1.0:
            raise ValueError(f"keep_last_fraction must be in (0, 1], got {self.keep_last_fraction}")


@dataclass
class WorldModelTrainConfig:
    """Hyperparameters of :func:`~torchrl_delay.world_model.train_world_model` (mirrored by
    ``train:`` in ``configs/world_model/*.yaml``).

    Every field is a keyword argument with a default; ``--help`` of
    ``torchrl-delay-train-world-model`` lists them as ``train.<field>``.

    Keyword Args:
        hidden_size (int, optional): GRU hidden units of a new model (ignored when
            ``train_world_model(..., model=...)`` continues an existing one). Defaults to ``64``.
        num_layers (int, optional): stacked GRU layers of a new model. Defaults to ``1``.
        context (bool, optional): a new model also reads the receiver's own local features as a
            known input (``("stream", "context")``; collect the data with
            ``collect_streams(..., context=True)``): what lets a block driven by the receiver's
            own state (another agent reacting to it, a pendulum angle driven by the on-board
            angular velocity) be predicted. Defaults to ``False``.
        actions (bool, optional): a new model also reads the receiver's own executed actions as a
            known input (collect with ``collect_streams(..., actions=True)``; placed after the local
            features when ``context`` is also set). This is what makes a delayed *own* sensor
            (sensor latency) predictable: the model rolls the state forward with the commands sent
            since the stamp. Defaults to ``False``.
        joint (bool, optional): a new model is a joint receiver model, one stream per receiver
            holding every block it hears, so coupled blocks are predicted from each other (collect
            with ``joint=True``; see :mod:`torchrl_delay.world_model.model`). Defaults to ``False``.
        epochs (int, optional): maximum number of epochs (early stopping may end sooner).
            Defaults to ``15``.
        steps_per_epoch (int or None, optional): gradient steps per epoch; ``None`` takes as many
            as cover the training transitions once. Defaults to ``None``.
        slice_len (int, optional): steps of each sub-trajectory of a batch (drawn by torchrl's
            ``SliceSampler``). Defaults to ``32``.
        num_slices (int, optional): sub-trajectories per batch. Defaults to ``64``.
        lr (float, optional): Adam learning rate, decayed by a cosine schedule to 5 % of it over
            ``epochs * steps_per_epoch`` steps; > 0. Defaults to ``3e-3``.
        weight_decay (float, optional): Adam weight decay. Defaults to ``0.0``.
        grad_clip (float, optional): gradient-norm clipping threshold; ``0`` turns clipping off.
            Defaults to ``1.0``.
        val_fraction (float, optional): share of env-level episodes held out for validation
            (early stopping, the kept epoch, the process noise ``Q``), in ``[0, 1)``. Defaults to
            ``0.2``.
        patience (int, optional): early stopping after this many epochs without a relative
            improvement of ``min_delta`` of the selection metric. Defaults to ``5``.
        min_delta (float, optional): relative improvement of the selection metric that counts as
            one. Defaults to ``1e-3``.
        open_loop_steps (int, optional): if > 0, the last ``open_loop_steps`` steps of each slice
            are also rolled out open-loop and their normalised error (divided by the step count) is
            added to the loss; ``0`` is the paper's one-step objective. In ``[0, slice_len)``.
            Defaults to ``0``.
        open_loop_weight (float, optional): weight of that open-loop term. Defaults to ``1.0``.
        open_loop_horizon (int, optional): horizon of the validation open-loop RMSE logged each
            epoch (and used by ``select_on="open_loop"``). Defaults to ``12``.
        select_on (str, optional): the metric of early stopping and of the kept epoch,
            ``"one_step"`` (validation nMSE) or ``"open_loop"`` (validation open-loop RMSE at
            ``open_loop_horizon``). Defaults to ``"one_step"``.
        seed (int, optional): seeds the train/validation split, the initialisation and the
            sampling. Defaults to ``0``.

    Raises:
        ValueError: a field out of its range (the message names it and the range).

    Example:
        >>> WorldModelTrainConfig(epochs=2).slice_len
        32
        >>> WorldModelTrainConfig(open_loop_steps=40)
        Traceback (most recent call last):
        ...
        ValueError: open_loop_steps must be in [0, slice_len) = [0, 32), got 40
    """

    hidden_size: int = option(64, help="GRU hidden units (a new model only)")
    num_layers: int = option(1, help="stacked GRU layers (a new model only)")
    context: bool = option(
        False,
        help="a new model also reads the receiver context ('stream', 'context') of the data "
        "(collected with context=True); see torchrl_delay.filtering.models",
    )
    actions: bool = option(
        False,
        help="a new model also reads the receiver's executed actions from ('stream', 'context') "
        "(collected with actions=True, after the local features when context is also set)",
    )
    joint: bool = option(
        False,
        help="a new model is a joint receiver model: one stream per receiver holding every block "
        "(data collected with joint=True); see torchrl_delay.world_model.model",
    )
    epochs: int = option(15, help="maximum number of epochs")
    steps_per_epoch: int | None = option(
        None, help="batches per epoch; null: as many as cover the training transitions once"
    )
    slice_len: int = option(32, help="steps of each sub-trajectory of a batch")
    num_slices: int = option(64, help="sub-trajectories per batch")
    lr: float = option(3e-3, help="Adam learning rate, decayed by a cosine to 5 % of it")
    weight_decay: float = option(0.0, help="Adam weight decay")
    grad_clip: float = option(1.0, help="gradient-norm clip; 0 turns clipping off")
    val_fraction: float = option(0.2, help="share of env-level episodes held out for validation")
    patience: int = option(
        5, help="early stopping: epochs without a relative improvement of min_delta"
    )
    min_delta: float = option(1e-3, help="relative improvement of the selection metric that counts")
    open_loop_steps: int = option(
        0,
        help="if > 0, each slice's last open_loop_steps steps are also rolled out open-loop and "
        "their error (normalised, divided by the step count) is added to the loss; 0 is the "
        "paper's one-step objective",
    )
    open_loop_weight: float = option(1.0, help="weight of the open-loop term of the loss")
    open_loop_horizon: int = option(
        12, help="horizon of the validation open-loop RMSE logged each epoch"
    )
    select_on: Literal["one_step", "open_loop"] = option(
        "one_step",
        help="metric for early stopping and the kept epoch: one_step (validation nMSE) or "
        "open_loop (validation open-loop RMSE at open_loop_horizon)",
    )
    seed: int = option(0, help="seeds the split, the initialisation and the sampling")

    def __post_init__(self) -> None:
        if self.select_on not in ("one_step", "open_loop"):
            raise ValueError(f"select_on must be 'one_step' or 'open_loop', got {self.select_on!r}")
        for name in ("hidden_size", "num_layers", "epochs", "slice_len", "num_slices", "patience"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.steps_per_epoch is not None and self.steps_per_epoch < 1:
            raise ValueError(f"steps_per_epoch must be >= 1 or null, got {self.steps_per_epoch}")
        if not 0 <= self.open_loop_steps < self.slice_len:
            raise ValueError(
                f"open_loop_steps must be in [0, slice_len) = [0, {self.slice_len}), "
                f"got {self.open_loop_steps}"
            )
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
