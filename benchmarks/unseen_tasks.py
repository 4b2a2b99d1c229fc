"""The default filter on two VMAS tasks it was never tuned on: is ``gru_kalman`` no worse than the
best of ``kinematic`` and ``gru_alone``, and does ``best_per_block`` help over ``world_model``?

The two tasks are not among the shipped ones (:data:`torchrl_delay.envs.TASKS`):

* ``wind_flocking`` exactly as in ``examples/own_vmas.py`` (its env factory, layout and MAPPO
  training, at the example's full sizes): two agents that hold a distance from each other against
  a wind, each hearing its teammate's position and velocity;
* ``transport`` with VMAS's own defaults (4 agents, one package of mass 50) and VMAS's own
  heuristic (:class:`~torchrl_delay.policies.VmasHeuristicPolicy`): the agents push a package to
  a goal, and the package's state (its position relative to the goal, relative to the receiver,
  its velocity and its on-goal flag) reaches every agent from one remote sensor
  (``entity:package``). *Decision*: this scenario, because its policy acts on the package block
  alone (the heuristic aims at a point behind the package), the heuristic costs no training, and
  the shared object moves only as the agents push it: a transition that a GRU may learn or miss,
  unlike a static landmark (``dispersion``) or a target behind a lidar (``flocking``,
  ``discovery``), whose readings are no block another agent could send.

For each task the policy is trained (or built), world-model data come from its delay-free
roll-outs (``collect_streams``) and a GRU world model is trained with the example's settings; then
the experiment runner evaluates ``undelayed, stale, kinematic, gru_alone, gru_kalman`` at fixed
delays 2, 4, 6, 8 on seeds 0-3 with 32 episodes, twice: ``filter.block_models`` =
``best_per_block`` (the default) and ``world_model``. The report gives the mean returns, the
recovery ratio ρ = (R − R_stale) / (R_undelayed − R_stale) (``nan`` where the delay costs nothing
measurable, the runner's rule), the paired difference over seeds of the default ``gru_kalman``
minus the better of ``kinematic`` and ``gru_alone`` (mean ± two standard errors), the per-block
model choice and the world model's validation error per block.

Training uses seeds disjoint from the evaluation seeds (0-3) and from the runner's calibration
seed (10000): :data:`TRAIN_SEEDS`. Policies, world models and the runner's outputs are written
under ``--work-dir``; a re-run loads them and the runner reuses its finished jobs.

Run from the repository root (about 5 minutes on one torch thread)::

    python benchmarks/unseen_tasks.py --out results/benchmarks/unseen_tasks.md

Example (a smoke run of every step at tiny sizes, well under a minute)::

    python benchmarks/unseen_tasks.py --tiny --work-dir outputs/benchmarks/unseen_tasks_tiny
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase, StepCounter, TransformedEnv, VmasEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # the example is imported as the package ``examples``
    sys.path.insert(0, str(ROOT))

from torchrl_delay.channel import DelayChannel  # noqa: E402
from torchrl_delay.experiments import run_experiment  # noqa: E402
from torchrl_delay.experiments.runner import (  # noqa: E402
    gap_noise,
    paired_difference,
    paired_verdict,
    recovery,
)
from torchrl_delay.filtering import DampedKinematic, ZeroOrderHold  # noqa: E402
from torchrl_delay.filtering.calibration import _prepared, _teacher_forced  # noqa: E402
from torchrl_delay.filtering.selection import rollout_data  # noqa: E402
from torchrl_delay.filtering.streams import StreamLayout  # noqa: E402
from torchrl_delay.layouts import Block, GroupLayout, ObservationLayout, Segment  # noqa: E402
from torchrl_delay.policies import VmasHeuristicPolicy  # noqa: E402
from torchrl_delay.world_model import (  # noqa: E402
    WorldModelTrainConfig,
    collect_streams,
    load_world_model,
    save_world_model,
    train_world_model,
)

own_vmas = importlib.import_module("examples.own_vmas")

METHODS = ["undelayed", "stale", "kinematic", "gru_alone", "gru_kalman"]
DELAYS = (2, 4, 6, 8)
SEEDS = [0, 1, 2, 3]
EPISODES = 32
MAX_STEPS = 100
#: The runner's defaults that the per-feature diagnosis repeats.
CALIBRATION_SEED, GAMMA_KINEMATIC, SELECTION_HORIZON = 10_000, 0.5, 12
#: The two runs of the runner per task: ``filter.block_models``.
VARIANTS = ("best_per_block", "world_model")
#: Seeds of everything trained, disjoint from the evaluation seeds and the calibration seed.
TRAIN_SEEDS = {"policy": 100, "world_model_data": 200, "world_model_training": 300}
#: ``transport``'s scenario options: VMAS's defaults, written out.
TRANSPORT = {"n_agents": 4, "n_packages": 1, "package_mass": 50}


def make_transport_env(num_envs: int, seed: int | None, max_steps: int | None) -> EnvBase:
    """The delay-free env: VMAS ``transport`` (obs 11 per agent), episodes truncated by a
    ``StepCounter`` (an episode also ends when the package is on the goal)."""
    env = VmasEnv(
        "transport",
        num_envs=num_envs,
        seed=seed,
        continuous_actions=True,
        max_steps=None,  # VMAS flags its own limit as terminated; StepCounter truncates instead
        **TRANSPORT,
    )
    return TransformedEnv(env, StepCounter(max_steps)) if max_steps else env


def make_transport_layout() -> ObservationLayout:
    """``[0:2]`` own pos, ``[2:4]`` own vel (local) | ``[4:6]`` package − goal, ``[6:8]`` package −
    own pos, ``[8:10]`` package vel, ``[10]`` package on goal: one block from the package's sensor,
    heard by every agent; its position relative to the receiver is anchored to the own position,
    the others are absolute (the goal does not move)."""
    package = Block(
        "package",
        (Segment(4, 2), Segment(6, 2, anchor=0), Segment(8, 2), Segment(10, 1)),
        source="entity:package",
    )
    group = GroupLayout(
        "agents",
        obs_dim=11,
        n_agents=TRANSPORT["n_agents"],
        local=(("pos", 0, 2), ("vel", 2, 2)),
        blocks=(package,),
    )
    return ObservationLayout("own/transport", (group,))


def transport_policy(tiny: bool, seed: int) -> TensorDictModuleBase:
    """VMAS's ``transport`` heuristic (nothing trained: ``tiny`` and ``seed`` are unused)."""
    del tiny, seed
    return VmasHeuristicPolicy("transport")


