"""Training of the GRU world model on per-stream sequences (:mod:`torchrl_delay.world_model.data`).

* **Split** by trajectory: whole env-level episodes (``("stream", "env_episode")``, so every stream of
  one physical episode lands on the same side) go to validation with probability ``val_fraction``.
* **Normalisation** from the training split: ``x`` and ``Δ = x_next - x`` per block and feature.
* **Batches**: sub-trajectories of ``slice_len`` steps drawn by
  :class:`~torchrl.data.replay_buffers.SliceSampler` (``traj_key="episode"``,
  ``output_layout="batch_time"``, short episodes padded and masked). In torchrl 0.15 the sampler
  ORs a slice-start marker into the stored ``init_key`` entry (it only does so when the storage
  carries that entry, hence ``("stream", "is_init")`` in the data); the GRU starts from a zero hidden
  state at each slice start (and at every episode start, the paper's reset on termination).
* **Receiver context** (``context=True``, data from ``collect_streams(..., context=True)``): the model
  also reads ``("stream", "context")``, normalised with training-split statistics; every function here
  passes it along when the model has one.
* **Loss**: MSE of the normalised increment, ``mean((Δ̂ - Δ)/σ_Δ)²`` over valid (unpadded) features.
* **Normalised MSE** (the paper's convergence metric), per component ``(k, d)``::

      nMSE[k, d] = mean_t (x̂_{t+1} - x_{t+1})² / σ_Δ[k, d]²

  i.e. the MSE of the next-state prediction in normalised target units: the prediction error divided
  by the variance of the one-step *increment* (not of the state, whose variance would make any
  persistence model look perfect). A model predicting the mean increment scores ≈ 1; the reported
  figure is the mean over valid components, measured with teacher forcing over whole episodes (hidden
  state from each episode's start) on the training and the validation split after every epoch.
* **Early stopping** on the validation nMSE (``patience`` epochs without a relative improvement of
  ``min_delta``); the best epoch's weights are kept.
* **Process noise**: at the end ``q[k, d]``, the one-step MSE in absolute units on validation (teacher
  forcing, like :func:`~torchrl_delay.filtering.one_step_error`), is stored in the model.

Example:
    >>> import torch
    >>> from torchrl_delay.layouts import Block, GroupLayout, Segment
    >>> from torchrl_delay.world_model import (
    ...     WorldModelTrainConfig, make_stream_buffer, sequences_to_streams, train_world_model)
    >>> g = GroupLayout("agents", 1, 1, (Block("b", (Segment(0, 1),)),))
    >>> x = torch.cumsum(torch.rand(16, 21, 1), 1)  # random walks with positive steps
    >>> buffer = make_stream_buffer(sequences_to_streams(x, torch.zeros(16, dtype=torch.long)))
    >>> config = WorldModelTrainConfig(epochs=2, hidden_size=8, slice_len=10, seed=0)
    >>> model, history = train_world_model(buffer, g, config, progress=False)
    >>> len(history["val_nmse"]), model.process_noise().shape
    (2, torch.Size([1, 1]))
"""

from __future__ import annotations

import copy
import math
import time

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import SliceSampler
from torchrl.record.loggers.csv import CSVLogger
from tqdm.auto import tqdm

from torchrl_delay.filtering.streams import StreamLayout
from torchrl_delay.layouts.base import GroupLayout, ObservationLayout
from torchrl_delay.world_model.configs import WorldModelTrainConfig
from torchrl_delay.world_model.data import resolve_group
from torchrl_delay.world_model.model import GRUWorldModel, pack_segments

__all__ = [
    "WorldModelTrainConfig",
    "evaluate_world_model",
    "open_loop_by_block",
    "open_loop_error",
    "split_by_trajectory",
    "train_world_model",
]


#: The entries of per-stream transitions that training reads.
STREAM_KEYS = (
    ("stream", "x"),
    ("next", "stream", "x"),
    ("stream", "block"),
    ("stream", "is_init"),
    ("stream", "env_episode"),
    "episode",
)


