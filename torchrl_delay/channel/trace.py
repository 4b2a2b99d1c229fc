"""Delays and losses replayed from a recorded network trace (e.g. an 802.11 simulation in ns-3).

A :class:`NetworkTrace` holds, for ``N`` network nodes that each send one state packet per control
period to every other node, the send time of every packet and, per (sender, receiver, packet), whether
it arrived and after how long. :class:`TraceDelay` and :class:`TraceLoss` replay it through the
ordinary :class:`~torchrl_delay.channel.DelayChannel`: each stream (env, receiving agent, block) is
mapped to one network flow, and each control step of an env reads one packet index of the trace.
Traces are written by :func:`torchrl_delay.network.generate_trace` (ns-3); reading and replaying them
needs no simulator.

Trace file
----------
A ``.npz`` archive (:meth:`NetworkTrace.save`, :meth:`NetworkTrace.load`) with

* ``send_time`` float64 ``[N, P]``: seconds at which node ``i`` handed its packet ``p`` to the
  network (packet ``p`` of a node goes to every other node at that instant);
* ``received`` bool ``[N, N, P]``: whether packet ``p`` of sender ``i`` reached receiver ``j``
  (``False`` on the diagonal: there is no flow ``i -> i``);
* ``delay_us`` int32 ``[N, N, P]``: arrival minus send time in whole microseconds where received
  (0 elsewhere). *Decision*: integer microseconds instead of float seconds because they compress
  several times better (the shipped 16-node traces stay well under 1 MB) and a microsecond is far
  below any control period;
* ``settings``: a JSON string with ``format`` (``"torchrl_delay.network_trace"``), ``version``,
  ``period`` (seconds between two packets of a node) and whatever the generator records (simulator
  version, seed, every option).

Stream → flow mapping
---------------------
The receivers of the layout's groups are the first nodes, in group order: agent ``i`` of the first
group is node ``i``, agent ``i`` of the second group follows them, and so on. A block whose source is
a member of a group (``"agent:<name>"`` with ``<name>`` = ``<group>_<j>`` or, for a plural group name
such as VMAS' ``agents``, ``agent_<j>``) uses the flow from that member's node to the receiver.
*Decision*: every other source (``"entity:landmark_0"``, a scripted prey ``"agent:agent_0"`` outside
the layout's groups) is a node of its own, numbered after the receivers in the order the blocks name
them: an entity's state reaches the agents from some sender on the network (a beacon, a remote
sensor, a base station), and a node of its own keeps its traffic, contention and losses in the
trace. ``nodes={"entity:line": 0, ...}`` overrides the rule (any source or member name to a node
index), e.g. to have one designated node relay every landmark. A trace with fewer nodes than the
layout needs is refused with the count it needs; extra nodes are simply more traffic on the network.
``"self"`` sources (a delayed own sensor) have no network flow and are refused.

Replay
------
Env ``n`` at episode step ``t`` reads packet index ``p = (o_n + t) mod P`` for *all* its streams at
once, so what the network did at one instant to several flows (a collision burst, a queue filling
up) hits the same streams at the same step. The offset ``o_n`` is

* ``offset="random"`` (default): drawn per (env, episode) from the channel's seeded per-env streams
  (:class:`~torchrl_delay.channel.random.StreamRandom`), so the envs of a batch, their successive
  episodes and different seeds replay different windows, every method of one seed the same ones.
  The value is a hash of (seed, env, episode) alone: the delay and the loss model of one channel
  compute the same ``o_n`` without sharing state. (Groups of one channel have their own streams and
  so their own windows; use an integer offset to align several groups.)
* ``offset=<int>``: ``o_n = offset + n * stride`` (the same windows in every episode and seed).

*Decision*: the trace wraps around (index ``mod P``) rather than ending the replay, because episode
lengths are not known to a delay model; a shipped trace is many episodes long, so a window crosses
the seam rarely (a warning is given once if an episode is longer than the whole trace).

A packet's delay in control steps is ``ceil((arrival - send) / period)`` by default. *Decision*: the
ceiling because a receiver can use a packet only at the first control instant at or after its
arrival: a packet sent at step ``t`` that takes 0.1 ms is seen at ``t + 1``, never at ``t``, so even
an idle network costs one step. ``rounding="round"`` (nearest step, a receiver that waits up to half a
period before acting) and ``"floor"`` (a receiver that acts at the end of the period) are available.
A lost packet (it never arrived) is lost on its stream. A packet that arrives later than the model's
``max_delay`` steps is *refused* unless asked for: without ``max_delay`` the model's largest delay is
the largest of the flows it replays and :class:`~torchrl_delay.channel.DelayChannel` raises if its
buffer is shorter; with ``max_delay=m`` a later packet is counted as lost by the buffer (the
channel's ``overflow`` count, apart from the network's losses). *Decision*: refuse by default because
a buffer shorter than the network's delays silently turns latency into loss.

Example:
    >>> import torch
    >>> from torchrl_delay.channel import TraceDelay, TraceLoss, NetworkTrace
    >>> from torchrl_delay.layouts import get_layout
    >>> trace = NetworkTrace.load("artifacts/network/n6_10hz_load.npz")
    >>> trace.n_nodes, trace.period
    (6, 0.1)
    >>> layout = get_layout("mpe/simple_spread_v3")  # 3 agents + 3 landmark nodes
    >>> delay = TraceDelay(trace, layout, offset=0, max_delay=12)
    >>> loss = TraceLoss(trace, layout, offset=0)
    >>> g = torch.Generator().manual_seed(0)
    >>> state = delay.init_state((2, 3, 5), torch.device("cpu"))
    >>> d, _ = delay.sample(state, torch.tensor([1, 1]), g, max_delay=12)
    >>> d.shape, bool((d >= 1).all())
    (torch.Size([2, 3, 5]), True)
"""

