"""Does a training curve collapse? The largest fall below the running best after the rise.

A curve *collapses* when, after its deterministic evaluation first reaches 90 % of its final value,
it falls more than 10 % of ``best - random`` below its running best. Progress is measured from the
random policy's return, so the rule reads the same for negative returns (MPE Spread): the rise ends
at the first evaluation at or above ``random + 0.9 (final - random)``, where ``final`` is the mean
of the last ``--final`` evaluations and ``random`` the random policy's held-out return from the
policy's metadata (``random_return_mean``) unless ``--random`` is given.

``--column`` picks the evaluation read: ``eval_return`` (the model-selection evaluation) or
``curve_return`` (the larger curve evaluation of ``curve_episodes``,
:class:`~torchrl_delay.policies.Trainer`). With a few hundred evaluations the running best of a
noisy column is the maximum of many noisy numbers, so a small evaluation reads as a collapse where
the policy does not fall: compare the columns when both are there.

Run::

    python benchmarks/curve_collapse.py artifacts/policies/qmix_rnn_mpe_simple_spread_v3_curve.csv
    python benchmarks/curve_collapse.py outputs/policies/<name>_curve.csv --column curve_return
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path


def collapse(
    frames: list[float], values: list[float], random: float, final_points: int = 5
) -> dict:
    """The collapse rule on one curve: where the rise ends, the tolerance and the largest fall.

    Example:
        >>> r = collapse([1, 2, 3, 4, 5], [0.0, 9.0, 10.0, 8.5, 10.0], random=0.0, final_points=1)
        >>> r["start_frames"], r["tolerance"], r["largest_fall"], r["collapsed"]
        (2, 1.0, 1.5, True)
    """
    if len(frames) != len(values) or not values:
        raise ValueError("collapse needs one value per frame count and at least one of each.")
    if any(not math.isfinite(v) for v in values) or not math.isfinite(random):
        raise ValueError("collapse: the curve and the random return must be finite numbers.")
    tail = values[-final_points:]
    final = sum(tail) / len(tail)
    best = max(values)
    threshold = random + 0.9 * (final - random)
    start = next(i for i, v in enumerate(values) if v >= min(threshold, best))
    tolerance = 0.1 * (best - random)
    running, fall, at = values[start], 0.0, frames[start]
    for x, v in zip(frames[start:], values[start:]):
        running = max(running, v)
        if running - v > fall:
            fall, at = running - v, x
    return {
        "final": final,
        "best": best,
        "random": random,
        "start_frames": frames[start],
        "tolerance": tolerance,
        "largest_fall": fall,
        "fall_frames": at,
        "collapsed": fall > tolerance,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("curve", help="a <name>_curve.csv written by the trainer")
    parser.add_argument("--column", default="eval_return", help="eval_return or curve_return")
    parser.add_argument("--random", type=float, default=None, help="the random policy's return")
    parser.add_argument("--final", type=int, default=5, help="evaluations averaged as final")
    args = parser.parse_args(argv)
    path = Path(args.curve)
    with open(path) as f:
        rows = [r for r in csv.DictReader(f) if r.get(args.column)]
    if not rows:
        raise SystemExit(f"{path} has no {args.column!r} values.")
    random = args.random
    if random is None:
        meta = path.with_name(path.name.replace("_curve.csv", ".json"))
        if not meta.is_file():
            raise SystemExit(f"no {meta} to read random_return_mean from: pass --random.")
        random = json.loads(meta.read_text()).get("random_return_mean")
        if random is None:
            raise SystemExit(
                f"{meta} has no random_return_mean yet (it is written by the run's final "
                f"held-out evaluation): pass --random."
            )
    frames = [float(r["frames"]) for r in rows]
    result = collapse(frames, [float(r[args.column]) for r in rows], random, args.final)
    verdict = "collapses" if result["collapsed"] else "does not collapse"
    print(
        f"{path.name} ({args.column}, {len(rows)} evaluations) {verdict}: from "
        f"{result['start_frames']:.0f} frames the largest fall below the running best is "
        f"{result['largest_fall']:.2f} (at {result['fall_frames']:.0f} frames) against a tolerance "
        f"of {result['tolerance']:.2f} (best {result['best']:.2f}, random {result['random']:.2f}, "
        f"final {result['final']:.2f})"
    )


if __name__ == "__main__":
    main()
