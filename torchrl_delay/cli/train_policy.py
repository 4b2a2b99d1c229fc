"""Train a delay-free policy from a typed config (``torchrl-delay-train-policy``).

Usage::

    torchrl-delay-train-policy --config configs/mappo_vmas_balance.yaml
    torchrl-delay-train-policy --config configs/qmix_mpe_simple_spread_v3.yaml lr=1e-4 seed=1
    torchrl-delay-train-policy --config configs/mappo_vmas_balance.yaml --resume total_frames=900000
    torchrl-delay-train-policy --config configs/mappo_vmas_balance.yaml --out artifacts/policies

The config's ``algorithm`` picks the config class and the trainer: ``mappo``
(:class:`~torchrl_delay.policies.MAPPOConfig`, :func:`~torchrl_delay.policies.train_mappo`),
``qmix`` (:class:`~torchrl_delay.policies.QMIXConfig`, :func:`~torchrl_delay.policies.train_qmix`)
or ``chase`` (the scripted Tag predators, :class:`~torchrl_delay.policies.ChaseConfig`: nothing to
train, evaluated and written by :func:`~torchrl_delay.policies.heuristic.ship_chase_policy`).
``KEY=VALUE`` words override single fields (``a.b=VALUE`` for a nested one).

Writes into ``--out`` (default ``outputs/policies``): ``<name>.pt`` + ``<name>.json`` (the best
deterministic policy, re-evaluated on held-out seeds), ``<name>_curve.csv``/``.png``,
``<name>_logs/`` (torchrl CSVLogger) and ``<name>_train_state.pt`` (for ``--resume``). Shipping a
policy into ``artifacts/policies`` is an explicit ``--out artifacts/policies``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

import yaml

from torchrl_delay.config import ConfigError, add_config_arguments, config_from_args
from torchrl_delay.policies.configs import DEFAULT_OUT, ChaseConfig, MAPPOConfig, QMIXConfig

__all__ = ["ALGORITHMS", "main", "train"]


# The trainers import torchrl: they are imported when a run starts, so that --help and usage errors
# answer without it (seconds of import time).
def _train_mappo(config, out_dir, resume, verbose) -> dict:
    from torchrl_delay.policies.mappo import train_mappo

    return train_mappo(config, out_dir, resume, verbose)


def _train_qmix(config, out_dir, resume, verbose) -> dict:
    from torchrl_delay.policies.qmix import train_qmix

    return train_qmix(config, out_dir, resume, verbose)


def _ship_chase(config, out_dir, resume, verbose) -> dict:
    from torchrl_delay.policies.heuristic import ship_chase_policy

    return ship_chase_policy(config, out_dir)


#: algorithm -> (config class, ``run(config, out_dir, resume, verbose) -> summary``)
ALGORITHMS: dict[str, tuple[type, Callable[..., dict]]] = {
    "mappo": (MAPPOConfig, _train_mappo),
    "qmix": (QMIXConfig, _train_qmix),
    "chase": (ChaseConfig, _ship_chase),
}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="torchrl-delay-train-policy",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--out", default=str(DEFAULT_OUT), help=f"output folder (default {DEFAULT_OUT})"
    )
    resume = parser.add_mutually_exclusive_group()
    resume.add_argument(
        "--resume",
        action="store_true",
        help="continue from <out>/<name>_train_state.pt towards the config's total_frames",
    )
    resume.add_argument(
        "--resume-from", metavar="STATE", default=None, help="continue from this training state"
    )
    parser.add_argument("--quiet", action="store_true", help="no per-iteration progress lines")
    add_config_arguments(parser, MAPPOConfig)
    for cls in (QMIXConfig, ChaseConfig):  # list every algorithm's fields in --help
        other = add_config_arguments(argparse.ArgumentParser(add_help=False), cls)
        parser.epilog = f"{parser.epilog}\n\n{other.epilog}"
    return parser


def _algorithm(parser: argparse.ArgumentParser, args: argparse.Namespace) -> str:
    """The ``algorithm`` of the config: an ``algorithm=...`` override, else the file's."""
    for item in args.overrides:
        key, sep, value = item.partition("=")
        if sep and key.strip() == "algorithm":
            algorithm = value.strip()
            break
    else:
        if args.config is None:
            parser.error("pass --config FILE (or algorithm=mappo|qmix|chase with every field)")
        path = Path(args.config)
        if not path.is_file():
            parser.error(f"config file '{path}' does not exist (pass an existing YAML file)")
        data = yaml.safe_load(path.read_text()) or {}
        algorithm = data.get("algorithm") if isinstance(data, dict) else None
    if algorithm not in ALGORITHMS:
        parser.error(
            f"the config's algorithm is {algorithm!r}; set one of {sorted(ALGORITHMS)} "
            "(algorithm: ... in the file or algorithm=... on the command line)"
        )
    return algorithm


def train(argv: list[str] | None = None) -> dict:
    """Parse ``argv``, train (or ship) the policy and print and return the summary."""
    parser = _parser()
    args = parser.parse_intermixed_args(argv)  # options may follow KEY=VALUE words
    algorithm = _algorithm(parser, args)
    cls, run = ALGORITHMS[algorithm]
    try:
        config = config_from_args(cls, args)
    except ConfigError as err:
        parser.error(str(err))
    resume = args.resume_from or (True if args.resume else None)
    if resume and algorithm == "chase":
        parser.error("the chase policy is scripted: there is no training state to resume")
    summary = run(config, args.out, resume, not args.quiet)
    print(json.dumps(summary, indent=2, default=str))
    return summary


def main(argv: list[str] | None = None) -> None:
    """The console entry point: :func:`train` (exit status 0 on success, 2 on a usage error)."""
    train(argv)


if __name__ == "__main__":
    main()