from __future__ import annotations

import json
import math
import warnings
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from os import PathLike
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from torchrl_delay.channel.models import DelayModel, LossModel
from torchrl_delay.channel.random import StreamRandom
from torchrl_delay.layouts.base import GroupLayout, LayoutError, ObservationLayout

__all__ = [
    "TRACE_FORMAT",
    "NetworkTrace",
    "TraceDelay",
    "TraceLoss",
    "load_trace",
    "stream_nodes",
    "trace_models",
]

TRACE_FORMAT = "torchrl_delay.network_trace"
TRACE_VERSION = 1
Rounding = Literal["ceil", "round", "floor"]
_ROUNDINGS = ("ceil", "round", "floor")
_OFFSET_SALT = 0x7A11CE  # keys the per-episode window offset apart from the channel's other draws


class TraceError(ValueError):
    """A trace file or array is malformed, or does not fit the layout / period it is used with."""


# ------------------------------------------------------------------------------------------ trace
@dataclass(frozen=True, eq=False)
class NetworkTrace:
    """Per-packet outcomes of ``N`` nodes each sending one packet per period to every other node.

    Args:
        send_time: float64 ``[N, P]``, seconds; strictly increasing along ``P`` with spacing
            ``period`` (the control rate of the trace).
        received: bool ``[N, N, P]``: packet ``p`` of sender ``i`` reached receiver ``j``.
        delay_us: integer ``[N, N, P]``: arrival minus send time in microseconds where received.
        settings: at least ``{"period": seconds}``; the generator stores its options here.
        source: where the trace was read from (for messages).

    Every check runs at construction: shapes, finite send times, a regular send period equal to
    ``settings["period"]``, non-negative delays, no flow from a node to itself.
    """

    send_time: np.ndarray
    received: np.ndarray
    delay_us: np.ndarray
    settings: dict[str, Any] = field(default_factory=dict)
    source: str = "<arrays>"

    def __post_init__(self) -> None:
        where = f"network trace {self.source}"
        send = np.asarray(self.send_time)
        recv = np.asarray(self.received)
        delay = np.asarray(self.delay_us)
        if send.ndim != 2 or send.shape[0] < 2 or send.shape[1] < 1:
            raise TraceError(
                f"{where}: send_time must be [N, P] with N >= 2 nodes and P >= 1 packets, got "
                f"shape {send.shape}."
            )
        n, p = send.shape
        if recv.shape != (n, n, p) or delay.shape != (n, n, p):
            raise TraceError(
                f"{where}: received and delay_us must be [N, N, P] = {[n, n, p]} (from send_time), "
                f"got {list(recv.shape)} and {list(delay.shape)}."
            )
        if recv.dtype != np.bool_:
            raise TraceError(f"{where}: received must be boolean, got {recv.dtype}.")
        if not np.issubdtype(delay.dtype, np.integer):
            raise TraceError(
                f"{where}: delay_us must hold whole microseconds (an integer array), got "
                f"{delay.dtype}."
            )
        if not np.issubdtype(send.dtype, np.floating):
            raise TraceError(f"{where}: send_time must be float seconds, got {send.dtype}.")
        if not np.isfinite(send).all():
            bad = np.argwhere(~np.isfinite(send))[0].tolist()
            raise TraceError(
                f"{where}: send_time has non-finite values (NaN or inf), first at [node, packet] = "
                f"{bad}."
            )
        if not isinstance(self.settings, Mapping):
            raise TraceError(f"{where}: settings must be a mapping, got {self.settings!r}.")
        period = self.settings.get("period")
        if (
            isinstance(period, bool)
            or not isinstance(period, (int, float))
            or not math.isfinite(period)
            or period <= 0
        ):
            raise TraceError(
                f"{where}: settings['period'] must be a positive number of seconds, got {period!r}."
            )
        if p > 1:
            gaps = np.diff(send, axis=1)
            off = np.abs(gaps - period) > 1e-6 * max(1.0, period)
            if off.any():
                i, q = np.argwhere(off)[0].tolist()
                raise TraceError(
                    f"{where}: node {i} sends packets {q} and {q + 1} {gaps[i, q]:.9g} s apart, but "
                    f"the trace's period is {period} s; a trace has one packet per node and period."
                )
        negative = recv & (delay < 0)
        if negative.any():
            i, j, q = np.argwhere(negative)[0].tolist()
            raise TraceError(
                f"{where}: negative delay {int(delay[i, j, q])} us for packet {q} of flow {i} -> {j} "
                "(a packet cannot arrive before it is sent)."
            )
        if recv[np.arange(n), np.arange(n)].any():
            raise TraceError(f"{where}: received is True on the diagonal (no flow i -> i exists).")
        object.__setattr__(self, "send_time", send.astype(np.float64, copy=False))
        object.__setattr__(self, "received", recv)
        object.__setattr__(self, "delay_us", delay.astype(np.int64, copy=False))
        object.__setattr__(self, "settings", dict(self.settings))

    # ------------------------------------------------------------------ description
    @property
    def n_nodes(self) -> int:
        return int(self.send_time.shape[0])

    @property
    def n_packets(self) -> int:
        """Packets per node ``P`` (one per period)."""
        return int(self.send_time.shape[1])

    @property
    def period(self) -> float:
        """Seconds between two packets of a node (``1 / rate``)."""
        return float(self.settings["period"])

    @property
    def delay(self) -> np.ndarray:
        """Delays in seconds ``[N, N, P]``, NaN where the packet was lost (and on the diagonal)."""
        return np.where(self.received, self.delay_us * 1e-6, np.nan)

    @property
    def arrival_time(self) -> np.ndarray:
        """Arrival times in seconds ``[N, N, P]``, NaN where the packet was lost."""
        return self.send_time[:, None, :] + self.delay

    def flows(self) -> list[tuple[int, int]]:
        """Every (sender, receiver) pair, ``i != j``, in row-major order."""
        return [(i, j) for i in range(self.n_nodes) for j in range(self.n_nodes) if i != j]

    def delay_steps(self, rounding: Rounding = "ceil") -> np.ndarray:
        """Delays in control steps of this trace's period, int64 ``[N, N, P]``, ``-1`` where lost.

        Example:
            >>> t = NetworkTrace.load("artifacts/network/n6_10hz.npz")
            >>> int(t.delay_steps()[0, 1, 0]), int(t.delay_steps("round")[0, 1, 0])
            (1, 0)
        """
        if rounding not in _ROUNDINGS:
            raise ValueError(f"rounding must be one of {_ROUNDINGS}, got {rounding!r}.")
        x = self.delay_us / (self.period * 1e6)
        steps = {"ceil": np.ceil, "floor": np.floor, "round": lambda v: np.floor(v + 0.5)}[
            rounding
        ](x)
        return np.where(self.received, steps, -1).astype(np.int64)

    def flow_statistics(self) -> dict[tuple[int, int], dict[str, float]]:
        """Per flow ``(i, j)``: packets ``sent``, ``received``, ``loss`` rate and ``mean_delay`` (s)."""
        out = {}
        for i, j in self.flows():
            r = self.received[i, j]
            n_rx = int(r.sum())
            out[(i, j)] = {
                "sent": self.n_packets,
                "received": n_rx,
                "loss": 1.0 - n_rx / self.n_packets,
                "mean_delay": float(self.delay_us[i, j][r].mean() * 1e-6) if n_rx else math.nan,
            }
        return out

    def summary(self) -> str:
        """One line: nodes, packets, period, loss rate and delay quantiles over all flows."""
        off = ~np.eye(self.n_nodes, dtype=bool)
        r = self.received[off]
        d = self.delay_us[off][r] * 1e-3
        q = np.percentile(d, [50, 90, 99]) if d.size else [math.nan] * 3
        return (
            f"{self.n_nodes} nodes x {self.n_packets} packets at {1 / self.period:g} Hz: loss "
            f"{1 - r.mean():.2%}, delay p50 {q[0]:.2f} ms, p90 {q[1]:.2f} ms, p99 {q[2]:.2f} ms"
        )

    # ------------------------------------------------------------------ files
    def save(self, path: str | PathLike) -> Path:
        """Write the trace as a compressed ``.npz`` (see the module docstring for its entries)."""
        path = Path(path)
        if path.suffix != ".npz":
            raise ValueError(f"a network trace is written as .npz, got {str(path)!r}.")
        settings = {"format": TRACE_FORMAT, "version": TRACE_VERSION, **self.settings}
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            path,
            send_time=self.send_time,
            received=self.received,
            delay_us=np.where(self.received, self.delay_us, 0).astype(np.int32),
            settings=np.array(json.dumps(settings, sort_keys=True)),
        )
        return path

    @classmethod
    def load(cls, path: str | PathLike) -> NetworkTrace:
        """Read a trace written by :meth:`save`; errors name what is missing or wrong."""
        return _load_cached(*_file_key(path))


