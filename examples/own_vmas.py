"""Your own multi-agent env, from env to a stale-vs-filtered table: VMAS ``wind_flocking``.

*Why this scenario*: two agents fly against a wind and are rewarded for holding a distance of 1
from each other (and for their speed). With ``observe_rel_pos`` / ``observe_rel_vel`` each agent
observes its teammate's position and velocity relative to its own, which is exactly the state a
deployed team sends over a radio: the channel delays and drops that block, and a policy that holds
the formation from a stale teammate position pays in reward. ``navigation`` (torchrl's tutorial
scenario) senses teammates through lidar only, and ``transport`` and ``wheel`` observe no teammate.

The steps, each a few lines:

1. an env factory (torchrl's ``VmasEnv`` with a ``StepCounter`` episode limit) following the
   factory contract of :mod:`torchrl_delay.envs.resolve`;
2. the layout: own position and velocity local, the teammate block relative to them;
3. a policy trained by torchrl's multi-agent PPO recipe (the torchrl MAPPO tutorial: shared-weight
   ``MultiAgentMLP`` actor, centralised critic, ``ClipPPOLoss`` with GAE, a ``Collector``);
   *Decision*: this recipe, because the project's ``Trainer`` is configured by a registered task;
4. world-model data from the policy's delay-free roll-outs (``collect_streams``) and a small GRU
   world model (``train_world_model``);
5. the runner with these objects: undelayed, stale, kinematic and gru_kalman at a few delays.

Run from the repository root (``--tiny``: the CI sizes, well under a minute)::

    python examples/own_vmas.py            # about 3 minutes on 2 CPU cores
    python examples/own_vmas.py --tiny --out outputs/examples/own_vmas_tiny

The functions ``make_env`` and ``make_layout`` can also be named in a config
(``env: examples.own_vmas:make_env``, ``layout: examples.own_vmas:make_layout``).
"""

from __future__ import annotations

import argparse

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, StepCounter, TransformedEnv, VmasEnv
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from torchrl_delay.experiments import run_experiment
from torchrl_delay.layouts import Block, GroupLayout, ObservationLayout, Segment
from torchrl_delay.world_model import WorldModelTrainConfig, collect_streams, train_world_model

GROUP = "agents"
MAX_STEPS = 100
#: Scenario options: observe the teammate, and weigh the formation (distance) term of the reward.
SCENARIO = {"observe_rel_pos": True, "observe_rel_vel": True, "dist_shaping_factor": 10.0}


def make_env(num_envs: int, seed: int | None, max_steps: int | None) -> EnvBase:
    """The delay-free env: ``wind_flocking`` observing the teammate (obs 8 per agent)."""
    env = VmasEnv(
        "wind_flocking",
        num_envs=num_envs,
        seed=seed,
        continuous_actions=True,
        max_steps=None,  # VMAS flags its own limit as terminated; StepCounter truncates instead
        **SCENARIO,
    )
    return TransformedEnv(env, StepCounter(max_steps)) if max_steps else env


def make_layout() -> ObservationLayout:
    """``[0:2]`` own pos, ``[2:4]`` own vel (local) | ``[4:6]`` teammate − own pos, ``[6:8]``
    teammate − own vel: one block sent by the other agent, relative to the receiver's own state."""
    teammate = Block(
        "teammate",
        (Segment(4, 2, anchor=0), Segment(6, 2, anchor=2)),
        source=("agent:agent_1", "agent:agent_0"),  # agent 0 hears agent 1 and vice versa
    )
    group = GroupLayout(
        GROUP, obs_dim=8, n_agents=2, local=(("pos", 0, 2), ("vel", 2, 2)), blocks=(teammate,)
    )
    return ObservationLayout("own/wind_flocking", (group,))


