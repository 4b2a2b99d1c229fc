"""Network traces: file format and checks, stream -> flow mapping, replay through the channel against a
per-stream reference that walks the trace in plain Python, the ``trace:`` setting and the runner.

None of these needs ns-3 (the shipped traces of ``artifacts/network/`` are read); the simulator's
own tests are in ``tests/test_ns3.py``.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from counting_env import CountingMarlEnv

from torchrl_delay.channel import (
    DelayChannel,
    NetworkTrace,
    StreamRandom,
    TraceDelay,
    TraceLoss,
    trace_models,
)
from torchrl_delay.channel.trace import TraceError, stream_nodes
from torchrl_delay.experiments.settings import parse_setting
from torchrl_delay.layouts import (
    Block,
    GroupLayout,
    LayoutError,
    ObservationLayout,
    Segment,
    get_layout,
)
from torchrl_delay.seeding import SeededTransformedEnv

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "artifacts" / "network"
TASK_TRACE = SHIPPED / "n6_50hz_load.npz"

# the counting env's layout: receivers 0 and 1; block "a" from entity a (node 2), block "b" from the
# other agent
GROUP = GroupLayout(
    group="agents",
    obs_dim=4,
    n_agents=2,
    blocks=(
        Block("a", (Segment(1, 1),), source="entity:a"),
        Block(
            "b", (Segment(2, 1, anchor=0), Segment(3, 1)), source=("agent:agent_1", "agent:agent_0")
        ),
    ),
)
LAYOUT = ObservationLayout("counting", (GROUP,))
SENDERS = [[2, 1], [2, 0]]  # the node each (receiver, block) stream comes from


def synthetic_trace(n=3, packets=40, period=0.1, seed=0, loss=0.2, max_s=0.7) -> NetworkTrace:
    """A trace with random delays in [0, max_s] s and random losses, for exact replay tests."""
    rng = np.random.default_rng(seed)
    send = 1.0 + period * np.arange(packets)[None, :] + rng.uniform(0, period, (n, 1))
    received = rng.random((n, n, packets)) >= loss
    received[np.arange(n), np.arange(n)] = False
    delay_us = rng.integers(50, int(max_s * 1e6), (n, n, packets))
    return NetworkTrace(send, received, np.where(received, delay_us, 0), {"period": period})


def reference_steps(trace: NetworkTrace, i: int, j: int, p: int) -> int | None:
    """Plain Python: packet p of flow i -> j in control steps (ceil), ``None`` if it was lost."""
    if not bool(trace.received[i, j, p]):
        return None
    return math.ceil(int(trace.delay_us[i, j, p]) / (trace.period * 1e6))


# ------------------------------------------------------------------------------- shipped traces
def test_shipped_traces_are_small_and_record_their_settings():
    files = sorted(SHIPPED.glob("*.npz"))
    assert len(files) >= 12, [f.name for f in files]
    total = sum(f.stat().st_size for f in files)
    assert total < 5 * 2**20, f"shipped traces total {total / 2**20:.1f} MiB"
    counts = set()
    for f in files:
        assert f.stat().st_size < 2**20, f"{f.name} is {f.stat().st_size / 2**20:.2f} MiB"
        t = NetworkTrace.load(f)
        s = t.settings
        assert s["generator"] == "ns-3" and s["ns3_version"].startswith("3.44")
        assert s["config"]["n_nodes"] == t.n_nodes and s["config"]["seed"] >= 1
        assert math.isclose(1 / s["config"]["rate_hz"], t.period)
        assert t.n_packets == round(s["config"]["duration"] * s["config"]["rate_hz"])
        counts.add(t.n_nodes)
    assert {3, 6, 8, 16} <= counts


def test_shipped_traces_cover_congested_regimes():
    """An idle small network costs one step; many nodes or background load cost more and lose."""
    idle = NetworkTrace.load(SHIPPED / "n6_10hz.npz")
    steps = idle.delay_steps()[idle.received]
    assert set(np.unique(steps).tolist()) == {1}, "sub-millisecond delays: one step with ceil"
    loaded = NetworkTrace.load(TASK_TRACE)
    steps = loaded.delay_steps()[loaded.received]
    assert np.median(steps) >= 2 and steps.max() >= 10
    crowded = NetworkTrace.load(SHIPPED / "n16_50hz.npz")
    off = ~np.eye(16, dtype=bool)
    assert 1 - crowded.received[off].mean() > 0.1, "16 nodes at 50 Hz saturate the channel"


# ------------------------------------------------------------------------------- format and checks
def test_save_load_round_trip(tmp_path):
    t = synthetic_trace()
    path = t.save(tmp_path / "t.npz")
    back = NetworkTrace.load(path)
    assert np.array_equal(back.received, t.received)
    assert np.array_equal(back.delay_us[t.received], t.delay_us[t.received])
    assert np.array_equal(back.send_time, t.send_time)
    assert back.period == 0.1 and back.settings["format"] == "torchrl_delay.network_trace"
    arrival = back.arrival_time
    assert np.isnan(arrival[~t.received]).all()
    assert np.allclose(arrival[t.received], (t.send_time[:, None] + t.delay_us * 1e-6)[t.received])


def test_bad_files_are_refused_with_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        NetworkTrace.load(tmp_path / "missing.npz")
    (tmp_path / "text.npz").write_text("not an archive")
    with pytest.raises(TraceError, match=r"not a readable \.npz"):
        NetworkTrace.load(tmp_path / "text.npz")
    shipped = Path("artifacts/network/n3_10hz.npz").read_bytes()
    for name, content in (("empty", b""), ("truncated", shipped[: len(shipped) // 2])):
        (tmp_path / f"{name}.npz").write_bytes(content)
        with pytest.raises(TraceError, match=r"not a readable \.npz archive \((EOFError|BadZip)"):
            NetworkTrace.load(tmp_path / f"{name}.npz")
    np.savez(tmp_path / "partial.npz", send_time=np.zeros((2, 3)))
    with pytest.raises(TraceError, match="lacks"):
        NetworkTrace.load(tmp_path / "partial.npz")
    t = synthetic_trace()
    np.savez(
        tmp_path / "other.npz",
        send_time=t.send_time,
        received=t.received,
        delay_us=t.delay_us.astype(np.int32),
        settings=np.array(json.dumps({"format": "something else", "period": 0.1})),
    )
    with pytest.raises(TraceError, match="format"):
        NetworkTrace.load(tmp_path / "other.npz")


def test_bad_arrays_are_refused_at_construction():
    t = synthetic_trace()
    send = t.send_time.copy()
    send[1, 5] = np.nan
    with pytest.raises(TraceError, match="non-finite"):
        NetworkTrace(send, t.received, t.delay_us, {"period": 0.1})
    delay = t.delay_us.copy()
    i, j, p = np.argwhere(t.received)[3]
    delay[i, j, p] = -5
    with pytest.raises(TraceError, match="negative delay"):
        NetworkTrace(t.send_time, t.received, delay, {"period": 0.1})
    with pytest.raises(TraceError, match="period"):
        NetworkTrace(t.send_time, t.received, t.delay_us, {"period": 0.05})  # ticks 0.1 s apart
    with pytest.raises(TraceError, match="period"):
        NetworkTrace(t.send_time, t.received, t.delay_us, {})
    recv = t.received.copy()
    recv[0, 0, 0] = True
    with pytest.raises(TraceError, match="diagonal"):
        NetworkTrace(t.send_time, recv, t.delay_us, {"period": 0.1})
    with pytest.raises(TraceError, match=r"\[N, N, P\]"):
        NetworkTrace(t.send_time, t.received[:, :, :-1], t.delay_us, {"period": 0.1})
    with pytest.raises(TraceError, match="whole microseconds"):
        NetworkTrace(t.send_time, t.received, t.delay_us * 1e-6, {"period": 0.1})


def test_rounding_of_seconds_to_steps():
    send = np.array([[0.0, 0.1], [0.0, 0.1]])
    received = np.zeros((2, 2, 2), dtype=bool)
    received[0, 1] = True
    delay = np.zeros((2, 2, 2), dtype=np.int64)
    delay[0, 1] = [100, 150_000]  # 0.1 ms and 150 ms at 10 Hz
    t = NetworkTrace(send, received, delay, {"period": 0.1})
    assert t.delay_steps("ceil")[0, 1].tolist() == [1, 2]
    assert t.delay_steps("round")[0, 1].tolist() == [0, 2]
    assert t.delay_steps("floor")[0, 1].tolist() == [0, 1]
    assert t.delay_steps()[1, 0].tolist() == [-1, -1]


# --------------------------------------------------------------------------------- stream -> flow
def test_stream_nodes_of_the_tasks():
    recv, send = stream_nodes(get_layout("vmas/balance"))["agents"]
    assert recv.tolist() == [0, 1, 2] and send.tolist() == [[3, 4]] * 3
    layout = get_layout("mpe/simple_spread_v3")
    recv, send = stream_nodes(layout)["agent"]
    # landmarks 0-2 on nodes 3-5, then the two other agents of each receiver
    assert send.tolist() == [[3, 4, 5, 1, 2], [3, 4, 5, 0, 2], [3, 4, 5, 0, 1]]
    recv, send = stream_nodes(get_layout("mpe/simple_tag_v3"))["adversary"]
    # obstacles on nodes 3 and 4, the other predators, the prey (an agent outside the group) on 5
    assert send.tolist() == [[3, 4, 1, 2, 5, 5], [3, 4, 0, 2, 5, 5], [3, 4, 0, 1, 5, 5]]
    _, send = stream_nodes(LAYOUT, nodes={"entity:a": 1})["agents"]
    assert send.tolist() == [[1, 1], [1, 0]]


def test_too_few_nodes_and_self_sources_are_refused():
    small = NetworkTrace.load(SHIPPED / "n3_10hz.npz")
    with pytest.raises(TraceError, match="needs 6"):
        TraceDelay(small, get_layout("mpe/simple_spread_v3"))
    with pytest.raises(TraceError, match="its own node"):
        TraceDelay(small, LAYOUT, nodes={"entity:a": 0})
    own = GroupLayout("agents", 2, 1, (Block("enc", (Segment(0, 1),), source="self"),))
    with pytest.raises(LayoutError, match="self"):
        TraceLoss(small, own)


def test_period_and_option_checks():
    with pytest.raises(TraceError, match="control period"):
        TraceDelay(TASK_TRACE, get_layout("vmas/balance"), period=0.1)  # a 50 Hz trace
    TraceDelay(TASK_TRACE, get_layout("vmas/balance"), period=0.02)
    with pytest.raises(ValueError, match="rounding"):
        TraceDelay(TASK_TRACE, get_layout("vmas/balance"), rounding="up")
    with pytest.raises(ValueError, match="stride"):
        TraceLoss(TASK_TRACE, get_layout("vmas/balance"), stride=3)
    delay = TraceDelay(TASK_TRACE, get_layout("vmas/balance"), offset="random")
    g = torch.Generator().manual_seed(0)
    with pytest.raises(TypeError, match="StreamRandom"):
        delay.sample(delay.init_state((2, 3, 2), "cpu"), torch.ones(2), g, max_delay=40)


# ------------------------------------------------------------------------- replay vs reference
def test_model_replay_equals_the_trace_packet_by_packet():
    """TraceDelay / TraceLoss, batched, against a plain loop over envs, steps, receivers and blocks."""
    trace = NetworkTrace.load(TASK_TRACE)
    layout = get_layout("mpe/simple_spread_v3")
    recv, send = stream_nodes(layout)["agent"]
    cap = 12
    delay = TraceDelay(trace, layout, offset=7, stride=101, max_delay=cap)
    loss = TraceLoss(trace, layout, offset=7, stride=101)
    n_envs, (a, k) = 5, tuple(send.shape)
    state_d = delay.init_state((n_envs, a, k), torch.device("cpu"))
    state_l = loss.init_state((n_envs, a, k), torch.device("cpu"))
    g = torch.Generator()
    checked = lost_seen = over_seen = 0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rows = []
        for t in [1, 2, 3, 50, 2999, 3000, 3001]:  # through the wrap-around at P = 3000
            step = torch.full((n_envs,), t)
            d, state_d = delay.sample(state_d, step, g, max_delay=20)
            lost, state_l = loss.sample(state_l, step, g)
            rows.append((t, d, lost))
    wraps = [w for w in caught if "wraps around" in str(w.message)]
    assert len(wraps) == 2, "one warning per model, once, when an episode passes the trace"
    for t, d, lost in rows:
        for n in range(n_envs):
            p = (7 + 101 * n + t) % trace.n_packets
            for i in range(a):
                for b in range(k):
                    ref = reference_steps(trace, int(send[i, b]), int(recv[i]), p)
                    assert bool(lost[n, i, b]) == (ref is None), (n, t, i, b)
                    if ref is None:
                        lost_seen += 1
                        assert d[n, i, b] == 21  # never delivered, even without the loss model
                    elif ref > cap:
                        over_seen += 1
                        assert d[n, i, b] == 21  # later than the model's buffer: overflow
                    else:
                        assert d[n, i, b] == ref, (n, t, i, b)
                    checked += 1
    assert checked == 7 * n_envs * a * k and lost_seen > 0


@pytest.mark.parametrize("fifo", [False, True])
def test_channel_replay_equals_a_per_stream_reference(fifo):
    """Through DelayChannel: every packet arrives at the step the trace says, or never."""
    trace = synthetic_trace(n=3, packets=40, loss=0.25, max_s=0.65)
    batch, steps, max_delay = 3, 30, 7
    delay, loss = trace_models(trace, LAYOUT, offset=5, stride=11)
    base = CountingMarlEnv(batch=batch, n_agents=2, obs_dim=4)
    env = SeededTransformedEnv(
        base, DelayChannel(LAYOUT, delay, loss, max_delay=max_delay, fifo=fifo)
    )
    env.set_seed(0)
    td = env.rollout(steps)
    mask = td["next", "agents", "packets", "mask"]  # [B, T, A, M, K]
    stamp = td["next", "agents", "packets", "stamp"]
    expected_lost = 0
    for n in range(batch):
        for i in range(2):
            for b in range(2):
                # plain Python: when does each stamp s = 1..T arrive (None: never)?
                arrival, last = {}, 0
                for s in range(1, steps + 1):
                    p = (5 + 11 * n + s) % trace.n_packets
                    d = reference_steps(trace, SENDERS[i][b], i, p)
                    if d is None:
                        expected_lost += 1
                        continue
                    when = s + d
                    if fifo:
                        when = max(when, last)
                        last = when
                    arrival[s] = when
                for t in range(1, steps + 1):
                    got = sorted(
                        int(stamp[n, t - 1, i, m, b])
                        for m in range(max_delay + 1)
                        if mask[n, t - 1, i, m, b]
                    )
                    want = sorted(s for s, w in arrival.items() if w == t)
                    assert got == want, (n, i, b, t, got, want)
    stats = env.transform.statistics()["agents"]
    assert stats["lost"] == expected_lost > 0
    assert stats["overflow"] == 0  # delays of at most 0.65 s = 7 steps fit the buffer


def test_channel_refuses_a_buffer_shorter_than_the_trace_unless_capped():
    trace = synthetic_trace(max_s=0.65)  # delays up to 7 steps
    delay, loss = trace_models(trace, LAYOUT, offset=0)
    with pytest.raises(ValueError, match="beyond the buffer"):
        DelayChannel(LAYOUT, delay, loss, max_delay=4)
    delay, loss = trace_models(trace, LAYOUT, offset=0, max_delay=4)
    env = SeededTransformedEnv(
        CountingMarlEnv(batch=2, n_agents=2, obs_dim=4),
        DelayChannel(LAYOUT, delay, loss, max_delay=4),
    )
    env.rollout(30)
    stats = env.transform.statistics()["agents"]
    late = sum(
        1
        for n in range(2)
        for i in range(2)
        for b in range(2)
        for s in range(1, 31)
        if (d := reference_steps(trace, SENDERS[i][b], i, s % 40)) is not None and d > 4
    )
    assert stats["overflow"] == late > 0, "packets later than the buffer are counted as lost"


def test_random_windows_hit_all_streams_of_an_env_at_once():
    """offset='random': one trace index per (env, step) for every stream, shared by delay and loss,
    different across envs, a function of the seed and episode only."""
    trace = NetworkTrace.load(TASK_TRACE)
    layout = get_layout("mpe/simple_spread_v3")
    delay, loss = trace_models(trace, layout)
    table = delay.replay.table  # [P, A, K], -1 lost
    n = 8

    def window(seed: int, episodes: int = 1) -> list[int]:
        rng = StreamRandom(seed, n, torch.device("cpu"))
        for _ in range(episodes):
            rng.new_episode(torch.ones(n, dtype=torch.bool))
        starts = []
        state = delay.init_state((n, 3, 5), torch.device("cpu"))
        for t in (1, 2, 3):
            rng.begin(torch.full((n,), t))
            d, _ = delay.sample(state, torch.full((n,), t), rng, max_delay=200)
            lost, _ = loss.sample(state, torch.full((n,), t), rng)
            for e in range(n):
                rows = torch.where(d[e] > 200, -1, d[e])
                hits = [p for p in range(trace.n_packets) if torch.equal(table[p], rows)]
                assert hits, "every stream of env e read one and the same trace index"
                assert torch.equal(lost[e], table[hits[0]] < 0), "loss and delay share it"
                if t == 1:
                    starts.append(hits)
                else:
                    assert any((h - (t - 1)) % trace.n_packets in starts[e] for h in hits)
        return [s[0] for s in starts]

    first = window(0)
    assert len(set(first)) > n // 2, "the envs of a batch replay different windows"
    assert window(0) == first, "the same seed gives the same windows"
    assert window(1) != first and window(0, episodes=2) != first


# ------------------------------------------------------------------------------ setting and runner
def test_trace_setting():
    layout = get_layout("vmas/balance")
    s = parse_setting(f"trace:{TASK_TRACE}:offset=3:stride=10:round=ceil:hz=50+max:12")
    assert s.is_trace and s.max_delay == 12 and s.fixed_delay is None
    delay, loss = s.channel_models(layout)
    assert isinstance(delay, TraceDelay) and isinstance(loss, TraceLoss)
    assert delay.max_delay == 12 and delay.replay.offset == 3 and delay.replay.stride == 10
    DelayChannel(layout, delay, loss, **s.channel_kwargs())
    full = parse_setting(f"trace:{TASK_TRACE}")
    assert full.max_delay == int(NetworkTrace.load(TASK_TRACE).delay_steps().max())
    with pytest.raises(ValueError, match="layout"):
        full.channel_models()
    for bad, match in [
        (f"trace:{TASK_TRACE}+bernoulli:0.1", "own losses"),
        (f"trace:{TASK_TRACE}+hold:0.5", "own losses"),
        (f"trace:{TASK_TRACE}:speed=3", "key=value"),
        (f"trace:{TASK_TRACE}:hz=10", "recorded at 50 Hz"),
        (f"trace:{TASK_TRACE}:offset=soon", "offset"),
        (f"trace:{TASK_TRACE}:round=up", "round"),
        ("trace:no/such/file.npz", "not found"),
        (f"fixed:2+trace:{TASK_TRACE}", "two delay models"),
    ]:
        with pytest.raises((ValueError, FileNotFoundError), match=match):
            parse_setting(bad)


def test_runner_replays_a_trace(tmp_path):
    from torchrl_delay.experiments.runner import run_experiment

    setting = f"trace:{TASK_TRACE}+max:12"
    config = {
        "task": "vmas/balance",
        "policy": "artifacts/policies/mappo_vmas_balance.pt",
        "methods": ["undelayed", "stale"],
        "settings": [setting],
        "seeds": [0],
        "episodes": 2,
        "max_steps": 8,
        "progress": False,
        "out_dir": str(tmp_path),
    }
    rows = run_experiment(config)
    by = {(r["method"], r["setting"]): r["mean_return"] for r in rows}
    assert by[("stale", setting)] != by[("undelayed", "none")], "the trace delays the blocks"


def test_trace_models_for_several_groups():
    g2 = GroupLayout("others", 2, 2, (Block("x", (Segment(1, 1),), source="agent:agent_0"),))
    layout = ObservationLayout("two", (GROUP, g2))
    trace = synthetic_trace(n=5)
    delay, loss = trace_models(trace, layout, offset=0)
    assert set(delay) == {"agents", "others"} and set(loss) == {"agents", "others"}
    recv, send = stream_nodes(layout)["others"]
    assert recv.tolist() == [2, 3]  # after the first group's two receivers
    assert send.tolist() == [[0], [0]]  # agent_0 of the group "agents" is node 0
    assert stream_nodes(layout)["agents"][1].tolist() == [[4, 1], [4, 0]]  # entity a: node 4
    DelayChannel(layout, delay, loss)


# ------------------------------------------------------------------------- generator without ns-3
def test_generator_options_are_checked_and_the_command_has_help(capsys, monkeypatch):
    from torchrl_delay.network import TraceConfig, generate_trace, ns3_trace

    with pytest.raises(SystemExit) as exit_:
        ns3_trace.main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "--background-mbps" in out and "--rate-manager" in out and "--positions" in out
    for bad, match in [
        ({"n_nodes": 1}, "n_nodes"),
        ({"standard": "80211z"}, "standard"),
        ({"packet_bytes": 4}, "packet_bytes"),
        ({"background_flows": 2}, "background_mbps"),
        ({"positions": np.zeros((4, 2))}, "4 nodes"),
        ({"positions": np.full((3, 6, 2), np.nan)}, "finite"),
        ({"duration": 0.01}, "one period"),
    ]:
        with pytest.raises(ValueError, match=match):
            TraceConfig(**{"n_nodes": 6, **bad})
    grid = TraceConfig(n_nodes=5, placement="grid", spacing=10).node_positions()
    assert grid.shape == (1, 5, 3) and grid[0, 4].tolist() == [10.0, 10.0, 0.0]
    monkeypatch.setattr(ns3_trace, "ns3_available", lambda: False)
    with pytest.raises(ModuleNotFoundError, match=r"\.\[network\]"):
        generate_trace(n_nodes=3)