def _file_key(path: str | PathLike) -> tuple[str, float, int]:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(
            f"network trace {str(path)!r} not found (shipped traces are in artifacts/network/; "
            "torchrl-delay-network-trace writes new ones)."
        )
    st = p.stat()
    return str(p.resolve()), st.st_mtime, st.st_size


@lru_cache(maxsize=16)
def _load_cached(path: str, mtime: float, size: int) -> NetworkTrace:
    where = f"network trace {path!r}"
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:  # absent, empty, truncated
        raise TraceError(
            f"{where} is not a readable .npz archive ({type(err).__name__}: {err}): regenerate it "
            "with torchrl-delay-network-trace or give another trace file."
        ) from err
    missing = [k for k in ("send_time", "received", "delay_us", "settings") if k not in arrays]
    if missing:
        raise TraceError(
            f"{where} lacks {missing}; a trace holds send_time, received, delay_us and settings."
        )
    try:
        settings = json.loads(str(arrays["settings"]))
    except json.JSONDecodeError as err:
        raise TraceError(f"{where}: settings is not JSON ({err}).") from err
    if not isinstance(settings, dict) or settings.get("format") != TRACE_FORMAT:
        raise TraceError(
            f"{where}: settings['format'] is {settings.get('format') if isinstance(settings, dict) else settings!r}, "
            f"expected {TRACE_FORMAT!r}."
        )
    if settings.get("version") != TRACE_VERSION:
        raise TraceError(
            f"{where}: trace format version {settings.get('version')!r}; this library reads "
            f"version {TRACE_VERSION}."
        )
    return NetworkTrace(
        arrays["send_time"], arrays["received"], arrays["delay_us"], settings, source=repr(path)
    )


