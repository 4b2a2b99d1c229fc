"""How much of its delay-free return a policy keeps on the stale (delay-unaware) view, beside RDC's
oracle: ``results/policies/stale_share.md``.

Takes ``torchrl-delay-experiment`` configs with the methods ``undelayed`` and ``stale``
(``configs/stale_share_*.yaml``), reads the ``results.csv`` in each one's ``out_dir`` and writes one
row per config: the delay-free and
stale returns (our scale, RDC's in brackets), "kept" = stale / delay-free per seed (mean ± standard
error over the seeds) and the same share for RDC's oracle (QMIX trained without delay, tested with
it) from :mod:`torchrl_delay.experiments.published`, with their relative difference.

*Decision*: the share is computed per seed and then averaged, not as a ratio of the means, so that
its standard error comes from the same seeds as the returns; with 8 seeds of 160 episodes the two
differ in the fourth digit.

Example (the shipped document)::

    torchrl-delay-experiment --config configs/stale_share_qmix_rnn_tag_averaged.yaml
    python benchmarks/stale_share.py configs/stale_share_qmix_rnn_tag_averaged.yaml \\
        --out results/policies/stale_share.md
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import statistics
from collections import defaultdict
from pathlib import Path

import yaml

from torchrl_delay.experiments.published import published_reference

#: the agreement band of the issue's comparison: the share within ± 15 % (relative) of RDC's
BAND = 0.15
DELAYS = ("fixed:6", "fixed:12")


def per_seed(results: Path) -> dict[str, dict[int, float]]:
    """``{setting: {seed: mean return}}`` of one run's ``results.csv`` (``none``: delay-free)."""
    out: dict[str, dict[int, float]] = defaultdict(dict)
    with open(results / "results.csv") as f:
        for row in csv.DictReader(f):
            key = "none" if row["method"] == "undelayed" else row["setting"]
            if row["method"] in ("undelayed", "stale"):
                out[key][int(row["seed"])] = float(row["mean_return"])
    return out


def share_row(run: Path) -> tuple[str, list[str], list[bool]]:
    """One table row of the run folder ``run`` and, per delay, whether the share is within the band."""
    settings = json.loads((run / "settings.json").read_text())
    ref = published_reference(settings)
    if ref is None:
        raise SystemExit(f"{run}: no published reference for {settings.get('task')!r}")
    returns = per_seed(run)
    missing = [s for s in ("none", *DELAYS) if s not in returns]
    if missing:
        raise SystemExit(f"{run}/results.csv has no rows for {missing}; run the stale_share config")
    seeds = sorted(returns["none"])
    free = statistics.fmean(returns["none"].values())
    cells = [f"{free:.2f} ({ref.return_scale * free:.1f})", f"{ref.undelayed:.1f}"]
    within = []
    for setting in DELAYS:
        if sorted(returns[setting]) != seeds:
            raise SystemExit(f"{run}: {setting} has seeds {sorted(returns[setting])}, not {seeds}")
        kept = [returns[setting][s] / returns["none"][s] for s in seeds]
        mean = statistics.fmean(kept)
        se = statistics.stdev(kept) / math.sqrt(len(kept)) if len(kept) > 1 else math.nan
        stale = statistics.fmean(returns[setting].values())
        theirs = ref.stale[setting] / ref.undelayed
        relative = mean / theirs - 1
        within.append(abs(relative) <= BAND)
        cells += [
            f"{stale:.2f} ({ref.return_scale * stale:.1f})",
            f"{mean:.3f} ± {se:.3f}",
            f"{theirs:.3f}",
            f"{100 * relative:+.1f} %",
        ]
    return f"`{settings['run']}`", cells, within


def run_folder(config: Path) -> Path:
    """The ``out_dir`` of the experiment config ``config``."""
    out = yaml.safe_load(config.read_text()).get("out_dir")
    if not out:
        raise SystemExit(f"{config} has no out_dir; the stale-share configs name their folder")
    return Path(out)


def document(configs: list[Path]) -> str:
    """The whole markdown document for the experiment configs ``configs`` (already run)."""
    head = (
        "| policy | delay-free | RDC delay-free | stale d = 6 | kept | RDC kept | relative "
        "| stale d = 12 | kept | RDC kept | relative |\n|" + "---|" * 11
    )
    rows, verdicts = [], []
    for config in configs:
        name, cells, within = share_row(run_folder(config))
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
        inside = " and ".join(d.split(":")[1] for d, w in zip(DELAYS, within) if w)
        outside = " and ".join(d.split(":")[1] for d, w in zip(DELAYS, within) if not w)
        verdicts.append(
            f"- {name}: within ± {100 * BAND:.0f} % of RDC's share at d = {inside or 'none'}"
            + (f"; outside at d = {outside}" if outside else "")
        )
    commands = "\n".join(f"    torchrl-delay-experiment --config {c}" for c in configs)
    return f"""# The recurrent QMIX policies under delay without compensation, beside RDC's oracle

How much of its delay-free return each policy keeps when it acts on the stale (delay-unaware) view
at fixed delays 6 and 12, at RDC's test size (the seeds and episodes of each run's
`settings.json`; the policies' model selection used seeds 10000 and 10001). Returns on our scale
(mean over the agents), RDC's scale (sum over the agents) in brackets. "kept" is the stale return
over the delay-free return, per seed, mean ± standard error over the seeds; RDC's is its oracle's
(QMIX trained without delay, tested with delay). For Spread the returns are negative, so "kept"
above 1 is a loss: 1.487 is a return 48.7 % worse than delay-free. "relative" is kept / RDC kept − 1.

{head}
{chr(10).join(rows)}

{chr(10).join(verdicts)}

Commands (outputs: the run folders under `results/policies/stale_share/`), then this document:

{commands}
    python benchmarks/stale_share.py {" ".join(str(c) for c in configs)} \\
        --out results/policies/stale_share.md
"""


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("configs", nargs="+", type=Path, help="stale-share experiment configs, run")
    parser.add_argument("--out", type=Path, help="write the document here (default: print it)")
    args = parser.parse_args(argv)
    text = document(args.configs)
    if args.out is None:
        print(text)
    else:
        args.out.write_text(text)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
