"""Regenerate the shipped network traces of ``artifacts/network/`` with ns-3 (the ``network`` extra).

Run from the repository root (one process, so ns-3 is imported once; a few minutes on 2 cores)::

    python scripts/network_traces.py            # every trace
    python scripts/network_traces.py n6_10hz    # only the traces whose name starts with this

Every trace: 802.11n ad hoc, MinstrelHt rate control, 16 dBm, nodes on a line 5 m apart, 200-byte
unicast state packets from every node to every other node, random tick phases, 1 s warm-up, ns-3
seed 1 / run 1. ``_load`` adds two background stations near the centre, each sending 15 Mbit/s of
1000-byte UDP packets to a node (a channel close to saturation). The 6-node traces serve the three
tasks of ``configs/network/`` (3 agents plus up to 3 entity sources each); the 3-, 8- and 16-node
traces show how delay and loss grow with the number of nodes (``scripts/network_figure.py``).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from torchrl_delay.network import TraceConfig, generate_trace

OUT = Path("artifacts/network")
LOAD = {"background_flows": 2, "background_mbps": 15.0}


def traces() -> dict[str, TraceConfig]:
    out = {}
    for n in (3, 6, 8, 16):
        for hz in (10, 50):
            # 6-node task traces: 60 s; the others 30 s at 10 Hz, 20 s at 50 Hz (file sizes)
            duration = 60.0 if n == 6 else (30.0 if hz == 10 else 20.0)
            for load in (False, True):
                name = f"n{n}_{hz}hz" + ("_load" if load else "")
                out[name] = TraceConfig(
                    n_nodes=n, rate_hz=float(hz), duration=duration, **(LOAD if load else {})
                )
    return out


def main(prefixes: list[str]) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for name, config in traces().items():
        if prefixes and not any(name.startswith(p) for p in prefixes):
            continue
        start = time.perf_counter()
        trace = generate_trace(config)
        path = trace.save(OUT / f"{name}.npz")
        print(
            f"{path}: {trace.summary()} ({path.stat().st_size / 1024:.0f} KiB, "
            f"{time.perf_counter() - start:.1f} s)",
            flush=True,
        )


if __name__ == "__main__":
    main(sys.argv[1:])
