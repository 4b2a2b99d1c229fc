"""MultiAgentBatchEnv: equal to the PettingZoo API it replaces, partial resets, seeding, collectors."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs

from torchrl_delay.envs import make_env
from torchrl_delay.envs.batched import (
    MPEInstance,
    MultiAgentBatchEnv,
    ParallelEnvInstance,
    flee_action,
)

mpe2 = pytest.importorskip("mpe2")

SPREAD = {"agent": ["agent_0", "agent_1", "agent_2"]}
TAG = {"adversary": ["adversary_0", "adversary_1", "adversary_2"]}


def _module(name):
    import importlib

    return importlib.import_module(f"mpe2.{name}_v4")


def _env(instance_cls, name, groups, n, scripted=None, scripted_groups=None, **kwargs):
    module = _module(name)
    make = module.raw_env if instance_cls is MPEInstance else module.parallel_env
    return MultiAgentBatchEnv(
        [instance_cls(make(max_cycles=7, **kwargs), scripted=scripted) for _ in range(n)],
        groups,
        scripted_group_map=scripted_groups,
    )


@pytest.mark.parametrize(
    "name,groups,scripted",
    [("simple_spread", SPREAD, None), ("simple_tag", TAG, {"agent_0": flee_action})],
)
def test_mpe_fast_path_equals_pettingzoo_parallel_api(name, groups, scripted):
    # The direct world stepping must replay the PettingZoo ParallelEnv exactly (obs, rewards,
    # done flags), across several episodes with auto-resets, for the same seeds and actions.
    seen = {"agent": ["agent_0"]} if scripted else None
    fast = _env(MPEInstance, name, groups, 3, scripted, seen)
    reference = _env(ParallelEnvInstance, name, groups, 3, scripted, seen)
    fast.set_seed(5)
    reference.set_seed(5)
    torch.manual_seed(0)
    a = fast.rollout(20, break_when_any_done=False)
    torch.manual_seed(0)
    b = reference.rollout(20, break_when_any_done=False)
    assert (a == b).all()
    assert a["next", "truncated"].sum() == 3 * 2  # two episode ends (7 steps) per instance
    if scripted:  # the prey acts: it has a velocity
        assert a["next", "agent", "observation"][..., :2].abs().sum() > 0
    else:
        assert a["next", "agent", "reward"].abs().sum() > 0


def test_specs_keys_and_scripted_observation():
    env = make_env("mpe/simple_tag_v3", num_envs=3, seed=0)
    check_env_specs(env)
    assert set(env.action_keys) == {("adversary", "action")}
    assert ("agent", "observation") in env.observation_spec.keys(True)
    assert env.observation_spec["agent", "observation"].shape == (3, 1, 14)
    td = env.rollout(4)
    assert td["agent", "observation"].shape == (3, 4, 1, 14)
    assert set(td["next"].keys()) >= {"adversary", "agent", "done"}
    assert "reward" not in td["next", "agent"].keys(include_nested=True)


def test_partial_reset_resets_only_flagged_instances():
    env = make_env("mpe/simple_spread_v3", num_envs=3, seed=1, max_steps=10)
    td = env.reset()
    td = env.rand_step(td)
    before = td["next", "agent", "observation"].clone()
    reset_td = td["next"].clone()
    reset_td["_reset"] = torch.tensor([[False], [True], [False]])
    raw = env._reset(reset_td)  # the env's own output keeps the other instances' state
    assert torch.equal(raw["agent", "observation"][[0, 2]], before[[0, 2]])
    out = env.reset(reset_td)
    assert torch.equal(out["agent", "observation"][[0, 2]], before[[0, 2]])
    assert not torch.equal(out["agent", "observation"][1], before[1])
    # the reset instance starts a new episode: its step counter restarted
    assert env.batch.steps[1] == 0 and env.batch.steps[0] == 1


def test_stepping_an_ended_instance_is_an_error():
    env = make_env("mpe/simple_spread_v3", num_envs=2, seed=0, max_steps=2)
    td = env.reset()
    td = env.rand_step(td)
    td = env.rand_step(td["next"].exclude("done", "terminated", "truncated"))
    with pytest.raises(RuntimeError, match="were not reset"):
        env.rand_step(td["next"].clone())


def test_seeded_env_replays_and_instances_differ():
    a = make_env("mpe/simple_spread_v3", num_envs=2, seed=3)
    b = make_env("mpe/simple_spread_v3", num_envs=2, seed=3)
    torch.manual_seed(0)
    ra = a.rollout(30, break_when_any_done=False)
    torch.manual_seed(0)
    rb = b.rollout(30, break_when_any_done=False)
    assert (ra == rb).all()
    assert not torch.equal(ra["agent", "observation"][0, 0], ra["agent", "observation"][1, 0])
    a.set_seed(4)  # another seed, another start
    assert not torch.equal(a.reset()["agent", "observation"], ra["agent", "observation"][:, 0])


def test_group_map_must_cover_agents():
    with pytest.raises(ValueError, match="every controlled agent once"):
        MultiAgentBatchEnv(
            [MPEInstance(_module("simple_spread").raw_env())], {"agent": ["agent_0", "agent_1"]}
        )


def test_collector_over_batched_env():
    env = make_env("mpe/simple_spread_v3", num_envs=4, seed=0, max_steps=5)
    collector = Collector(env, None, frames_per_batch=40, total_frames=80)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2 and batches[0].batch_size == torch.Size([4, 10])
    # auto-reset at the 5-step time limit: each instance saw two episodes per batch
    assert batches[0]["next", "truncated"].sum() == 8


def test_flee_action_runs_from_the_nearest_adversary_and_stays_inside():
    obs = np.zeros(14, dtype=np.float32)
    obs[8:14] = (0.0, 0.2, 3.0, 3.0, -3.0, 3.0)  # nearest adversary just above
    assert flee_action(obs) == 3  # down
    obs[2:4] = (0.0, -1.3)  # but far below the arena: the boundary pull wins
    assert flee_action(obs) == 4  # up


def test_consecutive_seeds_give_disjoint_episodes():
    # seeds 0 and 1 must not share episodes (with ``seed + i`` per instance they would share 3 of 4)
    a = make_env("mpe/simple_spread_v3", num_envs=4, seed=0).reset()["agent", "observation"]
    b = make_env("mpe/simple_spread_v3", num_envs=4, seed=1).reset()["agent", "observation"]
    for i in range(4):
        for j in range(4):
            assert not torch.equal(a[i], b[j])


@pytest.mark.parametrize(
    "scenario,conf,groups",
    [
        ("Walker2d", "2x3", {"agent": ["agent_0", "agent_1"]}),  # the gather of qpos / qvel
        ("Reacher", "2x1", {"agent_0": ["agent_0"], "agent_1": ["agent_1"]}),  # MaMuJoCo's builder
        ("InvertedPendulum", None, {"agent": ["agent_0"]}),  # one agent: the env's observation
    ],
)
@pytest.mark.parametrize("own_rule", [True, False], ids=["step_rule", "gymnasium_step"])
def test_mamujoco_fast_paths_equal_pettingzoo_parallel_api(
    scenario, conf, groups, own_rule, monkeypatch
):
    # Stepping the single-agent MuJoCo env directly (MaMuJoCoInstance), and all instances together
    # with the task's reward written out (MaMuJoCoBatch, or Gymnasium's own step per instance
    # where no rule is known), must replay MaMuJoCo's ParallelEnv exactly: observations, rewards,
    # terminations and the time limit, over several episodes with partial resets.
    mamujoco = pytest.importorskip("gymnasium_robotics").mamujoco_v1
    from torchrl_delay.envs import mujoco_batch
    from torchrl_delay.envs.batched import MaMuJoCoInstance
    from torchrl_delay.envs.mujoco_batch import MaMuJoCoBatch

    if not own_rule:
        monkeypatch.setattr(mujoco_batch, "STEP_RULES", {})
    kwargs = {"agent_obsk": 1} if conf else {}
    # Walker2d: long enough for random actions to topple it (a termination) within the limit
    limit, steps = (60, 100) if scenario == "Walker2d" else (9, 25)

    def instances(cls):
        return [
            cls(mamujoco.parallel_env(scenario, conf, max_episode_steps=limit, **kwargs))
            for _ in range(3)
        ]

    batch = MaMuJoCoBatch(instances(MaMuJoCoInstance))
    assert batch.fast == own_rule
    envs = [
        MultiAgentBatchEnv(batch, groups),
        MultiAgentBatchEnv(instances(MaMuJoCoInstance), groups),
        MultiAgentBatchEnv(instances(ParallelEnvInstance), groups),
    ]
    rollouts = []
    for env in envs:
        env.set_seed(2)
        torch.manual_seed(0)
        rollouts.append(env.rollout(steps, break_when_any_done=False))
    if scenario == "Walker2d":  # the plain-selection observation took the gather path
        assert all(i.gather is not None for i in batch.instances)
    a = rollouts[0]
    for other in rollouts[1:]:
        assert (a == other).all()
    assert (a["next", "done"].sum(1) >= 2).all()  # at least two episode ends per instance
    group = next(iter(groups))
    assert a["next", group, "reward"].abs().sum() > 0
    if scenario != "Reacher":  # random actions topple them before the time limit
        assert a["next", "terminated"].any()


def test_mamujoco_batch_rejects_mixed_instances():
    mamujoco = pytest.importorskip("gymnasium_robotics").mamujoco_v1
    from torchrl_delay.envs.batched import MaMuJoCoInstance
    from torchrl_delay.envs.mujoco_batch import MaMuJoCoBatch

    walker = MaMuJoCoInstance(mamujoco.parallel_env("Walker2d", "2x3", agent_obsk=1))
    reacher = MaMuJoCoInstance(mamujoco.parallel_env("Reacher", "2x1", agent_obsk=1))
    with pytest.raises(ValueError, match="one scenario"):
        MaMuJoCoBatch([walker, reacher])
    other = MaMuJoCoInstance(
        mamujoco.parallel_env("Walker2d", "2x3", agent_obsk=1, healthy_reward=2.0)
    )
    with pytest.raises(ValueError, match="different parameters"):
        MaMuJoCoBatch([walker, other])
    with pytest.raises(ValueError, match="at least one"):
        MaMuJoCoBatch([])


def _deterministic_policy(td):
    right = td["agent", "observation"][..., 4] > 0  # toward the first landmark, along x
    return td.set(("agent", "action"), 1 + right.long())


def test_seed_segments_replay_each_seeds_own_env():
    # seed_segments: each segment of the batch replays its seed's own env, base env (instance
    # resets) and random transforms (delays, losses, observation noise) alike
    from torchrl_delay.channel import (
        DelayChannel,
        GilbertElliottLoss,
        ObservationNoise,
        UniformDelay,
    )
    from torchrl_delay.layouts import get_layout
    from torchrl_delay.seeding import SeededTransformedEnv, seed_segments

    layout = get_layout("mpe/simple_spread_v3")

    def make(n):
        return SeededTransformedEnv(
            make_env("mpe/simple_spread_v3", num_envs=n, max_steps=6),
            [
                ObservationNoise(layout, 0.2),
                DelayChannel(
                    layout, UniformDelay(0, 5), GilbertElliottLoss.from_rate(0.3, mean_burst=2.0)
                ),
            ],
        )

    seeds = [3, 5, 8]
    both = make(2 * len(seeds))
    seed_segments(both, seeds)
    together = both.rollout(14, _deterministic_policy, break_when_any_done=False)
    for k, seed in enumerate(seeds):
        alone = make(2)
        alone.set_seed(seed)
        own = alone.rollout(14, _deterministic_policy, break_when_any_done=False)
        assert (together[2 * k : 2 * k + 2] == own).all(), seed
    first, second = together[0:2], together[2:4]
    assert not torch.equal(
        first["next", "agent", "observation"], second["next", "agent", "observation"]
    )
    with pytest.raises(ValueError, match="equal segments"):
        seed_segments(make(4), [1, 2, 3])


def test_an_env_without_segment_seeds_is_refused():
    from torchrl_delay.seeding import seed_segments, supports_seed_segments

    env = make_env("vmas/balance", num_envs=2)
    assert not supports_seed_segments(env)
    assert supports_seed_segments(make_env("mpe/simple_spread_v3", num_envs=2))
    with pytest.raises(ValueError, match="cannot be seeded by segments"):
        seed_segments(env, [0, 1])


@pytest.mark.parametrize(
    "name,groups,prey",
    [
        ("simple_spread", SPREAD, None),
        ("simple_tag", TAG, "flee"),
        ("simple_tag", TAG, "pretrained"),
        ("simple_tag", {**TAG, "agent": ["agent_0"]}, None),  # the prey's reward: caught, out
    ],
)
def test_mpe_batch_equals_the_world_stepped_one_instance_at_a_time(name, groups, prey):
    # MPEBatch steps every world as arrays: the same observations, rewards and flags, bit for
    # bit, as MPEInstance (checked equal to PettingZoo above), over episodes with partial resets
    from torchrl_delay.envs.mpe_batch import MPEBatch
    from torchrl_delay.envs.prey import PretrainedPrey

    policy = {"flee": flee_action, "pretrained": PretrainedPrey(), None: None}[prey]
    scripted = {"agent_0": policy} if prey else None
    seen = {"agent": ["agent_0"]} if prey else None
    module = _module(name)
    batch = MPEBatch(module.raw_env(max_cycles=9), 5, scripted=scripted)
    fast = MultiAgentBatchEnv(batch, groups, scripted_group_map=seen)
    reference = MultiAgentBatchEnv(
        [MPEInstance(module.raw_env(max_cycles=9), scripted=scripted) for _ in range(5)],
        groups,
        scripted_group_map=seen,
    )
    check_env_specs(fast)
    for env in (fast, reference):
        env.set_segment_seeds([3, 4, 5, 6, 7])
    generator = torch.Generator().manual_seed(1)
    td_a, td_b = fast.reset(), reference.reset()
    rewards, ends = {g: 0.0 for g in groups}, 0
    for t in range(40):
        for group, agents in groups.items():
            action = torch.randint(0, 5, (5, len(agents)), generator=generator)
            td_a.set((group, "action"), action)
            td_b.set((group, "action"), action.clone())
        step_a, td_a = fast.step_and_maybe_reset(td_a)
        step_b, td_b = reference.step_and_maybe_reset(td_b)
        assert (step_a == step_b).all() and (td_a == td_b).all(), t
        for group in groups:
            rewards[group] += step_a["next", group, "reward"].abs().sum().item()
        ends += int(step_a["next", "done"].sum())
    assert all(r > 0 for r in rewards.values()), rewards
    assert ends == 5 * 4  # four 9-step episodes per instance, auto-reset