def load_trace(trace: NetworkTrace | str | PathLike) -> NetworkTrace:
    """A :class:`NetworkTrace` as is, or read from a path."""
    if isinstance(trace, NetworkTrace):
        return trace
    if isinstance(trace, (str, PathLike)):
        return NetworkTrace.load(trace)
    raise TypeError(f"expected a NetworkTrace or the path of a trace file, got {trace!r}.")


# ------------------------------------------------------------------------------ stream -> flow map
def _member_names(g: GroupLayout) -> dict[str, int]:
    """Names ``<stem>_<j>`` of a group's own agents, for a group named ``<stem>`` or ``<stem>s``."""
    if g.group is None or g.n_agents is None:
        return {}
    stems = {g.group}
    if g.group.endswith("s"):
        stems.add(g.group[:-1])
    return {f"{stem}_{j}": j for stem in stems for j in range(g.n_agents)}


def stream_nodes(
    layout: ObservationLayout | GroupLayout,
    nodes: Mapping[str, int] | None = None,
) -> dict[str | None, tuple[torch.Tensor, torch.Tensor]]:
    """Trace nodes of every stream: per group, receivers ``[A]`` and senders ``[A, K]``.

    See the module docstring for the rule; ``nodes`` maps source strings (``"entity:line"``,
    ``"agent:agent_0"``) to node indices and takes precedence over it.

    Example:
        >>> from torchrl_delay.layouts import get_layout
        >>> recv, send = stream_nodes(get_layout("vmas/balance"))["agents"]
        >>> recv.tolist(), send.tolist()  # blocks: package (node 3), line (node 4)
        ([0, 1, 2], [[3, 4], [3, 4], [3, 4]])
    """
    if isinstance(layout, GroupLayout):
        layout = ObservationLayout("custom", (layout,))
    overrides = dict(nodes or {})
    for name, node in overrides.items():
        if isinstance(node, bool) or not isinstance(node, int) or node < 0:
            raise ValueError(f"nodes[{name!r}] must be a node index >= 0, got {node!r}.")
    base, members = 0, {}
    firsts: dict[str | None, int] = {}
    for g in layout.groups:
        firsts[g.group] = base
        for name, j in _member_names(g).items():
            members.setdefault(f"agent:{name}", base + j)
        base += 1 if g.n_agents is None else g.n_agents
    extra: dict[str, int] = {}
    out = {}
    for g in layout.groups:
        a = 1 if g.n_agents is None else g.n_agents
        recv = torch.arange(firsts[g.group], firsts[g.group] + a)
        send = torch.empty(a, g.n_blocks, dtype=torch.long)
        for k, block in enumerate(g.blocks):
            for i in range(a):
                src = block.source_of(i)
                if src == "self":
                    raise LayoutError(
                        f"block {block.name!r} of group {g.group!r} is the receiver's own delayed "
                        "sensor (source 'self'): it has no network flow to replay; map it to a "
                        "node with nodes={'self': <node>} or use a synthetic delay model for it."
                    )
                if src in overrides:
                    node = overrides[src]
                elif src in members:
                    node = members[src]
                else:
                    node = extra.setdefault(src, base + len(extra))
                send[i, k] = node
        out[g.group] = (recv, send)
    return out


