"""Per-block model choice: the open-loop error against a per-stream reference, the choice, and the
filter with the chosen models against the filters of each model alone."""

from __future__ import annotations

import pytest
import torch
from test_channel import LAYOUT
from test_filter import ContextDrift, filtered_env, rollout

from torchrl_delay.channel import DelayChannel, UniformDelay
from torchrl_delay.filtering import DampedKinematic, DiagonalLinear, ZeroOrderHold
from torchrl_delay.filtering.calibration import open_loop_error
from torchrl_delay.filtering.selection import PerBlockChoice, choose_per_block
from torchrl_delay.filtering.streams import StreamLayout

G = LAYOUT["agents"]  # blocks a (1 feature) and b (2 features, one relative to local feature 0)


def reference_open_loop(model, obs, done, horizon):
    """Per step and layout block, the open-loop error computed stream by stream and start by start
    (the variance per block and feature over every state)."""
    streams = StreamLayout(G, joint=model.joint)
    B, T, A, _ = obs.shape
    x = streams.to_streams(G.to_absolute(obs))  # [B, T, A, K, D]
    var = x.permute(3, 4, 0, 1, 2).reshape(streams.k, streams.d, -1).var(-1)  # [K, D]
    sq = torch.zeros(horizon, streams.k, streams.d)
    n = torch.zeros(horizon, streams.k)
    local = obs[..., G.local_index]
    for b in range(B):
        for a in range(A):
            for k in range(streams.k):
                blk = torch.tensor([k])

                def ctx(i, b=b, a=a):
                    if not model.context_dim:
                        return None
                    return torch.cat([local[b, i, a], local[b, i + 1, a]]).view(1, -1)

                for t0 in range(T - 1):
                    # teacher-forced state before step t0, restarted at episode starts
                    start = max(i for i in range(t0 + 1) if i == 0 or done[b, i - 1])
                    h = model.init_hidden(x[b, start, a, k].view(1, -1))
                    for i in range(start, t0):
                        _, h = model.step(x[b, i, a, k].view(1, -1), h, blk, ctx(i))
                    xs = x[b, t0, a, k].view(1, -1)
                    for j in range(1, horizon + 1):
                        if t0 + j > T - 1 or done[b, t0 : t0 + j].any():
                            break
                        xs, h = model.step(xs, h, blk, ctx(t0 + j - 1))
                        sq[j - 1, k] += ((xs[0] - x[b, t0 + j, a, k]) ** 2) / var[k]
                        n[j - 1, k] += 1
    out = torch.zeros(horizon, G.n_blocks)
    for j in range(horizon):
        per_feature = streams.to_comm((sq[j] / n[j].clamp_min(1).view(-1, 1)).unsqueeze(0))[0]
        out[j] = torch.zeros(G.n_blocks).index_add_(0, G.comm_block, per_feature)
    return out / torch.tensor(G.block_sizes, dtype=torch.float32)


@pytest.mark.parametrize("model", [DampedKinematic(0.7), ContextDrift()], ids=["kin", "context"])
def test_open_loop_error_equals_the_per_stream_reference(model):
    g = torch.Generator().manual_seed(0)
    B, T = 2, 9
    obs = torch.randn(B, T, 2, 4, generator=g).cumsum(1)
    done = torch.zeros(B, T, dtype=torch.bool)
    done[0, 3] = True  # a second episode in env 0
    got = open_loop_error(model, G, obs, done, horizon=4)
    torch.testing.assert_close(got, reference_open_loop(model, obs, done, 4))


def linear_and_constant(T=30):
    """Block a moves at constant velocity, block b stands still."""
    t = torch.arange(T, dtype=torch.float32).view(1, T, 1, 1)
    obs = torch.zeros(1, T, 2, 4)
    obs[..., 1:2] = 0.5 * t  # block a
    obs[..., 2:4] = 3.0  # block b (and local feature 0 is 0)
    return obs, torch.zeros(1, T, dtype=torch.bool)


