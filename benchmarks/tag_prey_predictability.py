"""How predictable is the pretrained Tag prey's motion, and how much of it do the world models learn?

The receiver of a Tag predator team knows, undelayed, everything the pretrained prey reads: the prey's
velocity and position, the obstacles and the three predators (its own position and the other two's).
The prey acts greedily on that observation (:class:`~torchrl_delay.envs.prey.PretrainedPrey`) and
the MPE integrator moves it, ``v' = clip((1 - damping) v + accel dt u)``, unless it touches a predator
or an obstacle (a stiff contact force). So the one-step increment of the prey's velocity, the block
whose prediction error is the largest of Tag's joint world models, is a function of the receiver's
state. This script measures how much of it each predictor explains on held-out delay-free data of a
world-model config (its env and data-collecting policy, ``--seed`` disjoint from training):

* ``damping only``: ``(1 - damping) v`` (the part of the increment that needs no policy);
* ``prey policy + integrator``: the prey's own greedy action on the observation rebuilt from the
  joint stream through mpe2's integrator, without and with the contact forces (with them it is
  exact on every step: the check that the rebuilt observation and the physics are the scenario's);
* each world model (``--models``): its teacher-forced one-step prediction.

Rows: the normalised MSE of the velocity increment (its MSE over the increment's variance on all
steps, so ``1`` is no better than its mean and the columns add up by their step counts), on all
steps, on the steps where the prey touches nothing (``free``) and on those in contact (within
``--contact-slack`` of a predator's or an obstacle's surface); the share of the squared error on the
contact steps; the share of the free steps predicted within 1e-3.

A second table asks whether knowing the prey would be enough over a delay: the open-loop error of
each world model after ``--horizons`` steps, alone and with the prey's blocks replaced at every step
by the prey's exact policy and physics applied to the model's own estimate (the other predators
stay the model's predictions). Physical constants come from the mpe2 scenario's world::

    python benchmarks/tag_prey_predictability.py \
        --config configs/world_model/mpe_simple_tag_v3_pretrained_prey_qmix_rnn_averaged_joint.yaml \
        --models artifacts/world_models/mpe_simple_tag_v3_pretrained_prey_qmix_rnn_averaged_joint.pt \
        --out results/world_models/tag_prey_predictability.md
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import torch

from torchrl_delay.cli.train_world_model import (
    WorldModelJobConfig,
    collecting_policy,
    resolve_job,
)
from torchrl_delay.config import load_config
from torchrl_delay.envs.factory import _mpe_module
from torchrl_delay.envs.prey import PretrainedPrey
from torchrl_delay.policies import with_policy_inputs
from torchrl_delay.world_model import collect_streams, load_world_model

#: the joint stream of a Tag predator, in the layout's block order (absolute frame):
#: obstacle_0, obstacle_1, adversary_0, adversary_1 (the two other predators), prey_pos, prey_vel
OBSTACLES, OTHERS, PREY_POS, PREY_VEL = slice(0, 4), slice(4, 8), slice(8, 10), slice(10, 12)
OWN_POS = slice(2, 4)  # of the receiver context: own velocity and position at t, then at t + 1
POLICY = "prey policy + integrator, no contact forces"
POLICY_CONTACTS = "prey policy + integrator + contact forces"


@dataclass(frozen=True)
class Physics:
    """The constants of mpe2's ``simple_tag`` world that move the prey."""

    dt: float
    damping: float
    accel: float
    max_speed: float
    mass: float
    prey_size: float
    predator_size: float
    obstacle_size: float
    contact_force: float
    contact_margin: float

    @classmethod
    def of_scenario(cls) -> Physics:
        env = _mpe_module("simple_tag").raw_env()
        env.reset(seed=0)
        world = env.unwrapped.world
        prey = next(a for a in world.agents if not a.adversary)
        predator = next(a for a in world.agents if a.adversary)
        return cls(
            world.dt,
            world.damping,
            prey.accel,
            prey.max_speed,
            prey.mass,
            prey.size,
            predator.size,
            world.landmarks[0].size,
            world.contact_force,
            world.contact_margin,
        )