def _check_nodes(
    trace: NetworkTrace, mapping: dict, layout: ObservationLayout | GroupLayout
) -> None:
    needed = max(int(max(r.max(), s.max())) for r, s in mapping.values()) + 1
    task = getattr(layout, "task", None) or getattr(layout, "group", None)
    if needed > trace.n_nodes:
        raise TraceError(
            f"{trace.source} has {trace.n_nodes} nodes but the layout of {task!r} needs {needed}: "
            "its receivers plus one sender node per entity or outside agent its blocks come from "
            f"({_describe(mapping, layout)}). Generate a trace with at least {needed} nodes, or "
            "map sources onto existing nodes with nodes={...}."
        )
    for group, (recv, send) in mapping.items():
        same = send == recv.view(-1, 1)
        if same.any():
            i, k = same.nonzero()[0].tolist()
            raise TraceError(
                f"group {group!r}: receiver {i}'s block {k} is mapped to its own node {int(recv[i])}; "
                "a trace has no flow from a node to itself."
            )


def _describe(mapping: dict, layout) -> str:
    groups = layout.groups if isinstance(layout, ObservationLayout) else (layout,)
    parts = []
    for g in groups:
        recv, send = mapping[g.group]
        parts.append(f"group {g.group!r}: receivers on nodes {recv.tolist()}")
        for k, b in enumerate(g.blocks):
            parts.append(f"{b.name} from nodes {sorted(set(send[:, k].tolist()))}")
    return "; ".join(parts)


