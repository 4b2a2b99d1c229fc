"""Network traces: per-packet delays and losses of a simulated 802.11 network (ns-3).

:func:`generate_trace` runs an ns-3 simulation of ``N`` nodes that each send their state packet to
every other node at the control rate and returns a
:class:`~torchrl_delay.channel.trace.NetworkTrace`; the console command
``torchrl-delay-network-trace`` writes one to a file. ns-3 is an optional dependency
(``pip install -e ".[network]"``), imported only when a simulation runs: replaying a trace
(:class:`~torchrl_delay.channel.TraceDelay`, :class:`~torchrl_delay.channel.TraceLoss`, the
``trace:<file>`` setting) needs no simulator.
"""

from torchrl_delay.network.ns3_trace import TraceConfig, generate_trace, ns3_available

__all__ = ["TraceConfig", "generate_trace", "ns3_available"]
