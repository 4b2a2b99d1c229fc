"""``torchrl-delay-experiment``: run one experiment (methods × delay settings × seeds) from a config.

Examples::

    torchrl-delay-experiment --config configs/quickstart.yaml
    torchrl-delay-experiment --config configs/quickstart.yaml seeds=[0] episodes=8 out_dir=outputs/q
    torchrl-delay-experiment --config configs/quickstart.yaml backend=process workers=2
    torchrl-delay-experiment --config configs/quickstart.yaml backend=ray ray_address=auto
    torchrl-delay-experiment --config configs/quickstart.yaml \\
        "world_model={agents: artifacts/world_models/vmas_balance.pt}"
    torchrl-delay-experiment task=null env=examples.gym_single_agent:make_env \\
        layout=examples.gym_single_agent:make_layout policy=examples.gym_single_agent:make_policy \\
        "methods=[undelayed,stale,kinematic]" "settings=[fixed:2,fixed:4]"

An experiment runs a registered task (``task``: its env, layout and shipped checkpoints) or your own
env: ``env``, ``layout`` and ``policy`` as ``module:function`` (``env`` called with ``num_envs``,
``seed`` and ``max_steps``; ``policy`` with ``env``), modules found from the working directory.

The jobs (method, delay setting, seed) are independent and give the same numbers on every backend
(``sequential``, ``process``, ``ray``) with the default ``--threads 1`` (workers always run one torch
thread). Writes ``results.csv``, ``settings.json``, ``table.md`` and a plot to ``out_dir``, and
each finished job's result to ``out_dir/cells/`` as it completes: the same command run again (after
an interruption, or with more seeds) runs only the jobs not done yet (``resume=false``: all).
"""

from __future__ import annotations

import argparse

from torchrl_delay.config import add_config_arguments, config_from_args
from torchrl_delay.experiments.config import ExperimentConfig

__all__ = ["main"]


def build_parser() -> argparse.ArgumentParser:
    """The command's parser: ``[--config FILE] [--threads N] [KEY=VALUE ...]``."""
    parser = argparse.ArgumentParser(
        prog="torchrl-delay-experiment",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads of this process (workers use 1)"
    )
    return add_config_arguments(parser, ExperimentConfig)


def main(argv: list[str] | None = None) -> None:
    """Parse ``argv`` (default ``sys.argv[1:]``) and run the experiment."""
    parser = build_parser()
    args = parser.parse_intermixed_args(argv)
    config = config_from_args(ExperimentConfig, args, parser)
    # imported after parsing: --help and usage errors answer without importing torchrl
    import torch

    from torchrl_delay.experiments.runner import run_experiment

    torch.set_num_threads(args.threads)
    run_experiment(config)


if __name__ == "__main__":
    main()
