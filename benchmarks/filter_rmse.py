"""Estimation error of the belief filters on VMAS balance: stale view vs kinematic vs zero-order hold.

Delay-free rollouts: the scenario's heuristic acts on the *true* observation, so the trajectory does not
depend on the method, and with the same env and channel seeds every method sees the same states and the
same packets (the script checks this). Each rollout goes through the delay channel at fixed delays
2, 6, 12 and uniform [3, 9] (optionally with loss), and the RMSE between the estimate of the
communicated features (absolute frame) and the truth is printed for

* ``stale``: the delay-unaware view (the channel's output),
* ``zoh``: zero-order hold in the Kalman filter,
* ``kinematic γ``: the damped kinematic Kalman filter (first order, :class:`~torchrl_delay.filtering.DampedKinematic`),
  with damping 0.9 and 0.5,
* ``gru`` / ``gru_alone``: the GRU world model with the Kalman filter / open-loop, when a checkpoint is
  given with ``--world-model`` (the shipped ones are in ``artifacts/world_models/``).

With ``--rollout propagated`` the learned-model filters use
``BeliefFilter(rollout="propagated")`` (one GRU step per stream and control step, corrections carried
to now through the identity Jacobian); ``--rollout both`` adds those as extra rows
(``gru [propagated]``, ``gru_alone [propagated]``) beside the exact ones, on the same trajectories and
packets. (Zero-order hold gives the same estimates in both modes, so it is not repeated.)

``Q`` of every model is its own one-step error measured on a separate calibration rollout
(:func:`~torchrl_delay.filtering.one_step_error`); ``R = 0.4 Q``. Run::

    python benchmarks/filter_rmse.py                       # ~1 min
    python benchmarks/filter_rmse.py --loss 0.3 --num-envs 128
    python benchmarks/filter_rmse.py --world-model artifacts/world_models/vmas_balance.pt \
        --rollout both --settings "fixed 6" "fixed 12" "uniform [3, 9]"
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from torchrl.envs import Compose, TransformedEnv

from torchrl_delay.channel import (
    DelayChannel,
    FixedDelay,
    GilbertElliottLoss,
    UniformDelay,
)
from torchrl_delay.envs import first_episode_mask, make_env
from torchrl_delay.filtering import BeliefFilter, DampedKinematic, ZeroOrderHold, one_step_error
from torchrl_delay.layouts import get_layout
from torchrl_delay.policies import VmasHeuristicPolicy
from torchrl_delay.seeding import SeededTransformedEnv

TASK = "vmas/balance"
SETTINGS = {
    "fixed 2": lambda: FixedDelay(2),
    "fixed 6": lambda: FixedDelay(6),
    "fixed 12": lambda: FixedDelay(12),
    "uniform [3, 9]": lambda: UniformDelay(3, 9),
}


def truth_policy():
    """The heuristic acting on the true observation: delay-free, method-independent trajectories."""
    heuristic = VmasHeuristicPolicy("balance")
    return TensorDictModule(
        lambda obs: heuristic.heuristic.compute_action(obs.reshape(-1, obs.shape[-1]), 1.0).reshape(
            *obs.shape[:-1], 2
        ),
        in_keys=[("agents", "true_observation")],
        out_keys=[("agents", "action")],
    )


def calibrate(layout, models: dict, num_envs: int, steps: int, seed: int) -> dict:
    env = TransformedEnv(
        make_env(TASK, num_envs=num_envs, seed=seed, max_steps=steps),
        DelayChannel(layout, FixedDelay(0), emit_packets=False),
    )
    with torch.no_grad():
        td = env.rollout(steps, truth_policy(), break_when_any_done=False)
    obs = td["next", "agents", "true_observation"]
    done = td["next", "done"].squeeze(-1)
    return {name: one_step_error(m, layout["agents"], obs, done) for name, m in models.items()}


def run(layout, delay, loss, filt, num_envs, steps, seed):
    transforms = [DelayChannel(layout, delay, loss, max_delay=12, emit_packets=filt is not None)]
    if filt is not None:
        transforms.append(filt)
    env = SeededTransformedEnv(
        make_env(TASK, num_envs=num_envs, seed=seed, max_steps=steps), Compose(*transforms)
    )
    env.set_seed(seed)
    with torch.no_grad():
        td = env.rollout(steps, truth_policy(), break_when_any_done=False)
    g = layout["agents"]
    live = first_episode_mask(td)
    est = g.to_absolute(td["next", "agents", "observation"])
    truth = g.to_absolute(td["next", "agents", "true_observation"])
    err = (g.wrap_difference(est - truth) ** 2)[live]  # circular features: the wrapped difference
    return err.mean().sqrt().item(), td["next", "agents", "true_observation"]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--loss", type=float, default=0.0, help="Gilbert-Elliott loss rate (bursts of 4)"
    )
    parser.add_argument("--world-model", type=str, default=None, help="GRU world-model checkpoint")
    parser.add_argument(
        "--rollout",
        choices=("exact", "propagated", "both"),
        default="exact",
        help="roll-out mode of the GRU filters; 'both' adds the propagated ones as extra rows",
    )
    parser.add_argument(
        "--settings", nargs="+", default=list(SETTINGS), help=f"subset of {list(SETTINGS)}"
    )
    parser.add_argument(
        "--measurement-ratio",
        type=float,
        default=None,
        help="R = c Q (0.4: the reference code's rule, as in docs/results.md's table); default: the "
        "filter's R from the channel",
    )
    parser.add_argument("--json", type=str, default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    layout = get_layout(TASK)
    models = {
        "zoh": ZeroOrderHold(),
        "kinematic γ=0.9": DampedKinematic(0.9),
        "kinematic γ=0.5": DampedKinematic(0.5),
    }
    if args.world_model:
        from torchrl_delay.world_model import load_world_model

        models["gru"] = load_world_model(args.world_model, task=TASK)
    q = calibrate(layout, models, args.num_envs, args.steps, seed=args.seed + 1000)
    # R: the filter's default (from the channel) unless --measurement-ratio sets R = c Q
    r = {} if args.measurement_ratio is None else {"measurement_ratio": args.measurement_ratio}
    filters = {
        "stale": lambda: None,
        **{
            name: (lambda name=name: BeliefFilter(layout, models[name], process_noise=q[name], **r))
            for name in models
        },
    }
    if "gru" in models:
        rollouts = {
            "exact": ["exact"],
            "propagated": ["propagated"],
            "both": ["exact", "propagated"],
        }
        filters.pop("gru")
        for rollout in rollouts[args.rollout]:
            tag = "" if args.rollout == "exact" or rollout == "exact" else " [propagated]"
            for name, mode in (("gru", "kalman"), ("gru_alone", "standalone")):
                filters[name + tag] = lambda mode=mode, rollout=rollout: BeliefFilter(
                    layout, models["gru"], process_noise=q["gru"], mode=mode, rollout=rollout, **r
                )
    unknown = set(args.settings) - set(SETTINGS)
    if unknown:
        raise SystemExit(f"unknown settings {sorted(unknown)}; choose from {list(SETTINGS)}")
    loss = GilbertElliottLoss.from_rate(args.loss, 4.0) if args.loss > 0 else None
    table: dict[str, dict[str, float]] = {}
    for setting, delay in ((k, SETTINGS[k]) for k in args.settings):
        reference = None
        for name, make in filters.items():
            rmse, truth = run(layout, delay(), loss, make(), args.num_envs, args.steps, args.seed)
            if reference is None:
                reference = truth
            elif not torch.equal(reference, truth):
                raise RuntimeError(
                    "trajectories differ between methods: the comparison would be unfair"
                )
            table.setdefault(name, {})[setting] = rmse
        print(
            f"  {setting}: " + ", ".join(f"{n} {table[n][setting]:.4f}" for n in filters),
            flush=True,
        )
    cols = list(args.settings)
    print(
        f"\nRMSE of the communicated features (absolute frame), VMAS balance, {args.num_envs} envs x "
        f"{args.steps} steps, seed {args.seed}, loss {args.loss:.0%}\n"
    )
    print("| method | " + " | ".join(cols) + " |")
    print("|---|" + "---|" * len(cols))
    for name, row in table.items():
        print(f"| {name} | " + " | ".join(f"{row[c]:.4f}" for c in cols) + " |")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        with open(args.json, "w") as f:
            json.dump(
                {"args": vars(args), "rmse": table, "Q": {k: v.tolist() for k, v in q.items()}},
                f,
                indent=2,
            )


if __name__ == "__main__":
    main()
