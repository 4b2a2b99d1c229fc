"""Joint receiver streams: each block's packet fused at its own stamp into one receiver trajectory.

Checked two ways: an elementwise model on joint streams equals the per-block filter exactly (the
bookkeeping: stamps, re-walks, cached predictions, horizon, ages); a coupled model (each block's
step reads the other blocks) against a plain from-scratch per-receiver reference, under random
delays, loss, several arrivals per step, overtaking packets and partial resets, both roll-outs.
"""

from __future__ import annotations

import pytest
import torch
from test_channel import LAYOUT, ScriptedDelay, ScriptedLoss
from test_filter import filtered_env, rollout
from torchrl.envs import Compose

from torchrl_delay.channel import DelayChannel, FixedDelay, UniformDelay
from torchrl_delay.envs import make_env
from torchrl_delay.filtering import BeliefFilter, DampedKinematic, ZeroOrderHold
from torchrl_delay.filtering.models import TransitionModel, known_inputs_of
from torchrl_delay.filtering.streams import StreamLayout
from torchrl_delay.layouts import get_layout
from torchrl_delay.seeding import SeededTransformedEnv

G = LAYOUT["agents"]
BLOCKS = [G.block_slices[k] for k in range(G.n_blocks)]  # features of each block (C = 3)


class JointKinematic(DampedKinematic):
    joint = True


class JointHold(ZeroOrderHold):
    joint = True


class Coupled(TransitionModel):
    """A joint test model: every block drifts towards the mean of all features (the coupling),
    with the receiver context and a recurrent term; not affine in ``x`` (``tanh``)."""

    joint = True
    context_dim = 2  # the counting layout has one local feature

    def init_hidden(self, x0):
        return x0.new_zeros(*x0.shape[:-1], 1)

    def step(self, x, h, block, context=None):
        assert x.shape[-1] == G.comm_dim and (block == 0).all()
        h = 0.7 * h + context[:, 1:2]
        pull = torch.tanh(x.mean(-1, keepdim=True) - x)
        return x + 0.3 * pull + 0.05 * torch.tanh(h) + 0.2 * (context[:, 1:2] - context[:, :1]), h


def scripted_channel(seed, *, T=36, B=3, max_delay=5, fifo=True):
    g = torch.Generator().manual_seed(seed)
    delays = torch.randint(0, max_delay + 1, (T, B, 2, 2), generator=g)
    burst = torch.rand(T, B, 1, 1, generator=g) < 0.2
    delays = torch.where(burst, torch.full_like(delays, max_delay), delays)  # multi-arrivals
    losses = torch.rand(T, B, 2, 2, generator=g) < 0.2
    losses[10:20, 0] = True  # an outage longer than the window for env 0
    return DelayChannel(
        LAYOUT, ScriptedDelay(delays), ScriptedLoss(losses), max_delay=max_delay, fifo=fifo
    )


def run(model, seed, T=36, B=3, fifo=True, **filt):
    env = filtered_env(
        scripted_channel(seed, T=T, B=B, fifo=fifo),
        model,
        batch=B,
        done_prob=0.05,
        noise=0.3,
        seed=seed,
        process_noise=0.05,
        measurement_ratio=0.4,  # the reference's R = 0.4 Q
        **filt,
    )
    td = rollout(env, T)
    assert td["next", "done"].any()
    return td, env


# ----------------------------------------------------------------------------- equal to per-block
@pytest.mark.parametrize("fifo", [True, False])
@pytest.mark.parametrize("rollout_mode", ["exact", "propagated"])
@pytest.mark.parametrize("horizon", [None, 2])
@pytest.mark.parametrize("mode", ["kalman", "standalone"])
def test_elementwise_model_on_joint_streams_equals_the_per_block_filter(
    fifo, rollout_mode, horizon, mode
):
    per_block, _ = run(
        DampedKinematic(0.8), 11, fifo=fifo, rollout=rollout_mode, horizon=horizon, mode=mode
    )
    joint, env = run(
        JointKinematic(0.8), 11, fifo=fifo, rollout=rollout_mode, horizon=horizon, mode=mode
    )
    assert (per_block["next", "agents", "packets", "mask"].sum(-2) > 1).any()
    for key in ("observation", "belief_var", "belief_age", "belief_error"):
        torch.testing.assert_close(
            joint["next", "agents", key], per_block["next", "agents", key], rtol=1e-6, atol=1e-6
        )
    stats = env.transform[-1].statistics()["agents"]
    assert stats["stream_steps"] == stats["receiver_steps"]  # one stream per receiver