def wind_flocking_policy(tiny: bool, seed: int) -> TensorDictModuleBase:
    """The example's MAPPO actor, trained with the example's frames."""
    frames = (2 if tiny else 60) * 64 * own_vmas.MAX_STEPS
    return own_vmas.train_policy(frames=frames, seed=seed)


@dataclass(frozen=True)
class Task:
    """One benchmark task: its env factory, layout and policy builder."""

    name: str
    make_env: Callable[..., EnvBase]
    make_layout: Callable[[], ObservationLayout]
    build_policy: Callable[[bool, int], TensorDictModuleBase]
    policy_note: str


TASKS = (
    Task(
        "wind_flocking",
        own_vmas.make_env,
        own_vmas.make_layout,
        wind_flocking_policy,
        "MAPPO (examples/own_vmas.py's recipe, 60 x 64 x 100 frames)",
    ),
    Task(
        "transport",
        make_transport_env,
        make_transport_layout,
        transport_policy,
        "VMAS's transport heuristic",
    ),
)


def _timed(timings: dict, name: str, fn: Callable):
    start = time.perf_counter()
    out = fn()
    timings[name] = time.perf_counter() - start
    return out


def prepare(task: Task, work: Path, tiny: bool) -> tuple[TensorDictModuleBase, object, dict]:
    """The task's policy and world model (loaded from ``work`` when there) and the world model's
    training record (validation errors, seconds of each step when it ran)."""
    work.mkdir(parents=True, exist_ok=True)
    layout = task.make_layout()
    record_path = work / "world_model.json"
    record = json.loads(record_path.read_text()) if record_path.exists() else {"seconds": {}}
    policy_path = work / "policy.pt"
    if policy_path.exists():
        policy = torch.load(policy_path, weights_only=False)
    else:
        policy = _timed(
            record["seconds"],
            "policy",
            lambda: task.build_policy(tiny, TRAIN_SEEDS["policy"]),
        )
        torch.save(policy, policy_path)
    model_path = work / "world_model.pt"
    if model_path.exists() and "history" in record:
        return policy, load_world_model(model_path, layout), record
    buffer = _timed(
        record["seconds"],
        "world_model_data",
        lambda: collect_streams(
            task.make_env,
            policy,
            layout=layout,
            num_envs=32,
            frames=32 * MAX_STEPS * (1 if tiny else 8),
            seed=TRAIN_SEEDS["world_model_data"],
            max_steps=MAX_STEPS,
        ),
    )
    train = WorldModelTrainConfig(
        hidden_size=32, epochs=2 if tiny else 15, seed=TRAIN_SEEDS["world_model_training"]
    )
    model, history = _timed(
        record["seconds"],
        "world_model_training",
        lambda: train_world_model(buffer, layout, train, progress=False),
    )
    save_world_model(model, model_path, layout)
    record["history"] = {
        k: history[k]
        for k in (
            "best_epoch",
            "epochs_run",
            "best_val_nmse",
            "val_nmse_components",
            "val_open_loop_rmse_blocks",
        )
    }
    record_path.write_text(json.dumps(record, indent=1))
    return policy, model, record