# ------------------------------------------------------------------------------------------ replay
class _TraceReplay:
    """The per-group tables ``[P, A, K]`` (delay steps, ``-1`` lost) and the window offsets."""

    def __init__(
        self,
        owner: str,
        trace: NetworkTrace | str | PathLike,
        layout: ObservationLayout | GroupLayout,
        group: str | None,
        nodes: Mapping[str, int] | None,
        offset: int | Literal["random"],
        stride: int,
        rounding: Rounding,
        period: float | None,
    ) -> None:
        self.trace = load_trace(trace)
        if period is not None:
            if not isinstance(period, (int, float)) or isinstance(period, bool) or period <= 0:
                raise ValueError(f"{owner}: period must be a positive number of seconds.")
            if abs(period - self.trace.period) > 1e-9 * max(1.0, period):
                raise TraceError(
                    f"{owner}: the env's control period is {period} s but {self.trace.source} was "
                    f"recorded at a period of {self.trace.period} s ({1 / self.trace.period:g} Hz); "
                    "its delays in steps would be wrong. Use a trace recorded at the control rate."
                )
        if rounding not in _ROUNDINGS:
            raise ValueError(f"{owner}: rounding must be one of {_ROUNDINGS}, got {rounding!r}.")
        if offset != "random" and (isinstance(offset, bool) or not isinstance(offset, int)):
            raise ValueError(
                f"{owner}: offset is 'random' or a packet index (int), got {offset!r}."
            )
        if isinstance(stride, bool) or not isinstance(stride, int):
            raise ValueError(f"{owner}: stride must be an int, got {stride!r}.")
        if offset == "random" and stride:
            raise ValueError(f"{owner}: stride applies to an integer offset, not to 'random'.")
        mapping = stream_nodes(layout, nodes)
        groups = list(mapping)
        if group is None and len(groups) == 1:
            group = groups[0]
        if group not in mapping:
            raise ValueError(
                f"{owner}: the layout has groups {groups}; name the group this model serves "
                "(group=...), or build one model per group with trace_models()."
            )
        _check_nodes(self.trace, mapping, layout)
        recv, send = mapping[group]
        self.group = group
        self.receivers, self.senders = recv, send
        steps = torch.from_numpy(self.trace.delay_steps(rounding))  # [N, N, P]
        table = steps[send, recv.view(-1, 1)]  # [A, K, P]
        self.table = table.permute(2, 0, 1).contiguous()  # [P, A, K]
        self.offset, self.stride, self.rounding = offset, stride, rounding
        self._warned = False

    @property
    def n_packets(self) -> int:
        return self.table.shape[0]

    def offsets(self, n_envs: int, generator, device) -> torch.Tensor:
        """Each env's window start ``o_n`` ``[N]``."""
        if self.offset == "random":
            if not isinstance(generator, StreamRandom):
                raise TypeError(
                    "offset='random' draws each env's window from the channel's per-env streams "
                    "(StreamRandom), so the delay and the loss model agree; with a torch.Generator "
                    "give an integer offset (offset=0, stride=...)."
                )
            return (generator.episode_key(_OFFSET_SALT) % self.n_packets).to(device)
        env = torch.arange(n_envs, device=device)
        return (self.offset + env * self.stride) % self.n_packets

    def rows(self, shape, step: torch.Tensor | None, generator, device) -> torch.Tensor:
        """This step's table rows ``[N, A, K]`` (delay steps, ``-1`` lost)."""
        if step is None:
            raise ValueError("a trace model needs each env's episode step (step=...).")
        n = shape[0]
        if tuple(shape[1:]) != tuple(self.table.shape[1:]):
            raise ValueError(
                f"trace model of group {self.group!r} replays streams [A, K] = "
                f"{list(self.table.shape[1:])}, got state shape {list(shape)}."
            )
        step = step.to(device).long().reshape(-1)
        if not self._warned and int(step.max()) >= self.n_packets:
            self._warned = True
            warnings.warn(
                f"an episode reached step {int(step.max())}, beyond the {self.n_packets} packets of "
                f"{self.trace.source}: the replay wraps around to its start.",
                UserWarning,
                stacklevel=3,
            )
        index = (self.offsets(n, generator, device) + step) % self.n_packets
        return self.table.to(device)[index]