def test_joint_streams_count_one_model_step_per_receiver_and_stamp():
    """With a fixed delay d a joint receiver re-walks at most d + 1 stamps per control step."""
    for d in (3, 6):
        env = filtered_env(DelayChannel(LAYOUT, FixedDelay(d)), JointHold(), process_noise=0.1)
        rollout(env, 30)
        s = env.transform[-1].statistics()["agents"]
        assert s["model_steps"] / s["receiver_steps"] <= d + 1
        assert s["model_steps"] / s["receiver_steps"] >= d - 1


# ----------------------------------------------------------------------------- from scratch
def joint_reference(received, t, model, q, r, cap, mode, local):
    """Estimate at stamp ``t`` of one receiver from every block packet received so far, recomputed
    from scratch: ``received[s]`` maps block -> value of stamp ``s``."""
    assert known_inputs_of(model) == ("local",)
    x = torch.zeros(G.comm_dim)
    for k, sl in enumerate(BLOCKS):
        x[sl] = received[0][k]
    P = r.clone()
    h = model.init_hidden(x.unsqueeze(0))[0]
    block = torch.zeros(1, dtype=torch.long)
    for s in range(1, t + 1):
        ctx = torch.cat([local[s - 1], local[s]]).unsqueeze(0)
        x_new, h_new = model.step(x.unsqueeze(0), h.unsqueeze(0), block, ctx)
        x, h = x_new[0], h_new[0]
        P = torch.minimum(P + q, cap)
        for k, z in received.get(s, {}).items():
            sl = BLOCKS[k]
            if mode == "standalone":
                x[sl], P[sl] = z, r[sl]
            else:
                gain = P[sl] / (P[sl] + r[sl])
                x[sl], P[sl] = x[sl] + gain * (z - x[sl]), (1 - gain) * P[sl]
    return x, P


def check_joint_against_reference(td, model, q_value=0.05, ratio=0.4, mode="kalman"):
    B, T = td.shape
    pk = td["next", "agents", "packets"]
    M = pk["mask"].shape[-2]
    est = G.to_absolute(td["next", "agents", "observation"])
    var = td["next", "agents", "belief_var"]
    q = torch.full((G.comm_dim,), q_value)
    r, cap = ratio * q, 100.0 * q
    checked = 0
    for b in range(B):
        for a in range(2):
            received: dict[int, dict[int, torch.Tensor]] = {}
            local: dict[int, torch.Tensor] = {}
            for i in range(T):
                if i == 0 or bool(td["next", "done"][b, i - 1]):  # episode start
                    root = td["agents", "packets"][b, i, a]
                    received = {0: {k: root["value"][M - 1, sl] for k, sl in enumerate(BLOCKS)}}
                    local = {0: td["agents", "observation"][b, i, a, G.local_index]}
                t = int(td["next", "agents", "step"][b, i, a, 0])
                local[t] = td["next", "agents", "observation"][b, i, a, G.local_index]
                for m in range(M):
                    for k, sl in enumerate(BLOCKS):
                        if pk["mask"][b, i, a, m, k]:
                            received.setdefault(t - (M - 1) + m, {})[k] = pk["value"][
                                b, i, a, m, sl
                            ]
                x, P = joint_reference(received, t, model, q, r, cap, mode, local)
                assert est[b, i, a].tolist() == pytest.approx(x.tolist(), abs=1e-5), (b, i, a)
                assert var[b, i, a].tolist() == pytest.approx(P.tolist(), abs=1e-5), (b, i, a)
                checked += 1
    return checked


