"""The joint receiver world model: data, training, checkpoints, the filter and the evaluation."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import Compose
from torchrl.envs.utils import check_env_specs

from torchrl_delay.channel import DelayChannel, FixedDelay
from torchrl_delay.envs import make_env
from torchrl_delay.filtering import BeliefFilter, one_step_error
from torchrl_delay.layouts import LayoutError, get_layout
from torchrl_delay.seeding import SeededTransformedEnv
from torchrl_delay.world_model import (
    GRUWorldModel,
    WorldModelTrainConfig,
    collect_streams,
    load_world_model,
    open_loop_by_block,
    rollout_to_streams,
    save_world_model,
    train_world_model,
)

TASK = "vmas/balance"
LAYOUT = get_layout(TASK)
G = LAYOUT["agents"]
TINY = WorldModelTrainConfig(
    hidden_size=8,
    epochs=1,
    steps_per_epoch=3,
    slice_len=8,
    num_slices=4,
    open_loop_steps=2,
    open_loop_horizon=4,
    context=True,
    joint=True,
)


@pytest.fixture(scope="module")
def rollout():
    env = SeededTransformedEnv(
        make_env(TASK, num_envs=3, seed=0, max_steps=20), DelayChannel(LAYOUT, FixedDelay(0))
    )
    env.set_seed(0)
    return env.rollout(20, break_when_any_done=False)


def test_joint_streams_hold_every_block_of_one_receiver(rollout):
    joint = rollout_to_streams(rollout, LAYOUT, context=True, joint=True)
    n, t, a = 3, 20, G.n_agents
    assert joint.shape == (n * a * t,)
    x = joint["stream", "x"]
    assert x.shape[-1] == G.comm_dim and (joint["stream", "block"] == 0).all()
    truth = G.to_absolute(rollout["agents", "true_observation"])  # [N, T, A, C]
    diff = G.wrap_difference(x.view(n, a, t, -1) - truth.permute(0, 2, 1, 3))  # angles unwrapped
    torch.testing.assert_close(diff, torch.zeros_like(diff), atol=1e-5, rtol=0)
    # every receiver is kept: no source is merged for joint streams
    assert joint["stream", "receiver"].unique().numel() == a
    with pytest.raises(ValueError, match="joint=True"):
        rollout_to_streams(rollout, LAYOUT, joint=True, dedupe_sources=True)


def test_joint_model_trains_saves_loads_and_filters(tmp_path, rollout):
    buffer = collect_streams(
        TASK, num_envs=4, frames=4 * 30, max_steps=30, seed=0, context=True, joint=True
    )
    model, history = train_world_model(buffer, LAYOUT, TINY, progress=False)
    assert model.joint and (model.k, model.d) == (1, G.comm_dim)
    assert model.block_sizes == tuple(G.block_sizes)
    assert set(history["val_open_loop_rmse_blocks"]) == {b.name for b in G.blocks}
    path = tmp_path / "joint.pt"
    save_world_model(model, path, LAYOUT, task=TASK)
    loaded = load_world_model(path, LAYOUT, task=TASK)
    assert loaded.joint and loaded.process_noise().shape == (1, G.comm_dim)
    torch.testing.assert_close(loaded.q, model.q)

    filt = BeliefFilter(LAYOUT, loaded, outputs=("variance", "age"))
    env = SeededTransformedEnv(
        make_env(TASK, num_envs=2, seed=1, max_steps=15),
        Compose(DelayChannel(LAYOUT, FixedDelay(4)), filt),
    )
    check_env_specs(env)
    td = env.rollout(15)
    assert torch.isfinite(td["next", "agents", "observation"]).all()
    assert (td["next", "agents", "belief_age"][:, -1] == 4).all()
    s = filt.statistics()["agents"]
    assert s["stream_steps"] == s["receiver_steps"]  # one stream per receiver
    assert s["model_steps"] <= 5 * s["receiver_steps"]  # at most d + 1 steps per receiver


def test_per_block_data_for_a_joint_model_is_a_clear_error(rollout):
    per_block = rollout_to_streams(rollout, LAYOUT, context=True)
    with pytest.raises(ValueError, match=r"joint \(one per receiver\).*joint=True"):
        train_world_model(per_block, LAYOUT, TINY, progress=False)


def test_a_joint_model_for_another_layout_is_refused():
    model = GRUWorldModel(get_layout("vmas/buzz_wire")["agents"].block_sizes, 8, joint=True)
    with pytest.raises(LayoutError, match="blocks of sizes"):
        BeliefFilter(LAYOUT, model)


def test_open_loop_by_block_and_one_step_error_for_both_kinds(rollout):
    joint = GRUWorldModel(G.block_sizes, 8, context_dim=2 * G.local_index.numel(), joint=True)
    per_block = GRUWorldModel(G.block_sizes, 8, context_dim=2 * G.local_index.numel())
    data = {
        True: rollout_to_streams(rollout, LAYOUT, context=True, joint=True),
        False: rollout_to_streams(rollout, LAYOUT, context=True),
    }
    for model in (joint, per_block):
        rmse = open_loop_by_block(model, data[model.joint], G, horizon=5)
        assert list(rmse) == [b.name for b in G.blocks]
        assert all(v > 0 for v in rmse.values())
    obs = rollout["agents", "true_observation"]
    done = torch.zeros(obs.shape[:2], dtype=torch.bool)
    assert one_step_error(joint, G, obs, done).shape == (1, G.comm_dim)
    assert one_step_error(per_block, G, obs, done).shape == (G.n_blocks, max(G.block_sizes))
