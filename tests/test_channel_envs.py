"""The channel on the seven real tasks, in batched envs and under a Collector; noise and smoothing."""

from __future__ import annotations

import pytest
import torch
from counting_env import CountingMarlEnv
from test_channel import LAYOUT
from torchrl.collectors import Collector
from torchrl.envs import Compose, ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs

from torchrl_delay.channel import (
    BernoulliLoss,
    DelayChannel,
    FixedDelay,
    GilbertElliottLoss,
    ObservationNoise,
    UniformDelay,
)
from torchrl_delay.envs import TASKS, ActionSmoothing, make_env
from torchrl_delay.layouts import get_layout
from torchrl_delay.seeding import SeededTransformedEnv

SHORT = {"max_steps": 10}


def _needs(task):
    if task.startswith("mpe/"):
        pytest.importorskip("mpe2")
    if task.startswith(("mamujoco/", "mujoco/")):
        pytest.importorskip("gymnasium_robotics")


@pytest.mark.parametrize("task", TASKS)
def test_channel_on_every_task(task):
    _needs(task)
    layout = get_layout(task)
    env = SeededTransformedEnv(
        make_env(task, num_envs=2, seed=0, **SHORT),
        DelayChannel(layout, UniformDelay(0, 3), BernoulliLoss(0.2)),
    )
    check_env_specs(env)
    td = env.rollout(8, break_when_any_done=False)
    for g in layout.groups:
        nxt = td["next"]
        obs, truth = nxt[g.obs_key], nxt[g.key("true_observation")]
        local = g.local_index
        assert torch.equal(obs[..., local], truth[..., local]), "local features stay current"
        age = nxt[g.key("block_age")]
        assert age.shape[-1] == g.n_blocks and (age >= 0).all() and (age <= 8).all()
        # a block showing age 0 shows the current truth
        fresh = age.index_select(-1, g.comm_block) == 0
        shown = obs.index_select(-1, g.comm_index)
        current = truth.index_select(-1, g.comm_index)
        assert torch.equal(shown[fresh], current[fresh])
        assert (age > 0).any(), "the delay must show somewhere"


def test_transform_inside_parallel_workers_and_outside():
    pytest.importorskip("mpe2")
    task = "mpe/simple_spread_v3"
    layout = get_layout(task)

    def worker():
        return SeededTransformedEnv(make_env(task, **SHORT), DelayChannel(layout, FixedDelay(3)))

    inside = ParallelEnv(2, worker)
    inside.set_seed(0)
    td_in = inside.rollout(6, break_when_any_done=False)  # [2 workers, 1 env, 6 steps]
    inside.close()
    td_in = td_in.squeeze(1)
    outside = SeededTransformedEnv(
        make_env(task, num_envs=2, seed=0, **SHORT), DelayChannel(layout, FixedDelay(3))
    )
    check_env_specs(outside)
    td_out = outside.rollout(6, break_when_any_done=False)
    for td in (td_in, td_out):
        age = td["next", "agent", "block_age"]
        assert age.shape == (2, 6, 3, layout["agent"].n_blocks)
        assert age[:, :, 0, 0].tolist() == [[1, 2, 3, 3, 3, 3]] * 2


def test_collector_run_on_vmas():
    layout = get_layout("vmas/balance")
    env = SeededTransformedEnv(
        make_env("vmas/balance", num_envs=8, seed=0, max_steps=20),
        DelayChannel(layout, UniformDelay(2, 6), GilbertElliottLoss.from_rate(0.1, 3.0)),
    )
    collector = Collector(env, policy=None, frames_per_batch=8 * 30, total_frames=8 * 60)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    batch = batches[-1]
    age = batch["next", "agents", "block_age"]
    step = batch["next", "agents", "step"]
    assert age.shape == (8, 30, 3, 2)
    assert (age <= torch.minimum(step, torch.tensor(6 + 30))).all()
    assert batch["next", "done"].any(), "episodes of 20 steps end inside a 30-step batch"
    # right after a reset the episode step restarts
    assert (step[..., 0, 0] == 1).sum() >= 8


def test_observation_noise_before_channel_is_measurement_noise():
    g = LAYOUT["agents"]
    base = CountingMarlEnv(batch=64, n_agents=2, obs_dim=4)
    lost = BernoulliLoss(
        1.0
    )  # after reset nothing arrives: the reset packet must hold with its noise
    env = SeededTransformedEnv(
        base,
        Compose(
            ObservationNoise(LAYOUT, 0.2, scale=torch.tensor([1.0, 2.0, 3.0, 4.0])),
            DelayChannel(LAYOUT, FixedDelay(1), lost),
        ),
    )
    check_env_specs(env)
    td = env.rollout(5, break_when_any_done=False)
    obs, truth = td["next", "agents", "observation"], td["next", "agents", "true_observation"]
    assert torch.equal(truth[..., 1], td["next", "agents", "step"][..., 0].float()), (
        "truth is clean"
    )
    assert torch.equal(obs[..., 0], truth[..., 0]), "local features untouched by apply_to='blocks'"
    held = obs[:, :, :, g.comm_index]
    assert torch.equal(held, held[:, :1].expand_as(held)), (
        "a held packet keeps its measurement noise"
    )
    err = held[:, 0] - td["agents", "true_observation"][:, 0][..., g.comm_index]
    assert err.std(dim=(0, 1)).tolist() == pytest.approx([0.4, 0.6, 0.8], rel=0.25)


def test_action_smoothing_executes_the_running_average_and_restarts_at_reset():
    base = CountingMarlEnv(batch=2, n_agents=2, obs_dim=4, done_prob=0.0)
    env = SeededTransformedEnv(base, ActionSmoothing([("agents", "action")], alpha=0.75))
    td = env.reset()
    actions = [1.0, 0.0, 0.0, 1.0]
    for a in actions:
        td["agents", "action"] = torch.full((2, 2, 1), a)
        out = env.step(td)
        assert (out["agents", "action"] == a).all(), "the rollout keeps the policy's action"
        td = out["next"].clone()
    executed = [x[0, 0, 0].item() for x in base.received_actions]
    expected, u = [], None
    for a in actions:
        u = a if u is None else 0.75 * u + 0.25 * a
        expected.append(u)
    assert executed == pytest.approx(expected)
    # a partial reset of env 1 restarts its average only
    td["_reset"] = torch.tensor([[False], [True]])
    td = env.reset(td)
    td["agents", "action"] = torch.full((2, 2, 1), -1.0)
    env.step(td)
    last = base.received_actions[-1][:, 0, 0]
    assert last.tolist() == pytest.approx([0.75 * expected[-1] + 0.25 * -1.0, -1.0])


def test_serial_env_of_mamujoco_with_channel_inside():
    pytest.importorskip("gymnasium_robotics")
    task = "mamujoco/Walker2d-2x3"
    layout = get_layout(task)

    def worker():
        return SeededTransformedEnv(
            make_env(task, max_steps=20), DelayChannel(layout, FixedDelay(2))
        )

    env = SerialEnv(2, worker)
    env.set_seed(1)
    td = env.rollout(5, break_when_any_done=False).squeeze(1)  # [2 workers, 1 env, 5 steps]
    age = td["next", "agent", "block_age"]
    assert age[:, :, 0, 0].tolist() == [[1, 2, 2, 2, 2]] * 2