@pytest.mark.parametrize("fifo", [True, False])
@pytest.mark.parametrize("mode", ["kalman", "standalone"])
def test_coupled_joint_model_equals_the_from_scratch_receiver_reference(fifo, mode):
    td, _ = run(Coupled(), 5, fifo=fifo, mode=mode)
    assert check_joint_against_reference(td, Coupled(), mode=mode) == td.numel() * 2

    class Uncoupled(Coupled):  # no pull between blocks: the reference must tell the difference
        def step(self, x, h, block, context=None):
            h = 0.7 * h + context[:, 1:2]
            return x + 0.05 * torch.tanh(h) + 0.2 * (context[:, 1:2] - context[:, :1]), h

    with pytest.raises(AssertionError):
        check_joint_against_reference(td, Uncoupled(), mode=mode)


def test_coupled_joint_model_propagated_runs_the_model_once_per_receiver():
    td, env = run(Coupled(), 6, rollout="propagated")
    s = env.transform[-1].statistics()["agents"]
    assert s["model_steps"] == s["receiver_steps"]
    assert torch.isfinite(td["next", "agents", "observation"]).all()


def test_a_nan_block_packet_is_skipped_without_dropping_the_others():
    class NaNChannel(DelayChannel):
        def _step(self, tensordict, next_tensordict):
            out = super()._step(tensordict, next_tensordict)
            value = out.get(("agents", "packets", "value")).clone()
            value[..., 0] = float("nan")  # block 0 of every packet
            out.set(("agents", "packets", "value"), value)
            return out

    env = filtered_env(NaNChannel(LAYOUT, FixedDelay(1)), JointKinematic(0.8), process_noise=0.05)
    td = rollout(env, 12)
    obs = td["next", "agents", "observation"]
    assert torch.isfinite(obs).all()
    age = td["next", "agents", "belief_age"]
    assert (age[:, -1, :, 0] == 12).all()  # block 0 never updated after the reset packet
    assert (age[:, -1, :, 1] == 1).all()  # block 1 fused at every step
    assert env.transform[-1].statistics()["agents"]["skipped_non_finite"] > 0


def test_stream_layout_joint_masks():
    s = StreamLayout(G, joint=True)
    mask = torch.tensor([[True, False], [False, True]])
    assert s.features(mask).tolist() == [[True, False, False], [False, True, True]]
    assert s.block_any(s.features(mask)).tolist() == mask.tolist()
    assert (s.k, s.d, s.blocks) == (1, 3, 2)
    per_block = StreamLayout(G)
    assert (per_block.k, per_block.d, per_block.blocks) == (2, 2, 1)


def test_the_variance_output_is_a_copy_not_a_view_of_the_filter_ring():
    """Blocks of equal size (and joint streams) map to the output without a gather: the variance
    of step 1 must still be the one of step 1 after later steps (delay 3: ``R + Q`` at step 1)."""
    layout = get_layout("vmas/balance")
    for model in (ZeroOrderHold(), JointHold()):
        env = SeededTransformedEnv(
            make_env("vmas/balance", num_envs=2, seed=0),
            Compose(
                DelayChannel(layout, FixedDelay(3)),
                BeliefFilter(
                    layout,
                    model,
                    process_noise=0.1,
                    measurement_ratio=0.4,
                    outputs=("variance",),
                ),
            ),
        )
        var = env.rollout(6)["next", "agents", "belief_var"]
        torch.testing.assert_close(var[:, 0], torch.full_like(var[:, 0], 0.14))
        torch.testing.assert_close(var[:, 1], torch.full_like(var[:, 1], 0.24))


@pytest.mark.parametrize("rollout_mode", ["exact", "propagated"])
def test_multi_rate_blocks_on_joint_streams_equal_the_per_block_filter(rollout_mode):
    """Blocks sent at different rates (every step and every third step, random phases) arrive at
    different stamps of one joint trajectory."""
    out = []
    for model in (DampedKinematic(0.7), JointKinematic(0.7)):
        channel = DelayChannel(LAYOUT, UniformDelay(0, 4), period=[1, 3], max_delay=4, seed=3)
        env = filtered_env(
            channel, model, done_prob=0.05, seed=3, process_noise=0.05, rollout=rollout_mode
        )
        out.append(rollout(env, 30))
    for key in ("observation", "belief_var", "belief_age"):
        torch.testing.assert_close(out[1]["next", "agents", key], out[0]["next", "agents", key])
    age = out[0]["next", "agents", "belief_age"]
    assert age[..., 1].float().mean() > age[..., 0].float().mean()  # block 1 is sent less often
