"""World-model checkpoints: one ``torch.save`` file, loaded with ``weights_only=True`` and validated.

The file is a plain dict (only tensors, strings, numbers, lists, tuples, dicts, ``None``)::

    {"format": "torchrl_delay.world_model", "format_version": 1, "task": "vmas/balance",
     "group": "agents", "layout": <ObservationLayout(task, (group,)).identity()>,
     "config": {"block_sizes": [...], "hidden_size": 64, "num_layers": 1},
     "state_dict": {... weights, x/delta mean and std, valid, q ...}, "metadata": {...}}

The layout is what a checkpoint is saved and loaded with; the task is a label (the layout's
``task`` by default, ``None`` for a bare :class:`~torchrl_delay.layouts.GroupLayout`), so a model of
an env no registry knows is saved and loaded like a shipped one. :func:`load_world_model` checks, in
order: that the file is such a checkpoint, its format version, the task label (if one is given), the
block dimensions and then the layout identity of the group against the layout the caller uses (if
one is given, or registered under the given task). The number of agents is not compared: the model
works per stream, whatever the number of receivers.

Example:
    >>> import os, tempfile
    >>> from torchrl_delay.layouts import Block, GroupLayout, Segment
    >>> from torchrl_delay.world_model import GRUWorldModel, load_world_model, save_world_model
    >>> layout = GroupLayout(None, 3, None, (Block("angle", (Segment(0, 2),)),))  # no registry
    >>> path = os.path.join(tempfile.mkdtemp(), "pendulum.pt")
    >>> save_world_model(GRUWorldModel(layout.block_sizes, 8), path, layout, task="my/pendulum")
    >>> load_world_model(path, layout).block_sizes
    (2,)
    >>> load_world_model(path, layout, task="vmas/balance")
    Traceback (most recent call last):
    ...
    torchrl_delay.world_model.checkpoint.WorldModelCheckpointError: ...
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from torchrl_delay._utils import check_state_values
from torchrl_delay.layouts.base import GroupLayout, ObservationLayout, identity_differences
from torchrl_delay.layouts.registry import available_layouts, get_layout
from torchrl_delay.world_model.data import resolve_group
from torchrl_delay.world_model.model import GRUWorldModel

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "WorldModelCheckpointError",
    "load_world_model",
    "save_world_model",
]

FORMAT = "torchrl_delay.world_model"
FORMAT_VERSION = 1


class WorldModelCheckpointError(ValueError):
    """A world-model checkpoint is unreadable or does not match the task/layout it is used with."""


def _group_identity(task: str | None, g: GroupLayout) -> dict:
    return ObservationLayout(task or "", (g,)).identity()["groups"][0]


def save_world_model(
    model: GRUWorldModel,
    path: str | os.PathLike,
    layout: ObservationLayout | GroupLayout,
    *,
    task: str | None = None,
    group: str | None = None,
    metadata: dict | None = None,
) -> None:
    """Write ``model`` for the layout's group (``group``, default the first) to ``path``.

    Args:
        model: the trained model; its blocks must be those of the group.
        path: the checkpoint file (parent folders are created).
        layout: the layout the model was trained with (an :class:`ObservationLayout` or a
            :class:`GroupLayout`); its identity is stored and compared on load.

    Keyword Args:
        task (str): a label for the checkpoint (default: the layout's ``task``; ``None`` for a
            bare ``GroupLayout``); only compared with ``load_world_model(..., task=...)``.
        group (str): the modelled group of an ``ObservationLayout`` (default: its first).
        metadata (dict): JSON-like values stored beside it (numbers, strings, lists, dicts), e.g.
            the training summary.
    """
    if isinstance(layout, str):
        raise TypeError(
            f"save_world_model(model, path, layout, *, task=None, ...) takes the layout object "
            f"third, got the string {layout!r}; pass get_layout({layout!r}) (or your own layout) "
            f"and the task label as task=."
        )
    g = resolve_group(layout, group)
    if task is None and isinstance(layout, ObservationLayout):
        task = layout.task
    if list(g.block_sizes) != list(model.block_sizes):
        raise WorldModelCheckpointError(
            f"the model's blocks {list(model.block_sizes)} do not match group {g.group!r} of the "
            f"layout ({list(g.block_sizes)})."
        )
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "task": task,
        "group": g.group,
        "layout": _group_identity(task, g),
        "config": model.config(),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "metadata": dict(metadata or {}),
    }
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    torch.save(payload, path)


def read_checkpoint(path: str | os.PathLike) -> dict:
    """The raw checkpoint dict (``weights_only=True``), with the format and version checked."""
    if os.path.isfile(path) and os.path.getsize(path) == 0:
        raise WorldModelCheckpointError(
            f"{path}: the file is empty (0 bytes): it was not written completely (an interrupted "
            "save, copy or download). Write it again with save_world_model or "
            "torchrl-delay-train-world-model."
        )
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as err:  # unpickling refused or a corrupt file
        raise WorldModelCheckpointError(
            f"{path}: not a readable world-model checkpoint ({type(err).__name__}: {err})."
        ) from err
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise WorldModelCheckpointError(
            f"{path}: not a world-model checkpoint (no format tag {FORMAT!r}); write one with "
            f"save_world_model or torchrl-delay-train-world-model."
        )
    version = ckpt.get("format_version")
    if version != FORMAT_VERSION:
        raise WorldModelCheckpointError(
            f"{path}: checkpoint format version {version!r}, this code reads version "
            f"{FORMAT_VERSION}. Retrain it (torchrl-delay-train-world-model), or load it with the "
            f"torchrl_delay version that wrote it."
        )
    return ckpt


def _compare_layout(path, ckpt: dict, g: GroupLayout) -> None:
    config = ckpt["config"]
    sizes = list(config["block_sizes"])
    if sizes != list(g.block_sizes):
        raise WorldModelCheckpointError(
            f"{path}: the model was trained on {len(sizes)} blocks of sizes {sizes} (K={len(sizes)}, "
            f"D={max(sizes)}) but group {g.group!r} of the layout has {g.n_blocks} blocks of sizes "
            f"{list(g.block_sizes)} (K={g.n_blocks}, D={max(g.block_sizes)}). Build the layout with "
            f"the options the model was trained with (get_layout(task, ...) for a registered task) "
            f"or retrain the model for this layout."
        )
    problems = identity_differences(ckpt["layout"], g)
    if problems:
        raise WorldModelCheckpointError(
            f"{path}: the layout differs from the one the model was trained with (checkpoint vs "
            f"yours): " + "; ".join(problems) + ". Pass the layout the model was trained with "
            "(same block order, features and frames), or retrain the model for this layout."
        )


#: Smallest normalisation scale a checkpoint may hold (the trainer floors scales far above it).
MIN_SCALE = 1e-6


def _check_state(path, state: dict, reference: dict | None = None) -> None:
    """Every stored tensor finite and of a dtype the model takes exactly (with ``reference``, the
    model's own state dict: see :func:`~torchrl_delay._utils.check_state_values`); normalisation
    scales positive and not vanishing; ``q >= 0``."""
    problems = check_state_values(state, reference)
    if problems:
        raise WorldModelCheckpointError(
            f"{path}: the stored weights cannot be used: " + "; ".join(problems) + ". The "
            "checkpoint is corrupt, its training diverged or it was written from another model. "
            "Retrain the world model."
        )
    for name in ("x_std", "delta_std", "context_std"):
        value = state.get(name)
        if value is not None and value.numel() and (value < MIN_SCALE).any():
            raise WorldModelCheckpointError(
                f"{path}: normalisation scale {name!r} has entries below {MIN_SCALE:g} "
                f"(min {float(value.min()):.3g}): inputs would be blown up by up to "
                f"{1 / max(float(value.min()), 1e-300):.3g}x. Retrain the world model."
            )
    q = state.get("q")
    if q is not None and (q < 0).any():
        raise WorldModelCheckpointError(
            f"{path}: the stored one-step error q has negative entries; retrain the world model."
        )


def load_world_model(
    path: str | os.PathLike,
    layout: ObservationLayout | GroupLayout | None = None,
    *,
    task: str | None = None,
) -> GRUWorldModel:
    """Load a :class:`GRUWorldModel` written by :func:`save_world_model`, in eval mode.

    Args:
        path: the checkpoint file.
        layout: the layout the model will be used with (an :class:`ObservationLayout`, whose group of
            the checkpoint's name is compared, or a :class:`GroupLayout`); any layout, registered or
            not. ``None``: no layout check, unless ``task`` is a registered task.

    Keyword Args:
        task (str): if given, must be the checkpoint's task label. With no ``layout``, a
            registered task's layout (``get_layout(task)``) is compared too.

    Raises:
        WorldModelCheckpointError: not a checkpoint (an empty or unreadable file included), another
            format version, another task label, other block dimensions or another layout, NaN or
            infinite weights, integer weights or a precision the model cannot hold exactly (the
            rules of :func:`~torchrl_delay.policies.load_policy`), or weights that do not fit the
            stored configuration; the message says what differs and how to fix it.
    """
    if isinstance(layout, str):
        raise TypeError(
            f"load_world_model(path, layout=None, *, task=None) takes a layout object second, got "
            f"the string {layout!r}; pass task={layout!r} (a label, and the registered layout) or "
            f"layout=get_layout({layout!r})."
        )
    ckpt = read_checkpoint(path)
    if task is not None and task != ckpt["task"]:
        raise WorldModelCheckpointError(
            f"{path}: this world model was saved for task {ckpt['task']!r}, not {task!r}. Pass the "
            f"checkpoint of {task!r}, train one (torchrl-delay-train-world-model task={task}), or "
            f"leave task out to check only the layout."
        )
    if layout is None and task is not None and task in available_layouts():
        layout = get_layout(task)
    if layout is not None:
        if isinstance(layout, ObservationLayout):
            names = [g.group for g in layout.groups]
            if ckpt["group"] not in names:
                raise WorldModelCheckpointError(
                    f"{path}: the model is for group {ckpt['group']!r}, the layout has groups {names}."
                )
            layout = layout[ckpt["group"]]
        _compare_layout(path, ckpt, layout)
    config = ckpt["config"]
    # a checkpoint without context_dim is a per-block model (no context buffers): context_dim 0
    context_dim = int(config.get("context_dim", 0))
    try:
        model = GRUWorldModel(
            config["block_sizes"],
            hidden_size=config["hidden_size"],
            num_layers=config["num_layers"],
            context_dim=context_dim,
            known_inputs=config.get("known_inputs"),  # absent: ("local",) for a context model
            joint=config.get("joint", False),  # absent: a per-block model
        )
    except (TypeError, ValueError) as err:
        raise WorldModelCheckpointError(
            f"{path}: the stored configuration {config} is not a valid GRUWorldModel ({err}); "
            "retrain the world model or write it again with save_world_model."
        ) from None
    state = dict(ckpt["state_dict"])
    _check_state(path, state, model.state_dict())
    if not context_dim:
        state.setdefault("context_mean", torch.zeros(0))
        state.setdefault("context_std", torch.ones(0))
    try:
        model.load_state_dict(state)
    except RuntimeError as err:
        raise WorldModelCheckpointError(
            f"{path}: the weights do not fit the stored configuration {config} ({err}). The "
            "configuration and the weights were written by different models: write the checkpoint "
            "again with save_world_model, or retrain the world model."
        ) from err
    model.metadata = ckpt.get("metadata", {})
    model.layout_identity = ckpt["layout"]
    return model.eval()
