"""MPE Tag's predators against the two preys: the scripted flee rule and EPyMARL's pretrained prey.

For each predator policy (the shipped scripted chase predators, the shipped QMIX predators, random
actions) and each prey (``make_env("mpe/simple_tag_v3", prey=...)``), the deterministic return
without delay and behind the delay channel at fixed delays (the delay-unaware ``stale`` view: RDC's
"oracle" row), per seed a batch of episodes; returns on this project's scale (mean over the
predators) and on RDC's (the sum, 3x). The stale share is the stale return over the delay-free one,
the figure RDC's oracle rows give (Tag 84.5 / 213.4 = 40 % at d = 6, 66.1 / 213.4 = 31 % at
d = 12). Writes ``results/policies/tag_prey.md``::

    python benchmarks/tag_prey.py                       # 8 seeds x 64 episodes, about 3 minutes
    python benchmarks/tag_prey.py --seeds 2 --episodes 16 --out outputs/tag_prey.md
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from torchrl_delay.channel import DelayChannel, FixedDelay
from torchrl_delay.layouts import get_layout
from torchrl_delay.policies import evaluate_policy, load_policy

TASK = "mpe/simple_tag_v3"
POLICIES = {
    "chase (scripted)": "artifacts/policies/chase_mpe_simple_tag_v3.pt",
    "QMIX": "artifacts/policies/qmix_mpe_simple_tag_v3.pt",
    "random": None,
}
RDC_SCALE = 3  # RDC sums the predators' shared reward; this project averages it
RDC_ORACLE = {0: 213.4, 6: 84.5, 12: 66.1}  # RDC's FT-QMIX, trained without delay (its appendix)


def returns(policy, prey: str, delay: int, seeds: list[int], episodes: int) -> torch.Tensor:
    """Per-seed mean returns ``[len(seeds)]`` (this project's scale)."""
    layout = get_layout(TASK)
    channel = None if delay == 0 else (lambda: [DelayChannel(layout, FixedDelay(delay))])
    env_kwargs = {"max_steps": 25, "prey": prey}
    return torch.stack(
        [
            evaluate_policy(policy, TASK, episodes, s, env_kwargs, transforms=channel).mean()
            for s in seeds
        ]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=8, help="seeds 20000, 20001, ...")
    parser.add_argument("--episodes", type=int, default=64, help="episodes per seed")
    parser.add_argument("--delays", type=int, nargs="+", default=[0, 6, 12])
    parser.add_argument("--out", default="results/policies/tag_prey.md")
    args = parser.parse_args()
    seeds = [20000 + s for s in range(args.seeds)]
    start = time.perf_counter()
    rows = []
    for prey in ("flee", "pretrained"):
        for name, path in POLICIES.items():
            policy = None if path is None else load_policy(path)
            per_delay = {d: returns(policy, prey, d, seeds, args.episodes) for d in args.delays}
            free = per_delay[args.delays[0]]
            cells = []
            for d, r in per_delay.items():
                se = float(r.std() / len(r) ** 0.5)
                cell = f"{r.mean():.2f} ± {se:.2f} ({RDC_SCALE * r.mean():.1f})"
                if d != args.delays[0] and abs(float(free.mean())) > 0:
                    cell += f", {100 * float(r.mean() / free.mean()):.0f} %"
                cells.append(cell)
            rows.append(f"| {prey} | {name} | " + " | ".join(cells) + " |")
            print(rows[-1], flush=True)
    elapsed = time.perf_counter() - start
    rdc = " | ".join(
        f"{RDC_ORACLE[d] / RDC_SCALE:.2f} ({RDC_ORACLE[d]:.1f})"
        + ("" if d == 0 else f", {100 * RDC_ORACLE[d] / RDC_ORACLE[0]:.0f} %")
        for d in args.delays
        if d in RDC_ORACLE
    )
    header = " | ".join(f"d = {d}" for d in args.delays)
    text = [
        "# MPE Tag: predators against the flee rule and EPyMARL's pretrained prey",
        "",
        f"`python benchmarks/tag_prey.py --seeds {args.seeds} --episodes {args.episodes}"
        f"{' --delays ' + ' '.join(map(str, args.delays)) if args.delays != [0, 6, 12] else ''}`"
        f" ({elapsed:.0f} s): seeds {seeds[0]}..{seeds[-1]} x {args.episodes} episodes of 25 "
        "steps, deterministic predators; fixed delays through the delay channel, the "
        "delay-unaware (stale) view. Each cell: mean return ± s.e. over the per-seed means on "
        f"this project's scale (mean over the predators), in brackets RDC's scale (the sum, "
        f"{RDC_SCALE}x), and the stale return as a share of the delay-free one.",
        "",
        f"| prey | predators | {header} |",
        "|---|---|" + "---|" * len(args.delays),
        *rows,
    ]
    if len(rdc.split("|")) == len(args.delays):
        text.append(f"| RDC's pretrained prey | RDC FT-QMIX (its paper) | {rdc} |")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(text) + "\n")
    print(f"wrote {args.out} in {elapsed:.0f} s")


if __name__ == "__main__":
    main()
