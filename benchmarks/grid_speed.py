"""The paper grid's cost per job, measured side by side: the env path and the seeds per roll-out.

For each task config (``configs/paper/<name>.yaml``), a slice of its grid: the methods
``undelayed``, ``stale`` and ``gru_kalman`` at a fixed delay of 6 on ``--seeds`` seeds, at the
config's episodes per seed and ``--steps`` steps per episode (the per-step cost is what the grid
pays; episodes are cut short so a repeat takes seconds). Three ways of running the same jobs,
interleaved over ``--repeats`` rounds after a warm-up, medians reported:

* **one seed per roll-out, instance by instance** (mpe and MaMuJoCo tasks): each MaMuJoCo instance
  stepped through MaMuJoCo's ``parallel_env``
  (:class:`~torchrl_delay.envs.batched.ParallelEnvInstance`, where
  :class:`~torchrl_delay.envs.mujoco_batch.MaMuJoCoBatch` runs MuJoCo's step per instance and the
  rewards and observations as arrays), each mpe2 world on its own
  (:class:`~torchrl_delay.envs.batched.MPEInstance`, where
  :class:`~torchrl_delay.envs.mpe_batch.MPEBatch` steps them all as arrays);
* **one seed per roll-out** (``seed_batch: 1``): today's env path, one env of ``episodes``
  instances per job;
* **seeds in one roll-out** (``seed_batch`` = ``--seeds``): one env of ``seeds x episodes``
  instances per (method, setting), each seed's segment seeded as its own run
  (:func:`~torchrl_delay.seeding.seed_segments`); VMAS tasks cannot be seeded by segments and run
  seed by seed (their row shows the same cost twice).

Each way's returns are compared with the first way's (the largest difference is printed: 0 means
the same numbers), and the cost is given as microseconds per instance-step (one env instance
advanced by one control step, everything included: env, channel, filter, policy) with the
speed-up over the slowest way. One thread (``torch.set_num_threads(1)``), as the grid's workers.
Run::

    python benchmarks/grid_speed.py                                # the default tasks (~6 min)
    python benchmarks/grid_speed.py --configs mamujoco_walker2d_2x3 --steps 200 --repeats 5
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from pathlib import Path

import torch
import yaml

from torchrl_delay.experiments import runner
from torchrl_delay.experiments.settings import parse_setting

DEFAULT_CONFIGS = (
    "mamujoco_walker2d_2x3",
    "mamujoco_reacher_2x1",
    "mujoco_inverted_pendulum",
    "mpe_simple_tag_v3_pretrained_prey_qmix_rnn",
    "mpe_simple_spread_v3_qmix_rnn",
    "vmas_balance",
)
METHODS = ("undelayed", "stale", "gru_kalman")
WAYS = (
    "one seed per roll-out, instance by instance",
    "one seed per roll-out",
    "seeds in one roll-out",
)


def _context(name: str, steps: int) -> runner._Context:
    with open(Path("configs/paper") / f"{name}.yaml") as f:
        config = yaml.safe_load(f)
    config.update(max_steps=min(steps, config["max_steps"]), methods=list(METHODS), progress=False)
    run = runner._prepare(config, {})
    return runner._context(run.key, run.numeric, {})


def _instance_by_instance(enabled: bool) -> None:
    """Make the factories step each instance on its own (``enabled``), or as they do."""
    from torchrl_delay.envs import batched, mpe_batch, mujoco_batch

    if not hasattr(_instance_by_instance, "own"):
        _instance_by_instance.own = (mujoco_batch.MaMuJoCoBatch, mpe_batch.supports)
    mamujoco, supports = _instance_by_instance.own

    def one_by_one(instances):  # MaMuJoCo's parallel_env of each instance, stepped on its own
        return [batched.ParallelEnvInstance(instance.env) for instance in instances]

    mujoco_batch.MaMuJoCoBatch = one_by_one if enabled else mamujoco
    mpe_batch.supports = (lambda raw_env: False) if enabled else supports


def _run(ctx, way: int, seeds: list[int]) -> tuple[float, list[torch.Tensor]]:
    setting = parse_setting("fixed:6")
    _instance_by_instance(way == 0)
    try:
        start = time.perf_counter()
        out = []
        for method in METHODS:
            s = setting if method != "undelayed" else parse_setting("none")
            if way == 2:
                out += ctx.evaluate_seeds(method, s, seeds)
            else:
                out += [ctx.evaluate(method, s, seed) for seed in seeds]
        return time.perf_counter() - start, out
    finally:
        _instance_by_instance(False)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--configs", nargs="+", default=list(DEFAULT_CONFIGS))
    parser.add_argument("--seeds", type=int, default=8, help="seeds per (method, setting)")
    parser.add_argument("--steps", type=int, default=50, help="steps per episode")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default="outputs/benchmarks/grid_speed.md")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    seeds = list(range(args.seeds))
    lines = [
        "# The grid's cost per job (`benchmarks/grid_speed.py`)",
        "",
        f"Machine: {platform.platform()}, {platform.machine()}, torch {torch.__version__}, 1 "
        f"thread; methods {', '.join(METHODS)} at fixed:6, {args.seeds} seeds, at most {args.steps} "
        f"steps per episode, medians of {args.repeats} interleaved repeats after a warm-up.",
        "",
        "Ways (the script's docstring): each instance stepped on its own (MaMuJoCo through its "
        "PettingZoo layer, mpe2 one world at a time), the tasks' env path, and the 8 seeds of a "
        "(method, setting) in one roll-out (`seed_batch: 8`). The return difference is against "
        "the first way's returns of the same seeds and episodes.",
        "",
        "| config | episodes x steps per seed | way | us per instance-step | speed-up | max return "
        "difference |",
        "|---|---|---|---|---|---|",
    ]
    for name in args.configs:
        ctx = _context(name, args.steps)
        episodes = ctx.config["episodes"]
        steps = ctx.config["max_steps"]
        task = str(ctx.config["task"] or ctx.config["layout"])
        ways = [0, 1, 2] if task.startswith(("mpe/", "mamujoco/", "mujoco/")) else [1, 2]
        times: dict[int, list[float]] = {w: [] for w in ways}
        returns: dict[int, list[torch.Tensor]] = {}
        for w in ways:  # warm-up, and the returns to compare
            returns[w] = _run(ctx, w, seeds)[1]
        for _ in range(args.repeats):
            for w in ways:
                times[w].append(_run(ctx, w, seeds)[0])
        instance_steps = len(METHODS) * len(seeds) * episodes * steps
        cost = {w: 1e6 * statistics.median(times[w]) / instance_steps for w in ways}
        slowest = max(cost.values())
        for w in ways:
            diff = max((a - b).abs().max().item() for a, b in zip(returns[w], returns[ways[0]]))
            row = (
                f"| {name} | {episodes} x {steps} | {WAYS[w]} | {cost[w]:.0f} | {slowest / cost[w]:.2f}x "
                f"| {diff:.3g} |"
            )
            lines.append(row)
            print(row, flush=True)
        runner._CONTEXTS.clear()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
