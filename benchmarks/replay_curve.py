"""Re-run a shipped training run with a larger curve evaluation, and check that it is the same run.

A training run is deterministic on one CPU thread: the same config and seed give the same losses,
the same model-selection evaluations and the same weights, number for number. A run that was
stopped and resumed is deterministic too, given where it was resumed (the trainer re-seeds the env
from the iteration and starts an empty replay). So a shipped run can be replayed part by part,
each part stopped at the iteration where the shipped run was resumed (``--resume-at``), with
``curve_episodes`` added: a larger deterministic evaluation that takes no part in training or
model selection (:class:`~torchrl_delay.policies.Trainer`). After each part the replay's
model-selection evaluations are compared with the shipped curve's, value for value; the replay
stops at the first that differs (the shipped run was resumed before it at an iteration not listed,
or the code changed), and says where.

A part already done in ``--out`` (its training state at or past the part's end) is skipped, so the
replay itself can be split over several sittings at the listed iterations.

``--write-shipped``: once the whole run is replayed and matches, the replay's curve-evaluation
columns (``curve_return``, ``curve_return_std``) are written into the shipped curve, every other
column and row left as shipped (its timings are the shipped run's), and the shipped plot is
redrawn. The shipped policy is not touched: the replay selects the same weights.

Run::

    python benchmarks/replay_curve.py --config configs/qmix_rnn_mpe_simple_spread_v3.yaml \\
        --shipped artifacts/policies/qmix_rnn_mpe_simple_spread_v3_curve.csv \\
        --resume-at 2180 --curve-episodes 1000 --out outputs/curve_replay/spread --write-shipped
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import torch
import yaml

from torchrl_delay.cli.train_policy import train
from torchrl_delay.policies import MAPPO, QMIX
from torchrl_delay.policies.trainer import plot_curve

CURVE_COLUMNS = ("curve_return", "curve_return_std")


def _curve(path: Path) -> dict[int, dict]:
    with open(path) as f:
        return {int(r["iteration"]): r for r in csv.DictReader(f)}


def first_difference(replay: dict[int, dict], shipped: dict[int, dict], upto: int) -> int | None:
    """The first iteration ``<= upto`` whose training numbers or selection evaluation differ."""
    keys = ("frames", "train_episode_reward", "eval_return")
    for it in sorted(i for i in replay if i <= upto):
        if it not in shipped or any(replay[it].get(k, "") != shipped[it].get(k, "") for k in keys):
            return it
    return None


def write_shipped(replay_csv: Path, shipped_csv: Path, title: str = "") -> None:
    """Write the replay's :data:`CURVE_COLUMNS` into the shipped curve and redraw its plot.

    Every other column keeps the shipped value; the rows must be the same iterations.
    """
    with open(replay_csv) as f:
        replay = {r["iteration"]: r for r in csv.DictReader(f)}
    with open(shipped_csv) as f:
        reader = csv.DictReader(f)
        fields, rows = list(reader.fieldnames or []), list(reader)
    if [r["iteration"] for r in rows] != list(replay):
        raise SystemExit(f"{replay_csv} and {shipped_csv} do not hold the same iterations.")
    for row in rows:
        for k in CURVE_COLUMNS:
            row[k] = replay[row["iteration"]].get(k, "")
    fields = sorted(
        {*fields, *CURVE_COLUMNS}, key=lambda k: (k != "iteration", k)
    )  # the trainer's column order
    with open(shipped_csv, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    plot_curve(shipped_csv, shipped_csv.with_suffix(".png"), title)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", required=True, help="the shipped run's training config")
    parser.add_argument("--shipped", required=True, help="the shipped run's <name>_curve.csv")
    parser.add_argument(
        "--resume-at", nargs="*", type=int, default=[], help="its resume iterations"
    )
    parser.add_argument("--curve-episodes", type=int, required=True)
    parser.add_argument("--out", required=True, help="the replay's output folder")
    parser.add_argument("--parts", type=int, default=None, help="run at most this many parts")
    parser.add_argument(
        "--write-shipped",
        action="store_true",
        help="when the whole run matches, write its curve columns into the shipped curve",
    )
    args = parser.parse_args(argv)
    shipped = _curve(Path(args.shipped))
    last = max(shipped)
    frames_per_iteration = int(shipped[1]["frames"])
    name = yaml.safe_load(Path(args.config).read_text())["name"]
    out = Path(args.out)
    state = out / f"{name}_train_state.pt"
    ends = sorted({*args.resume_at, last})
    ran = 0
    for end in ends:
        done = torch.load(state, weights_only=False)["iteration"] if state.is_file() else 0
        if done >= end:
            continue
        if args.parts is not None and ran == args.parts:
            print(f"stopped before the part ending at iteration {end} (--parts {args.parts})")
            return
        overrides = [
            f"total_frames={end * frames_per_iteration}",
            f"curve_episodes={args.curve_episodes}",
        ]
        argv = ["--config", args.config, "--out", str(out), "--quiet", *overrides]
        train([*argv, "--resume"] if done else argv)
        ran += 1
        diff = first_difference(_curve(out / f"{name}_curve.csv"), shipped, end)
        if diff is not None:
            raise SystemExit(
                f"the replay differs from the shipped run at iteration {diff}: the shipped run "
                f"was resumed after an earlier evaluation than {diff} (add it to --resume-at) or "
                "the code changed."
            )
        print(f"iterations {done + 1}..{end}: the same run as shipped")
    replay_csv = out / f"{name}_curve.csv"
    print(f"replayed to iteration {last}; the curve evaluation is in {replay_csv}")
    if args.write_shipped:
        diff = first_difference(_curve(replay_csv), shipped, last)
        if diff is not None or max(_curve(replay_csv)) != last:
            raise SystemExit(f"{replay_csv} is not the whole shipped run: nothing written.")
        algorithm = json.loads(replay_csv.with_name(f"{name}.json").read_text())["algorithm"]
        title = {a.title.lower(): a.title for a in (MAPPO, QMIX)}.get(algorithm, "")
        write_shipped(replay_csv, Path(args.shipped), title)
        print(f"wrote {', '.join(CURVE_COLUMNS)} into {args.shipped} and redrew its plot")


if __name__ == "__main__":
    main()