class TraceDelay(DelayModel):
    """Per-packet delays replayed from a :class:`NetworkTrace` (see the module docstring).

    Args:
        trace: a :class:`NetworkTrace` or the path of a trace file.
        layout: the task's layout (or one group's); it maps streams to flows (module docstring).
        group: the group this model serves, for a layout of several groups.
        nodes: source string -> trace node, overriding the default mapping.
        offset: ``"random"`` (a window per env and episode from the channel's seeded streams) or
            the packet index env 0 starts at.
        stride: with an integer offset, env ``n`` starts at ``offset + n * stride``.
        rounding: seconds to steps, ``"ceil"`` (default), ``"round"`` or ``"floor"``.
        period: the env's control period in seconds; when given, it must equal the trace's.
        max_delay: the buffer in steps; a packet delayed longer is counted as lost by the
            channel (overflow). ``None`` (default): the largest delay of the replayed flows, so a
            shorter channel buffer is refused at construction.

    A lost packet (and an overflow) is returned as ``max_delay + 1`` of the channel, so it is never
    delivered even without :class:`TraceLoss`; pair the two (:func:`trace_models`) to have network
    losses counted as ``lost``.
    """

    def __init__(
        self,
        trace: NetworkTrace | str | PathLike,
        layout: ObservationLayout | GroupLayout,
        *,
        group: str | None = None,
        nodes: Mapping[str, int] | None = None,
        offset: int | Literal["random"] = "random",
        stride: int = 0,
        rounding: Rounding = "ceil",
        period: float | None = None,
        max_delay: int | None = None,
    ) -> None:
        super().__init__()
        self.replay = _TraceReplay(
            "TraceDelay", trace, layout, group, nodes, offset, stride, rounding, period
        )
        table = self.replay.table
        got = table[table >= 0]
        if got.numel() == 0:
            raise TraceError(
                f"TraceDelay: no packet of the replayed flows ever arrived in {self.replay.trace.source}."
            )
        if max_delay is not None and (
            isinstance(max_delay, bool) or not isinstance(max_delay, int) or max_delay < 0
        ):
            raise ValueError(
                f"TraceDelay: max_delay must be a whole number >= 0, got {max_delay!r}."
            )
        self.max_delay = max_delay
        self._lo, self._hi = int(got.min()), int(got.max())

    def support_bounds(self) -> tuple[int, int]:
        hi = self._hi if self.max_delay is None else min(self._hi, self.max_delay)
        return min(self._lo, hi), hi

    def log_prob_support(self, support: torch.Tensor) -> torch.Tensor:
        """The replayed flows' delay histogram (received packets), one per (receiver, block)."""
        table = self.replay.table  # [P, A, K], -1 where lost
        hits = table.unsqueeze(-1) == support.long().view(1, 1, 1, -1)  # [P, A, K, S]
        received = (table >= 0).sum(0).clamp_min(1).unsqueeze(-1).double()
        return (hits.sum(0).double() / received).log()

    def sample(self, state, step, generator, *, max_delay: int, **kwargs):
        rows = self.replay.rows(state.shape, step, generator, state.device)
        cap = max_delay if self.max_delay is None else min(max_delay, self.max_delay)
        delay = torch.where((rows < 0) | (rows > cap), max_delay + 1, rows)
        return delay, delay

    def param_shape(self) -> tuple[int, ...]:
        return tuple(self.replay.table.shape[1:])

    def __repr__(self) -> str:
        r = self.replay
        return (
            f"TraceDelay({r.trace.source}, group={r.group!r}, offset={r.offset!r}, "
            f"rounding={r.rounding!r}, max_delay={self.max_delay})"
        )


