"""Run an experiment from a YAML config, with ``key=value`` overrides (values parsed as YAML).

python benchmarks/run_experiment.py --config configs/quickstart.yaml
python benchmarks/run_experiment.py --config configs/quickstart.yaml seeds=[0] episodes=8 out_dir=/tmp/q
"""

from __future__ import annotations

import argparse

import torch
import yaml

from torchrl_delay.experiments.runner import run_experiment


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--config", required=True)
    parser.add_argument("overrides", nargs="*", help="key=value (YAML values)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with open(args.config) as f:
        config = yaml.safe_load(f)
    for item in args.overrides:
        key, sep, value = item.partition("=")
        if not sep:
            parser.error(f"override {item!r} is not key=value")
        config[key] = yaml.safe_load(value)
    run_experiment(config)


if __name__ == "__main__":
    main()
