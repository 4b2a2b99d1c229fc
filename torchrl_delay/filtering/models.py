"""Transition models of the belief filter: one interface, batched over streams.

A transition model advances the state ``x`` (one block's features, absolute frame, ``[S, D]`` for
``S`` streams) by one control step: ``(x_next, h_next) = model.step(x, h, block)``, where ``h`` is the
model's own recurrent state ``[S, H]`` (``H = 0`` for a memoryless model) and ``block`` ``[S]`` the block
index of each stream (a learned model may condition on it). The filter propagates the covariance with
the model's diagonal Jacobian, the identity by default (the paper's choice, no Jacobian of a GRU).

*Receiver context* (``context_dim > 0``): a model may also read ``context`` ``[S, context_dim]``, the
receiving agent's own local features (the part of its observation that is never delayed, in layout
order: ``GroupLayout.local_index``) at the step's source and target stamps, ``[local(s - 1),
local(s)]``, so ``context_dim = 2 L``. Both are known to the receiver whenever the filter steps to a
stamp ``s <= now``, so the roll-out stays causal. *Decision*: a block's own history cannot show what
drives it when it reacts to the receiver (MPE Tag's prey flees from the predators: its per-block world
model has one of the worst open-loop errors of the tasks); the receiver's own trajectory is the one piece
of that cause which is never delayed. Models without it (``context_dim = 0``, all models here) are
called with ``context=None``.

*Known inputs*: the context is one mechanism for everything the receiver knows when it steps to a
stamp ``s <= now``; a model lists what it reads in :attr:`TransitionModel.known_inputs`, and the
context is their concatenation in this order:

* ``"local"``: the receiver's local features ``[local(s - 1), local(s)]`` (``2 L``);
* ``"action"``: the receiver's own executed action between ``s - 1`` and ``s``
  (:func:`encode_action`: continuous actions as they are, a categorical index one-hot), ``A_dim``
  features. For a delayed *own* sensor this is what moves the state between the stale packet and now
  (the Smith-predictor structure); the filter keeps it in its ring, so a re-walk from an old stamp
  sees the actions of that stamp.

A model with ``context_dim > 0`` and no ``known_inputs`` of its own reads ``("local",)``.

*Joint receiver models* (:attr:`TransitionModel.joint`): a per-block model predicts each block
from its own history; when blocks are coupled (MPE Tag's prey flees from the predators, which are
other blocks of the same receiver) nothing in one block's stream says where it goes. A joint model's
stream is one (environment, receiver): ``x`` ``[S, C]`` is the receiver's whole communicated vector
(every block, absolute frame, layout order), ``block`` is 0, and one step predicts every block from
all of them. *Decision*: a flag on the one interface, not a sibling class, because the filter's
recursion is the same (elementwise Kalman on a diagonal covariance): only the streams differ, and
each block's packet updates only that block's features at its own stamp. Models without their own
notion of blocks (:class:`ZeroOrderHold`, :class:`DampedKinematic`) work either way.

* :class:`ZeroOrderHold`: ``x_next = x`` (what the stale view does, with a covariance).
* :class:`DampedKinematic`: the paper's "naive Kalman": ``x_next = x + γ (x - x_prev)``, the velocity
  taken from the model's previous input (its hidden state), damped by ``γ`` per step.
* :class:`DiagonalLinear`: ``x_next = a ⊙ x + b`` with a known diagonal Jacobian ``a`` (known dynamics).
* The GRU world model (:mod:`torchrl_delay.world_model`) implements the same interface.

Example:
    >>> import torch
    >>> m = DampedKinematic(damping=1.0)
    >>> x = torch.tensor([[1.0, 2.0]]); h = m.init_hidden(torch.tensor([[0.0, 1.0]]))
    >>> m.step(x, h, torch.zeros(1, dtype=torch.long))[0]  # constant velocity (1, 1)
    tensor([[2., 3.]])
"""

from __future__ import annotations

import itertools

import torch
from torch import nn

__all__ = [
    "KNOWN_INPUTS",
    "DampedKinematic",
    "DiagonalLinear",
    "DtypeCast",
    "TransitionModel",
    "ZeroOrderHold",
    "action_classes",
    "encode_action",
    "executed_actions",
    "known_inputs_of",
    "model_dtype",
]


