"""Write the delay-aware retraining configs (``configs/retrained/*.yaml``) from the delay-free ones.

Each retrained policy is its task's delay-free training config (same networks, algorithm and
hyperparameters) with a ``delay_training`` block (:mod:`torchrl_delay.policies.delay_aware`):

* ``dr``: the randomised channel only (uniform per-packet delay on ``[0, 12]``);
* ``dr_h``: plus the last 9 delayed observations and the block ages as inputs (RDC's window);
* ``dr_h_kd``: plus distillation from the task's shipped delay-free policy (on Tag the scripted
  chase predators, through their actions);
* ``*_max6``: the same trained with delays ``[0, 6]`` only (the train/test shift is measured at
  delays 8-12);
* for the recurrent QMIX policies of RDC's recipe, the three variants on RDC's training distribution
  (``*_rdc3_9``: RDC's draws on ``[3, 9]``, ``draws: rdc``) and on ``U[0, 12]``, each distilled from
  the delay-free policy itself (RDC's teacher), the best variant also at twice the budget.

*Decision*: a retraining run has no curve evaluation (``curve_episodes=0``) even where its base
has one, because the large curve evaluation serves the delay-free policy's collapse criterion and
the retrained policies are compared by the evaluation tables of ``benchmarks/retrained.py``.

*Decision on the budget*: ``total_frames`` is the frame count of the delay-free policy's own
training run (the last row of its shipped curve), so both sides of the comparison had the same
experience; the ``_2x`` configs double it (a run of its own, with its own model selection).

Usage::

    python benchmarks/retrained_configs.py          # write configs/retrained/*.yaml
    python benchmarks/retrained_configs.py --check  # exit 1 if a written file differs
"""

from __future__ import annotations

import argparse
import csv
import sys
from dataclasses import dataclass
from pathlib import Path

from torchrl_delay.config import dump_config, load_config
from torchrl_delay.policies import MAPPOConfig, QMIXConfig

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "configs" / "retrained"
POLICIES = "artifacts/policies"
RETRAINED = "artifacts/policies/retrained"


@dataclass(frozen=True)
class Base:
    """A delay-free training config and the retraining runs derived from it."""

    config: str  # the delay-free training config
    cls: type  # its config class
    teacher: str  # the distillation teacher of the dr_h_kd variant
    ranges: dict[str, dict]  # file-name suffix -> the training delay (delay_training's delay/draws)
    doubled: frozenset[tuple[str, str]]  # (variant, range suffix) runs also trained at 2x budget


#: the ranges of the first policies: U[0, 12], and U[0, 6] (the train/test shift at delays 8-12)
UNIFORM_RANGES = {"": {"delay": [0, 12]}, "_max6": {"delay": [0, 6]}}
#: the ranges of the recurrent QMIX policies of RDC's recipe: RDC's training distribution (its draws
#: on [3, 9]) and U[0, 12]
RDC_RANGES = {"_rdc3_9": {"delay": [3, 9], "draws": "rdc"}, "": {"delay": [0, 12]}}

#: variant -> delay_training without the delay range and teacher
VARIANTS = {
    "dr": {},
    "dr_h": {"history": 9, "ages": True},
    "dr_h_kd": {"history": 9, "ages": True, "kd": True},
}

