"""Re-evaluate every shipped policy beside the baselines of its task (``torchrl-delay-evaluate-policies``).

Usage::

    torchrl-delay-evaluate-policies                       # artifacts/policies -> outputs/policies/quality.md
    torchrl-delay-evaluate-policies --tasks vmas/balance --episodes 100
    torchrl-delay-evaluate-policies --write results/policies/quality.md

For each ``<name>.json`` + ``<name>.pt`` in ``--dir`` the policy is loaded with
:func:`~torchrl_delay.policies.load_policy` and run deterministically
(``ExplorationType.DETERMINISTIC``) for ``--episodes`` episodes (one per env of a batched env, first
episode of each, the training ``max_steps``), on seeds disjoint from training and model selection.
The random policy (uniform actions from the spec) and, for VMAS tasks, the zero action ("stand
still") and the scenario's built-in heuristic (where it has one; buzz_wire has none), and for MPE
tasks the no-op action (index 0, "stay") are evaluated on the same seeds and episode length. MPE rows
(QMIX policies and baselines) also give the return in pymarl/RDC's scale (the team reward is the *sum*
over the controlled agents, ``n_agents`` times our mean) beside RDC's undelayed QMIX numbers
(Spread -33.1, Tag 213.4; Tag is comparable against RDC's prey only, EPyMARL's pretrained one:
rows of a policy trained with env options, such as ``prey=pretrained``, name them beside the task).
Returns are summed over the episode and averaged over agents
(:func:`~torchrl_delay.envs.evaluate.episode_returns`).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

# torch, torchrl and the modules that import them are imported in the functions that use them, so
# that --help and usage errors answer without them (seconds of import time).

__all__ = ["evaluate", "evaluate_dir", "main", "task_outcome", "to_markdown"]

#: the default table file
DEFAULT_WRITE = Path("outputs/policies/quality.md")

#: RDC's undelayed QMIX returns (pymarl scale: the team reward is the sum over agents)
RDC_QMIX_UNDELAYED = {"mpe/simple_spread_v3": -33.1, "mpe/simple_tag_v3": 213.4}


def _rdc_note(task: str, mean: float, dims: dict) -> str:
    """``"RDC scale x"`` for MPE tasks: our mean-over-agents return times the controlled agents."""
    if not task.startswith("mpe/"):
        return ""
    n = sum(d["n_agents"] for d in dims.values())
    ref = RDC_QMIX_UNDELAYED.get(task)
    out = f"RDC scale (sum over {n} agents) {mean * n:.1f}"
    return out + (f", RDC QMIX d=0: {ref}" if ref is not None else "")


def task_outcome(task: str, td) -> str:
    """What the quality bar asks beyond the return, from a deterministic ``[N, T]`` rollout.

    * Walker2d and InvertedPendulum: the share of episodes that run to the time limit (the torso, the
      pole never fell);
    * Reacher: the final fingertip-to-target distance (``agent_1``'s own ``fingertip - target``
      features) and the share of episodes ending within 0.05 of the target (arm length 0.21);
    * buzz_wire: the share of episodes that reach the goal (terminated without the -10 wall-contact
      penalty: the scenario ends an episode at the goal or at a contact; the time limit is
      ``truncated``, see :func:`~torchrl_delay.envs.make_env`).
    """
    import torch

    from torchrl_delay.envs.evaluate import first_episode_mask

    first = first_episode_mask(td)
    if task.startswith(("mamujoco/Walker2d", "mujoco/InvertedPendulum")):
        terminated = (td["next", "terminated"].reshape(*td.shape, -1).any(-1) & first).any(-1)
        return f"{100 * (1 - terminated.float().mean()):.0f} % of episodes reach the time limit"
    if task == "vmas/buzz_wire":
        terminated = td["next", "terminated"].reshape(*td.shape, -1).any(-1) & first
        reward = td["next", "agents", "reward"].reshape(*td.shape, -1).mean(-1)
        reached = (terminated & (reward > -5.0)).any(-1)
        return f"{100 * reached.float().mean():.0f} % of episodes reach the goal"
    if task.startswith("mamujoco/Reacher"):
        last = first.sum(-1) - 1  # index of each episode's last step
        rel = td["next", "agent_1", "observation"][..., 0, 3:6]  # [N, T, 3]
        dist = rel[torch.arange(td.shape[0]), last].norm(dim=-1)
        return (
            f"final fingertip-target distance median {dist.median():.3f}, "
            f"{100 * (dist < 0.05).float().mean():.0f} % within 0.05"
        )
    return ""


def evaluate_with_outcome(policy, task: str, episodes: int, seed: int, env_kwargs: dict):
    """:func:`~torchrl_delay.policies.evaluate_policy`'s returns (same seeding, same numbers) and
    :func:`task_outcome`. The policy acts through the input transforms it reads through (a
    recurrent agent's state), as in the trainer's evaluations."""
    import torch
    from torchrl.envs import Compose
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from torchrl_delay.envs import make_env
    from torchrl_delay.envs.evaluate import returns_from_rollout
    from torchrl_delay.layouts import get_layout
    from torchrl_delay.policies import policy_input_transforms
    from torchrl_delay.seeding import SeededTransformedEnv

    max_steps = int(env_kwargs.get("max_steps", 100))
    with torch.random.fork_rng(devices=[]), set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.manual_seed(seed)
        env = make_env(task, num_envs=episodes, seed=seed, **env_kwargs)
        inputs = policy_input_transforms(policy, get_layout(task))
        if inputs:
            env = SeededTransformedEnv(env, Compose(*inputs))
            env.set_seed(seed)
        with torch.no_grad():
            td = env.rollout(max_steps, policy, break_when_any_done=False)
    return returns_from_rollout(td, get_layout(task)), task_outcome(task, td)


def _row(task: str, name: str, rets, max_steps: int, extra: str = "") -> dict:
    mean, std = float(rets.mean()), float(rets.std())
    se = std / math.sqrt(rets.numel())
    return {
        "task": task,
        "policy": name,
        "mean": mean,
        "std": std,
        "se": se,
        "episodes": int(rets.numel()),
        "max_steps": max_steps,
        "note": extra,
    }


def evaluate_dir(directory, episodes: int, seed: int, tasks=None) -> list[dict]:
    """One row per shipped policy of ``directory`` and per baseline of its task (see the module)."""
    from torchrl_delay.policies import (
        NoOpAction,
        VmasHeuristicPolicy,
        ZeroAction,
        evaluate_policy,
        load_policy,
        read_meta,
    )

    rows = []
    metas = sorted(Path(directory).glob("*.json"))
    metas = [m for m in metas if m.with_suffix(".pt").exists()]
    if tasks:
        metas = [m for m in metas if read_meta(m)["task"] in tasks]
    if not metas:
        raise SystemExit(
            f"No shipped policies (<name>.pt + <name>.json) in {directory}; pass --dir."
        )
    baselines_done = set()
    for js in metas:
        meta = read_meta(js)
        task, env_kwargs = meta["task"], dict(meta["config"].get("env", {}))
        max_steps = int(env_kwargs.get("max_steps", 100))
        label = _task_label(task, env_kwargs)
        t0 = time.perf_counter()
        policy = load_policy(js)
        rets, outcome = evaluate_with_outcome(policy, task, episodes, seed, env_kwargs)
        note = (
            f"{meta['algorithm']}, {meta.get('frames', '?')} frames, "
            f"{meta.get('cpu_time_s', meta.get('wall_time_s', '?'))} CPU-s; shipped "
            f"{meta.get('eval_return_mean', float('nan')):.2f} ± "
            f"{meta.get('eval_return_std', float('nan')):.2f} ({meta.get('eval_episodes', '?')} ep)"
        )
        dims = meta.get("dims", {})
        rdc = _rdc_note(task, float(rets.mean()), dims)
        note = "; ".join(x for x in (note, rdc, outcome) if x)
        rows.append(_row(label, js.stem, rets, max_steps, note))
        print(f"evaluated {js.stem} in {time.perf_counter() - t0:.1f}s", flush=True)
        key = (task, max_steps, tuple(sorted(env_kwargs.items())))
        if key in baselines_done:
            continue
        baselines_done.add(key)
        rets, outcome = evaluate_with_outcome(None, task, episodes, seed, env_kwargs)
        note = "; ".join(x for x in (_rdc_note(task, float(rets.mean()), dims), outcome) if x)
        rows.append(_row(label, "random", rets, max_steps, note))
        if task.startswith("mpe/") and dims:  # discrete actions: 0 is "stay"
            rets = evaluate_policy(NoOpAction(dims), task, episodes, seed, env_kwargs)
            note = _rdc_note(task, float(rets.mean()), dims)
            rows.append(_row(label, "no-op action (stay)", rets, max_steps, note))
        for group, dims in meta.get("dims", {}).items():
            if task.startswith("vmas/"):  # continuous actions
                zero = ZeroAction(dims["action_dim"], group)
                rets = evaluate_policy(zero, task, episodes, seed, env_kwargs)
                rows.append(_row(label, "zero action (stand still)", rets, max_steps))
        if task.startswith("vmas/"):
            try:
                heuristic = VmasHeuristicPolicy(task.split("/", 1)[1])
            except ValueError:  # e.g. buzz_wire ships no HeuristicPolicy
                continue
            rets = evaluate_policy(heuristic, task, episodes, seed, env_kwargs)
            rows.append(_row(label, "heuristic (VMAS built-in)", rets, max_steps))
    return rows


def _task_label(task: str, env_kwargs: dict) -> str:
    """The task, with the env options a policy was trained with beside it (``max_steps`` has its
    own column): ``mpe/simple_tag_v3 [prey=pretrained]``."""
    options = {
        k: v for k, v in sorted(env_kwargs.items()) if k not in ("max_steps", "max_episode_steps")
    }
    if not options:
        return task
    return f"{task} [{', '.join(f'{k}={v}' for k, v in options.items())}]"


def to_markdown(rows: list[dict], seed: int) -> str:
    """The rows of :func:`evaluate_dir` as a markdown table."""
    lines = [
        f"Deterministic evaluation, seed {seed} (disjoint from training and model selection).",
        "",
        "| task | policy | return mean ± std | s.e. | episodes | max_steps | note |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['task']} | {r['policy']} | {r['mean']:.2f} ± {r['std']:.2f} | {r['se']:.2f} | "
            f"{r['episodes']} | {r['max_steps']} | {r['note']} |"
        )
    return "\n".join(lines) + "\n"


def evaluate(argv: list[str] | None = None) -> list[dict]:
    """Parse ``argv``, evaluate, print the table and write it to ``--write``; returns the rows."""
    parser = argparse.ArgumentParser(
        prog="torchrl-delay-evaluate-policies", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--dir", default="artifacts/policies", help="folder of shipped policies")
    parser.add_argument("--episodes", type=int, default=500, help="episodes per policy (>= 100)")
    parser.add_argument("--seed", type=int, default=20_000, help="evaluation seed")
    parser.add_argument(
        "--write", default=str(DEFAULT_WRITE), help=f"the markdown table (default {DEFAULT_WRITE})"
    )
    parser.add_argument("--tasks", nargs="*", default=None, help="only these tasks (default all)")
    args = parser.parse_args(argv)
    if args.episodes < 100:
        parser.error("--episodes must be >= 100")
    import torch

    torch.set_num_threads(1)
    rows = evaluate_dir(args.dir, args.episodes, args.seed, args.tasks)
    table = to_markdown(rows, args.seed)
    print(table)
    out = Path(args.write)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(table)
    return rows


def main(argv: list[str] | None = None) -> None:
    """The console entry point: :func:`evaluate` (exit status 0 on success, 2 on a usage error)."""
    evaluate(argv)


if __name__ == "__main__":
    main()