class TransitionModel(nn.Module):
    """Interface of the filter's transition models (see the module docstring)."""

    #: Width of the context the model reads (see the module docstring); 0: none.
    context_dim: int = 0
    #: What the context holds, in order (``"local"``, ``"action"``); empty: the model reads none.
    known_inputs: tuple[str, ...] = ()
    #: ``True``: one stream per receiver holding every block (``x`` ``[S, C]``); ``False``: one
    #: stream per block (see the module docstring).
    joint: bool = False
    #: The group layout a learned model was trained for (``ObservationLayout.identity()`` of its
    #: group, set by the world-model checkpoint loader); the filter refuses another layout. ``None``:
    #: a model that works on any layout (the models of this module).
    layout_identity: dict | None = None

    def init_hidden(self, x0: torch.Tensor) -> torch.Tensor:
        """Recurrent state ``[S, H]`` at an episode start, given the first state ``x0`` ``[S, D]``.

        The default is an empty state (``H = 0``); its width is whatever this returns.
        """
        return x0.new_zeros(*x0.shape[:-1], 0)

    def step(
        self,
        x: torch.Tensor,
        h: torch.Tensor,
        block: torch.Tensor,
        context: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(x_next, h_next)``; ``context`` ``[S, context_dim]`` when ``context_dim > 0``, else None."""
        raise NotImplementedError

    def prepare(self) -> None:
        """Called by the filter before the model steps of one control step (and :meth:`release`
        after): a model may validate per-call caches here once instead of at every step."""

    def release(self) -> None:
        """End of the model steps of one control step (see :meth:`prepare`)."""

    def jacobian_diag(
        self, x: torch.Tensor, h: torch.Tensor, block: torch.Tensor
    ) -> torch.Tensor | None:
        """Diagonal of ``∂x_next/∂x`` ``[S, D]``, or ``None`` for the identity (the default)."""
        return None

    def process_noise(self) -> torch.Tensor | None:
        """Per-block, per-feature process noise ``Q`` ``[K, D]`` if the model knows it (a world model's
        one-step error), else ``None`` (the filter then needs ``process_noise=``)."""
        return None


KNOWN_INPUTS = ("local", "action")


def known_inputs_of(model) -> tuple[str, ...]:
    """The known inputs a model reads (``("local",)`` for a context model that does not say)."""
    parts = tuple(getattr(model, "known_inputs", ()) or ())
    if not parts and int(getattr(model, "context_dim", 0)):
        return ("local",)
    unknown = [p for p in parts if p not in KNOWN_INPUTS]
    if unknown:
        raise ValueError(f"unknown known inputs {unknown}; choose from {KNOWN_INPUTS}.")
    return parts


def action_classes(spec) -> int | None:
    """The number of classes of a categorical (integer) action spec, ``None`` for other actions
    (continuous, one-hot, boolean), which :func:`encode_action` uses as they are."""
    if spec.dtype.is_floating_point or spec.dtype == torch.bool:
        return None
    n = getattr(getattr(spec, "space", None), "n", None)
    if n is None:
        raise ValueError(f"an integer action spec without a number of classes: {spec}.")
    return int(n)


def encode_action(action: torch.Tensor, classes: int | None = None) -> torch.Tensor:
    """An executed action as model input features ``[..., A_dim]`` (float).

    Continuous or one-hot actions (floating point, ``[..., D]``) are used as they are; a categorical
    index (integer, ``[...]`` or ``[..., 1]``) becomes a one-hot of ``classes`` features; a boolean
    one-hot becomes float.

    Example:
        >>> encode_action(torch.tensor([[2], [0]]), classes=3)
        tensor([[0., 0., 1.],
                [1., 0., 0.]])
    """
    if action.dtype == torch.bool:
        return action.float()
    if action.is_floating_point():
        return action.float()
    if classes is None:
        raise ValueError(
            "a categorical (integer) action needs its number of classes to be one-hot encoded."
        )
    index = action.squeeze(-1) if action.dim() and action.shape[-1] == 1 else action
    return torch.nn.functional.one_hot(index.long(), classes).float()


def executed_actions(td, g, classes: int | None = None) -> torch.Tensor:
    """The actions executed at each transition of a TorchRL rollout ``td`` for group ``g``
    (``executed_action`` of an ``ActionDelay``, else the commanded ``action``), encoded as model
    inputs (:func:`encode_action`)."""
    group = () if g.group is None else (g.group,)
    executed = ("next", *group, "executed_action")
    key = executed if executed in td.keys(True) else (*group, "action")
    action = td.get(key, None)
    if action is None:
        raise KeyError(
            f"the data holds no executed actions {g.key('action')!r} (a torchrl rollout or "
            "collector batch holds them)."
        )
    return encode_action(action, classes)


def model_dtype(model: TransitionModel) -> torch.dtype | None:
    """The floating dtype a model computes in (its first floating parameter or buffer), or ``None``
    for a model with no floating tensors (it works in any dtype)."""
    # lazily: the first floating tensor ends the walk (the filter asks at every step)
    for tensor in itertools.chain(model.parameters(), model.buffers()):
        if tensor.is_floating_point():
            return tensor.dtype
    return None


class DtypeCast(TransitionModel):
    """Run ``model`` in its own dtype on states of another (e.g. a float32 GRU in a float64 env).

    Inputs are cast to the model's dtype and results back to the caller's, so the filter's state
    keeps the observation's dtype. The belief filter wraps a model in it when the dtypes differ.

    Example:
        >>> lin = DiagonalLinear(torch.full((1, 2), 0.5))
        >>> x = torch.ones(3, 2, dtype=torch.float64)
        >>> y, _ = DtypeCast(lin).step(x, x[:, :0], torch.zeros(3, dtype=torch.long))
        >>> y.dtype, y[0].tolist()
        (torch.float64, [0.5, 0.5])
    """

    def __init__(self, model: TransitionModel) -> None:
        super().__init__()
        self.model = model
        self.dtype = model_dtype(model)
        self.context_dim = model.context_dim
        self.known_inputs = known_inputs_of(model)
        self.layout_identity = model.layout_identity
        self.joint = model.joint

    def _in(self, x: torch.Tensor | None) -> torch.Tensor | None:
        return None if x is None or self.dtype is None else x.to(self.dtype)

    def init_hidden(self, x0):
        return self.model.init_hidden(self._in(x0)).to(x0.dtype)

    def step(self, x, h, block, context=None):
        x_next, h_next = self.model.step(self._in(x), self._in(h), block, self._in(context))
        return x_next.to(x.dtype), h_next.to(h.dtype)

    def prepare(self) -> None:
        self.model.prepare()

    def release(self) -> None:
        self.model.release()

    def jacobian_diag(self, x, h, block):
        jac = self.model.jacobian_diag(self._in(x), self._in(h), block)
        return None if jac is None else jac.to(x.dtype)

    def process_noise(self):
        return self.model.process_noise()


class ZeroOrderHold(TransitionModel):
    """The state does not change between packets; the covariance still grows by ``Q`` per step."""

    def step(self, x, h, block, context=None):
        return x, h


class DampedKinematic(TransitionModel):
    """First-order kinematic extrapolation with damping: ``v = x - x_prev``, ``x_next = x + γ v``.

    The hidden state is the previous input, so the velocity is the difference of consecutive
    estimates (at an episode start the velocity is zero). With ``γ = 1`` a constant-velocity signal is
    extrapolated exactly; ``γ < 1`` makes open-loop predictions slow down (safer during outages).
    """

    def __init__(self, damping: float = 0.9) -> None:
        super().__init__()
        if not isinstance(damping, (int, float)) or not 0.0 <= damping <= 1.0:
            raise ValueError(f"damping must be in [0, 1], got {damping}.")
        self.damping = float(damping)

    def init_hidden(self, x0):
        return x0.clone()

    def step(self, x, h, block, context=None):
        return x + self.damping * (x - h), x

    def jacobian_diag(self, x, h, block):
        # d/dx [x + γ (x - h)] = 1 + γ; the paper's naive filter keeps the identity, so do we.
        return None

    def extra_repr(self) -> str:
        return f"damping={self.damping}"


class DiagonalLinear(TransitionModel):
    """Known linear dynamics per block and feature: ``x_next = a ⊙ x + b`` (``a``, ``b``: ``[K, D]``)."""

    def __init__(self, a: torch.Tensor, b: torch.Tensor | None = None) -> None:
        super().__init__()
        a = torch.as_tensor(a, dtype=torch.float32)
        b = torch.zeros_like(a) if b is None else torch.as_tensor(b, dtype=torch.float32)
        if a.ndim != 2 or b.shape != a.shape:
            raise ValueError(
                f"DiagonalLinear needs a and b of shape [K, D], got {tuple(a.shape)} and "
                f"{tuple(b.shape)}."
            )
        if not (torch.isfinite(a).all() and torch.isfinite(b).all()):
            raise ValueError("DiagonalLinear: a and b must be finite.")
        self.register_buffer("a", a)
        self.register_buffer("b", b)

    def step(self, x, h, block, context=None):
        return self.a[block] * x + self.b[block], h

    def jacobian_diag(self, x, h, block):
        return self.a[block].expand_as(x)
