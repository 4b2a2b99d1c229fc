"""Declarative observation layouts: which features are local and which travel as delayed packets.

A *layout* tells the delay channel and the belief filter how one agent group's observation vector is
built. Every feature is either

* **local**: measured by the receiver itself and always current (own position, own velocity), or
* part of a **communicated block**: a group of features that reaches the receiver as one timestamped
  packet stream. A block has a *source* (``"agent:<name>"`` for another agent's state,
  ``"entity:<name>"`` for an object that is sensed remotely, ``"self"`` for the agent's own delayed
  sensor) and is made of one or more contiguous :class:`Segment` s, each in its own *frame*:

  - :attr:`Frame.ABSOLUTE`: the observation holds the value ``x`` itself;
  - :attr:`Frame.RELATIVE`: the observation holds ``sign * (x - anchor)`` where ``anchor`` is the
    receiver's own (local) position features. ``sign=+1`` is MPE's ``entity - self``, ``sign=-1`` is
    VMAS' ``self - entity``.

Packets are carried in *absolute* coordinates (:meth:`GroupLayout.to_absolute`): a relative feature
observed at time ``s`` is converted with the receiver's own position at ``s``, which the receiver knows.
A filter estimate of the *current* absolute value is converted back with the *current* own position
(:meth:`GroupLayout.from_absolute`). The communicated features of one group, in absolute coordinates and
in block order, form the group's *communicated vector* of size ``C``.

Example:
    >>> import torch
    >>> from torchrl_delay.layouts import Block, GroupLayout, Segment
    >>> layout = GroupLayout(
    ...     group="agents", obs_dim=6, n_agents=2,
    ...     local=("own_pos", 0, 2),
    ...     blocks=(
    ...         Block("landmark", (Segment(2, 2, anchor=0),), source="entity:landmark"),
    ...         Block("mate_vel", (Segment(4, 2),), source=("agent:agent_1", "agent:agent_0")),
    ...     ),
    ... )
    >>> obs = torch.tensor([[1.0, 1.0, 2.0, 3.0, 0.5, 0.5]])  # own pos (1, 1), landmark at (3, 4)
    >>> layout.to_absolute(obs)
    tensor([[3.0000, 4.0000, 0.5000, 0.5000]])
    >>> moved = torch.tensor([[2.0, 2.0, 0.0, 0.0, 0.0, 0.0]])  # we moved to (2, 2)
    >>> layout.from_absolute(layout.to_absolute(obs), moved)
    tensor([[2.0000, 2.0000, 1.0000, 2.0000, 0.5000, 0.5000]])
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import TYPE_CHECKING

import torch

from torchrl_delay._utils import check_int

if TYPE_CHECKING:  # annotations only: a layout is built and read without importing torchrl
    from tensordict.utils import NestedKey
    from torchrl.data import Composite, TensorSpec

__all__ = [
    "Block",
    "Frame",
    "GroupLayout",
    "LayoutError",
    "ObservationLayout",
    "Segment",
    "identity_differences",
]


class LayoutError(ValueError):
    """A layout is inconsistent, or does not match the environment it is applied to."""


class Frame(str, Enum):
    """Coordinate frame of a block segment in the observation."""

    ABSOLUTE = "absolute"
    RELATIVE = "relative"


@dataclass(frozen=True)
class Segment:
    """A contiguous run of features ``obs[start:start + size]`` inside one block.

    Args:
        start: index of the first feature in the observation vector.
        size: number of features.
        anchor: for a relative segment, the index of the first of the receiver's own position
            features (``size`` of them, all local). ``None`` makes the segment absolute.
        sign: ``+1`` if the observation holds ``x - anchor``, ``-1`` if it holds ``anchor - x``.
        period: for a circular (angle) feature, its period (``math.pi`` for VMAS' ``rot % pi``): a
            filter then wraps innovations and errors to ``(-period/2, period/2]`` and returns estimates
            in ``[0, period)``. ``None`` for ordinary features. Only for absolute segments.
    """

    start: int
    size: int
    anchor: int | None = None
    sign: int = 1
    period: float | None = None

    def __post_init__(self) -> None:
        where = f"Segment(start={self.start!r}, size={self.size!r})"
        for name in ("start", "size", "anchor", "sign"):
            value = getattr(self, name)
            if value is not None or name != "anchor":
                object.__setattr__(self, name, check_int(value, name, where, error=LayoutError))
        if self.period is not None:
            try:
                period = float(self.period)
            except (TypeError, ValueError):
                period = math.nan
            if not math.isfinite(period) or period <= 0:
                raise LayoutError(
                    f"{where}: period must be a finite number > 0 (a circular feature's period, "
                    f"e.g. math.pi) or None, got {self.period!r}."
                )
        if self.size <= 0 or self.start < 0:
            raise LayoutError(
                f"Segment(start={self.start}, size={self.size}): need start >= 0, size > 0."
            )
        if self.sign not in (1, -1):
            raise LayoutError(f"Segment sign must be +1 or -1, got {self.sign}.")
        if self.anchor is not None and self.anchor < 0:
            raise LayoutError(f"Segment anchor must be a feature index >= 0, got {self.anchor}.")
        if self.period is not None and (self.period <= 0 or self.anchor is not None):
            raise LayoutError(
                "A periodic segment needs period > 0 and an absolute frame (no anchor)."
            )

    @property
    def frame(self) -> Frame:
        return Frame.ABSOLUTE if self.anchor is None else Frame.RELATIVE

    @property
    def features(self) -> range:
        return range(self.start, self.start + self.size)


@dataclass(frozen=True)
class Block:
    """One communicated packet stream per receiver: the unit that is delayed and lost as a whole.

    Args:
        name: a name unique within the group (``"landmark_0"``, ``"prey_vel"``).
        segments: the features of the block, in the order they form the block's vector.
        source: who emits it, ``"agent:<name>"``, ``"entity:<name>"`` or ``"self"``; a tuple gives one
            source per agent of the group (e.g. "the other agent" differs per receiver).
    """

    name: str
    segments: tuple[Segment, ...]
    source: str | tuple[str, ...] = "self"

    def __post_init__(self) -> None:
        if isinstance(self.segments, Segment) or not isinstance(self.segments, (tuple, list)):
            raise LayoutError(
                f"Block {self.name!r}: segments must be a tuple of Segment, got "
                f"{self.segments!r}; e.g. segments=(Segment(0, 2),) (mind the comma)."
            )
        if not self.segments:
            raise LayoutError(f"Block {self.name!r} has no segments.")
        for seg in self.segments:
            if not isinstance(seg, Segment):
                raise LayoutError(
                    f"Block {self.name!r}: segments must be Segment objects, got {seg!r}; write "
                    "Segment(start, size) (or segments((start, size), ...))."
                )
        object.__setattr__(self, "segments", tuple(self.segments))
        if isinstance(self.source, str):
            sources = (self.source,)
        elif isinstance(self.source, (tuple, list)):
            sources = tuple(self.source)
        else:
            sources = (self.source,)
        for s in sources:
            if not isinstance(s, str) or not (
                s == "self" or s.startswith("agent:") or s.startswith("entity:")
            ):
                raise LayoutError(
                    f"Block {self.name!r}: source {s!r} must be 'self', 'agent:<name>' or 'entity:<name>'."
                )

    @property
    def size(self) -> int:
        return sum(s.size for s in self.segments)

    @property
    def features(self) -> list[int]:
        return [i for s in self.segments for i in s.features]

    def source_of(self, agent: int) -> str:
        return self.source if isinstance(self.source, str) else self.source[agent]


@dataclass(frozen=True)
class GroupLayout:
    """Layout of one agent group's observation (or of a single-agent env when ``n_agents is None``).

    Args:
        group: the group's key in the tensordict (``"agents"``, ``"adversary"``); ``None`` for a
            single-agent env whose observation sits at the root.
        obs_dim: length of the observation vector.
        n_agents: size of the agent dimension, ``None`` for a single-agent env (no agent dim).
        blocks: the communicated blocks, in order; their features must not overlap.
        local: optional names for local features, ``(name, start, size)`` triples or a tuple of them.
            Purely descriptive (every feature outside a block is local anyway) but checked for range.
        obs_name: the observation entry inside the group (``"observation"``).

    The compiled index tensors (``comm_index``, ``comm_block``, ``comm_anchor``, ``comm_sign``,
    ``feature_block``) drive batched gathers in the channel and the filter.
    """

    group: str | None
    obs_dim: int
    n_agents: int | None
    blocks: tuple[Block, ...]
    local: tuple = ()
    obs_name: str = "observation"
    comm_index: torch.Tensor = field(init=False, repr=False, compare=False)
    comm_block: torch.Tensor = field(init=False, repr=False, compare=False)
    comm_anchor: torch.Tensor = field(init=False, repr=False, compare=False)
    comm_sign: torch.Tensor = field(init=False, repr=False, compare=False)
    comm_period: torch.Tensor = field(init=False, repr=False, compare=False)
    feature_block: torch.Tensor = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        where = f"layout of group {self.group!r}"
        object.__setattr__(
            self, "obs_dim", check_int(self.obs_dim, "obs_dim", where, 1, LayoutError)
        )
        if self.n_agents is not None:
            n = check_int(self.n_agents, "n_agents", where, 1, LayoutError)
            object.__setattr__(self, "n_agents", n)
        if isinstance(self.blocks, Block) or not isinstance(self.blocks, (tuple, list)):
            raise LayoutError(
                f"{where}: blocks must be a tuple of Block, got {self.blocks!r}; e.g. "
                "blocks=(Block(...),) (mind the comma)."
            )
        for block in self.blocks:
            if not isinstance(block, Block):
                raise LayoutError(f"{where}: blocks must be Block objects, got {block!r}.")
        object.__setattr__(self, "blocks", tuple(self.blocks))
        if self.local and isinstance(self.local[0], str):
            object.__setattr__(self, "local", (tuple(self.local),))
        for entry in self.local:
            if not (isinstance(entry, (tuple, list)) and len(entry) == 3):
                raise LayoutError(
                    f"{where}: local features are (name, start, size) triples, got {entry!r}; "
                    "e.g. local=(('pos', 0, 2), ('vel', 2, 2))."
                )
            check_int(entry[1], f"local feature {entry[0]!r} start", where, 0, LayoutError)
            check_int(entry[2], f"local feature {entry[0]!r} size", where, 1, LayoutError)
        names = [b.name for b in self.blocks]
        if len(set(names)) != len(names):
            raise LayoutError(f"{where}: block names must be unique, got {names}.")
        owner: dict[int, str] = {}
        for block in self.blocks:
            if not isinstance(block.source, str) and (
                self.n_agents is None or len(block.source) != self.n_agents
            ):
                raise LayoutError(
                    f"{where}: block {block.name!r} lists {len(block.source)} sources but the group has "
                    f"{self.n_agents} agents; give one source per agent or a single string."
                )
            for i in block.features:
                if i >= self.obs_dim:
                    raise LayoutError(
                        f"{where}: block {block.name!r} uses feature {i} but obs_dim is {self.obs_dim}."
                    )
                if i in owner:
                    raise LayoutError(
                        f"{where}: feature {i} is in both block {owner[i]!r} and block {block.name!r}."
                    )
                owner[i] = block.name
        for block in self.blocks:
            for seg in block.segments:
                if seg.anchor is None:
                    continue
                for i in range(seg.anchor, seg.anchor + seg.size):
                    if i >= self.obs_dim:
                        raise LayoutError(
                            f"{where}: block {block.name!r} anchor feature {i} >= obs_dim."
                        )
                    if i in owner:
                        raise LayoutError(
                            f"{where}: block {block.name!r} is relative to feature {i}, which is itself "
                            f"communicated (block {owner[i]!r}); anchors must be local features."
                        )
        for name, start, size in self.local:
            if start < 0 or start + size > self.obs_dim:
                raise LayoutError(
                    f"{where}: local feature {name!r} [{start}:{start + size}] out of range."
                )
            clash = [owner[i] for i in range(start, start + size) if i in owner]
            if clash:
                raise LayoutError(f"{where}: local feature {name!r} overlaps block {clash[0]!r}.")
        comm_index, comm_block, comm_anchor, comm_sign, comm_period = [], [], [], [], []
        for k, block in enumerate(self.blocks):
            for seg in block.segments:
                for j, i in enumerate(seg.features):
                    comm_index.append(i)
                    comm_block.append(k)
                    comm_anchor.append(-1 if seg.anchor is None else seg.anchor + j)
                    comm_sign.append(float(seg.sign))
                    comm_period.append(0.0 if seg.period is None else float(seg.period))
        feature_block = torch.full((self.obs_dim,), -1, dtype=torch.long)
        feature_block[torch.tensor(comm_index, dtype=torch.long)] = torch.tensor(
            comm_block, dtype=torch.long
        )
        object.__setattr__(self, "comm_index", torch.tensor(comm_index, dtype=torch.long))
        object.__setattr__(self, "comm_block", torch.tensor(comm_block, dtype=torch.long))
        object.__setattr__(self, "comm_anchor", torch.tensor(comm_anchor, dtype=torch.long))
        object.__setattr__(self, "comm_sign", torch.tensor(comm_sign))
        object.__setattr__(self, "comm_period", torch.tensor(comm_period))
        object.__setattr__(self, "feature_block", feature_block)
        lo = comm_index[0] if comm_index else 0
        contiguous = comm_index == list(range(lo, lo + len(comm_index)))
        # the communicated features as one slice when they are a contiguous range (views, no gather)
        object.__setattr__(
            self, "_comm_slice", slice(lo, lo + len(comm_index)) if contiguous else None
        )
        # the communicated features filling one contiguous range, in feature order or permuted
        # (blocks listed out of feature order): writing them back is one slice write (after one
        # reorder when permuted), not a scatter. (range, order in comm or None: the identity)
        lo = min(comm_index) if comm_index else 0
        in_range = sorted(comm_index) == list(range(lo, lo + len(comm_index)))
        object.__setattr__(
            self,
            "_comm_range",
            (
                slice(lo, lo + len(comm_index)),
                None if contiguous else torch.argsort(self.comm_index),
            )
            if in_range
            else None,
        )
        sizes = {b.size for b in self.blocks}
        object.__setattr__(self, "_common_block_size", sizes.pop() if len(sizes) == 1 else None)
        object.__setattr__(self, "_index_cache", {})

    # ------------------------------------------------------------------ description
    @property
    def obs_key(self) -> NestedKey:
        return self.obs_name if self.group is None else (self.group, self.obs_name)

    @property
    def n_blocks(self) -> int:
        return len(self.blocks)

    @property
    def comm_dim(self) -> int:
        """Size ``C`` of the communicated vector (all blocks, absolute coordinates)."""
        return int(self.comm_index.numel())

    @property
    def block_sizes(self) -> list[int]:
        return [b.size for b in self.blocks]

    @property
    def block_slices(self) -> list[slice]:
        """Slices of each block inside the communicated vector."""
        out, start = [], 0
        for size in self.block_sizes:
            out.append(slice(start, start + size))
            start += size
        return out

    @property
    def common_block_size(self) -> int | None:
        """The size every block has, or ``None`` when the sizes differ (or there is no block)."""
        return self._common_block_size

    @property
    def local_index(self) -> torch.Tensor:
        return (self.feature_block < 0).nonzero().squeeze(-1)

    def key(self, name: str) -> NestedKey:
        """The key of an entry ``name`` that lives beside the observation (in the group)."""
        return name if self.group is None else (self.group, name)

    # ------------------------------------------------------------------ frames
    def _device_index(self, device: torch.device) -> tuple[torch.Tensor, ...]:
        """``(comm_index, anchor, relative, sign, range order)`` on ``device``, built once per
        device (the last: where each feature of a permuted range comes from in ``comm``; ``None``
        when the range is in feature order or there is none)."""
        cache = self._index_cache
        if device not in cache:
            order = None if self._comm_range is None else self._comm_range[1]
            cache[device] = (
                self.comm_index.to(device),
                self.comm_anchor.clamp_min(0).to(device),
                (self.comm_anchor >= 0).to(device),
                self.comm_sign.to(device),
                None if order is None else order.to(device),
            )
        return cache[device]

    def comm_features(self, obs: torch.Tensor) -> torch.Tensor:
        """The communicated features ``[..., C]`` of observations ``[..., F]``, in the observed
        frame (a view when they are one contiguous range of the observation)."""
        if self._comm_slice is not None:
            return obs[..., self._comm_slice]
        return obs.index_select(-1, self._device_index(obs.device)[0])

    def with_comm(self, obs: torch.Tensor, comm: torch.Tensor) -> torch.Tensor:
        """A copy of ``obs`` ``[..., F]`` whose communicated features are ``comm`` ``[..., C]``."""
        index = self._device_index(obs.device)
        if self._comm_range is None:
            return obs.index_copy(-1, index[0], comm.to(obs.dtype))
        out = obs.clone()
        out[..., self._comm_range[0]] = (
            comm if index[4] is None else comm.index_select(-1, index[4])
        )
        return out

    def block_features(self, x: torch.Tensor) -> torch.Tensor:
        """Per-block values ``[..., K]`` repeated over each block's features ``[..., C]``."""
        if self._common_block_size is not None:
            return x.repeat_interleave(self._common_block_size, -1)
        return x.index_select(-1, self.comm_block.to(x.device))

    def to_absolute(self, obs: torch.Tensor) -> torch.Tensor:
        """Communicated vector ``[..., C]`` in absolute coordinates from observations ``[..., F]``."""
        _, anchor, relative, sign, _ = self._device_index(obs.device)
        x = self.comm_features(obs)
        own = obs.index_select(-1, anchor)
        # own + sign * x in one operation (sign is +-1, so the product is exact either way)
        return torch.where(relative, torch.addcmul(own, sign.to(obs.dtype), x), x)

    def from_absolute(self, comm: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """Write the absolute communicated vector ``comm`` back into a copy of ``obs``.

        Relative features are expressed against the own position features held by ``obs`` (the
        current ones), so ``from_absolute(to_absolute(o), o) == o``.
        """
        _, anchor, relative, sign, _ = self._device_index(obs.device)
        own = obs.index_select(-1, anchor)
        value = torch.where(relative, sign.to(obs.dtype) * (comm - own), comm)
        return self.with_comm(obs, value.to(obs.dtype))

    def wrap_difference(self, diff: torch.Tensor) -> torch.Tensor:
        """A difference of communicated vectors ``[..., C]`` with circular features wrapped to
        ``[-period/2, period/2)``; other features unchanged."""
        period = self.comm_period.to(diff.device, diff.dtype)
        if not bool((period > 0).any()):
            return diff
        safe = torch.where(period > 0, period, torch.ones_like(period))
        wrapped = torch.remainder(diff + safe / 2, safe) - safe / 2
        return torch.where(period > 0, wrapped, diff)

    # ------------------------------------------------------------------ validation
    def validate(self, observation_spec: Composite) -> None:
        """Check this layout against an env's observation spec; raise :class:`LayoutError` if it differs."""
        key = self.obs_key
        try:
            spec: TensorSpec = observation_spec[key]
        except KeyError:
            available = [k for k in observation_spec.keys(True, True)]
            raise LayoutError(
                f"Layout expects an observation at {key!r}, but the env's observation spec has only "
                f"{available}. Pass the matching layout or set `group`/`obs_name`."
            ) from None
        shape = tuple(spec.shape)
        if not shape or shape[-1] != self.obs_dim:
            raise LayoutError(
                f"Layout for {key!r} describes {self.obs_dim} features but the env's observation has "
                f"shape {shape} (last dim {shape[-1] if shape else None}). Rebuild the layout for this "
                f"task's configuration (number of agents/landmarks) or pick the layout of the right task."
            )
        if self.n_agents is not None and (len(shape) < 2 or shape[-2] != self.n_agents):
            raise LayoutError(
                f"Layout for {key!r} describes {self.n_agents} agents but the observation spec has shape "
                f"{shape}; its agent dimension (-2) should be {self.n_agents}."
            )
        if not spec.dtype.is_floating_point:
            raise LayoutError(
                f"Observation {key!r} has dtype {spec.dtype}; a float observation is required."
            )

    def describe(self) -> str:
        """A human-readable table of the layout."""
        lines = [f"group {self.group!r}: obs_dim={self.obs_dim}, n_agents={self.n_agents}"]
        for name, start, size in self.local:
            lines.append(f"  local  {name:<16} [{start}:{start + size}]")
        for block in self.blocks:
            segs = ", ".join(
                f"[{s.start}:{s.start + s.size}]"
                + ("" if s.anchor is None else f" rel{'+' if s.sign > 0 else '-'}@{s.anchor}")
                for s in block.segments
            )
            lines.append(f"  block  {block.name:<16} {segs}  source={block.source}")
        return "\n".join(lines)


@dataclass(frozen=True)
class ObservationLayout:
    """The layouts of all agent groups of one task.

    Groups without a layout pass through the delay channel and the belief filter untouched (e.g. a
    scripted prey in MPE Tag).

    Example:
        >>> from torchrl_delay.layouts import get_layout
        >>> layout = get_layout("vmas/balance")
        >>> layout["agents"].comm_dim
        12
    """

    task: str
    groups: tuple[GroupLayout, ...]
    meta: Mapping[str, object] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.groups, GroupLayout) or not isinstance(self.groups, (tuple, list)):
            raise LayoutError(
                f"Layout {self.task!r}: groups must be a tuple of GroupLayout, got "
                f"{self.groups!r}; e.g. ObservationLayout(task, (group,)) (mind the comma)."
            )
        for g in self.groups:
            if not isinstance(g, GroupLayout):
                raise LayoutError(
                    f"Layout {self.task!r}: groups must be GroupLayout objects, got {g!r}."
                )
        object.__setattr__(self, "groups", tuple(self.groups))
        names = [g.group for g in self.groups]
        if len(set(names)) != len(names):
            raise LayoutError(f"Layout {self.task!r}: duplicate groups {names}.")

    def __getitem__(self, group: str | None) -> GroupLayout:
        for g in self.groups:
            if g.group == group:
                return g
        raise KeyError(
            f"Layout {self.task!r} has no group {group!r}; groups: {[g.group for g in self.groups]}"
        )

    def __iter__(self):
        return iter(self.groups)

    def validate(self, observation_spec: Composite) -> None:
        for g in self.groups:
            g.validate(observation_spec)

    def identity(self) -> dict:
        """A JSON-able fingerprint (task and every block's features), stored in checkpoints."""
        return {
            "task": self.task,
            "groups": [
                {
                    "group": g.group,
                    "obs_dim": g.obs_dim,
                    "n_agents": g.n_agents,
                    "blocks": [dataclasses.asdict(b) for b in g.blocks],
                }
                for g in self.groups
            ],
        }

    def describe(self) -> str:
        return f"layout {self.task!r}\n" + "\n".join(g.describe() for g in self.groups)


def as_observation_layout(layout, owner: str):
    """``layout`` as an :class:`~torchrl_delay.layouts.ObservationLayout` (a ``GroupLayout`` is
    wrapped in one); a ``TypeError`` naming ``owner`` for anything else, with ``get_layout`` named
    for a task name given as a string.

    Example:
        >>> as_observation_layout("vmas/balance", "DelayChannel")
        Traceback (most recent call last):
        ...
        TypeError: DelayChannel: layout must be an ObservationLayout or a GroupLayout, got 'vmas/balance'; for a registered task pass get_layout('vmas/balance') (torchrl_delay.layouts).
    """
    if isinstance(layout, GroupLayout):
        return ObservationLayout("custom", (layout,))
    if isinstance(layout, ObservationLayout):
        return layout
    hint = (
        f"; for a registered task pass get_layout({layout!r}) (torchrl_delay.layouts)"
        if isinstance(layout, str)
        else ""
    )
    raise TypeError(
        f"{owner}: layout must be an ObservationLayout or a GroupLayout, got {layout!r}{hint}."
    )


def _plain(obj):
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def _describe_block(block: Mapping) -> str:
    segs = ", ".join(
        f"[{s['start']}:{s['start'] + s['size']}]"
        + ("" if s.get("anchor") is None else f"@{s['anchor']}")
        + ("" if s.get("period") is None else f"%{s['period']:.3g}")
        for s in block.get("segments", [])
    )
    return f"{block.get('name')!r} ({segs}, source {_plain(block.get('source'))})"


def identity_differences(expected: Mapping, actual: GroupLayout) -> list[str]:
    """What differs between a group identity (``ObservationLayout.identity()["groups"][i]``, as a
    model or checkpoint stores it) and the group layout ``actual``; empty when they match.

    The number of agents is not compared: models work per stream, whatever the number of receivers.

    Example:
        >>> from torchrl_delay.layouts import get_layout
        >>> spread, tag = get_layout("mpe/simple_spread_v3"), get_layout("mpe/simple_tag_v3")
        >>> trained = tag.identity()["groups"][0]
        >>> identity_differences(trained, tag["adversary"])
        []
        >>> identity_differences(trained, spread["agent"])[0]
        "group 'adversary' vs 'agent'"
    """
    have = ObservationLayout("", (actual,)).identity()["groups"][0]
    problems = []
    if expected.get("group") != have["group"]:
        problems.append(f"group {expected.get('group')!r} vs {have['group']!r}")
    if expected.get("obs_dim") != have["obs_dim"]:
        problems.append(f"obs_dim {expected.get('obs_dim')} vs {have['obs_dim']}")
    want_blocks, have_blocks = expected.get("blocks", []), have["blocks"]
    if len(want_blocks) != len(have_blocks):
        problems.append(f"{len(want_blocks)} blocks vs {len(have_blocks)}")
    for i, (a, b) in enumerate(zip(want_blocks, have_blocks)):
        if _plain(a) != _plain(b):
            problems.append(f"block {i}: {_describe_block(a)} vs {_describe_block(b)}")
    return problems


def segments(*spans: Sequence[int]) -> tuple[Segment, ...]:
    """Shorthand: ``segments((start, size), (start, size, anchor), (start, size, anchor, sign))``."""
    return tuple(Segment(*span) for span in spans)