def _all(buffer) -> TensorDictBase:
    return buffer[:] if not isinstance(buffer, TensorDictBase) else buffer


def split_by_trajectory(
    data: TensorDictBase, val_fraction: float, seed: int = 0, key=("stream", "env_episode")
) -> tuple[TensorDictBase, TensorDictBase]:
    """Split transitions into (train, validation) by whole trajectories (``key``), order preserved."""
    ids = data.get(key)
    unique = torch.unique(ids)
    gen = torch.Generator().manual_seed(seed)
    n_val = round(val_fraction * unique.numel())
    n_val = min(max(n_val, 1), unique.numel() - 1) if unique.numel() >= 2 else 0
    val_ids = unique[torch.randperm(unique.numel(), generator=gen)[:n_val]]
    is_val = torch.isin(ids, val_ids)
    return data[~is_val], data[is_val]


def _stats(data: TensorDictBase, k: int, d: int):
    x, xn = data["stream", "x"], data["next", "stream", "x"]
    block = data["stream", "block"]
    delta = xn - x
    out = []
    for v in (x, delta):
        mean, std = torch.zeros(k, d), torch.ones(k, d)
        for b in range(k):
            sel = v[block == b]
            if sel.shape[0] > 1:
                mean[b], std[b] = sel.mean(0), sel.std(0)
            elif sel.shape[0] == 1:
                mean[b] = sel[0]
        out += [mean, std]
    return out


def _context(model: GRUWorldModel, data: TensorDictBase) -> torch.Tensor | None:
    """The data's receiver context if the model reads one (a clear error if the data has none)."""
    if not model.context_dim:
        return None
    ctx = data.get(("stream", "context"), None)
    if ctx is None:
        raise ValueError(
            "the world model reads a receiver context but the data has no ('stream', 'context'): "
            "collect it with collect_streams(..., context=True)."
        )
    return ctx


@torch.no_grad()
def evaluate_world_model(model: GRUWorldModel, data: TensorDictBase) -> dict[str, torch.Tensor]:
    """Teacher-forced one-step errors over whole episodes: ``{"nmse": [K, D], "mse": [K, D]}``.

    ``nmse`` is in normalised target units (see the module docstring), ``mse`` in absolute units (the
    process noise ``Q``); both are 0 on padding and for blocks without data.
    """
    was_training = model.training
    model.eval()
    x, xn = data["stream", "x"], data["next", "stream", "x"]
    block = data["stream", "block"].long()
    init = data["stream", "is_init"].reshape(-1).bool()
    # one row, cut into its episodes by is_init (and by block changes, for safety)
    init = init.clone()
    init[1:] |= block[1:] != block[:-1]
    if x.shape[0] == 0:
        zeros = torch.zeros(model.k, model.d)
        return {"nmse": zeros, "mse": zeros.clone(), "count": torch.zeros(model.k)}
    ctx = _context(model, data)
    pred = model.forward_sequence(
        x.unsqueeze(0),
        block.unsqueeze(0),
        init.unsqueeze(0),
        None if ctx is None else ctx.unsqueeze(0),
    )[0]
    err = pred - xn
    nerr = err / model.delta_std[block]
    valid = model.valid[block]
    sq, nsq = torch.zeros(model.k, model.d), torch.zeros(model.k, model.d)
    count = torch.zeros(model.k)
    sq.index_add_(0, block, torch.where(valid, err**2, 0.0))
    nsq.index_add_(0, block, torch.where(valid, nerr**2, 0.0))
    count.index_add_(0, block, torch.ones_like(block, dtype=torch.float32))
    c = count.clamp_min(1).unsqueeze(-1)
    model.train(was_training)
    return {"nmse": nsq / c, "mse": sq / c, "count": count}