def test_each_block_gets_the_candidate_that_predicts_it_and_ties_keep_the_first():
    obs, done = linear_and_constant()
    models = {"hold": ZeroOrderHold(), "kinematic": DampedKinematic(1.0)}
    chosen = choose_per_block(G, models, obs, done, horizon=5)
    assert chosen.choice == {"a": "kinematic", "b": "hold"}  # b: both exact, the first kept
    errors = chosen.report["open_loop_error"]
    assert errors["a"]["kinematic"] < errors["a"]["hold"]
    # a decaying model is never chosen where the others predict better
    bad = {"decay": DiagonalLinear(torch.full((2, 2), 0.5)), **models}
    assert choose_per_block(G, bad, obs, done, horizon=5).choice == {"a": "kinematic", "b": "hold"}


def test_the_chosen_filter_equals_each_models_filter_on_its_blocks():
    """Per-block streams are independent: the filter with the choice gives, on every block, the
    estimates of the filter run with that block's model alone."""
    channel = lambda: DelayChannel(LAYOUT, UniformDelay(0, 4), max_delay=4, seed=3)  # noqa: E731
    kin = DampedKinematic(0.6)
    choice = PerBlockChoice(G, {"hold": ZeroOrderHold(), "kinematic": kin}, [1, 0])

    def estimates(model):
        env = filtered_env(channel(), model, batch=3, done_prob=0.1, process_noise=0.05)
        env.set_seed(0)
        return G.to_absolute(rollout(env, 25)["next", "agents", "observation"])

    both, hold, kinematic = estimates(choice), estimates(ZeroOrderHold()), estimates(kin)
    assert torch.equal(both[..., 0], kinematic[..., 0])  # block a: the kinematic
    assert torch.equal(both[..., 1:], hold[..., 1:])  # block b: the hold
    assert not torch.equal(hold[..., 0], kinematic[..., 0])  # the two differ there


def test_the_choices_process_noise_is_each_blocks_candidates():
    q_hold, q_kin = torch.full((2, 2), 0.1), torch.full((2, 2), 0.7)
    m = PerBlockChoice(
        G, {"hold": ZeroOrderHold(), "kin": DampedKinematic()}, [1, 0], [q_hold, q_kin]
    )
    q = m.process_noise()  # block a has one feature (the second is padding)
    assert q[0, 0].item() == pytest.approx(0.7) and q[1].tolist() == pytest.approx([0.1, 0.1])
    with pytest.raises(ValueError, match="one candidate index"):
        PerBlockChoice(G, {"hold": ZeroOrderHold()}, [0, 1])


def test_the_choice_follows_the_horizon_the_delay_asks_for():
    """A model better for short predictions and worse for long ones is chosen for a short delay's
    horizon only."""
    from torchrl_delay.filtering.selection import choose_from_errors

    models = {"world_model": ZeroOrderHold(), "kinematic": DampedKinematic(1.0)}
    flat = torch.full((4, 2), 0.5)
    steep = torch.tensor([0.1, 0.3, 0.9, 1.5]).view(4, 1).expand(4, 2)
    errors = {"world_model": flat, "kinematic": steep}
    assert choose_from_errors(G, models, errors, 2).choice == {"a": "kinematic", "b": "kinematic"}
    assert choose_from_errors(G, models, errors, 4).choice == {
        "a": "world_model",
        "b": "world_model",
    }
    # within the tie margin the first candidate stays
    close = {"world_model": flat, "kinematic": flat * 0.97}
    assert set(choose_from_errors(G, models, close, 4).choice.values()) == {"world_model"}


def test_a_candidate_no_block_uses_is_not_run():
    class Exploding(ZeroOrderHold):
        def step(self, x, h, block, context=None):
            raise AssertionError("an unused candidate ran")

    m = PerBlockChoice(G, {"unused": Exploding(), "hold": ZeroOrderHold()}, [1, 1])
    x = torch.ones(2, 2)
    out, _ = m.step(x, m.init_hidden(x), torch.tensor([0, 1]))
    assert torch.equal(out, x)
