"""The model's work per receiver: per-block against joint receiver streams, side by side.

For each world model given (``name=checkpoint``) the task's env runs with the channel and the
GRU–Kalman filter at each fixed delay, on the same seed and actions (the task's shipped policy), and
the filter's counters (:meth:`~torchrl_delay.filtering.BeliefFilter.statistics`) give the GRU
*stream-steps* per control step and receiver (``model_steps / receiver_steps``), the streams each
receiver holds, and the GRU batch rows per receiver; the wall time per control step of the filtered
env (median of interleaved repeats, one thread) is printed beside it. A per-block model runs ``d``
steps on each of the receiver's ``K`` block streams at a fixed delay ``d``; a joint model ``d`` (at
most ``d + 1``) steps on one stream of every block::

    python benchmarks/joint_cost.py --task mpe/simple_tag_v3 \
        --policy artifacts/policies/chase_mpe_simple_tag_v3.pt \
        --models per-block=artifacts/world_models/mpe_simple_tag_v3_chase.pt \
                 joint=artifacts/world_models/mpe_simple_tag_v3_chase_joint.pt
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
from torchrl.envs import Compose

from torchrl_delay.channel import DelayChannel, FixedDelay
from torchrl_delay.envs import make_env
from torchrl_delay.experiments.config import SHIPPED_CHECKPOINTS
from torchrl_delay.filtering import BeliefFilter
from torchrl_delay.layouts import get_layout
from torchrl_delay.policies import load_policy
from torchrl_delay.seeding import SeededTransformedEnv
from torchrl_delay.world_model import load_world_model


def measure(task, model, policy, delay, envs, steps, seed=0):
    layout = get_layout(task)
    filt = BeliefFilter(layout, model)
    env = SeededTransformedEnv(
        make_env(task, num_envs=envs, seed=seed, max_steps=steps),
        Compose(DelayChannel(layout, FixedDelay(delay)), filt),
    )
    env.set_seed(seed)
    with torch.inference_mode():
        start = time.perf_counter()
        env.rollout(steps, policy, break_when_any_done=False)
        wall = time.perf_counter() - start
    s = next(iter(filt.statistics().values()))
    env.close()
    return s, wall / steps


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="mpe/simple_tag_v3")
    parser.add_argument("--models", nargs="+", required=True, help="name=checkpoint")
    parser.add_argument("--policy", default=None, help="policy checkpoint (default: shipped)")
    parser.add_argument("--delays", default="6,12")
    parser.add_argument("--envs", type=int, default=16)
    parser.add_argument("--steps", type=int, default=25)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    policy_path = args.policy or SHIPPED_CHECKPOINTS[args.task][0]
    policy = load_policy(policy_path, task=args.task)
    layout = get_layout(args.task)
    models = {}
    for spec in args.models:
        name, _, path = spec.partition("=")
        models[name] = load_world_model(path, layout, task=args.task)
    lines = [
        f"GRU work per receiver and control step, {args.task}, {args.envs} envs x {args.steps} "
        f"steps, policy `{policy_path}` (`python benchmarks/joint_cost.py`); wall time: median "
        f"of {args.repeats} interleaved repeats, one thread.",
        "",
        "| model | delay | streams per receiver | GRU stream-steps per receiver | GRU steps per "
        "stream | ms per control step |",
        "|---|---|---|---|---|---|",
    ]
    for d in (int(v) for v in args.delays.split(",")):
        walls: dict[str, list[float]] = {n: [] for n in models}
        stats = {}
        for _ in range(args.repeats):
            for name, model in models.items():
                s, wall = measure(args.task, model, policy, d, args.envs, args.steps)
                walls[name].append(wall)
                stats[name] = s
        for name in models:
            s = stats[name]
            lines.append(
                f"| {name} | {d} | {s['stream_steps'] / s['receiver_steps']:.0f} | "
                f"{s['model_steps'] / s['receiver_steps']:.2f} | "
                f"{s['model_steps'] / s['stream_steps']:.2f} | "
                f"{1000 * statistics.median(walls[name]):.2f} |"
            )
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    return text


if __name__ == "__main__":
    main()
