"""Delay and loss of the shipped network traces against the number of nodes (agents).

Run from the repository root (reads ``artifacts/network/*.npz``, needs no ns-3)::

    python scripts/network_figure.py

Writes ``results/network/delay_loss_vs_agents.png`` (median, 90th and 99th percentile of the delay
of the packets that arrived, and the share of packets lost, per trace) and
``results/network/traces.md`` (the same numbers, plus the delay in control steps).
"""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from torchrl_delay.channel import NetworkTrace

SOURCE = Path("artifacts/network")
OUT = Path("results/network")
NAME = re.compile(r"^n(\d+)_(\d+)hz(_load)?\.npz$")


def statistics() -> list[dict]:
    rows = []
    for path in sorted(SOURCE.glob("*.npz")):
        m = NAME.match(path.name)
        if not m:
            continue
        t = NetworkTrace.load(path)
        off = ~np.eye(t.n_nodes, dtype=bool)
        got = t.received[off]
        ms = t.delay_us[off][got] * 1e-3
        steps = t.delay_steps()[off][got]
        rows.append(
            {
                "file": path.name,
                "nodes": int(m[1]),
                "hz": int(m[2]),
                "load": bool(m[3]),
                "packets": int(got.size),
                "loss": float(1 - got.mean()),
                "p50": float(np.percentile(ms, 50)),
                "p90": float(np.percentile(ms, 90)),
                "p99": float(np.percentile(ms, 99)),
                "steps_mean": float(steps.mean()),
                "steps_p90": int(np.percentile(steps, 90)),
                "steps_max": int(steps.max()),
            }
        )
    return rows


def figure(rows: list[dict], path: Path) -> None:
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for col, hz in enumerate((10, 50)):
        for load, color in ((False, "tab:blue"), (True, "tab:red")):
            sel = sorted(
                (r for r in rows if r["hz"] == hz and r["load"] == load), key=lambda r: r["nodes"]
            )
            if not sel:
                continue
            n = [r["nodes"] for r in sel]
            label = "2 x 15 Mbit/s background" if load else "no background"
            ax = axes[0, col]
            ax.plot(n, [r["p50"] for r in sel], "o-", color=color, label=f"{label}: median")
            ax.fill_between(
                n, [r["p50"] for r in sel], [r["p90"] for r in sel], color=color, alpha=0.2
            )
            ax.plot(n, [r["p99"] for r in sel], "^--", color=color, label=f"{label}: p99")
            axes[1, col].plot(n, [100 * r["loss"] for r in sel], "o-", color=color, label=label)
        axes[0, col].axhline(1000 / hz, color="gray", lw=0.8, ls=":")
        axes[0, col].text(3, 1000 / hz * 1.1, "one control period", color="gray", fontsize=8)
        axes[0, col].set_yscale("log")
        axes[0, col].set_title(f"{hz} Hz: delay of delivered packets (band: p50 to p90)")
        axes[0, col].set_ylabel("delay (ms)")
        axes[1, col].set_title(f"{hz} Hz: packets lost")
        axes[1, col].set_ylabel("lost (%)")
        axes[1, col].set_xlabel("nodes (each sends 200 B to every other node)")
        axes[1, col].set_xticks([3, 6, 8, 16])
    axes[0, 0].legend(fontsize=7)
    axes[1, 0].legend(fontsize=7)
    fig.suptitle("802.11n ad hoc (ns-3), nodes on a line 5 m apart, MinstrelHt")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def table(rows: list[dict]) -> str:
    lines = [
        "| trace | nodes | rate | background | loss | delay p50 / p90 / p99 (ms) | steps mean / p90 / max |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in sorted(rows, key=lambda r: (r["hz"], r["load"], r["nodes"])):
        lines.append(
            f"| `{r['file']}` | {r['nodes']} | {r['hz']} Hz | {'2 x 15 Mbit/s' if r['load'] else '-'} "
            f"| {100 * r['loss']:.1f} % | {r['p50']:.2f} / {r['p90']:.2f} / {r['p99']:.2f} "
            f"| {r['steps_mean']:.2f} / {r['steps_p90']} / {r['steps_max']} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    rows = statistics()
    figure(rows, OUT / "delay_loss_vs_agents.png")
    header = (
        "# Shipped network traces\n\nMade by `python scripts/network_figure.py` from "
        "`artifacts/network/` (written by `python scripts/network_traces.py`). Delays of the "
        "packets that arrived; steps: `ceil(delay / period)`.\n\n"
    )
    (OUT / "traces.md").write_text(header + table(rows))
    print(table(rows))


if __name__ == "__main__":
    main()