@torch.no_grad()
def open_loop_error(
    model: GRUWorldModel,
    data: TensorDictBase,
    horizon: int = 12,
    starts: tuple[int, ...] = (10, 40, 70),
) -> dict[str, torch.Tensor | float]:
    """Open-loop error after ``horizon`` steps, in absolute units: what a filter's rollout faces.

    For every episode long enough and every start ``t0`` in ``starts``, the hidden state reads the
    true states up to ``t0`` (teacher forcing, as the filter's predict-update cycle does), then the
    model rolls out ``horizon`` steps from the true ``x[t0]`` feeding back its own predictions.
    Returns ``{"mse": [K, D], "rmse": float}`` (``rmse`` over valid components, the unit of
    ``benchmarks/filter_rmse.py``; ``nan`` if no episode is long enough).
    """
    was_training = model.training
    model.eval()
    x, xn = data["stream", "x"], data["next", "stream", "x"]
    block = data["stream", "block"].long()
    init = data["stream", "is_init"].reshape(-1).bool().clone()
    ctx = _context(model, data)
    sq, count = torch.zeros(model.k, model.d), torch.zeros(model.k)
    if x.shape[0]:
        init[0] = True
        init[1:] |= block[1:] != block[:-1]
        seg, pos, n_seg, length = pack_segments(init)
        px = x.new_zeros(n_seg, length, model.d)
        pn = x.new_zeros(n_seg, length, model.d)
        px[seg, pos], pn[seg, pos] = x, xn
        pc = None
        if ctx is not None:
            pc = x.new_zeros(n_seg, length, model.context_dim)
            pc[seg, pos] = ctx
        blk = torch.zeros(n_seg, dtype=torch.long)
        blk[seg] = block
        lengths = torch.bincount(seg, minlength=n_seg)
        for t0 in starts:
            sel = lengths >= t0 + horizon
            if not bool(sel.any()):
                continue
            b = blk[sel]
            c = None if pc is None else pc[sel]
            h = model.hidden_after(px[sel, :t0], b, None if c is None else c[:, :t0])
            xs = px[sel, t0]
            for i in range(horizon):
                xs, h = model.step(xs, h, b, None if c is None else c[:, t0 + i])
            err = torch.where(model.valid[b], xs - pn[sel, t0 + horizon - 1], 0.0)
            sq.index_add_(0, b, err**2)
            count.index_add_(0, b, torch.ones_like(b, dtype=torch.float32))
    model.train(was_training)
    mse = sq / count.clamp_min(1).unsqueeze(-1)
    mask = model.valid & (count > 0).unsqueeze(-1)
    rmse = float(mse[mask].mean().sqrt()) if bool(mask.any()) else float("nan")
    return {"mse": mse, "rmse": rmse}


@torch.no_grad()
def open_loop_by_block(
    model: GRUWorldModel,
    data: TensorDictBase,
    layout: GroupLayout,
    horizon: int = 12,
) -> dict[str, float]:
    """Open-loop RMSE after ``horizon`` steps per layout block (absolute units), for per-block and
    joint models alike: :func:`open_loop_error`'s per-component MSE mapped back to the layout's
    blocks, the root of the mean over each block's features.

    Example:
        >>> from torchrl_delay.layouts import get_layout
        >>> from torchrl_delay.world_model import sequences_to_streams
        >>> g = get_layout("vmas/balance")["agents"]
        >>> data = sequences_to_streams(torch.zeros(4, 30, 6), torch.tensor([0, 1] * 2))
        >>> rmse = open_loop_by_block(GRUWorldModel(g.block_sizes, hidden_size=4), data, g, 5)
        >>> [b.name for b in g.blocks] == list(rmse)
        True
    """
    streams = StreamLayout(layout, joint=model.joint)
    mse = open_loop_error(model, data, horizon)["mse"]
    comm = streams.to_comm(mse.unsqueeze(0))[0]  # [C]
    return {
        block.name: float(comm[sl].mean().sqrt())
        for block, sl in zip(layout.blocks, layout.block_slices)
    }


def _mean_valid(value: torch.Tensor, model: GRUWorldModel, count: torch.Tensor) -> float:
    mask = model.valid & (count > 0).unsqueeze(-1)
    return float(value[mask].mean()) if bool(mask.any()) else float("nan")


