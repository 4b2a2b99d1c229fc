"""The ns-3 trace generator against ns-3's own FlowMonitor, its seeding, mobility and command line.

Skipped without the simulator (``pip install -e ".[network]"``); importing ns-3 takes about 20 s,
the simulations a few seconds each.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ns")

from torchrl_delay.channel import NetworkTrace
from torchrl_delay.network import TraceConfig, generate_trace
from torchrl_delay.network.ns3_trace import main


def test_trace_equals_flow_monitor_per_flow():
    """Per flow: FlowMonitor's tx and rx counts equal the trace's packets and arrivals exactly, and
    its mean delay equals the trace's within 1 us.

    Tolerances: both observe the same packets of the same run (the socket send and the IP send
    happen at the same simulated instant, as do the IP and socket receptions), so counts must be
    equal; the trace stores delays in whole microseconds (each rounded by at most 0.5 us), so the
    means may differ by at most 0.5 us.
    """
    config = TraceConfig(
        n_nodes=5, rate_hz=50, duration=2, warmup=0.5, background_flows=2, background_mbps=15
    )
    trace, monitor = generate_trace(config, flow_monitor=True)
    stats = trace.flow_statistics()
    assert set(monitor) == set(stats) == set(trace.flows())
    lossy = slow = 0
    for flow, fm in monitor.items():
        ours = stats[flow]
        assert fm["tx"] == ours["sent"] == 100, flow
        assert fm["rx"] == ours["received"], flow
        if ours["received"]:
            assert abs(fm["mean_delay"] - ours["mean_delay"]) <= 1e-6, flow
        lossy += ours["loss"] > 0
        slow += ours["mean_delay"] > 5e-3
    assert lossy and slow, "the loaded network must lose and queue packets for the check to bite"


def test_same_options_give_the_same_trace_and_the_seed_changes_it():
    config = TraceConfig(n_nodes=4, rate_hz=20, duration=2)
    a, b = generate_trace(config), generate_trace(config)
    assert np.array_equal(a.received, b.received) and np.array_equal(a.delay_us, b.delay_us)
    assert np.array_equal(a.send_time, b.send_time)
    c = generate_trace(config, seed=2)
    assert not np.array_equal(a.delay_us, c.delay_us)
    assert a.settings["config"]["seed"] == 1 and c.settings["config"]["seed"] == 2


def test_rollout_positions_move_the_nodes_out_of_range():
    """A [T, N, 2] roll-out: nodes 5 m apart for 3 s, then 3 km apart."""
    steps = 60
    spread = np.where(np.arange(steps) < 30, 5.0, 3000.0)
    positions = np.stack([np.stack([k * spread, np.zeros(steps)], -1) for k in range(3)], 1)
    trace = generate_trace(n_nodes=3, rate_hz=10, duration=6, positions=positions)
    off = ~np.eye(3, dtype=bool)
    early = trace.received[off][:, :10].mean()
    late = trace.received[off][:, -10:].mean()
    assert early == 1.0 and late == 0.0
    assert trace.settings["positions"] == {"shape": [steps, 3, 2]}


def test_broadcast_reaches_every_receiver():
    trace = generate_trace(n_nodes=4, rate_hz=10, duration=2, broadcast=True)
    off = ~np.eye(4, dtype=bool)
    assert trace.received[off].mean() > 0.95
    with pytest.raises(ValueError, match="unicast"):
        generate_trace(n_nodes=4, rate_hz=10, duration=1, broadcast=True, flow_monitor=True)


def test_command_line_writes_a_trace(tmp_path, capsys):
    out = tmp_path / "t.npz"
    main([str(out), "--nodes", "3", "--rate", "10", "--duration", "1", "--placement", "circle"])
    trace = NetworkTrace.load(out)
    assert trace.n_nodes == 3 and trace.n_packets == 10 and trace.period == 0.1
    assert trace.settings["config"]["placement"] == "circle"
    assert "3 nodes x 10 packets" in capsys.readouterr().out
