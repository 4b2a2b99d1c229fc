"""The GRU world model: a residual recurrent transition model over streams.

One *stream* is one (environment, receiver, block): the block's features in absolute coordinates,
padded to ``D`` (the group's largest block). One network serves every block of a group: its input is
the normalised state and a one-hot of the block index, its output the normalised increment::

    x_next = x + Δ,   Δ = σ_Δ[k] ⊙ head(GRU([norm_k(x), onehot(k)], h)) + μ_Δ[k]

with per-block, per-feature input statistics ``(μ_x, σ_x)`` and increment statistics ``(μ_Δ, σ_Δ)``
(buffers ``[K, D]``, std floored at ``1e-6``; padded features have mean 0, std 1 and ``Δ = 0``).
``head`` is ``LayerNorm → Linear`` as in the authors' reference code.

With ``context_dim > 0`` the GRU also reads the normalised *receiver context* (the receiving agent's own
local features at the step's two stamps, see :mod:`torchrl_delay.filtering.models`), with its own
statistics ``(μ_c, σ_c)`` (buffers ``[context_dim]``): the input is ``[norm_k(x), onehot(k),
norm(c)]``. ``context_dim = 0`` (the default) is the paper's per-block model.

*Joint receiver model* (``joint=True``): one stream per (environment, receiver) whose state is the
receiver's whole communicated vector (``K = 1`` stream block, ``D = C``, every layout block in
layout order), so one step predicts every block from all of them (the coupling of MPE Tag's prey to
the predators, of Spread's agents to the landmarks). ``block_sizes`` stay the layout's (the filter
and the checkpoints check them); the internal statistics are ``[1, C]``. The same training code and
objectives apply, on data converted with ``rollout_to_streams(..., joint=True)``.

*Decision*: the recurrent core is one ``nn.GRU(batch_first=True)`` of ``num_layers`` layers. The
filter's per-step call is a length-1 sequence over all streams at once (one batched call per step,
whatever the number of streams); training runs the whole slice through cuDNN/oneDNN's fused loop.
Sequences that hold episode starts inside (``is_init`` after ``t = 0``) are cut at those starts and
packed into a padded batch of segments, each starting from a zero hidden state, so the result is the
same as running the episodes separately. The hidden state ``[num_layers, S, H]`` is handed to the
filter flattened as ``[S, num_layers * H]`` (its ``[S, H]`` contract).

*Decision*: the core is a plain ``nn.GRU``, not torchrl's ``GRUModule``, because the filter calls the
model on tensors through the :class:`~torchrl_delay.filtering.TransitionModel` interface
(``step(x, h, block)`` with the hidden state it keeps per stream) and needs the per-block
normalisation, one-hot and residual head around the cell, while ``GRUModule`` reads and writes its
own TensorDict keys and switches between step and sequence mode globally (``set_recurrent_mode``);
its episode-start handling in sequence mode is what the segment packing here does.
:meth:`as_tensordict_module` gives the TensorDict view for torchrl pipelines.

The Jacobian is the identity (:meth:`jacobian_diag` returns ``None``, the paper's choice), and
:meth:`process_noise` returns ``q``, the per-component one-step MSE in absolute units measured on
validation data at the end of training (:func:`~torchrl_delay.world_model.train_world_model`).

Example:
    >>> import torch
    >>> m = GRUWorldModel(block_sizes=(2, 1), hidden_size=8)
    >>> x = torch.zeros(3, 2); block = torch.tensor([0, 1, 0])
    >>> x_next, h = m.step(x, m.init_hidden(x), block)
    >>> x_next.shape, h.shape, x_next[1, 1].item()  # block 1 has one feature: the padding stays 0
    (torch.Size([3, 2]), torch.Size([3, 8]), 0.0)
    >>> m.forward_sequence(torch.zeros(3, 5, 2), block, torch.zeros(3, 5, dtype=torch.bool)).shape
    torch.Size([3, 5, 2])
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_delay._utils import check_bool, check_int
from torchrl_delay.filtering.models import KNOWN_INPUTS, TransitionModel

__all__ = ["STD_FLOOR", "GRUWorldModel", "pack_segments"]

#: Smallest standard deviation used to normalise a feature or an increment.
STD_FLOOR = 1e-6


def pack_segments(starts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, int, int]:
    """Cut a flat sequence ``[N]`` at ``starts`` (``starts[0]`` must be ``True``) into segments.

    Returns ``(seg, pos, n_seg, max_len)``: step ``i`` is position ``pos[i]`` of segment ``seg[i]``,
    so ``packed[seg, pos] = values`` fills a padded ``[n_seg, max_len, ...]`` batch.

    Example:
        >>> seg, pos, n, length = pack_segments(torch.tensor([True, False, True, False, False]))
        >>> seg.tolist(), pos.tolist(), n, length
        ([0, 0, 1, 1, 1], [0, 1, 0, 1, 2], 2, 3)
    """
    seg = starts.long().cumsum(0) - 1
    start_index = starts.nonzero().squeeze(-1)
    pos = torch.arange(starts.numel(), device=starts.device) - start_index[seg]
    return seg, pos, int(start_index.numel()), int(pos.max()) + 1


class GRUWorldModel(TransitionModel):
    """Residual GRU transition model shared by the blocks of one group (see the module docstring).

    Args:
        block_sizes: number of features of each block (``K`` blocks, ``D = max(block_sizes)``).
        hidden_size: GRU width ``H`` (default 64).
        num_layers: stacked GRU layers (default 1); the filter's hidden state is ``num_layers * H``.
        context_dim: width of the context (the known inputs), 0 for none (default).
        known_inputs: what the context holds, in order: ``("local",)`` (``2 L`` features, the
            default when ``context_dim > 0``), ``("action",)`` (the receiver's executed action) or
            ``("local", "action")``; see :mod:`torchrl_delay.filtering.models`.
        joint: one stream per receiver holding every block (see the module docstring).

    Buffers (saved in the state dict): ``x_mean``, ``x_std``, ``delta_mean``, ``delta_std``, ``q``
    (all ``[K, D]``), ``valid`` (``[K, D]`` bool, ``False`` on padding), ``context_mean`` and
    ``context_std`` (``[context_dim]``).
    """

    def __init__(
        self,
        block_sizes: Sequence[int],
        hidden_size: int = 64,
        num_layers: int = 1,
        context_dim: int = 0,
        known_inputs: Sequence[str] | None = None,
        joint: bool = False,
    ) -> None:
        super().__init__()
        if isinstance(block_sizes, (str, bytes)) or not hasattr(block_sizes, "__iter__"):
            raise TypeError(
                f"GRUWorldModel: block_sizes is a list of block sizes (layout.block_sizes), got "
                f"{block_sizes!r}."
            )
        sizes = [check_int(s, "block_sizes", "GRUWorldModel") for s in block_sizes]
        if not sizes or min(sizes) < 1:
            raise ValueError(f"block_sizes must be a non-empty list of sizes >= 1, got {sizes}.")
        for name, value, least in (
            ("hidden_size", hidden_size, 1),
            ("num_layers", num_layers, 1),
            ("context_dim", context_dim, 0),
        ):
            if check_int(value, name, "GRUWorldModel") < least:
                raise ValueError("hidden_size and num_layers must be >= 1, context_dim >= 0.")
        hidden_size, num_layers = int(hidden_size), int(num_layers)
        self.context_dim = int(context_dim)
        if isinstance(known_inputs, str):
            raise TypeError(
                f"GRUWorldModel: known_inputs is a sequence of names from {KNOWN_INPUTS}, got the "
                f"string {known_inputs!r}; pass known_inputs=({known_inputs!r},)."
            )
        parts = tuple(known_inputs) if known_inputs is not None else ()
        if len(set(parts)) != len(parts):
            raise ValueError(f"GRUWorldModel: known_inputs {list(parts)} names an input twice.")
        if not parts and self.context_dim:
            parts = ("local",)
        unknown = [p for p in parts if p not in KNOWN_INPUTS]
        if unknown or bool(parts) != bool(self.context_dim):
            raise ValueError(
                f"known_inputs {list(parts)} do not fit context_dim={self.context_dim}: give a "
                f"context width with known inputs from {KNOWN_INPUTS}, or neither."
            )
        self.known_inputs = parts
        self.block_sizes = tuple(sizes)
        self.joint = check_bool(joint, "joint", "GRUWorldModel")
        self.k, self.d = (1, sum(sizes)) if self.joint else (len(sizes), max(sizes))
        self.hidden_size, self.num_layers = int(hidden_size), int(num_layers)
        valid = torch.zeros(self.k, self.d, dtype=torch.bool)
        for k, s in enumerate([self.d] if self.joint else sizes):
            valid[k, :s] = True
        self.register_buffer("valid", valid)
        self.register_buffer("x_mean", torch.zeros(self.k, self.d))
        self.register_buffer("x_std", torch.ones(self.k, self.d))
        self.register_buffer("delta_mean", torch.zeros(self.k, self.d))
        self.register_buffer("delta_std", torch.ones(self.k, self.d))
        self.register_buffer("q", torch.zeros(self.k, self.d))
        self.register_buffer("context_mean", torch.zeros(self.context_dim))
        self.register_buffer("context_std", torch.ones(self.context_dim))
        self.gru = nn.GRU(
            self.d + self.k + self.context_dim, self.hidden_size, self.num_layers, batch_first=True
        )
        self.head = nn.Sequential(
            nn.LayerNorm(self.hidden_size), nn.Linear(self.hidden_size, self.d)
        )
        with torch.no_grad():  # start close to "the mean increment"
            self.head[-1].weight.mul_(0.1)
            self.head[-1].bias.zero_()

    # ------------------------------------------------------------------ configuration
    def config(self) -> dict:
        """The constructor arguments (stored in checkpoints)."""
        return {
            "block_sizes": list(self.block_sizes),
            "hidden_size": self.hidden_size,
            "num_layers": self.num_layers,
            "context_dim": self.context_dim,
            "known_inputs": list(self.known_inputs),
            "joint": self.joint,
        }

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """:meth:`torch.nn.Module.load_state_dict`, with a state dict of another configuration named.

        A state dict whose tensors have other shapes (a joint model's into a per-block one or the
        reverse, another hidden size, number of layers, context width or other blocks) raises a
        ``RuntimeError`` that says which setting differs and how to build a model that takes it,
        instead of torch's list of size mismatches.
        """
        own = self.state_dict()
        mismatched = [
            k
            for k, v in state_dict.items()
            if k in own and isinstance(v, torch.Tensor) and tuple(v.shape) != tuple(own[k].shape)
        ]
        layers = sum(1 for k in state_dict if k.startswith("gru.weight_ih_l"))
        if mismatched or (strict and layers and layers != self.num_layers):
            raise RuntimeError(self._describe_mismatch(state_dict, mismatched, layers))
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

    def _describe_mismatch(self, state_dict, mismatched: list[str], layers: int) -> str:
        """The settings of the model a state dict comes from, where they differ from this one's."""
        diffs = []
        valid = state_dict.get("valid")
        n, c = len(self.block_sizes), sum(self.block_sizes)
        if isinstance(valid, torch.Tensor) and valid.ndim == 2:
            k, d = valid.shape
            saved_joint = k == 1 and n > 1 and d == c
            saved_blocks = k == n and n > 1 and d == max(self.block_sizes)
            if saved_joint and not self.joint:
                diffs.append(
                    f"the state dict is of a joint model (one stream per receiver, statistics "
                    f"[1, {c}]) and this model is per-block (joint=False, [{self.k}, {self.d}]): "
                    "build it with joint=True"
                )
            elif saved_blocks and self.joint:
                diffs.append(
                    f"the state dict is of a per-block model (one stream per block, statistics "
                    f"[{k}, {d}]) and this model is joint (joint=True, [1, {c}]): build it with "
                    "joint=False"
                )
            elif (k, d) != (self.k, self.d):
                diffs.append(
                    f"block statistics [K, D]: state dict [{k}, {d}], model [{self.k}, {self.d}] "
                    f"(block_sizes {list(self.block_sizes)}, joint={self.joint}): build it with "
                    "the block sizes of the layout the state dict was trained for"
                )
        w_hh = state_dict.get("gru.weight_hh_l0")
        if isinstance(w_hh, torch.Tensor) and w_hh.ndim == 2 and w_hh.shape[1] != self.hidden_size:
            diffs.append(
                f"hidden_size: state dict {w_hh.shape[1]}, model {self.hidden_size}: build it with "
                f"hidden_size={w_hh.shape[1]}"
            )
        if layers and layers != self.num_layers:
            diffs.append(
                f"num_layers: state dict {layers}, model {self.num_layers}: build it with "
                f"num_layers={layers}"
            )
        ctx = state_dict.get("context_mean")
        if isinstance(ctx, torch.Tensor) and ctx.ndim == 1 and ctx.numel() != self.context_dim:
            diffs.append(
                f"context_dim: state dict {ctx.numel()}, model {self.context_dim}: build it with "
                f"context_dim={ctx.numel()} (and its known_inputs)"
            )
        if not diffs:
            own = self.state_dict()
            diffs = [
                f"{k}: state dict {list(state_dict[k].shape)}, model {list(own[k].shape)}"
                for k in mismatched
            ]
        return (
            "GRUWorldModel.load_state_dict: the state dict comes from a model of another "
            "configuration; " + "; ".join(diffs) + ". A checkpoint written by save_world_model "
            "stores its configuration: load it with load_world_model."
        )

    @property
    def hidden_dim(self) -> int:
        """Width of the filter-facing hidden state, ``num_layers * hidden_size``."""
        return self.num_layers * self.hidden_size

    @torch.no_grad()
    def set_normalization(
        self,
        x_mean: torch.Tensor,
        x_std: torch.Tensor,
        delta_mean: torch.Tensor,
        delta_std: torch.Tensor,
    ) -> None:
        """Set the input and increment statistics (``[K, D]`` each); std floored, padding neutral."""
        for name, value, neutral in (
            ("x_mean", x_mean, 0.0),
            ("x_std", x_std, 1.0),
            ("delta_mean", delta_mean, 0.0),
            ("delta_std", delta_std, 1.0),
        ):
            value = torch.as_tensor(value, dtype=torch.float32).to(self.valid.device)
            if value.shape != (self.k, self.d):
                raise ValueError(
                    f"{name} must be [K, D] = [{self.k}, {self.d}], got {value.shape}."
                )
            if name.endswith("std"):
                value = value.clamp_min(STD_FLOOR)
            getattr(self, name).copy_(
                torch.where(self.valid, value, torch.full_like(value, neutral))
            )

    @torch.no_grad()
    def set_context_normalization(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """Set the receiver context's statistics (``[context_dim]`` each; std floored)."""
        for name, value in (("context_mean", mean), ("context_std", std)):
            value = torch.as_tensor(value, dtype=torch.float32).to(self.valid.device)
            if value.shape != (self.context_dim,):
                raise ValueError(f"{name} must be [{self.context_dim}], got {tuple(value.shape)}.")
            if name.endswith("std"):
                value = value.clamp_min(STD_FLOOR)
            getattr(self, name).copy_(value)

    @torch.no_grad()
    def set_process_noise(self, q: torch.Tensor) -> None:
        """Store the per-component one-step MSE ``[K, D]`` (0 on padding)."""
        q = torch.as_tensor(q, dtype=torch.float32).to(self.valid.device)
        self.q.copy_(torch.where(self.valid, q.expand(self.k, self.d), torch.zeros_like(self.q)))

    # ------------------------------------------------------------------ normalisation
    def normalize_delta(self, delta: torch.Tensor, block: torch.Tensor) -> torch.Tensor:
        """Increment ``Δ`` (absolute units) → normalised units; ``block`` broadcasts over ``delta[..., :]``."""
        return (delta - self.delta_mean[block]) / self.delta_std[block]

    def _inputs(
        self, x: torch.Tensor, block: torch.Tensor, context: torch.Tensor | None = None
    ) -> torch.Tensor:
        z = (x - self.x_mean[block]) / self.x_std[block]
        z = torch.where(self.valid[block], z, torch.zeros_like(z))
        parts = [z, F.one_hot(block, self.k).to(z.dtype)]
        if self.context_dim:
            parts.append((self._check_context(context, x) - self.context_mean) / self.context_std)
        return torch.cat(parts, -1)

    def _check_context(self, context: torch.Tensor | None, x: torch.Tensor) -> torch.Tensor:
        if (
            context is None
            or context.shape[:-1] != x.shape[:-1]
            or (context.shape[-1] != self.context_dim)
        ):
            got = None if context is None else tuple(context.shape)
            raise ValueError(
                f"this world model reads a receiver context of {self.context_dim} features per "
                f"stream ([..., {self.context_dim}] beside x {tuple(x.shape)}), got {got}; the filter "
                "passes it from the group's local features."
            )
        return context

    def _delta(self, dn: torch.Tensor, block: torch.Tensor) -> torch.Tensor:
        delta = dn * self.delta_std[block] + self.delta_mean[block]
        return torch.where(self.valid[block], delta, torch.zeros_like(delta))

    # ------------------------------------------------------------------ filter interface
    def init_hidden(self, x0: torch.Tensor) -> torch.Tensor:
        return x0.new_zeros(*x0.shape[:-1], self.hidden_dim)

    def step(
        self,
        x: torch.Tensor,
        h: torch.Tensor,
        block: torch.Tensor,
        context: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One step for ``S`` streams: ``x`` ``[S, D]``, ``h`` ``[S, L*H]``, ``block`` ``[S]``
        (``context`` ``[S, context_dim]`` for a model with a receiver context).

        Without autograd (the filter's case) this runs :meth:`_step_fast`, a hand-written GRU step on
        the same weights; with autograd it runs ``nn.GRU`` (training and gradient checks).
        """
        if not torch.is_grad_enabled() and x.dim() == 2:
            return self._step_fast(x, h, block, context)
        s = x.shape[0]
        block = block.long()
        h0 = h.reshape(s, self.num_layers, self.hidden_size).transpose(0, 1).contiguous()
        out, hn = self.gru(self._inputs(x, block, context).unsqueeze(1), h0)
        dn = self.head(out.squeeze(1))
        return x + self._delta(dn, block), hn.transpose(0, 1).reshape(s, self.hidden_dim)

    # ------------------------------------------------------------------ inference fast path
    def prepare(self) -> None:
        """Validate the fast path's weight tables once for the steps of one control step."""
        self.__dict__["_fast_prepared"] = self._fast_tables()

    def release(self) -> None:
        self.__dict__["_fast_prepared"] = None

    def _fast_tables(self) -> dict:
        """Inference copies of the weights laid out for :meth:`_step_fast`, rebuilt when any parameter
        or buffer changes (tracked by tensor version counters, so training or ``load_state_dict`` in
        place invalidate it)."""
        ln, lin = self.head[0], self.head[1]
        tensors = (
            *self.gru._flat_weights,  # nn.GRU keeps this list current when a weight is re-assigned
            ln.weight,
            ln.bias,
            lin.weight,
            lin.bias,
            self.valid,
            self.x_mean,
            self.x_std,
            self.delta_mean,
            self.delta_std,
            self.context_mean,
            self.context_std,
        )
        key = tuple((t.data_ptr(), 0 if t.is_inference() else t._version) for t in tensors)
        cache = self.__dict__.get("_fast_cache")
        if cache is not None and cache["key"] == key:
            return cache
        L = self.num_layers
        with torch.inference_mode(False), torch.no_grad():
            g = self.gru
            w0 = g.weight_ih_l0  # [3H, D + K (+ U)]: features, the block one-hot, the context
            valid = self.valid.to(w0.dtype)
            scale = valid / self.x_std  # (x - mu) / sigma on valid features, 0 on padding
            shift = -self.x_mean * scale
            onehot = torch.eye(self.k, dtype=w0.dtype, device=w0.device)
            table = torch.cat(
                [scale, shift, self.delta_std * valid, self.delta_mean * valid, onehot], -1
            ).contiguous()  # [K, 4D + K]: one gather per step gives every per-block constant
            whh = torch.stack([getattr(g, f"weight_hh_l{i}").t() for i in range(L)]).contiguous()
            bhh = torch.stack([getattr(g, f"bias_hh_l{i}") for i in range(L)]).unsqueeze(1)
            if L == 1:  # one addmm, no batch dim
                whh, bhh = whh[0], bhh[0, 0]
            wih = [w0.t().contiguous()] + [
                getattr(g, f"weight_ih_l{i}").t().contiguous() for i in range(1, L)
            ]
            bih = [getattr(g, f"bias_ih_l{i}").detach() for i in range(L)]
            cache = {
                "key": key,
                "table": table,
                "whh": whh,  # [L, H, 3H]
                "bhh": bhh.contiguous(),  # [L, 1, 3H]
                "wih": wih,
                "bih": bih,
                "ln": (ln.weight.detach(), ln.bias.detach(), ln.eps),
                "head": (lin.weight.t().contiguous(), lin.bias.detach()),
                # the context's normalisation as one addcmul: c * scale + shift
                "context": (1 / self.context_std, -self.context_mean / self.context_std),
            }
        self.__dict__["_fast_cache"] = cache
        return cache

    def _step_fast(
        self,
        x: torch.Tensor,
        h: torch.Tensor,
        block: torch.Tensor,
        context: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The GRU step of :meth:`step`, written out for small batches (no autograd).

        *Decision*: ``nn.GRU`` on a length-1 sequence costs ~170 µs per call at batch 1 on a CPU core
        (oneDNN set-up dominates). Here one gather of a small ``[K, 4D + K]`` table gives every
        per-block constant (normalisation, increment statistics, the one-hot; a per-block bias of
        ``3H`` would be cheaper in ops but moves ``3H`` floats per stream), the recurrent products of
        all layers are one ``baddbmm`` (they only need the previous hidden state), and the gates are
        fused in place (``sigmoid_``, ``addcmul``, ``tanh_``, ``lerp``). Same maths as ``nn.GRU``
        (gate order r, z, n; ``h' = n + z (h - n)``), equal up to float rounding.
        """
        c = self.__dict__.get("_fast_prepared") or self._fast_tables()
        s, D, H, L = x.shape[0], self.d, self.hidden_size, self.num_layers
        tab = c["table"].index_select(0, block)
        scale, shift, dstd, dmean, onehot = tab.split((D, D, D, D, self.k), 1)
        if L == 1:
            hs = (h,)
            gh = (torch.addmm(c["bhh"], h, c["whh"]),)
        else:
            hs = h.view(s, L, H).unbind(1)
            gh = torch.baddbmm(c["bhh"], h.view(s, L, H).transpose(0, 1), c["whh"]).unbind(0)
        parts = [torch.addcmul(shift, x, scale), onehot]  # [norm(x), onehot(k)]
        if self.context_dim:
            c_scale, c_shift = c["context"]
            parts.append(torch.addcmul(c_shift, self._check_context(context, x), c_scale))
        inp = torch.cat(parts, 1)
        outs = []
        for layer in range(L):
            gi = torch.addmm(c["bih"][layer], inp, c["wih"][layer])
            i_rz, i_n = gi.split((2 * H, H), 1)
            h_rz, h_n = gh[layer].split((2 * H, H), 1)
            r, z = i_rz.add_(h_rz).sigmoid_().split((H, H), 1)
            inp = torch.lerp(torch.addcmul(i_n, r, h_n).tanh_(), hs[layer], z)
            outs.append(inp)
        w_ln, b_ln, eps = c["ln"]
        w_head, b_head = c["head"]
        dn = torch.addmm(b_head, F.layer_norm(inp, (H,), w_ln, b_ln, eps), w_head)
        x_next = torch.addcmul(dmean, dn, dstd).add_(x)
        return x_next, (outs[0] if L == 1 else torch.cat(outs, 1))

    def jacobian_diag(self, x, h, block):
        return None  # identity: the paper does not differentiate the GRU

    def process_noise(self) -> torch.Tensor:
        return self.q.clone()

    # ------------------------------------------------------------------ sequences
    def predict_normalized_delta(
        self,
        x: torch.Tensor,
        block: torch.Tensor,
        is_init: torch.Tensor | None = None,
        context: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Normalised increments ``[B, T, D]`` for teacher-forced sequences ``x`` ``[B, T, D]``.

        ``block`` is ``[B]`` or ``[B, T]`` (constant along a row); the hidden state starts at zero at
        ``t = 0`` and wherever ``is_init`` ``[B, T]`` (or ``[B, T, 1]``) is ``True``; ``context``
        ``[B, T, context_dim]`` for a model with a receiver context.
        """
        b, t, _ = x.shape
        block = block.long()
        if block.dim() == 1:
            block = block.unsqueeze(1).expand(b, t)
        inp = self._inputs(x, block, context)  # [B, T, D + K (+ U)]
        if is_init is not None and is_init.dim() == 3:
            is_init = is_init.squeeze(-1)
        if is_init is None or t < 2 or not bool(is_init[:, 1:].any()):
            out, _ = self.gru(inp)
            return self.head(out)
        # cut the rows at the episode starts and pack the segments: [n_seg, L_max, D + K]
        starts = is_init.bool().clone()
        starts[:, 0] = True
        seg, pos, n_seg, length = pack_segments(starts.reshape(-1))
        packed = inp.new_zeros(n_seg, length, inp.shape[-1])
        packed[seg, pos] = inp.reshape(b * t, -1)
        out, _ = self.gru(packed)  # causal: the zero padding at segment ends changes nothing before
        return self.head(out[seg, pos]).reshape(b, t, -1)

    def hidden_after(
        self, x: torch.Tensor, block: torch.Tensor, context: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Filter-format hidden state ``[B, L*H]`` after reading ``x`` ``[B, T, D]`` (and ``context``
        ``[B, T, context_dim]``) from a zero state."""
        b, t, _ = x.shape
        if t == 0:
            return x.new_zeros(b, self.hidden_dim)
        block = block.long()
        if block.dim() == 1:
            block = block.unsqueeze(1).expand(b, t)
        _, hn = self.gru(self._inputs(x, block, context))
        return hn.transpose(0, 1).reshape(b, self.hidden_dim)

    def forward_sequence(
        self,
        x: torch.Tensor,
        block: torch.Tensor,
        is_init: torch.Tensor | None = None,
        context: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Teacher-forced next-state predictions ``[B, T, D]`` (hidden reset where ``is_init``)."""
        block = block.long()
        bt = block.unsqueeze(1).expand(x.shape[:2]) if block.dim() == 1 else block
        return x + self._delta(self.predict_normalized_delta(x, block, is_init, context), bt)

    forward = forward_sequence

    def as_tensordict_module(
        self,
        in_keys: Sequence | None = None,
        out_key=("stream", "x_pred"),
    ) -> TensorDictModule:
        """A :class:`~tensordict.nn.TensorDictModule` running :meth:`forward_sequence` on ``[B, T]`` data.

        ``in_keys`` default: ``("stream", "x")``, ``("stream", "block")``, ``("stream", "is_init")``
        and, for a model with a receiver context, ``("stream", "context")``.

        Example:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> m = GRUWorldModel((2,), hidden_size=4).as_tensordict_module()
            >>> td = TensorDict({"stream": {"x": torch.zeros(2, 3, 2),
            ...     "block": torch.zeros(2, 3, dtype=torch.long),
            ...     "is_init": torch.zeros(2, 3, dtype=torch.bool)}}, [2, 3])
            >>> m(td)["stream", "x_pred"].shape
            torch.Size([2, 3, 2])
        """
        if in_keys is None:
            in_keys = [("stream", "x"), ("stream", "block"), ("stream", "is_init")]
            in_keys += [("stream", "context")] if self.context_dim else []
        return TensorDictModule(self, in_keys=list(in_keys), out_keys=[out_key])

    def extra_repr(self) -> str:
        extra = (
            f", context_dim={self.context_dim}, known_inputs={self.known_inputs}"
            if self.context_dim
            else ""
        )
        return f"block_sizes={self.block_sizes}{extra}" + (", joint=True" if self.joint else "")