#: delay-free training config of each task and the runs derived from it
BASES = {
    "mpe_simple_spread_v3": Base(
        "configs/qmix_mpe_simple_spread_v3.yaml",
        QMIXConfig,
        "artifacts/policies/qmix_mpe_simple_spread_v3.pt",
        UNIFORM_RANGES,
        frozenset((v, "") for v in VARIANTS),
    ),
    "vmas_balance": Base(
        "configs/mappo_vmas_balance.yaml",
        MAPPOConfig,
        "artifacts/policies/mappo_vmas_balance.pt",
        UNIFORM_RANGES,
        frozenset((v, "") for v in VARIANTS),
    ),
    # Tag's first delay-free policy is the scripted chase predators (its learned feed-forward QMIX
    # barely catches the prey): the students are QMIX, distilled from the chase predators' actions
    "mpe_simple_tag_v3": Base(
        "configs/qmix_mpe_simple_tag_v3.yaml",
        QMIXConfig,
        "artifacts/policies/chase_mpe_simple_tag_v3.pt",
        {"": {"delay": [0, 12]}},
        frozenset(),
    ),
    # the recurrent QMIX policies of RDC's recipe, each distilled from itself (RDC's KD teacher is
    # its delay-free policy); the best variant (DR + H + KD on RDC's range) also at twice the budget
    "qmix_rnn_mpe_simple_spread_v3": Base(
        "configs/qmix_rnn_mpe_simple_spread_v3.yaml",
        QMIXConfig,
        "artifacts/policies/qmix_rnn_mpe_simple_spread_v3.pt",
        RDC_RANGES,
        frozenset({("dr_h_kd", "_rdc3_9")}),
    ),
    "qmix_rnn_mpe_simple_tag_v3_pretrained_prey": Base(
        "configs/qmix_rnn_mpe_simple_tag_v3_pretrained_prey.yaml",
        QMIXConfig,
        "artifacts/policies/qmix_rnn_mpe_simple_tag_v3_pretrained_prey.pt",
        RDC_RANGES,
        frozenset({("dr_h_kd", "_rdc3_9")}),
    ),
    # the same recipe with the averaged policy (averaged_policy_decay), distilled from the averaged
    # delay-free policy: the retrained side of the comparison uses the delay-free side's recipe
    "qmix_rnn_mpe_simple_spread_v3_averaged": Base(
        "configs/qmix_rnn_mpe_simple_spread_v3_averaged.yaml",
        QMIXConfig,
        "artifacts/policies/qmix_rnn_mpe_simple_spread_v3_averaged.pt",
        RDC_RANGES,
        frozenset({("dr_h_kd", "_rdc3_9")}),
    ),
    "qmix_rnn_mpe_simple_tag_v3_pretrained_prey_averaged": Base(
        "configs/qmix_rnn_mpe_simple_tag_v3_pretrained_prey_averaged.yaml",
        QMIXConfig,
        "artifacts/policies/qmix_rnn_mpe_simple_tag_v3_pretrained_prey_averaged.pt",
        RDC_RANGES,
        frozenset({("dr_h_kd", "_rdc3_9")}),
    ),
}


def base_frames(name: str) -> int:
    """Frames the delay-free policy ``name`` was trained for: the last row of its shipped curve."""
    with open(ROOT / POLICIES / f"{name}_curve.csv") as f:
        return int(list(csv.DictReader(f))[-1]["frames"])


def _delay_text(delay: dict) -> str:
    low, high = delay["delay"]
    if delay.get("draws") == "rdc":
        return (
            f"RDC's delays on {low}..{high} steps (draws: rdc, the evaluation's rdc:{low}:{high})"
        )
    return f"per-packet delays uniform on {low}..{high} steps"


def configs() -> dict[str, tuple[str, object]]:
    """``{file stem: (header comment, config)}`` of every retraining run."""
    out = {}
    for base in BASES.values():
        path, cls, teacher = base.config, base.cls, base.teacher
        base_cfg = load_config(cls, ROOT / path)
        frames = base_frames(base_cfg.name)
        for variant, spec in VARIANTS.items():
            for suffix, delay in base.ranges.items():
                for budget, mult in (("", 1), ("_2x", 2)):
                    if budget and (variant, suffix) not in base.doubled:
                        continue
                    name = f"{base_cfg.name}_{variant}{suffix}"
                    delay_training = {**delay, **{k: v for k, v in spec.items() if k != "kd"}}
                    if spec.get("kd"):
                        delay_training["teacher"] = teacher
                    cfg = load_config(
                        cls,
                        ROOT / path,
                        [
                            f"name={name}{budget}",
                            f"total_frames={frames * mult}",
                            f"delay_training={delay_training}",
                            "curve_episodes=0",
                        ],
                    )
                    stem = f"{name}{budget}"
                    cmd = (
                        f"torchrl-delay-train-policy --config configs/retrained/{stem}.yaml "
                        f"--out {RETRAINED}"
                    )
                    what = {
                        "dr": "DR (randomised delays, the delay-unaware view)",
                        "dr_h": "DR + H (9 delayed observations and the block ages as inputs)",
                        "dr_h_kd": f"DR + H + KD (plus distillation from {Path(teacher).stem})",
                    }[variant]
                    header = (
                        f"# {base_cfg.task} {cls.ALGORITHM.upper()}, delay-aware retraining: {what};\n"
                        f"# trained with {_delay_text(delay)},"
                        f" {frames * mult} frames ({mult}x the delay-free run's {frames}).\n"
                        f"# Train: {cmd}\n"
                    )
                    out[stem] = (header, cfg)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only compare with the files")
    args = parser.parse_args()
    stale = []
    for stem, (header, cfg) in configs().items():
        path = OUT / f"{stem}.yaml"
        tmp = dump_config(cfg, OUT / f".{stem}.tmp")
        text = header + tmp.read_text()
        tmp.unlink()
        if args.check:
            if not path.exists() or path.read_text() != text:
                stale.append(str(path))
        else:
            path.write_text(text)
            print(path)
    if stale:
        print("out of date (run python benchmarks/retrained_configs.py):", *stale, sep="\n  ")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