class TraceLoss(LossModel):
    """Per-packet losses replayed from a :class:`NetworkTrace`: lost = the packet never arrived.

    Args:
        trace: a :class:`NetworkTrace` or the path of a trace file.
        layout: the task's layout (or one group's); it maps streams to flows (module docstring).
        group: the group this model serves, for a layout of several groups.
        nodes: source string -> trace node, overriding the default mapping.
        offset: ``"random"`` (a window per env and episode from the channel's seeded streams) or
            the packet index env 0 starts at.
        stride: with an integer offset, env ``n`` starts at ``offset + n * stride``.
        rounding: seconds to steps, ``"ceil"`` (default), ``"round"`` or ``"floor"``.
        period: the env's control period in seconds; when given, it must equal the trace's.
    """

    def __init__(
        self,
        trace: NetworkTrace | str | PathLike,
        layout: ObservationLayout | GroupLayout,
        *,
        group: str | None = None,
        nodes: Mapping[str, int] | None = None,
        offset: int | Literal["random"] = "random",
        stride: int = 0,
        rounding: Rounding = "ceil",
        period: float | None = None,
    ) -> None:
        self.replay = _TraceReplay(
            "TraceLoss", trace, layout, group, nodes, offset, stride, rounding, period
        )

    def sample(self, state, step, generator, **kwargs):
        rows = self.replay.rows(state.shape, step, generator, state.device)
        return rows < 0, state

    def loss_rate(self) -> float:
        return float((self.replay.table < 0).double().mean())

    def param_shape(self) -> tuple[int, ...]:
        return tuple(self.replay.table.shape[1:])

    def __repr__(self) -> str:
        r = self.replay
        return f"TraceLoss({r.trace.source}, group={r.group!r}, offset={r.offset!r})"


def trace_models(
    trace: NetworkTrace | str | PathLike,
    layout: ObservationLayout | GroupLayout,
    *,
    max_delay: int | None = None,
    **kwargs,
) -> tuple[DelayModel | dict, LossModel | dict]:
    """A :class:`TraceDelay` and a :class:`TraceLoss` built with the same options.

    For a layout of one group the two models; for several groups ``{group: model}`` mappings (what
    :class:`~torchrl_delay.channel.DelayChannel` takes). ``kwargs`` are those of the two classes.

    Example:
        >>> from torchrl_delay.channel import DelayChannel
        >>> from torchrl_delay.layouts import get_layout
        >>> layout = get_layout("vmas/balance")
        >>> delay, loss = trace_models("artifacts/network/n6_50hz_load.npz", layout, max_delay=12)
        >>> channel = DelayChannel(layout, delay, loss, max_delay=12)
        >>> channel.max_delay
        12
    """
    trace = load_trace(trace)
    if isinstance(layout, GroupLayout):
        layout = ObservationLayout("custom", (layout,))
    if "group" in kwargs:
        raise TypeError("trace_models builds the models of every group; do not pass group=.")
    delays, losses = {}, {}
    for g in layout.groups:
        delays[g.group] = TraceDelay(trace, layout, group=g.group, max_delay=max_delay, **kwargs)
        losses[g.group] = TraceLoss(trace, layout, group=g.group, **kwargs)
    if len(layout.groups) == 1:
        return delays[layout.groups[0].group], losses[layout.groups[0].group]
    return delays, losses