def train_policy(frames: int, seed: int = 0, num_envs: int = 64) -> TensorDictModule:
    """Multi-agent PPO (torchrl's MAPPO tutorial recipe); returns the actor."""
    torch.manual_seed(seed)
    env = make_env(num_envs, seed, MAX_STEPS)
    obs_dim = env.observation_spec[GROUP, "observation"].shape[-1]
    act_spec = env.full_action_spec_unbatched[GROUP, "action"]
    n_agents, act_dim = act_spec.shape

    def mlp(out: int, centralised: bool) -> MultiAgentMLP:
        return MultiAgentMLP(
            obs_dim,
            out,
            n_agents,
            centralised=centralised,
            share_params=True,
            depth=2,
            num_cells=64,
            activation_class=torch.nn.Tanh,
        )

    actor = ProbabilisticActor(
        TensorDictModule(
            torch.nn.Sequential(mlp(2 * act_dim, False), NormalParamExtractor()),
            in_keys=[(GROUP, "observation")],
            out_keys=[(GROUP, "loc"), (GROUP, "scale")],
        ),
        spec=act_spec,
        in_keys=[(GROUP, "loc"), (GROUP, "scale")],
        out_keys=[(GROUP, "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": act_spec.space.low, "high": act_spec.space.high},
        return_log_prob=True,
        log_prob_key=(GROUP, "action_log_prob"),
    )
    critic = TensorDictModule(
        mlp(1, True), in_keys=[(GROUP, "observation")], out_keys=[(GROUP, "state_value")]
    )
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=1e-4)
    loss.set_keys(
        reward=(GROUP, "reward"),
        action=(GROUP, "action"),
        value=(GROUP, "state_value"),
        sample_log_prob=(GROUP, "action_log_prob"),
        done=(GROUP, "done"),
        terminated=(GROUP, "terminated"),
    )
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.9)
    optim = torch.optim.Adam(loss.parameters(), 3e-4)
    batch = num_envs * MAX_STEPS
    # the actor is feed-forward: no InitTracker or primer to add to the env
    collector = Collector(
        env,
        actor,
        frames_per_batch=batch,
        total_frames=frames,
        auto_register_policy_transforms=False,
    )
    for data in collector:
        for key in ("done", "terminated"):  # the env-level flags, per agent (as the tutorial)
            flag = data["next", key].unsqueeze(-1).expand(data["next", GROUP, "reward"].shape)
            data.set(("next", GROUP, key), flag)
        with torch.no_grad():
            loss.value_estimator(
                data,
                params=loss.critic_network_params,
                target_params=loss.target_critic_network_params,
            )
        flat = data.reshape(-1)
        for _ in range(10):
            for idx in torch.randperm(batch).split(batch // 4):
                out = loss(flat[idx])
                total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                optim.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
                optim.step()
    return actor.eval()


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", action="store_true", help="CI sizes (a smoke test)")
    parser.add_argument("--out", default="outputs/examples/own_vmas", help="output directory")
    args = parser.parse_args(argv)
    tiny = args.tiny
    layout = make_layout()
    policy = train_policy(frames=2 * 64 * MAX_STEPS if tiny else 60 * 64 * MAX_STEPS)
    buffer = collect_streams(
        make_env,
        policy,
        layout=layout,
        num_envs=32,
        frames=32 * MAX_STEPS * (1 if tiny else 8),
        max_steps=MAX_STEPS,
    )
    train = WorldModelTrainConfig(hidden_size=32, epochs=2 if tiny else 15)
    world_model, _ = train_world_model(buffer, layout, train, progress=False)
    config = {
        "task": None,
        "run": "own_vmas_wind_flocking",
        "methods": ["undelayed", "stale", "kinematic", "gru_kalman"],
        "settings": ["fixed:2", "fixed:6"] if tiny else ["fixed:2", "fixed:6", "fixed:10"],
        "seeds": [0] if tiny else [0, 1, 2, 3],
        "episodes": 4 if tiny else 32,
        "max_steps": 20 if tiny else MAX_STEPS,
        "out_dir": args.out,
        "progress": False,
    }
    return run_experiment(
        config, env=make_env, layout=layout, policy=policy, world_model=world_model
    )


if __name__ == "__main__":
    main()