def prey_observation(
    x: torch.Tensor, context: torch.Tensor, receiver: torch.Tensor
) -> torch.Tensor:
    """The prey's 14 observation features ``[vel, pos, obstacles - pos, predators - pos]`` (predators
    in world order) rebuilt from a predator's joint stream ``x [N, 12]`` and context."""
    pos, vel = x[:, PREY_POS], x[:, PREY_VEL]
    predators = torch.zeros(len(x), 3, 2)
    for r in range(3):
        rows = receiver == r
        others = [j for j in range(3) if j != r]
        predators[rows, r] = context[rows, OWN_POS]
        predators[rows, others[0]] = x[rows, OTHERS][:, :2]
        predators[rows, others[1]] = x[rows, OTHERS][:, 2:]
    obstacles = x[:, OBSTACLES].reshape(-1, 2, 2) - pos[:, None]
    return torch.cat(
        [vel, pos, obstacles.reshape(-1, 4), (predators - pos[:, None]).reshape(-1, 6)], -1
    )


def prey_step(
    x: torch.Tensor,
    context: torch.Tensor,
    receiver: torch.Tensor,
    prey: PretrainedPrey,
    phys: Physics,
    contacts: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The prey's next position and velocity ``([N, 2], [N, 2])`` from a predator's joint stream
    ``x`` at ``t``: its greedy move on the rebuilt observation (0 no-op, 1 left, 2 right, 3 down,
    4 up: mpe2's discrete moves), with or without the contact forces of the predators and the
    obstacles, through mpe2's integrator (position from the old velocity, then damping, force and
    the speed clip)."""
    obs = prey_observation(x, context, receiver)
    action = torch.as_tensor(prey.act(obs.detach().numpy()))
    pos, vel = x[:, PREY_POS], x[:, PREY_VEL]
    force = torch.zeros_like(vel)
    force[action == 1, 0], force[action == 2, 0] = -1.0, 1.0
    force[action == 3, 1], force[action == 4, 1] = -1.0, 1.0
    force = force * phys.accel
    if contacts:
        others = torch.cat([obs[:, 8:14].reshape(-1, 3, 2), obs[:, 4:8].reshape(-1, 2, 2)], 1)
        sizes = torch.tensor([phys.predator_size] * 3 + [phys.obstacle_size] * 2)
        delta = -others  # prey minus entity (the observation holds entity minus prey)
        dist = delta.norm(dim=-1, keepdim=True)
        k = phys.contact_margin
        penetration = k * torch.nn.functional.softplus(
            -(dist - phys.prey_size - sizes[:, None]) / k
        )
        force = force + (phys.contact_force * delta / dist * penetration).sum(1)
    v = (1 - phys.damping) * vel + force / phys.mass * phys.dt
    speed = v.norm(dim=-1, keepdim=True)
    v = torch.where(speed > phys.max_speed, v / speed.clamp_min(1e-12) * phys.max_speed, v)
    return pos + vel * phys.dt, v


def in_contact(observation: torch.Tensor, phys: Physics, slack: float) -> torch.Tensor:
    """Steps where the prey is within ``slack`` of a predator's or an obstacle's surface."""
    predators = observation[:, 8:14].reshape(-1, 3, 2).norm(dim=-1).min(-1).values
    obstacles = observation[:, 4:8].reshape(-1, 2, 2).norm(dim=-1).min(-1).values
    near_predator = predators < phys.prey_size + phys.predator_size + slack
    return near_predator | (obstacles < phys.prey_size + phys.obstacle_size + slack)


def one_step(model, data) -> torch.Tensor:
    """The model's teacher-forced one-step predictions of ``next x`` ``[N, 12]`` over the stored
    episodes (as :func:`~torchrl_delay.world_model.evaluate_world_model` runs them)."""
    x, block = data["stream", "x"], data["stream", "block"].long()
    init = data["stream", "is_init"].reshape(-1).bool().clone()
    init[1:] |= block[1:] != block[:-1]
    ctx = data["stream", "context"] if model.context_dim else None
    with torch.no_grad():
        return model.forward_sequence(
            x[None], block[None], init[None], None if ctx is None else ctx[None]
        )[0]


def open_loop(
    model,
    data,
    horizons: tuple[int, ...],
    prey: PretrainedPrey | None = None,
    phys: Physics | None = None,
    contacts: bool = True,
) -> dict[int, dict[str, float]]:
    """Open-loop RMSE per block ``{h: {block: rmse}}`` of ``model`` after ``h`` steps from every
    start of every episode, its hidden state teacher-forced up to the start (as the filter's
    predict-update cycle does); with ``prey`` the prey's blocks of each step are replaced by
    :func:`prey_step` on the model's own estimate (the prey's policy and physics known exactly, the
    other predators still the model's). ``data``: whole episodes of joint streams, as collected."""
    n = data["stream", "is_init"].numel()
    starts = data["stream", "is_init"].reshape(-1).nonzero().squeeze(-1)
    length = int(starts[1] - starts[0]) if len(starts) > 1 else n
    if n % length or not bool((starts == torch.arange(0, n, length)).all()):
        raise ValueError("open_loop needs episodes of one length, stored one after the other")
    x = data["stream", "x"].reshape(-1, length, 12)
    x_next = data["next", "stream", "x"].reshape(-1, length, 12)
    ctx = data["stream", "context"].reshape(-1, length, data["stream", "context"].shape[-1])
    receiver = data["stream", "receiver"].reshape(-1, length)[:, 0]
    block = torch.zeros(len(x), dtype=torch.long)
    names = ("obstacles", "other predators", "prey_pos", "prey_vel")
    parts = (OBSTACLES, OTHERS, PREY_POS, PREY_VEL)
    sq = {h: torch.zeros(len(names)) for h in horizons}
    count = dict.fromkeys(horizons, 0)
    with torch.no_grad():
        for t0 in range(length - min(horizons) + 1):
            h = model.hidden_after(x[:, :t0], block, ctx[:, :t0])
            est = x[:, t0]
            for j in range(1, max(horizons) + 1):
                if t0 + j > length:
                    break
                c = ctx[:, t0 + j - 1]
                nxt, h = model.step(est, h, block, c)
                if prey is not None:
                    pos, vel = prey_step(est, c, receiver, prey, phys, contacts)
                    nxt = nxt.clone()
                    nxt[:, PREY_POS], nxt[:, PREY_VEL] = pos, vel
                est = nxt
                if j in sq:
                    err = (est - x_next[:, t0 + j - 1]).pow(2)
                    sq[j] += torch.stack([err[:, p].mean(-1).sum() for p in parts])
                    count[j] += len(x)
    return {
        h: {name: float((sq[h][i] / count[h]).sqrt()) for i, name in enumerate(names)}
        for h in horizons
        if count[h]
    }


def measure(
    cfg: WorldModelJobConfig,
    models: list[str] = (),
    frames: int = 20_000,
    seed: int = 1000,
    slack: float = 0.01,
    horizons: tuple[int, ...] = (1, 6, 12),
) -> tuple[dict[str, dict[str, float]], dict]:
    """``({predictor: {"all", "free", "contact", "contact_share", "exact_free"}}, {"transitions",
    "contact_fraction", "open_loop": {model row: {h: {block: rmse}}}})`` on fresh delay-free data
    of ``cfg`` (see the module docstring)."""
    if cfg.task != "mpe/simple_tag_v3" or not cfg.train.joint or not cfg.train.context:
        raise ValueError(
            "the config must be a joint world-model config of mpe/simple_tag_v3 with a receiver "
            "context (train.joint: true, train.context: true): the prey's observation is rebuilt "
            "from a predator's joint stream and own position."
        )
    job = resolve_job(cfg)
    group = job.layout["adversary"]
    policy = collecting_policy(cfg, job, group)
    buffer = collect_streams(
        with_policy_inputs(job.factory, policy, job.layout),
        policy=policy,
        num_envs=cfg.data.num_envs,
        frames=frames,
        seed=seed,
        max_steps=cfg.data.max_steps,
        layout=job.layout,
        group="adversary",
        context=True,
        joint=True,
    )
    data = buffer[:]
    phys = Physics.of_scenario()
    keep = ~data["next", "done"].reshape(-1)  # the last step of an episode has no successor
    x, x_next = data["stream", "x"], data["next", "stream", "x"]
    context, receiver = data["stream", "context"], data["stream", "receiver"]
    obs = prey_observation(x, context, receiver)
    prey = PretrainedPrey()
    vel, target = x[:, PREY_VEL], x_next[:, PREY_VEL]
    contact = in_contact(obs, phys, slack)
    predictions = {
        "damping only": (1 - phys.damping) * vel,
        POLICY: prey_step(x, context, receiver, prey, phys, contacts=False)[1],
        POLICY_CONTACTS: prey_step(x, context, receiver, prey, phys, contacts=True)[1],
    }
    for path in models:
        model = load_world_model(path, job.layout)
        if not model.joint:
            raise ValueError(f"{path} is not a joint world model (train.joint: true)")
        predictions[Path(path).name] = one_step(model, data)[:, PREY_VEL]
    variance = (target - vel)[keep].var(0).sum()
    free, touching = keep & ~contact, keep & contact
    rows = {}
    for name, pred in predictions.items():
        err = pred - target
        sq = err.pow(2).sum(-1)
        rows[name] = {
            "all": float(sq[keep].mean() / variance),
            "free": float(sq[free].mean() / variance),
            "contact": float(sq[touching].mean() / variance),
            "contact_share": float(sq[touching].sum() / sq[keep].sum().clamp_min(1e-30)),
            "exact_free": float((err[free].norm(dim=-1) < 1e-3).float().mean()),
        }
    meta = {"transitions": int(keep.sum()), "contact_fraction": float(touching.sum() / keep.sum())}
    meta["open_loop"] = {}
    for path in models:
        model = load_world_model(path, job.layout)
        name = Path(path).name
        meta["open_loop"][name] = open_loop(model, data, horizons)
        meta["open_loop"][f"{name} + {POLICY}"] = open_loop(
            model, data, horizons, prey, phys, contacts=False
        )
        meta["open_loop"][f"{name} + {POLICY_CONTACTS}"] = open_loop(
            model, data, horizons, prey, phys, contacts=True
        )
    return rows, meta


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", required=True, help="a Tag joint world-model config (YAML)")
    parser.add_argument("--models", nargs="*", default=[], help="joint world-model checkpoints")
    parser.add_argument("--frames", type=int, default=20_000, help="held-out env steps")
    parser.add_argument("--seed", type=int, default=1000, help="seed of the held-out data")
    parser.add_argument("--contact-slack", type=float, default=0.01, help="contact distance slack")
    parser.add_argument(
        "--horizons", type=int, nargs="+", default=[1, 6, 12], help="open-loop steps"
    )
    parser.add_argument("--out", default=None, help="write the table to this markdown file")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    cfg = load_config(WorldModelJobConfig, args.config)
    try:
        rows, meta = measure(
            cfg, args.models, args.frames, args.seed, args.contact_slack, tuple(args.horizons)
        )
    except ValueError as err:
        parser.error(f"{args.config}: {err}")
    lines = [
        f"One-step prediction of the pretrained prey's velocity increment, {cfg.task} against "
        f"the prey of `{cfg.env}`: held-out delay-free data of `{args.config}` (its collecting "
        f"policy), seed {args.seed}, {args.frames} env steps, every predator's stream "
        f"({meta['transitions']} transitions; {meta['contact_fraction']:.1%} with the prey within "
        f"{args.contact_slack} of a predator or an obstacle). Normalised MSE: the MSE over the "
        "increment's variance on all steps (1: no better than its mean); `contact share`: the "
        "part of the squared error on the contact steps; `exact, free`: the share of the free "
        "steps predicted within 1e-3 (`python benchmarks/tag_prey_predictability.py`).",
        "",
        "| predictor | nMSE, all steps | nMSE, free | nMSE, contact | contact share | exact, free |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in rows.items():
        lines.append(
            f"| {name} | {r['all']:.3f} | {r['free']:.3f} | {r['contact']:.3f} | "
            f"{r['contact_share']:.2f} | {r['exact_free']:.3f} |"
        )
    if meta["open_loop"]:
        horizons = sorted({h for r in meta["open_loop"].values() for h in r})
        names = list(next(iter(next(iter(meta["open_loop"].values())).values())))
        lines += [
            "",
            "Open-loop RMSE (absolute units) after h steps from every start of every episode, the "
            "model's hidden state teacher-forced up to the start; the `+` rows replace the prey's "
            "blocks at every step by the prey's own policy and physics on the model's estimate "
            "(the other predators stay the model's).",
            "",
            "| model | h | " + " | ".join(names) + " |",
            "|---|---|" + "---|" * len(names),
        ]
        for name, by_h in meta["open_loop"].items():
            for h in horizons:
                values = " | ".join(f"{by_h[h][b]:.4f}" for b in names)
                lines.append(f"| {name} | {h} | {values} |")
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    return text


if __name__ == "__main__":
    main()