def evaluate(task: Task, work: Path, tiny: bool, policy, model) -> dict:
    """Per variant: (method, setting) → {seed: mean return}, and the runner's seconds."""
    out = {}
    for variant in VARIANTS:
        config = {
            "task": None,
            "run": f"unseen_{task.name}_{variant}",
            "methods": METHODS,
            "settings": [f"fixed:{d}" for d in (DELAYS[::2] if tiny else DELAYS)],
            "seeds": SEEDS[:1] if tiny else SEEDS,
            "episodes": 4 if tiny else EPISODES,
            "max_steps": 20 if tiny else MAX_STEPS,
            "filter": {"block_models": variant},
            "out_dir": str(work / variant),
            "progress": False,
        }
        start = time.perf_counter()
        rows = run_experiment(
            config, env=task.make_env, layout=task.make_layout(), policy=policy, world_model=model
        )
        table: dict[tuple[str, str], dict[int, float]] = {}
        for row in rows:
            table.setdefault((row["method"], row["setting"]), {})[int(row["seed"])] = float(
                row["mean_return"]
            )
        out[variant] = {"table": table, "seconds": time.perf_counter() - start}
        out[variant]["settings"] = config["settings"]
    return out


@torch.no_grad()
def open_loop_by_feature(
    task: Task, policy, model, episodes: int, max_steps: int
) -> dict[str, list[float]]:
    """The per-block choice's open-loop error split by feature: on the runner's calibration
    roll-out (same env, seed and policy), each candidate rolled 1 to 12 steps from every true
    state, the squared error divided by the feature's variance over every state (floored at
    1e-12), as :func:`~torchrl_delay.filtering.calibration.open_loop_error` computes
    it before averaging over a block's features; ``"variance"`` holds that variance."""
    layout = task.make_layout()
    g = layout.groups[0]
    env = TransformedEnv(
        task.make_env(num_envs=episodes, seed=CALIBRATION_SEED, max_steps=max_steps),
        DelayChannel(layout, emit_packets=False),
    )
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(max_steps, policy, break_when_any_done=False)
    obs, done, _ = rollout_data(td, g)
    candidates = {
        "world_model": model,
        "kinematic": DampedKinematic(GAMMA_KINEMATIC),
        "hold": ZeroOrderHold(),
    }
    out = {}
    for name, candidate in candidates.items():
        streams = StreamLayout(g, joint=False)
        x, context, live = _prepared(candidate, g, streams, obs, done, None)
        t, s, d = x.shape
        blocks = torch.arange(streams.k).repeat(s // streams.k)
        hidden = _teacher_forced(candidate, x, blocks, context, live)
        xs, hs = x[:-1].reshape(-1, d), torch.stack(hidden[:-1]).reshape((t - 1) * s, -1)
        rows, column = torch.arange(t - 1).repeat_interleave(s), torch.arange((t - 1) * s) % s
        k = streams.k  # variance per block and feature over every state, as the library's
        var = x.view(t, -1, k, d).var((0, 1)).clamp_min(1e-12).repeat(s // k, 1)
        ok = torch.ones((t - 1) * s, dtype=torch.bool)
        sq, count = torch.zeros(s, d), torch.zeros(s, 1)
        for j in range(1, SELECTION_HORIZON + 1):
            step = (rows + j - 1).clamp_max(t - 2)
            ok = ok & (rows + j <= t - 1) & live.reshape(-1)[step * s + column]
            xs, hs = candidate.step(xs, hs, blocks.repeat(t - 1), None)
            target = x[(rows + j).clamp_max(t - 1), column]
            sq += ((xs - target) ** 2 / var[column] * ok.unsqueeze(-1)).view(t - 1, s, d).sum(0)
            count += ok.view(t - 1, s).sum(0).unsqueeze(-1)
        per_block = sq.view(-1, streams.k, d).sum(0) / count.view(-1, streams.k, 1).sum(0)
        out[name] = streams.to_comm(per_block.view(1, streams.k, d))[0].tolist()
        out["variance"] = streams.to_comm(var[:k].reshape(1, k, d))[0].tolist()
    return out


def _mean(values: dict[int, float]) -> float:
    return statistics.fmean(values.values())


def _feature_table(g: GroupLayout, by_feature: dict, components: list) -> list[str]:
    """Markdown: the per-feature open-loop errors of the candidates, the variance they are divided
    by and the world model's one-step validation nMSE, one column per communicated feature."""
    position = [0] * g.n_blocks
    labels, nmse = [], []
    for block, index in zip(g.comm_block.tolist(), g.comm_index.tolist(), strict=True):
        labels.append(f"{g.blocks[block].name} obs[{index}]")
        row = components[block] if len(components) == g.n_blocks else components
        nmse.append(row[position[block]])
        position[block] += 1
    lines = [
        "The same open-loop errors per feature (the block's error is their mean; each feature "
        "in the absolute frame the filter works in, a relative one plus the receiver's own "
        "feature it is anchored to), the variance "
        "over every state of the calibration roll-out each is divided by, and the world "
        "model's one-step validation nMSE per feature:",
        "",
        "| | " + " | ".join(labels) + " |",
        "|---" * (len(labels) + 1) + "|",
    ]
    for name in ("world_model", "kinematic", "hold", "variance"):
        lines.append(f"| {name} | " + " | ".join(f"{v:.3g}" for v in by_feature[name]) + " |")
    lines += ["| world model one-step nMSE | " + " | ".join(f"{v:.3g}" for v in nmse) + " |", ""]
    for name in ("world_model", "kinematic", "hold"):
        values = by_feature[name]
        top = max(range(len(values)), key=values.__getitem__)
        share = values[top] / sum(values) if sum(values) > 0 else math.nan
        floored = by_feature["variance"][top] <= 1e-12
        lines.append(
            f"* {name}: the largest term is {labels[top]} ({share:.1%} of the sum over features)"
            + (", a constant feature: its variance is the 1e-12 floor." if floored else ".")
        )
    return [*lines, ""]


def report(
    task: Task, results: dict, record: dict, work: Path, by_feature: dict
) -> tuple[list[str], list[str]]:
    """The task's markdown section and its one-line findings (where the default loses)."""
    default, wm = results["best_per_block"]["table"], results["world_model"]["table"]
    undelayed = default[("undelayed", "none")]
    layout = task.make_layout()
    lines = [
        f"### {task.name}",
        "",
        f"Policy: {task.policy_note}. Undelayed return: {_mean(undelayed):.3f} "
        f"(per seed {', '.join(f'{undelayed[s]:.3f}' for s in sorted(undelayed))}).",
        "",
        "Mean returns over the seeds (`gru_kalman` = `best_per_block`, the default; `gru_kalman "
        "(wm)` = `world_model`):",
        "",
        "| delay | stale | kinematic | gru_alone | gru_kalman | gru_kalman (wm) | ρ kinematic | "
        "ρ gru_alone | ρ gru_kalman | ρ gru_kalman (wm) | gru_kalman − best of kinematic, "
        "gru_alone | gru_kalman (wm) − best | gru_kalman − gru_kalman (wm) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    findings = []
    for setting in results["best_per_block"]["settings"]:
        stale = default[("stale", setting)]
        noise = gap_noise(undelayed, stale)
        per = {
            "kinematic": default[("kinematic", setting)],
            "gru_alone": default[("gru_alone", setting)],
            "gru_kalman": default[("gru_kalman", setting)],
            "gru_kalman (wm)": wm[("gru_kalman", setting)],
        }
        rho = {k: recovery(_mean(v), _mean(stale), _mean(undelayed), noise) for k, v in per.items()}
        best_name = max(("kinematic", "gru_alone"), key=lambda k: _mean(per[k]))
        d, e = paired_difference(per["gru_kalman"], per[best_name])
        d_wm, e_wm = paired_difference(per["gru_kalman (wm)"], per[best_name])
        d_bw, e_bw = paired_difference(per["gru_kalman"], per["gru_kalman (wm)"])
        lines.append(
            f"| {setting} | {_mean(stale):.3f} | "
            + " | ".join(f"{_mean(v):.3f}" for v in per.values())
            + " | "
            + " | ".join(f"{r:.2f}" for r in rho.values())
            + f" | {d:+.3f} ± {e:.3f} (vs {best_name}) | {d_wm:+.3f} ± {e_wm:.3f} | "
            f"{d_bw:+.3f} ± {e_bw:.3f} |"
        )
        verdict = paired_verdict(d, e)
        findings.append(
            f"{task.name} {setting}: default gru_kalman vs {best_name} {d:+.3f} ± {e:.3f} "
            f"({verdict}); best_per_block vs world_model {d_bw:+.3f} ± {e_bw:.3f} "
            f"({paired_verdict(d_bw, e_bw)})"
        )
    same = all(default[k] == wm[k] for k in default if k[0] in ("undelayed", "stale", "kinematic"))
    lines += [
        "",
        "ρ is `nan` where the delay's cost R_undelayed − R_stale is within two standard errors of "
        "its per-seed mean (the runner's rule). The differences are paired over the seeds: mean ± "
        "two standard errors of the per-seed differences; 'best' is the better of `kinematic` and "
        "`gru_alone` by mean return at that delay."
        + ("" if same else " (The two runs' undelayed, stale and kinematic returns differ.)"),
        "",
    ]
    choice_path = work / "best_per_block" / "model_choice.json"
    if choice_path.exists():
        choice = json.loads(choice_path.read_text())
        names = ("world_model", "kinematic", "hold")
        lines += [
            "Per-block model of `gru_kalman` (`model_choice.json`): the choice for each delay "
            "(open-loop steps 1 to the delay), and each candidate's open-loop error on the "
            "runner's delay-free calibration roll-out, each feature's squared error divided by its "
            "variance, at 1 step and averaged over 1 to 12 steps:",
            "",
            "| group | block | chosen at d = "
            + " / ".join(next(iter(choice.values()))["choice_by_horizon"])
            + " | "
            + " | ".join(f"{n} 1 step / 1-12" for n in names)
            + " |",
            "|---|---|---|" + "---|" * len(names),
        ]
        for group, rep in choice.items():
            for block, errors in rep["open_loop_error_by_step"].items():
                chosen = " / ".join(c[block] for c in rep["choice_by_horizon"].values())
                cells = [f"{errors[n][0]:.4f} / {statistics.fmean(errors[n]):.4f}" for n in names]
                lines.append(f"| {group} | {block} | {chosen} | " + " | ".join(cells) + " |")
        lines.append("")
    history = record["history"]
    g = layout.groups[0]
    components = history["val_nmse_components"]
    lines += _feature_table(g, by_feature, components)
    lines += [
        f"World model (GRU, hidden 32, 15 epochs at most; kept epoch {history['best_epoch']} of "
        f"{history['epochs_run']}), validation error per block on its held-out episodes:",
        "",
        "| block | one-step nMSE (mean over features) | open-loop RMSE at 12 steps |",
        "|---|---|---|",
    ]
    for k, block in enumerate(g.blocks):
        row = components[k] if len(components) == g.n_blocks else components
        values = [v for v in row[: g.block_sizes[k]] if not math.isnan(v)]
        lines.append(
            f"| {block.name} | {statistics.fmean(values):.4f} | "
            f"{history['val_open_loop_rmse_blocks'][block.name]:.4f} |"
        )
    seconds = dict(record["seconds"])
    for variant in VARIANTS:
        seconds[f"runner ({variant})"] = results[variant]["seconds"]
    lines += [
        "",
        "Seconds: " + ", ".join(f"{k.replace('_', ' ')} {v:.0f}" for k, v in seconds.items()) + ".",
        "",
    ]
    return lines, findings


def main(argv: list[str] | None = None) -> list[str]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", action="store_true", help="tiny sizes (a smoke run)")
    parser.add_argument("--tasks", nargs="+", default=[t.name for t in TASKS])
    parser.add_argument("--work-dir", default="outputs/benchmarks/unseen_tasks")
    parser.add_argument("--out", default=None, help="markdown file of the report")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    start = time.perf_counter()
    sections, findings = [], []
    for task in TASKS:
        if task.name not in args.tasks:
            continue
        work = Path(args.work_dir) / task.name
        policy, model, record = prepare(task, work, args.tiny)
        results = evaluate(task, work, args.tiny, policy, model)
        sizes = (4, 20) if args.tiny else (EPISODES, MAX_STEPS)
        by_feature = open_loop_by_feature(task, policy, model, *sizes)
        lines, found = report(task, results, record, work, by_feature)
        print("\n".join(lines), flush=True)
        sections += lines
        findings += found
    elapsed = time.perf_counter() - start
    command = "python benchmarks/unseen_tasks.py" + (" " + " ".join(argv) if argv else "")
    if argv is None:
        command = "python " + " ".join(sys.argv)
    header = [
        "# The default filter on two tasks it was never tuned on",
        "",
        f"`{command}`: {elapsed:.0f} s of wall time on one torch thread (the steps loaded from "
        "the work directory count the seconds they took when they ran; see each task's "
        "'Seconds').",
        "",
        ("Tiny sizes (a smoke run, not a measurement). " if args.tiny else "")
        + f"Evaluation: methods {', '.join(METHODS)}; fixed delays "
        f"{', '.join(str(d) for d in DELAYS)}; seeds {SEEDS}; {EPISODES} episodes of "
        f"{MAX_STEPS} steps per (method, delay, seed); the runner's calibration seed 10000; "
        "`filter.block_models` = `best_per_block` (the default) and `world_model`, the other "
        "filter options at their defaults (`measurement_noise: channel`). Training seeds: "
        + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in TRAIN_SEEDS.items())
        + ". World-model data: 32 envs x 8 batches of 100 steps of the policy's delay-free "
        "roll-outs.",
        "",
        "Paired verdicts (a difference inside its ± counts as a tie):",
        "",
        *[f"* {f}" for f in findings],
        "",
        "The default `gru_kalman` loses to the better of `kinematic` and `gru_alone` beyond the "
        "paired noise at: "
        + (", ".join(f.split(": ")[0] for f in findings if "(worse);" in f) or "none")
        + ".",
        "",
    ]
    text = "\n".join(header + sections)
    print("\n".join(header), flush=True)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    return findings


if __name__ == "__main__":
    main()
