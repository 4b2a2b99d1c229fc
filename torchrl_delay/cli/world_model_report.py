"""``torchrl-delay-world-model-report``: world models on one figure and one table (MSE convergence).

Reads every ``<name>_curves.json`` that ``torchrl-delay-train-world-model`` wrote into ``--dir``
(default: the shipped models in ``artifacts/world_models``, not its sub-folders) and writes into
``--out`` (default ``outputs/world_models/report``):

* ``convergence_all.png``: validation (solid) and training (dotted) normalised one-step MSE per
  epoch, one colour per task (and group), log scale, best epoch marked;
* ``summary.md``: per model the data (policy, stream transitions), the best epoch of the run, the
  final normalised validation MSE, the validation open-loop RMSE, and whether it converged within 15
  epochs (best epoch ≤ 15, the paper's figure); then, for the models whose curves hold it, the
  validation open-loop RMSE per layout block (``val_open_loop_rmse_blocks``), per-block, receiver
  context and joint receiver models side by side.

Normalised MSE (see :mod:`torchrl_delay.world_model.train`): per component, the one-step MSE divided
by the variance of the one-step change Δ, averaged over components — a predictor of the mean change
scores about 1, a perfect one 0.

Run::

    torchrl-delay-world-model-report [--dir artifacts/world_models] [--out outputs/world_models/report]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["load_curves", "main", "table"]

PROG = "torchrl-delay-world-model-report"


def load_curves(folder: Path) -> list[dict]:
    runs = []
    for path in sorted(folder.glob("*_curves.json")):
        with open(path) as f:
            h = json.load(f)
        h["_name"] = path.name[: -len("_curves.json")]
        runs.append(h)
    return runs


def label(h: dict) -> str:
    group = h.get("group")
    config = h["config"]
    # Known inputs: "local" (the receiver context) and "action" (its own executed actions);
    # a model with a context and no list reads the receiver context.
    known = config.get("known_inputs", ["local"] if config.get("context_dim") else [])
    names = {"local": "receiver context", "action": "own actions"}
    context = "".join(f" + {names.get(k, k)}" for k in known)
    return (
        (h.get("task") or h["_name"])
        + (f" ({group})" if group and h["_name"].endswith(group) else "")
        + (" joint" if config.get("joint") else "")
        + context
    )


def table(runs: list[dict]) -> str:
    lines = [
        "| model | data (policy) | stream transitions train/val | best epoch / run | "
        "val nMSE | val open-loop RMSE | converged ≤ 15 epochs |",
        "|---|---|---|---|---|---|---|",
    ]
    for h in runs:
        i = h["best_epoch"] - 1
        horizon = h["config"].get("open_loop_horizon")
        ol = h.get("val_open_loop_rmse") or [float("nan")] * h["epochs_run"]
        policy = Path(str(h.get("policy", "?"))).name
        lines.append(
            f"| {label(h)} | {policy} | {h['n_train']}/{h['n_val']} | "
            f"{h['best_epoch']} / {h['epochs_run']} | {h['val_nmse'][i]:.3f} | "
            f"{ol[i]:.4f} @{horizon} | {'yes' if h['best_epoch'] <= 15 else 'no'} |"
        )
    blocks = [h for h in runs if h.get("val_open_loop_rmse_blocks")]
    if blocks:
        lines += ["", "Validation open-loop RMSE per block (absolute units):", ""]
        for h in blocks:
            per = h["val_open_loop_rmse_blocks"]
            horizon = h["config"].get("open_loop_horizon")
            cells = ", ".join(f"{name} {value:.3f}" for name, value in per.items())
            lines.append(f"- {label(h)} (@{horizon}): {cells}")
    return "\n".join(lines)


def plot(runs: list[dict], path: Path) -> None:
    import matplotlib  # imported when plotting, to select the file backend first

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for k, h in enumerate(runs):
        color = f"C{k % 10}"
        ax.plot(h["epoch"], h["val_nmse"], "-", color=color, label=label(h))
        ax.plot(h["epoch"], h["train_nmse"], ":", color=color, lw=1)
        i = h["best_epoch"] - 1
        ax.plot(h["epoch"][i], h["val_nmse"][i], "o", color=color, ms=4)
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("normalised MSE (one step)")
    ax.set_title("GRU world models: validation (solid), train (dotted), best (dot)", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    """Parse ``argv`` (default ``sys.argv[1:]``), write ``summary.md`` and ``convergence_all.png``."""
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--dir", default="artifacts/world_models", help="folder of the <name>_curves.json files"
    )
    parser.add_argument(
        "--out", default="outputs/world_models/report", help="folder of the table and the figure"
    )
    args = parser.parse_args(argv)
    folder, out = Path(args.dir), Path(args.out)
    runs = load_curves(folder)
    if not runs:
        parser.error(
            f"no *_curves.json in {folder}: train models with torchrl-delay-train-world-model"
        )
    text = table(runs)
    print(text)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.md").write_text(
        f"World models of `{folder}` (`{PROG}`); each row's training settings are in its "
        "`<name>_curves.json`.\n\n" + text + "\n"
    )
    plot(runs, out / "convergence_all.png")
    print(f"wrote {out / 'summary.md'} and {out / 'convergence_all.png'}")


if __name__ == "__main__":
    main()
