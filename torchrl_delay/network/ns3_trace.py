"""Network traces from the ns-3 simulator: ``N`` nodes on 802.11 exchanging state packets.

Every node sends one packet of ``packet_bytes`` (UDP payload) to every other node at the control rate
(unicast by default, one broadcast per tick with ``broadcast=True``). The simulation records, per
(sender, receiver, packet), the send time and the arrival time, or that the packet never arrived, and
returns a :class:`~torchrl_delay.channel.trace.NetworkTrace` whose ``settings`` hold every option, the
ns-3 version, the seed and ns-3's own FlowMonitor totals of the same run.

The network (all ns-3 helpers, nothing rebuilt by hand):

* 802.11 ``standard`` (``80211n`` by default; ``80211a/b/g/ac/ax``), ad hoc MAC (``AdhocWifiMac``;
  ``mac="infrastructure"`` puts an access point at the centre and the nodes as stations), a
  ``rate_manager`` (``MinstrelHt`` by default; any ns-3 ``*WifiManager`` by its short name, or
  ``ConstantRate:<mode>``), transmit power ``tx_power_dbm``, the default Yans channel (log-distance
  path loss, exponent 3);
* node positions from a ``placement`` (``line``, ``grid``, ``circle`` with a ``spacing`` in metres)
  or an explicit list ``positions`` ``[N, 2|3]``; or a roll-out ``[T, N, 2|3]``, moved with ns-3's
  ``WaypointMobilityModel`` (one waypoint per control step, ``position_scale`` metres per unit);
* optional background traffic: ``background_flows`` extra stations near the centre, each sending
  constant-bit-rate UDP (``OnOffApplication``, ``background_mbps``, ``background_bytes``) to one of
  the nodes;
* optional multi-hop routing (``routing="olsr"``); neighbour caches are filled up front
  (``NeighborCacheHelper``), so no ARP exchange delays the first packets;
* seeding through ns-3's ``RngSeedManager`` (``seed``, ``run``): the same options give the same
  trace.

The first ``warmup`` seconds of ticks are sent but not recorded (rate control and queues settle, OLSR
converges), and the simulation runs ``drain`` seconds past the last tick so that a packet counted as
lost was really dropped (retry limit, queue overflow or queue timeout) rather than still in flight.
``phase="random"`` (default) starts each node's ticks at a random offset within one period (ns-3's
RNG); ``"sync"`` makes all nodes tick at the same instants.

Example (needs the ``network`` extra)::

    from torchrl_delay.network import TraceConfig, generate_trace

    trace = generate_trace(TraceConfig(n_nodes=6, rate_hz=50, duration=20, background_flows=2,
                                       background_mbps=12))
    trace.save("outputs/n6_50hz_load.npz")
    print(trace.summary())

Without ns-3 the configuration still validates:

    >>> cfg = TraceConfig(n_nodes=4, rate_hz=20, duration=5)
    >>> cfg.n_packets, cfg.period
    (100, 0.05)
    >>> TraceConfig(n_nodes=1)
    Traceback (most recent call last):
    ...
    ValueError: TraceConfig: n_nodes must be an integer >= 2, got 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata
import importlib.util
import json
import math
import os
import pickle
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_delay.channel.trace import NetworkTrace

__all__ = ["STANDARDS", "TraceConfig", "generate_trace", "main", "ns3_available"]

STANDARDS = ("80211a", "80211b", "80211g", "80211n", "80211ac", "80211ax")
PLACEMENTS = ("line", "grid", "circle")
_PORT, _BG_PORT = 9000, 9001
_HEADER = 8  # bytes of (sender, sequence) at the head of every payload


def ns3_available() -> bool:
    """Whether the ns-3 Python bindings (``pip install ns3``) can be imported."""
    return importlib.util.find_spec("ns") is not None


@dataclass(frozen=True)
class TraceConfig:
    """All options of one simulation (see the module docstring); checked at construction."""

    n_nodes: int = 6
    rate_hz: float = 10.0
    duration: float = 60.0
    packet_bytes: int = 200
    broadcast: bool = False
    standard: str = "80211n"
    mac: str = "adhoc"
    rate_manager: str = "MinstrelHt"
    tx_power_dbm: float = 16.0
    placement: str = "line"
    spacing: float = 5.0
    positions: list | None = field(default=None, repr=False)
    position_scale: float = 1.0
    background_flows: int = 0
    background_mbps: float = 0.0
    background_bytes: int = 1000
    routing: str = "none"
    phase: str = "random"
    warmup: float = 1.0
    drain: float = 2.0
    seed: int = 1
    run: int = 1

    def __post_init__(self) -> None:
        def fail(name: str, want: str) -> None:
            raise ValueError(f"TraceConfig: {name} must be {want}, got {getattr(self, name)!r}.")

        def integer(name: str, lo: int) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                fail(name, f"an integer >= {lo}")

        def positive(name: str, zero_ok: bool = False) -> None:
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if not ok or v < 0 or (v == 0 and not zero_ok):
                fail(name, "a finite number " + (">= 0" if zero_ok else "> 0"))

        integer("n_nodes", 2)
        positive("rate_hz")
        positive("duration")
        integer("packet_bytes", _HEADER)
        if self.packet_bytes > 1472:
            fail("packet_bytes", "at most 1472 (one UDP datagram in one 1500-byte frame)")
        if self.standard not in STANDARDS:
            fail("standard", f"one of {STANDARDS}")
        if self.mac not in ("adhoc", "infrastructure"):
            fail("mac", "'adhoc' or 'infrastructure'")
        if not isinstance(self.rate_manager, str) or not self.rate_manager:
            fail("rate_manager", "an ns-3 WifiManager name such as 'MinstrelHt' or 'Ideal'")
        if not isinstance(self.tx_power_dbm, (int, float)) or not math.isfinite(self.tx_power_dbm):
            fail("tx_power_dbm", "a finite number (dBm)")
        if self.placement not in PLACEMENTS:
            fail("placement", f"one of {PLACEMENTS}")
        positive("spacing")
        positive("position_scale")
        integer("background_flows", 0)
        positive("background_mbps", zero_ok=True)
        if self.background_flows and self.background_mbps == 0:
            fail("background_mbps", "> 0 when background_flows > 0")
        integer("background_bytes", 12)
        if self.routing not in ("none", "olsr"):
            fail("routing", "'none' or 'olsr'")
        if self.phase not in ("random", "sync"):
            fail("phase", "'random' or 'sync'")
        positive("warmup", zero_ok=True)
        positive("drain")
        integer("seed", 1)
        integer("run", 0)
        if self.n_packets < 1:
            fail("duration", f"at least one period (1 / rate_hz = {self.period} s)")
        if self.positions is not None:
            pos = np.asarray(self.positions, dtype=np.float64)
            if pos.ndim not in (2, 3) or pos.shape[-1] not in (2, 3):
                raise ValueError(
                    f"TraceConfig: positions must be [N, 2|3] (fixed) or [T, N, 2|3] (a roll-out), "
                    f"got shape {list(pos.shape)}."
                )
            if pos.shape[-2] != self.n_nodes:
                raise ValueError(
                    f"TraceConfig: positions hold {pos.shape[-2]} nodes but n_nodes={self.n_nodes}."
                )
            if not np.isfinite(pos).all():
                raise ValueError("TraceConfig: positions must be finite numbers.")
            object.__setattr__(self, "positions", pos.tolist())

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def n_packets(self) -> int:
        """Recorded packets per node: ``round(duration * rate_hz)``."""
        return round(self.duration * self.rate_hz)

    @property
    def n_warmup(self) -> int:
        return round(self.warmup * self.rate_hz)

    def node_positions(self) -> np.ndarray:
        """Positions in metres, ``[T, N, 3]`` (``T = 1`` for fixed nodes)."""
        if self.positions is not None:
            pos = np.asarray(self.positions, dtype=np.float64) * self.position_scale
            if pos.ndim == 2:
                pos = pos[None]
            if pos.shape[-1] == 2:
                pos = np.concatenate([pos, np.zeros((*pos.shape[:-1], 1))], -1)
            return pos
        n, s = self.n_nodes, self.spacing
        if self.placement == "line":
            xy = np.stack([np.arange(n) * s, np.zeros(n)], -1)
        elif self.placement == "grid":
            side = math.ceil(math.sqrt(n))
            xy = np.stack([np.arange(n) % side * s, np.arange(n) // side * s], -1)
        else:  # circle whose neighbouring nodes are `spacing` apart
            radius = s / (2 * math.sin(math.pi / n)) if n > 1 else 0.0
            a = 2 * math.pi * np.arange(n) / n
            xy = np.stack([radius * np.cos(a), radius * np.sin(a)], -1)
        return np.concatenate([xy, np.zeros((n, 1))], -1)[None]

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        return d


# ------------------------------------------------------------------------------------- ns-3 side
_CPP = r"""
#include <cstring>
#include <vector>
namespace torchrl_delay_trace {
using namespace ns3;
struct Recorder {
  int n = 0, P = 0, W = 0, bytes = 0; uint32_t base = 0; bool broadcast = false;
  double period = 0.1;
  std::vector<long long> send_ns;   // [n * P]
  std::vector<long long> arrive_ns; // [n * n * P], -1: never arrived
  std::vector<Ptr<Socket>> sockets;
  std::vector<Ipv4Address> address;
  long long duplicates = 0;
};
static Recorder R;

void Receive(Ptr<Socket> socket) {
  Address from; Ptr<Packet> p;
  int me = (int)(socket->GetNode()->GetId() - R.base);
  while ((p = socket->RecvFrom(from))) {
    if (p->GetSize() < 8) continue;
    uint8_t head[8]; p->CopyData(head, 8);
    uint32_t src, seq; std::memcpy(&src, head, 4); std::memcpy(&seq, head + 4, 4);
    if ((int)src >= R.n || (int)seq < R.W || (int)seq >= R.W + R.P || me < 0 || me >= R.n) continue;
    long long &a = R.arrive_ns[((size_t)src * R.n + me) * R.P + (seq - R.W)];
    if (a >= 0) { R.duplicates++; continue; }
    a = Simulator::Now().GetNanoSeconds();
  }
}

void Tick(int i, int seq) {
  if (seq >= R.W) R.send_ns[(size_t)i * R.P + (seq - R.W)] = Simulator::Now().GetNanoSeconds();
  std::vector<uint8_t> buf(R.bytes, 0);
  uint32_t src = i, sq = seq; std::memcpy(buf.data(), &src, 4); std::memcpy(buf.data() + 4, &sq, 4);
  if (R.broadcast) {
    R.sockets[i]->SendTo(Create<Packet>(buf.data(), R.bytes), 0,
                         InetSocketAddress(Ipv4Address("255.255.255.255"), PORT));
  } else {
    for (int j = 0; j < R.n; j++)
      if (j != i)
        R.sockets[i]->SendTo(Create<Packet>(buf.data(), R.bytes), 0,
                             InetSocketAddress(R.address[j], PORT));
  }
  if (seq + 1 < R.W + R.P) Simulator::Schedule(Seconds(R.period), &Tick, i, seq + 1);
}

void Setup(NodeContainer nodes, Ipv4InterfaceContainer ifs, int n, int P, int W, double period,
           double start, int bytes, bool broadcast, std::vector<double> phase) {
  R = Recorder();
  R.n = n; R.P = P; R.W = W; R.period = period; R.bytes = bytes; R.broadcast = broadcast;
  R.base = nodes.Get(0)->GetId();
  R.send_ns.assign((size_t)n * P, -1); R.arrive_ns.assign((size_t)n * n * P, -1);
  TypeId tid = TypeId::LookupByName("ns3::UdpSocketFactory");
  for (int i = 0; i < n; i++) {
    Ptr<Socket> s = Socket::CreateSocket(nodes.Get(i), tid);
    s->Bind(InetSocketAddress(Ipv4Address::GetAny(), PORT));
    s->SetAllowBroadcast(true);
    s->SetRecvCallback(MakeCallback(&Receive));
    R.sockets.push_back(s);
    R.address.push_back(ifs.GetAddress(i));
    Simulator::Schedule(Seconds(start + phase[i]), &Tick, i, 0);
  }
}

void Waypoints(NodeContainer nodes, int T, std::vector<double> xyz, double t0, double period) {
  int n = nodes.GetN();
  for (int i = 0; i < n; i++) {
    Ptr<WaypointMobilityModel> m = nodes.Get(i)->GetObject<WaypointMobilityModel>();
    for (int s = 0; s < T; s++) {
      size_t k = ((size_t)s * n + i) * 3;
      m->AddWaypoint(Waypoint(Seconds(t0 + s * period), Vector(xyz[k], xyz[k + 1], xyz[k + 2])));
    }
  }
}

std::vector<long long> SendTimes() { return R.send_ns; }
std::vector<long long> Arrivals() { return R.arrive_ns; }
long long Duplicates() { return R.duplicates; }


// FlowMonitor per (sender, receiver) of the traced nodes: tx, rx, delay sum (ns), lost
std::vector<long long> FlowStats(Ptr<FlowMonitor> monitor, Ptr<FlowClassifier> classifier, int n) {
  std::vector<long long> out((size_t)n * n * 4, 0);
  monitor->CheckForLostPackets();
  Ptr<Ipv4FlowClassifier> cls = DynamicCast<Ipv4FlowClassifier>(classifier);
  for (auto &kv : monitor->GetFlowStats()) {
    Ipv4FlowClassifier::FiveTuple t = cls->FindFlow(kv.first);
    if (t.destinationPort != PORT) continue;
    int i = -1, j = -1;
    for (int k = 0; k < n; k++) {
      if (R.address[k] == t.sourceAddress) i = k;
      if (R.address[k] == t.destinationAddress) j = k;
    }
    if (i < 0 || j < 0) continue;
    size_t b = ((size_t)i * n + j) * 4;
    out[b] += kv.second.txPackets; out[b + 1] += kv.second.rxPackets;
    out[b + 2] += kv.second.delaySum.GetNanoSeconds(); out[b + 3] += kv.second.lostPackets;
  }
  return out;
}
}
""".replace("PORT", str(_PORT))

_defined = False


def _ns3():
    """Import ns-3 (about 20 s the first time) and define the C++ recorder once per process."""
    global _defined
    if not ns3_available():
        raise ModuleNotFoundError(
            'generating a network trace needs the ns-3 simulator: pip install -e ".[network]" '
            "(the ns3 wheel, CPython 3.11 on Linux x86-64). Replaying shipped traces does not."
        )
    import cppyy  # optional dependencies, imported only here
    from ns import ns

    if not _defined:
        cppyy.cppdef(_CPP)
        _defined = True
    return ns, cppyy


def _manager(name: str) -> tuple[str, dict[str, str]]:
    if name.startswith("ConstantRate:"):
        mode = name.split(":", 1)[1]
        return "ns3::ConstantRateWifiManager", {"DataMode": mode, "ControlMode": mode}
    return f"ns3::{name.removesuffix('WifiManager')}WifiManager", {}


def generate_trace(
    config: TraceConfig | None = None, *, flow_monitor: bool = False, **options: Any
) -> NetworkTrace | tuple[NetworkTrace, dict[tuple[int, int], dict[str, float]]]:
    """Simulate the network of ``config`` (or of ``TraceConfig(**options)``) in ns-3.

    Returns the :class:`~torchrl_delay.channel.trace.NetworkTrace`; with ``flow_monitor=True`` also
    ns-3's FlowMonitor statistics per unicast flow ``(i, j)`` of the same run: ``tx``, ``rx``,
    ``lost`` packets and ``mean_delay`` (s), counted from the first recorded tick on.
    """
    if config is None:
        config = TraceConfig(**options)
    elif options:
        config = dataclasses.replace(config, **options)
    if flow_monitor and config.broadcast:
        raise ValueError("FlowMonitor statistics per (sender, receiver) need unicast flows.")
    ns, cppyy = _ns3()
    clock = time.perf_counter()
    send_ns, arrive_ns, duplicates, stats, t_first, stop = _isolated(
        _simulate, ns, cppyy, config, flow_monitor
    )
    if (send_ns < 0).any():
        raise RuntimeError(
            "ns-3 did not send every scheduled packet; the trace would be incomplete."
        )
    c = config
    period = c.period
    received = arrive_ns >= 0
    delay_ns = np.where(received, arrive_ns - send_ns[:, None, :], 0)
    delay_us = np.rint(delay_ns / 1000).astype(np.int64)
    settings = {
        "period": period,
        "generator": "ns-3",
        "ns3_version": _ns3_version(),
        "config": {k: v for k, v in c.to_dict().items() if k != "positions"},
        "positions": None if c.positions is None else {"shape": list(np.shape(c.positions))},
        "first_tick_s": t_first,
        "simulated_s": stop,
        "wall_s": round(time.perf_counter() - clock, 3),
        "duplicates": duplicates,
    }
    trace = NetworkTrace(
        send_ns.astype(np.float64) * 1e-9, received, delay_us, settings, source="<ns-3 run>"
    )
    return (trace, stats) if flow_monitor else trace


def _isolated(fn, *args):
    """``fn(*args)`` in a forked child process; its pickled result, or its error re-raised here.

    *Decision*: every simulation runs in a child forked after ns-3 was imported, because ns-3 keeps
    global state between runs of one process (the RNG stream counter, so the same options would
    give a different trace after another run; the node list), and tearing a simulation down twice
    in one process corrupts the heap. The child leaves with ``os._exit``, skipping ns-3's
    destructors; the import (about 20 s) is paid once per process.
    """
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child
        os.close(read)
        code = 0
        try:
            payload = pickle.dumps(("ok", fn(*args)))
        except BaseException as err:  # sent to the parent, which raises it
            payload = pickle.dumps(("error", f"{type(err).__name__}: {err}"))
            code = 1
        try:
            with os.fdopen(write, "wb") as pipe:
                pipe.write(payload)
        finally:
            os._exit(code)
    os.close(write)
    with os.fdopen(read, "rb") as pipe:
        data = pipe.read()
    _, status = os.waitpid(pid, 0)
    if not data:
        raise RuntimeError(f"the ns-3 simulation process died (wait status {status}).")
    kind, value = pickle.loads(data)
    if kind == "error":
        raise RuntimeError(f"the ns-3 simulation failed: {value}")
    return value


def _simulate(ns, cppyy, c: TraceConfig, flow_monitor: bool):
    """Build and run the network; the recorded arrays (ns) and the FlowMonitor statistics."""
    n, n_bg = c.n_nodes, c.background_flows
    ns.RngSeedManager.SetSeed(c.seed)
    ns.RngSeedManager.SetRun(c.run)

    nodes = ns.NodeContainer()
    nodes.Create(n)
    background = ns.NodeContainer()
    if n_bg:
        background.Create(n_bg)
    ap = ns.NodeContainer()
    if c.mac == "infrastructure":
        ap.Create(1)

    wifi = ns.WifiHelper()
    wifi.SetStandard(getattr(ns, f"WIFI_STANDARD_{c.standard}"))
    manager, attrs = _manager(c.rate_manager)
    if attrs:
        wifi.SetRemoteStationManager(
            manager,
            "DataMode",
            ns.StringValue(attrs["DataMode"]),
            "ControlMode",
            ns.StringValue(attrs["ControlMode"]),
        )
    else:
        wifi.SetRemoteStationManager(manager)
    phy = ns.YansWifiPhyHelper()
    phy.SetChannel(ns.YansWifiChannelHelper.Default().Create())
    phy.Set("TxPowerStart", ns.DoubleValue(c.tx_power_dbm))
    phy.Set("TxPowerEnd", ns.DoubleValue(c.tx_power_dbm))
    mac = ns.WifiMacHelper()
    stations = ns.NodeContainer(nodes, background)
    if c.mac == "adhoc":
        mac.SetType("ns3::AdhocWifiMac")
        devices = wifi.Install(phy, mac, stations)
    else:
        ssid = ns.Ssid("torchrl-delay")
        mac.SetType("ns3::StaWifiMac", "Ssid", ns.SsidValue(ssid))
        devices = wifi.Install(phy, mac, stations)
        mac.SetType("ns3::ApWifiMac", "Ssid", ns.SsidValue(ssid))
        devices.Add(wifi.Install(phy, mac, ap))

    # positions: the traced nodes from the config, background stations and the AP at the centre
    pos = c.node_positions()  # [T, N, 3]
    centre = pos[0].mean(0)
    mobility = ns.MobilityHelper()
    if pos.shape[0] > 1:
        mobility.SetMobilityModel("ns3::WaypointMobilityModel")
        mobility.Install(nodes)
    else:
        alloc = ns.ListPositionAllocator()
        for x, y, z in pos[0]:
            alloc.Add(ns.Vector(float(x), float(y), float(z)))
        mobility.SetPositionAllocator(alloc)
        mobility.SetMobilityModel("ns3::ConstantPositionMobilityModel")
        mobility.Install(nodes)
    others = ns.NodeContainer(background, ap)
    if others.GetN():
        alloc = ns.ListPositionAllocator()
        for b in range(n_bg):  # on a circle of radius spacing / 2 around the centre
            a = 2 * math.pi * b / max(n_bg, 1)
            r = c.spacing / 2
            alloc.Add(ns.Vector(centre[0] + r * math.cos(a), centre[1] + r * math.sin(a), 0.0))
        if ap.GetN():
            alloc.Add(ns.Vector(float(centre[0]), float(centre[1]), 0.0))
        static = ns.MobilityHelper()
        static.SetPositionAllocator(alloc)
        static.SetMobilityModel("ns3::ConstantPositionMobilityModel")
        static.Install(others)

    internet = ns.InternetStackHelper()
    if c.routing == "olsr":
        olsr, static_routing = ns.OlsrHelper(), ns.Ipv4StaticRoutingHelper()
        routing = ns.Ipv4ListRoutingHelper()
        routing.Add(static_routing, 0)
        routing.Add(olsr, 10)
        internet.SetRoutingHelper(routing)
    everything = ns.NodeContainer(stations, ap)
    internet.Install(everything)
    ip = ns.Ipv4AddressHelper()
    ip.SetBase(ns.Ipv4Address("10.1.0.0"), ns.Ipv4Mask("255.255.0.0"))
    interfaces = ip.Assign(devices)
    ns.NeighborCacheHelper().PopulateNeighborCache()

    start = 1.0 + (c.warmup if c.routing == "olsr" else 0.0)  # after the stacks are up
    period, P, W = c.period, c.n_packets, c.n_warmup
    rng = ns.CreateObject[ns.UniformRandomVariable]()
    phase = [rng.GetValue(0.0, period) if c.phase == "random" else 0.0 for _ in range(n)]
    cppyy.gbl.torchrl_delay_trace.Setup(
        nodes,
        interfaces,
        n,
        P,
        W,
        period,
        start,
        c.packet_bytes,
        c.broadcast,
        cppyy.gbl.std.vector["double"](phase),
    )
    t_first = start + W * period  # the first recorded tick (before each node's phase)
    if pos.shape[0] > 1:
        cppyy.gbl.torchrl_delay_trace.Waypoints(
            nodes,
            pos.shape[0],
            cppyy.gbl.std.vector["double"](pos.ravel().tolist()),
            t_first,
            period,
        )
        # before the roll-out starts (warm-up), the nodes sit at its first positions
    for b in range(n_bg):
        sink_addr = interfaces.GetAddress(b % n)
        onoff = ns.OnOffHelper(
            "ns3::UdpSocketFactory", ns.InetSocketAddress(sink_addr, _BG_PORT).ConvertTo()
        )
        onoff.SetConstantRate(ns.DataRate(int(c.background_mbps * 1e6)), c.background_bytes)
        app = onoff.Install(background.Get(b))
        app.Start(ns.Seconds(0.5))
    if n_bg:
        sink = ns.PacketSinkHelper(
            "ns3::UdpSocketFactory",
            ns.InetSocketAddress(ns.Ipv4Address.GetAny(), _BG_PORT).ConvertTo(),
        )
        sink.Install(nodes)
    monitor = helper = None
    if flow_monitor:
        helper = ns.FlowMonitorHelper()
        monitor = helper.Install(nodes)
        monitor.Start(ns.Seconds(t_first))
    stop = t_first + (P + 1) * period + c.drain
    ns.Simulator.Stop(ns.Seconds(stop))
    ns.Simulator.Run()

    lib = cppyy.gbl.torchrl_delay_trace
    send_ns = np.array(lib.SendTimes(), dtype=np.int64).reshape(n, P)
    arrive_ns = np.array(lib.Arrivals(), dtype=np.int64).reshape(n, n, P)
    duplicates = int(lib.Duplicates())
    stats = None
    if flow_monitor:
        raw = np.array(lib.FlowStats(monitor, helper.GetClassifier(), n), dtype=np.int64)
        raw = raw.reshape(n, n, 4)
        stats = {
            (i, j): {
                "tx": int(raw[i, j, 0]),
                "rx": int(raw[i, j, 1]),
                "lost": int(raw[i, j, 3]),
                "mean_delay": float(raw[i, j, 2]) / raw[i, j, 1] * 1e-9
                if raw[i, j, 1]
                else math.nan,
            }
            for i in range(n)
            for j in range(n)
            if i != j
        }
    return send_ns, arrive_ns, duplicates, stats, t_first, stop


def _ns3_version() -> str:
    try:
        return importlib.metadata.version("ns3")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


# ------------------------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    """The parser of ``torchrl-delay-network-trace``: one option per :class:`TraceConfig` field."""
    parser = argparse.ArgumentParser(
        prog="torchrl-delay-network-trace",
        description=(
            "Simulate N nodes on an 802.11 network in ns-3, each sending its state packet to every "
            "other node at the control rate, and write the per-packet trace (.npz) that the "
            "trace:<file> delay setting replays. Needs the 'network' extra (pip install -e "
            '".[network]").'
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("out", help="the trace file to write (.npz)")
    d = TraceConfig()
    parser.add_argument("--nodes", type=int, default=d.n_nodes, help="number of traced nodes N")
    parser.add_argument("--rate", type=float, default=d.rate_hz, help="control rate f (Hz)")
    parser.add_argument("--duration", type=float, default=d.duration, help="recorded seconds")
    parser.add_argument("--bytes", type=int, default=d.packet_bytes, help="UDP payload per packet")
    parser.add_argument("--broadcast", action="store_true", help="one broadcast per tick")
    parser.add_argument("--standard", choices=STANDARDS, default=d.standard)
    parser.add_argument("--mac", choices=("adhoc", "infrastructure"), default=d.mac)
    parser.add_argument(
        "--rate-manager",
        default=d.rate_manager,
        help="ns-3 WifiManager (MinstrelHt, Minstrel, Ideal, Aarf, ...) or ConstantRate:<mode>",
    )
    parser.add_argument("--tx-power", type=float, default=d.tx_power_dbm, help="dBm")
    parser.add_argument("--placement", choices=PLACEMENTS, default=d.placement)
    parser.add_argument("--spacing", type=float, default=d.spacing, help="metres between nodes")
    parser.add_argument(
        "--positions",
        help="a .npy file: [N, 2|3] fixed positions or a [T, N, 2|3] roll-out (one row per step)",
    )
    parser.add_argument(
        "--position-scale", type=float, default=d.position_scale, help="metres per position unit"
    )
    parser.add_argument("--background-flows", type=int, default=d.background_flows)
    parser.add_argument(
        "--background-mbps",
        type=float,
        default=d.background_mbps,
        help="rate of each background flow",
    )
    parser.add_argument("--background-bytes", type=int, default=d.background_bytes)
    parser.add_argument("--routing", choices=("none", "olsr"), default=d.routing)
    parser.add_argument("--phase", choices=("random", "sync"), default=d.phase)
    parser.add_argument("--warmup", type=float, default=d.warmup, help="unrecorded seconds")
    parser.add_argument("--drain", type=float, default=d.drain, help="seconds after the last tick")
    parser.add_argument("--seed", type=int, default=d.seed, help="ns-3 RngSeedManager seed")
    parser.add_argument("--run", type=int, default=d.run, help="ns-3 RngSeedManager run")
    return parser


def config_from_args(args: argparse.Namespace) -> TraceConfig:
    positions = None
    if args.positions:
        positions = np.load(args.positions, allow_pickle=False)
    return TraceConfig(
        n_nodes=args.nodes,
        rate_hz=args.rate,
        duration=args.duration,
        packet_bytes=args.bytes,
        broadcast=args.broadcast,
        standard=args.standard,
        mac=args.mac,
        rate_manager=args.rate_manager,
        tx_power_dbm=args.tx_power,
        placement=args.placement,
        spacing=args.spacing,
        positions=positions,
        position_scale=args.position_scale,
        background_flows=args.background_flows,
        background_mbps=args.background_mbps,
        background_bytes=args.background_bytes,
        routing=args.routing,
        phase=args.phase,
        warmup=args.warmup,
        drain=args.drain,
        seed=args.seed,
        run=args.run,
    )


def main(argv: Sequence[str] | None = None) -> None:
    """``torchrl-delay-network-trace OUT.npz [options]``: simulate and write one trace."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not str(args.out).endswith(".npz"):
        parser.error(f"the trace file must end in .npz, got {args.out!r}")
    try:
        config = config_from_args(args)
    except ValueError as err:
        parser.error(str(err))
    trace = generate_trace(config)
    path = trace.save(Path(args.out))
    size = path.stat().st_size / 1024
    print(f"{path}: {trace.summary()} ({size:.0f} KiB, {trace.settings['wall_s']} s)")
    print(json.dumps(trace.settings["config"], sort_keys=True), file=sys.stderr)


if __name__ == "__main__":
    main()
