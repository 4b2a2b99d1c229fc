"""Write ``results/network/summary.md`` from the three runs of ``configs/network/``.

Run from the repository root after the experiments (needs no ns-3)::

    torchrl-delay-experiment --config configs/network/vmas_balance.yaml
    torchrl-delay-experiment --config configs/network/mpe_simple_spread_v3.yaml
    torchrl-delay-experiment --config configs/network/mpe_simple_tag_v3_chase.yaml
    python scripts/network_figure.py
    python scripts/network_summary.py

ρ uses the runner's rules (:func:`~torchrl_delay.experiments.runner.recovery` with
:func:`~torchrl_delay.experiments.runner.gap_noise`): it is only read where the delay's cost
``R_undelayed - R_stale`` exceeds two standard errors of its per-seed (paired) mean.
"""

from __future__ import annotations

import csv
import json
import re
import statistics
from collections import defaultdict
from pathlib import Path

import numpy as np

from torchrl_delay.channel import trace_models
from torchrl_delay.experiments.runner import gap_noise, recovery
from torchrl_delay.layouts import get_layout

OUT = Path("results/network")
RUNS = {
    "vmas_balance": "vmas/balance",
    "mpe_simple_spread_v3": "mpe/simple_spread_v3",
    "mpe_simple_tag_v3_chase": "mpe/simple_tag_v3",
}
METHODS = ("kinematic", "gru_alone", "gru_kalman")


def stream_delays(setting: str, task: str) -> str:
    """Delay (steps) and loss of the flows the task's streams replay from the trace."""
    path = setting.split(":", 1)[1].split("+")[0]
    delay, loss = trace_models(path, get_layout(task), offset=0)
    table = delay.replay.table
    got = table[table >= 0].numpy()
    return f"{got.mean():.2f} / {int(np.percentile(got, 90))} / {got.max()} | {100 * loss.loss_rate():.1f} %"


def run_scale(run: str) -> str:
    """``run: S x E, T steps`` from the run's ``settings.json`` (``run: not run`` without one)."""
    path = OUT / run / "settings.json"
    if not path.exists():
        return f"{run}: not run"
    config = json.loads(path.read_text())
    return f"`{run}` {len(config['seeds'])} x {config['episodes']}, {config['max_steps']} steps"


def main() -> None:
    lines = [
        "# Pre-trained policies behind an 802.11 network simulated in ns-3",
        "",
        "Every method on three tasks, each stream's delays and losses replayed from shipped ns-3 "
        "traces (`artifacts/network/`, `python scripts/network_traces.py`): 802.11n ad hoc, "
        "MinstrelHt, nodes 5 m apart on a line, 200-byte unicast state packets from every node to "
        "every other node; `_load`: two background stations sending 15 Mbit/s each. A block from "
        "agent j uses the flow j → i, each entity (landmark, obstacle, package, line, the prey) is a "
        "sender node of its own; the nodes a task does not use (balance's sixth node, the 8- and "
        "16-node traces' extra nodes) are stations sending like the others. A delay is "
        "`ceil(delay / period)` steps, so an idle network "
        "costs one step; every env and episode replays its own window of the trace (offset=random). "
        "The env steps once per trace period: a 50 Hz trace replays 20 ms of network per env step, "
        "the tasks' dynamics are not re-timed.",
        "",
        "Runs (seeds x episodes per (method, setting), episode length): "
        + "; ".join(run_scale(run) for run in RUNS)
        + ". Each run: `torchrl-delay-experiment --config configs/network/<run>.yaml`, then "
        "`python scripts/network_summary.py`; what the table says is read in the docs' results "
        "page (`docs/results.md`, delays from a real network).",
        "",
        "| task | trace | stream delay (steps) mean / p90 / max | stream loss | R undelayed | R stale | cost (noise) | ρ kinematic | ρ gru_alone | ρ gru_kalman |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    notes = []
    for run, task in RUNS.items():
        path = OUT / run / "results.csv"
        if not path.exists():
            notes.append(f"* `{run}`: not run.")
            continue
        with open(path) as f:
            rows = list(csv.DictReader(f))
        by = defaultdict(dict)
        for r in rows:
            by[(r["method"], r["setting"])][int(r["seed"])] = float(r["mean_return"])
        undelayed = by[("undelayed", "none")]
        settings = sorted({s for m, s in by if s != "none"})
        table_md = (OUT / run / "table.md").read_text()
        took = re.search(r"\((\d+) s\)", table_md)
        notes.append(f"* `{run}`: {took[1] if took else '?'} s ({task}).")
        for s in settings:
            stale = by[("stale", s)]
            noise = gap_noise(undelayed, stale)
            ru, rs = statistics.fmean(undelayed.values()), statistics.fmean(stale.values())
            cells = []
            for m in METHODS:
                rho = recovery(statistics.fmean(by[(m, s)].values()), rs, ru, noise)
                cells.append("-" if rho != rho else f"{rho:.2f}")
            name = s.split("/")[-1].removesuffix(".npz")
            cost = ru - rs
            flag = "" if cost > noise else " (within noise: ρ not read)"
            lines.append(
                f"| {task} | `{name}` | {stream_delays(s, task)} | {ru:.2f} | {rs:.2f} | "
                f"{cost:.2f} ({noise:.2f}){flag} | " + " | ".join(cells) + " |"
            )
    lines += [
        "",
        "ρ = (R − R_stale) / (R_undelayed − R_stale); `-`: the delay's cost is within the noise "
        "(two standard errors of the per-seed paired gap, at least 1 % of the undelayed return), "
        "where ρ would be noise. Stream delay and loss: over the packets of the flows the task's "
        "streams replay (whole trace).",
        "",
        "Run times:",
        *notes,
        "",
        "## The traces",
        "",
        "![delay and loss against the number of nodes](delay_loss_vs_agents.png)",
        "",
        "`python scripts/network_figure.py` (numbers: [traces.md](traces.md)).",
        "",
    ]
    (OUT / "summary.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
