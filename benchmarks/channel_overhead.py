"""Overhead of the delay channel over the bare env step, VMAS balance, measured side by side.

For each batch size the bare env, the env with a :class:`DelayChannel`, and the same without the
``packets`` output (what a delay-unaware evaluation needs) run interleaved so that machine load hits
all alike; the figure is the median
time per control step over the repeats, after a warm-up, in inference mode, with a fixed action (no
policy cost). Run::

    python benchmarks/channel_overhead.py                 # 1, 64, 1024 envs
    python benchmarks/channel_overhead.py --envs 4096 --steps 50
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import torch
from torchrl.envs import TransformedEnv

from torchrl_delay.channel import DelayChannel, GilbertElliottLoss, UniformDelay
from torchrl_delay.envs import make_env, task_layout


def time_rollout(env, steps: int, action: torch.Tensor) -> float:
    """Seconds per control step of a ``steps``-long loop of ``env.step_and_maybe_reset``."""
    td = env.reset()
    td["agents", "action"] = action
    start = time.perf_counter()
    for _ in range(steps):
        _, td = env.step_and_maybe_reset(td)
        td["agents", "action"] = action
    return (time.perf_counter() - start) / steps


VARIANTS = ("bare", "channel", "channel_no_packets")


def measure(num_envs: int, steps: int, repeats: int, seed: int = 0) -> dict:
    task = "vmas/balance"
    layout = task_layout(task)

    def channel(emit_packets: bool):
        return TransformedEnv(
            make_env(task, num_envs=num_envs, seed=seed, max_steps=200),
            DelayChannel(
                layout,
                UniformDelay(3, 9),
                GilbertElliottLoss.from_rate(0.1, 3.0),
                max_delay=12,
                emit_packets=emit_packets,
            ),
        )

    envs = {
        "bare": make_env(task, num_envs=num_envs, seed=seed, max_steps=200),
        "channel": channel(True),
        "channel_no_packets": channel(False),
    }
    action = torch.zeros(envs["bare"].full_action_spec["agents", "action"].shape)
    for env in envs.values():  # warm-up
        time_rollout(env, min(steps, 20), action)
    times = {name: [] for name in envs}
    for _ in range(repeats):  # interleaved, so that machine load hits every variant alike
        for name, env in envs.items():
            times[name].append(time_rollout(env, steps, action))
    med = {name: statistics.median(t) for name, t in times.items()}
    n_agents = action.shape[-2]
    row = {"num_envs": num_envs}
    for name in VARIANTS:
        row[f"{name}_ms"] = 1e3 * med[name]
        if name != "bare":
            row[f"{name}_overhead_pct"] = 100.0 * (med[name] - med["bare"]) / med["bare"]
    row["channel_agent_steps_per_s"] = num_envs * n_agents / med["channel"]
    return row


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 64, 1024])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--json", type=str, default=None, help="also write the rows to this file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(
        f"machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"threads={args.threads}; delay U[3,9], Gilbert-Elliott loss 10 % (bursts of 3), max_delay=12"
    )
    print(
        f"{'envs':>6} {'bare ms/step':>13} {'+channel ms/step':>17} {'overhead':>9} "
        f"{'no-packets ms':>14} {'overhead':>9} {'agent-steps/s':>14}"
    )
    rows = []
    with torch.inference_mode():
        for n in args.envs:
            row = measure(n, args.steps, args.repeats)
            rows.append(row)
            print(
                f"{n:>6} {row['bare_ms']:>13.3f} {row['channel_ms']:>17.3f} "
                f"{row['channel_overhead_pct']:>8.1f}% {row['channel_no_packets_ms']:>14.3f} "
                f"{row['channel_no_packets_overhead_pct']:>8.1f}% {row['channel_agent_steps_per_s']:>14.0f}"
            )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
