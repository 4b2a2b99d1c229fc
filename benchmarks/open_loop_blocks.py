"""Open-loop RMSE per block of several world models of one task, on the same held-out data.

Every model (per-block, receiver context, joint receiver) is rolled out open-loop for ``--horizon``
steps from the true state (:func:`~torchrl_delay.world_model.open_loop_by_block`) on delay-free
data of the task's world-model config (its env and data-collecting policy), collected with a seed
that no shipped model was trained on. Each model gets the streams it reads (per-block or joint,
with or without the receiver context) from one collection of that seed, so the rows compare the
models on the same trajectories. Prints a markdown table (one column per layout block), and writes
it with ``--out``::

    python benchmarks/open_loop_blocks.py --config configs/world_model/mpe_simple_tag_v3_chase.yaml \
        --models artifacts/world_models/mpe_simple_tag_v3_chase.pt \
                 artifacts/world_models/mpe_simple_tag_v3_chase_context.pt \
                 artifacts/world_models/mpe_simple_tag_v3_chase_joint.pt
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from torchrl_delay.cli.train_world_model import (
    WorldModelJobConfig,
    collecting_policy,
    resolve_job,
)
from torchrl_delay.config import load_config
from torchrl_delay.filtering.models import known_inputs_of
from torchrl_delay.policies import with_policy_inputs
from torchrl_delay.world_model import collect_streams, load_world_model, open_loop_by_block


def kind(model) -> str:
    """How a model reads its streams, for the table."""
    names = {"local": "receiver context", "action": "own actions"}
    parts = ["joint" if model.joint else "per-block"]
    parts += [names[k] for k in known_inputs_of(model)]
    return " + ".join(parts)


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", required=True, help="the task's world-model config (YAML)")
    parser.add_argument("--models", nargs="+", required=True, help="world-model checkpoints")
    parser.add_argument("--group", default=None, help="layout group (default: the first)")
    parser.add_argument("--frames", type=int, default=20_000, help="held-out env steps")
    parser.add_argument("--seed", type=int, default=1000, help="seed of the held-out data")
    parser.add_argument("--horizon", type=int, default=12, help="open-loop steps")
    parser.add_argument("--out", default=None, help="write the table to this markdown file")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    cfg = load_config(WorldModelJobConfig, args.config)
    job = resolve_job(cfg)
    g = job.layout.groups[0] if args.group is None else job.layout[args.group]
    policy = collecting_policy(cfg, job, g)
    data = {}
    rows = []
    for path in args.models:
        model = load_world_model(path, job.layout)
        parts = known_inputs_of(model)
        variant = (model.joint, "local" in parts, "action" in parts)
        if variant not in data:
            buffer = collect_streams(
                with_policy_inputs(job.factory, policy, job.layout),
                policy=policy,
                num_envs=cfg.data.num_envs,
                frames=args.frames,
                seed=args.seed,
                max_steps=cfg.data.max_steps,
                layout=job.layout,
                group=g.group,
                context=variant[1],
                actions=variant[2],
                joint=variant[0],
            )
            data[variant] = buffer[:]
        rmse = open_loop_by_block(model, data[variant], g, args.horizon)
        rows.append((Path(path).name, kind(model), rmse))
    names = [b.name for b in g.blocks]
    lines = [
        f"Open-loop RMSE after {args.horizon} steps per block (absolute units), {job.task}"
        f"{f' ({g.group})' if g.group else ''}: delay-free data of `{args.config}` with seed "
        f"{args.seed}, {args.frames} env steps (`python benchmarks/open_loop_blocks.py`).",
        "",
        "| model | streams | " + " | ".join(names) + " | RMS over blocks |",
        "|---|---|" + "---|" * (len(names) + 1),
    ]
    for name, how, rmse in rows:
        values = [rmse[n] for n in names]
        mean = (sum(v * v for v in values) / len(values)) ** 0.5
        lines.append(
            f"| {name} | {how} | " + " | ".join(f"{v:.4f}" for v in values) + f" | {mean:.4f} |"
        )
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    return text


if __name__ == "__main__":
    main()