def train_world_model(
    buffer,
    layout: ObservationLayout | GroupLayout,
    config: WorldModelTrainConfig | None = None,
    *,
    group: str | None = None,
    logger=None,
    log_dir: str | None = None,
    exp_name: str = "world_model",
    progress: bool = True,
    model: GRUWorldModel | None = None,
) -> tuple[GRUWorldModel, dict]:
    """Train a :class:`GRUWorldModel` on the stream transitions of ``buffer`` (see module docstring).

    Args:
        buffer: per-stream transitions: a replay buffer from
            :func:`~torchrl_delay.world_model.collect_streams` or
            :func:`~torchrl_delay.world_model.make_stream_buffer`, or the transitions as a
            TensorDict (:func:`~torchrl_delay.world_model.rollout_to_streams`).
        layout: the env's layout (an ``ObservationLayout`` or a ``GroupLayout``); ``group`` selects
            the group.
        config: the hyperparameters (:class:`WorldModelTrainConfig`; its defaults if ``None``).

    Keyword Args:
        group (str): the layout group to model (default: the first).
        logger: a torchrl logger (e.g. :class:`~torchrl.record.loggers.csv.CSVLogger`); if ``None``
            and ``log_dir`` is given, a ``CSVLogger(exp_name, log_dir)`` is created.
        progress (bool): show a tqdm bar over epochs.
        model (GRUWorldModel): continue training this model (its normalisation is kept) instead of
            a new one.

    Returns:
        ``(model, history)``: the best model (eval mode, ``q`` set) and a JSON-able dict with the
        per-epoch curves ``epoch`` (1, 2, ...), ``train_nmse``, ``val_nmse``,
        ``val_open_loop_rmse``, ``train_loss``, ``lr``, ``time_s``; ``best_epoch``, the 1-based
        number of the kept epoch (an entry of ``epoch``; its values are
        ``history[name][best_epoch - 1]``), ``best_val_nmse``, ``epochs_run``, ``stopped_early``,
        per-component ``val_nmse_components`` and ``q``, and ``val_open_loop_rmse_blocks`` (the
        open-loop RMSE at ``open_loop_horizon`` per layout block, :func:`open_loop_by_block`).

    Raises:
        KeyError: the data are not per-stream transitions (no ``("stream", "x")``, ...): the
            message says to build them with :func:`~torchrl_delay.world_model.rollout_to_streams`
            and :func:`~torchrl_delay.world_model.make_stream_buffer`.

    *Decision*: ``best_epoch`` counts from 1, as ``epoch`` and the logger's steps do, because the
    number is shown to people (summaries, plots, ``*_curves.json``).
    """
    cfg = WorldModelTrainConfig() if config is None else config
    hidden_size, num_layers, context = cfg.hidden_size, cfg.num_layers, cfg.context
    actions, joint = cfg.actions, cfg.joint
    epochs, slice_len, num_slices = cfg.epochs, cfg.slice_len, cfg.num_slices
    lr, weight_decay, grad_clip = cfg.lr, cfg.weight_decay, cfg.grad_clip
    val_fraction, patience, min_delta = cfg.val_fraction, cfg.patience, cfg.min_delta
    steps_per_epoch, select_on, seed = cfg.steps_per_epoch, cfg.select_on, cfg.seed
    open_loop_steps, open_loop_weight = cfg.open_loop_steps, cfg.open_loop_weight
    open_loop_horizon = cfg.open_loop_horizon

    g = resolve_group(layout, group)
    data = _all(buffer)
    if data.shape[0] == 0:
        raise ValueError("the buffer holds no transitions.")
    missing = [k for k in STREAM_KEYS if k not in data.keys(True)]
    if missing:
        raise KeyError(
            f"the data has no {missing[0]!r}: train_world_model takes per-stream transitions, not "
            f"an env's own transitions. Convert a rollout, collector batches or a replay buffer's "
            f"content with rollout_to_streams(td, layout) and put them in make_stream_buffer(...), "
            f"or collect them with collect_streams(env, policy, layout=layout)."
        )
    torch.manual_seed(seed)
    sizes = g.block_sizes
    fresh = model is None
    context_dim = 0
    known = ("local",) * bool(context) + ("action",) * bool(actions)
    if known:
        if ("stream", "context") not in data.keys(True):
            raise ValueError(
                f"context/actions need ('stream', 'context') in the data: collect it with "
                f"collect_streams(..., context={bool(context)}, actions={bool(actions)})."
            )
        context_dim = data["stream", "context"].shape[-1]
        local = 2 * g.local_index.numel() if context else 0
        if (actions and context_dim <= local) or (not actions and context_dim != local):
            raise ValueError(
                f"the data's context has {context_dim} features, which does not fit known inputs "
                f"{list(known)} (2 L = {2 * g.local_index.numel()} local features); collect the "
                "data with the same context and actions flags as the training config."
            )
    if model is None:
        model = GRUWorldModel(
            sizes,
            hidden_size=hidden_size,
            num_layers=num_layers,
            context_dim=context_dim,
            known_inputs=known,
            joint=joint,
        )
    elif list(model.block_sizes) != list(sizes):
        raise ValueError(f"model blocks {model.block_sizes} do not match the layout's {sizes}.")
    d = data["stream", "x"].shape[-1]
    if d != model.d:
        kind = "joint (one per receiver)" if model.joint else "per-block"
        raise ValueError(
            f"data has D = {d} features per stream, the model's {kind} streams need {model.d}: "
            f"collect the data with joint={model.joint} (collect_streams / rollout_to_streams)."
        )
    train_td, val_td = split_by_trajectory(data, val_fraction, seed)
    if train_td.shape[0] == 0:
        raise ValueError("no training data after the split: collect more episodes.")
    if fresh:
        model.set_normalization(*_stats(train_td, model.k, model.d))
        if model.context_dim:
            ctx = train_td["stream", "context"]
            model.set_context_normalization(ctx.mean(0), ctx.std(0))
    eval_val = val_td if val_td.shape[0] else train_td
    if logger is None and log_dir is not None:
        logger = CSVLogger(exp_name=exp_name, log_dir=log_dir)

    sampler = SliceSampler(
        slice_len=slice_len,
        traj_key="episode",
        strict_length=False,
        output_layout="batch_time",
        init_key=("stream", "is_init"),
        cache_values=True,
    )
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(train_td.shape[0]),
        sampler=sampler,
        batch_size=num_slices * slice_len,
    )
    rb.extend(train_td)
    if steps_per_epoch is None:
        steps_per_epoch = max(1, math.ceil(train_td.shape[0] / (num_slices * slice_len)))
    opt = torch.optim.Adam(model.parameters(), lr=lr, weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(
        opt, T_max=epochs * steps_per_epoch, eta_min=lr * 0.05
    )
    history: dict = {
        "epoch": [],
        "train_nmse": [],
        "val_nmse": [],
        "val_open_loop_rmse": [],
        "train_loss": [],
        "lr": [],
        "time_s": [],
        "n_train": int(train_td.shape[0]),
        "n_val": int(val_td.shape[0]),
        "config": {
            **model.config(),
            "epochs": epochs,
            "slice_len": slice_len,
            "num_slices": num_slices,
            "lr": lr,
            "steps_per_epoch": steps_per_epoch,
            "val_fraction": val_fraction,
            "patience": patience,
            "open_loop_steps": open_loop_steps,
            "open_loop_weight": open_loop_weight,
            "open_loop_horizon": open_loop_horizon,
            "select_on": select_on,
            "seed": seed,
        },
    }
    best, best_state, best_epoch, bad_epochs = math.inf, None, 0, 0
    start = time.perf_counter()
    bar = tqdm(range(1, epochs + 1), disable=not progress, desc="world model", unit="epoch")
    for epoch in bar:
        model.train()
        total, batches = 0.0, 0
        for _ in range(steps_per_epoch):
            s = rb.sample()
            loss = _loss(model, s, open_loop_steps, open_loop_weight)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if grad_clip:
                torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
            opt.step()
            sched.step()
            total += loss.item()
            batches += 1
        tr = evaluate_world_model(model, train_td)
        va = evaluate_world_model(model, eval_val)
        train_nmse = _mean_valid(tr["nmse"], model, tr["count"])
        val_nmse = _mean_valid(va["nmse"], model, va["count"])
        val_ol = open_loop_error(model, eval_val, open_loop_horizon)["rmse"]
        elapsed = time.perf_counter() - start
        for name, value in (
            ("epoch", epoch),
            ("train_nmse", train_nmse),
            ("val_nmse", val_nmse),
            ("val_open_loop_rmse", val_ol),
            ("train_loss", total / batches),
            ("lr", sched.get_last_lr()[0]),
            ("time_s", elapsed),
        ):
            history[name].append(value)
            if logger is not None and name != "epoch":
                logger.log_scalar(name, value, step=epoch)
        bar.set_postfix(train=f"{train_nmse:.4f}", val=f"{val_nmse:.4f}", open_loop=f"{val_ol:.4f}")
        score = val_nmse if select_on == "one_step" else val_ol
        if score < best * (1 - min_delta):
            best, best_epoch, bad_epochs = score, epoch, 0
            best_state = copy.deepcopy(model.state_dict())
        else:
            bad_epochs += 1
            if bad_epochs >= patience:
                break
    bar.close()
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    final = evaluate_world_model(model, eval_val)
    model.set_process_noise(final["mse"])
    history.update(
        best_epoch=best_epoch,
        best_val_nmse=history["val_nmse"][best_epoch - 1] if best_epoch else math.nan,
        best_val_open_loop_rmse=history["val_open_loop_rmse"][best_epoch - 1]
        if best_epoch
        else math.nan,
        epochs_run=len(history["epoch"]),
        stopped_early=len(history["epoch"]) < epochs,
        wall_time_s=time.perf_counter() - start,
        val_nmse_components=final["nmse"].tolist(),
        val_open_loop_rmse_blocks=open_loop_by_block(model, eval_val, g, open_loop_horizon),
        q=model.q.tolist(),
    )
    if logger is not None:
        logger.log_scalar("best_val_nmse", history["best_val_nmse"], step=best_epoch)
    return model, history


def _loss(
    model: GRUWorldModel, s: TensorDictBase, open_loop_steps: int = 0, open_loop_weight: float = 1.0
) -> torch.Tensor:
    """Masked MSE of the normalised increment on a ``[B, T]`` batch of slices (+ open-loop term)."""
    x, xn = s["stream", "x"], s["next", "stream", "x"]
    block = s["stream", "block"].long()
    is_init = s.get(("stream", "is_init"), None)
    ctx = _context(model, s)
    dn = model.predict_normalized_delta(x, block, is_init, ctx)
    target = model.normalize_delta(xn - x, block)
    weight = model.valid[block].to(x.dtype)
    mask = s.get(("collector", "mask"), None)
    if mask is not None:
        weight = weight * mask.reshape(*mask.shape[:2], 1).to(x.dtype)
    loss = ((dn - target) ** 2 * weight).sum() / weight.sum().clamp_min(1.0)
    if open_loop_steps:
        # slices never cross episodes: is_init only at t = 0, so the prefix is one sequence
        t0 = x.shape[1] - open_loop_steps
        b = block[:, 0]
        h = model.hidden_after(x[:, :t0], b, None if ctx is None else ctx[:, :t0])
        xs, ol, wsum = x[:, t0], x.new_zeros(()), x.new_zeros(())
        for k in range(open_loop_steps):
            xs, h = model.step(xs, h, b, None if ctx is None else ctx[:, t0 + k])
            err = (xs - xn[:, t0 + k]) / (model.delta_std[b] * (k + 1))
            w = weight[:, t0 + k]
            ol = ol + (err**2 * w).sum()
            wsum = wsum + w.sum()
        loss = loss + open_loop_weight * ol / wsum.clamp_min(1.0)
    return loss
