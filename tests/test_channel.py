"""Exact semantics of the delay channel on a counting env, against a per-stream reference."""

from __future__ import annotations

import pytest
import torch
from counting_env import CountingMarlEnv
from torchrl.envs import SerialEnv
from torchrl.envs.utils import check_env_specs

from torchrl_delay.channel import (
    BernoulliLoss,
    DelayChannel,
    DelayModel,
    FixedDelay,
    LossModel,
    PoissonDelay,
    RDCUniformDelay,
    UniformDelay,
)
from torchrl_delay.layouts import Block, GroupLayout, LayoutError, ObservationLayout, Segment
from torchrl_delay.seeding import SeededTransformedEnv

# obs: [0] own position (local), [1] absolute block "a", [2:4] relative block "b" (sign +1, anchor 0)
GROUP = GroupLayout(
    group="agents",
    obs_dim=4,
    n_agents=2,
    blocks=(
        Block("a", (Segment(1, 1),), source="entity:a"),
        Block(
            "b", (Segment(2, 1, anchor=0), Segment(3, 1)), source=("agent:agent_1", "agent:agent_0")
        ),
    ),
)
LAYOUT = ObservationLayout("counting", (GROUP,))


class ScriptedDelay(DelayModel):
    """Delays read from a table ``[T, N, A, K]`` (row = call count), for exact tests."""

    def __init__(self, table: torch.Tensor, receiver_side: bool = False) -> None:
        super().__init__()
        self.table, self.calls, self.receiver_side = table.long(), 0, receiver_side

    def support_bounds(self):
        return int(self.table.min()), int(self.table.max())

    def sample(self, state, step, generator, *, max_delay, **kwargs):
        d = self.table[self.calls % len(self.table)].to(state.device)
        self.calls += 1
        return d, d


class ScriptedLoss(LossModel):
    def __init__(self, table: torch.Tensor) -> None:
        self.table, self.calls = table.bool(), 0

    def sample(self, state, step, generator, **kwargs):
        lost = self.table[self.calls % len(self.table)].to(state.device)
        self.calls += 1
        return lost, state


def arrivals(packets, k: int, features: list[int]) -> list[tuple[int, list[float]]]:
    """(stamp, value) of block k's packets that arrived at one step, in slot (stamp) order.

    ``packets`` is one step of one receiver: ``value [M, C]``, ``stamp``/``mask`` ``[M, K]``.
    """
    mask = packets["mask"][:, k]
    return [
        (int(packets["stamp"][m, k]), packets["value"][m, features].tolist())
        for m in range(mask.shape[0])
        if mask[m]
    ]


def make_env(delay=None, loss=None, batch=3, done_prob=0.0, seed=0, **kw):
    base = CountingMarlEnv(batch=batch, n_agents=2, obs_dim=4, done_prob=done_prob, seed=seed)
    return SeededTransformedEnv(base, DelayChannel(LAYOUT, delay, loss, **kw))


def rollout(env, steps):
    return env.rollout(steps, break_when_any_done=False)


def shown_block(td, k):
    """The value shown for block k (block a: feature 1; block b: feature 3, absolute)."""
    return td["next", "agents", "observation"][..., 1 if k == 0 else 3]


def test_specs_and_keys():
    env = make_env(UniformDelay(0, 3), BernoulliLoss(0.2))
    check_env_specs(env)
    td = env.rollout(5)
    for key in ("true_observation", "block_age", "step", ("packets", "value"), ("packets", "mask")):
        assert ("next", "agents", *((key,) if isinstance(key, str) else key)) in td.keys(True)
    assert td["next", "agents", "packets", "value"].shape == (
        3,
        5,
        2,
        4,
        3,
    )  # M = max_delay + 1 = 4


@pytest.mark.parametrize("d", [0, 1, 3, 7])
def test_fixed_delay_shows_t_minus_d(d):
    env = make_env(FixedDelay(d), max_delay=7)
    td = rollout(env, 15)
    t = td["next", "agents", "step"][0, :, 0, 0]
    assert torch.equal(t, torch.arange(1, 16))
    expected = (t - d).clamp_min(0).float()
    for k in (0, 1):
        assert torch.equal(shown_block(td, k)[0, :, 0], expected)
    assert torch.equal(
        td["next", "agents", "block_age"][0, :, 0, 0], torch.minimum(t, torch.tensor(d))
    )
    # local features are always current; truth is untouched
    assert torch.equal(
        td["next", "agents", "observation"][..., 0],
        td["next", "agents", "true_observation"][..., 0],
    )
    assert torch.equal(td["next", "agents", "true_observation"][0, :, 0, 1], t.float())


def test_relative_block_packets_in_absolute_frame_and_view_in_observed_frame():
    base = CountingMarlEnv(batch=2, n_agents=2, obs_dim=4)
    base.offset[:, 2] = 5.0  # relative feature = t + 5, anchor (own pos) = t -> absolute = 2t + 5
    env = SeededTransformedEnv(base, DelayChannel(LAYOUT, FixedDelay(2)))
    td = rollout(env, 6)
    packets = td["next", "agents", "packets"]
    for b, i, a in [(0, 2, 0), (1, 5, 1)]:
        # one arrival per step with a fixed delay: stamp t - 2, absolute = anchor(s) + rel(s) = 2s + 5
        ((stamp, value),) = arrivals(packets[b, i, a], 1, [1])
        assert stamp == i + 1 - 2 and value == [2.0 * stamp + 5]
    # the view keeps the relative value as observed at its stamp (RDC semantics)
    t = td["next", "agents", "step"][..., 0]
    assert torch.equal(
        td["next", "agents", "observation"][..., 2], ((t - 2).clamp_min(0) + 5).float()
    )


@pytest.mark.parametrize(
    "blocks",
    [
        (Block("a", (Segment(1, 2),)), Block("b", (Segment(3, 2, anchor=5),))),  # contiguous, equal
        (Block("a", (Segment(4, 1),)), Block("b", (Segment(1, 2, anchor=5), Segment(7, 1)))),
        # a contiguous range listed out of feature order (VMAS balance's blocks)
        (Block("a", (Segment(3, 2),)), Block("b", (Segment(1, 2, anchor=5),))),
    ],
)
def test_layout_fast_paths_match_the_index_form(blocks):
    # the channel's and filter's slice / repeat paths against the plain index tensors
    g = GroupLayout(group="agents", obs_dim=8, n_agents=2, blocks=blocks)
    obs = torch.randn(3, 2, 8)
    assert torch.equal(g.comm_features(obs), obs.index_select(-1, g.comm_index))
    comm = torch.randn(3, 2, g.comm_dim)
    assert torch.equal(g.with_comm(obs, comm), obs.index_copy(-1, g.comm_index, comm))
    per_block = torch.randint(0, 9, (3, 2, g.n_blocks))
    assert torch.equal(g.block_features(per_block), per_block.index_select(-1, g.comm_block))
    assert g.common_block_size == (2 if blocks[0].size == blocks[1].size else None)
    torch.testing.assert_close(g.from_absolute(g.to_absolute(obs), obs), obs)


def test_fifo_keeps_order_and_several_packets_arrive_in_one_step():
    # stream delays per emission step: 4, 3, 2, 1, 0 -> FIFO: all five arrive together at t=5
    T = 5
    table = torch.zeros(T, 1, 2, 2, dtype=torch.long)
    table[:, 0, 0, 0] = torch.tensor([4, 3, 2, 1, 0])
    env = make_env(ScriptedDelay(table), batch=1, max_delay=4)
    td = rollout(env, T)
    mask = td["next", "agents", "packets", "mask"][0, :, 0, :, 0]  # [T, M]
    assert mask.sum(-1).tolist() == [0, 0, 0, 0, 5]
    got = arrivals(td["next", "agents", "packets"][0, -1, 0], 0, [0])
    assert got == [(s, [float(s)]) for s in (1, 2, 3, 4, 5)]  # all five, in timestamp order
    assert td["next", "agents", "packets", "age"][0, -1, 0, :, 0].tolist() == [4, 3, 2, 1, 0]
    assert shown_block(td, 0)[0, :, 0].tolist() == [0.0, 0.0, 0.0, 0.0, 5.0]
    assert td["next", "agents", "block_age"][0, :, 0, 0].tolist() == [1, 2, 3, 4, 0]


def test_overtaking_option_delivers_out_of_order_and_keeps_newest_shown():
    table = torch.zeros(4, 1, 2, 2, dtype=torch.long)
    table[:, 0, 0, 0] = torch.tensor([3, 0, 0, 0])  # packet 1 arrives at t=4, packets 2..4 at once
    fifo = rollout(make_env(ScriptedDelay(table.clone()), batch=1, max_delay=3), 4)
    free = rollout(make_env(ScriptedDelay(table.clone()), batch=1, max_delay=3, fifo=False), 4)
    # FIFO: packets 2 and 3 wait for packet 1
    assert fifo["next", "agents", "packets", "mask"][0, :, 0, :, 0].sum(-1).tolist() == [0, 0, 0, 4]
    assert shown_block(fifo, 0)[0, :, 0].tolist() == [0.0, 0.0, 0.0, 4.0]
    # overtaking: 2, 3, 4 arrive on time; the late packet 1 arrives at t=4 but does not replace the newer view
    assert free["next", "agents", "packets", "mask"][0, :, 0, :, 0].sum(-1).tolist() == [0, 1, 1, 2]
    assert [st for st, _ in arrivals(free["next", "agents", "packets"][0, 3, 0], 0, [0])] == [1, 4]
    assert shown_block(free, 0)[0, :, 0].tolist() == [0.0, 2.0, 3.0, 4.0]


def test_loss_holds_the_last_packet():
    T = 8
    lost = torch.zeros(T, 1, 2, 2, dtype=torch.bool)
    lost[2:6] = True  # packets of steps 3..6 lost everywhere
    env = make_env(FixedDelay(1), ScriptedLoss(lost), batch=1)
    td = rollout(env, T)
    assert shown_block(td, 0)[0, :, 0].tolist() == [0.0, 1.0, 2.0, 2.0, 2.0, 2.0, 2.0, 7.0]
    assert td["next", "agents", "block_age"][0, :, 0, 0].tolist() == [1, 1, 1, 2, 3, 4, 5, 1]
    assert env.transform.statistics()["agents"]["lost"] == 4 * 4


def test_overflow_beyond_max_delay_is_lost_and_counted():
    env = make_env(PoissonDelay(3.0), max_delay=2, batch=8)
    rollout(env, 50)
    stats = env.transform.statistics()["agents"]
    assert stats["overflow"] > 0 and stats["lost"] == 0
    assert stats["emitted"] == 8 * 2 * 2 * 50
    # every packet is either delivered, lost, overflowed, or still in flight (at most max_delay steps)
    in_flight = stats["emitted"] - stats["delivered"] - stats["overflow"]
    assert 0 <= in_flight <= 8 * 2 * 2 * 2


def test_rdc_receiver_side_age_follows_its_samples():
    env = make_env(RDCUniformDelay(3, 9), batch=16, seed=0)
    td = rollout(env, 60)
    age = td["next", "agents", "block_age"]
    t = td["next", "agents", "step"]
    late = t[..., 0] > 9
    # after the first 9 steps the shown age is the sampled RDC age: in [3, 9], growing by <= 1 per step
    assert ((age >= 3) & (age <= 9))[late].all()
    assert (age[:, 1:] <= age[:, :-1] + 1).all()
    stamp = t - age
    assert (stamp[:, 1:] >= stamp[:, :-1]).all()


def test_multi_rate_source_emits_every_k_steps():
    env = make_env(FixedDelay(0), period=3, batch=6)
    td = rollout(env, 12)
    mask = td["next", "agents", "packets", "mask"].any(-2)  # [B, T, A, K]
    assert (mask.sum(1) == 4).all()  # 12 steps / period 3
    ages = td["next", "agents", "block_age"]
    assert ages.max() == 2
    # the phase is per env: not all envs emit on the same steps
    assert not (mask[:, :, 0, 0] == mask[:1, :, 0, 0]).all()


def test_single_agent_env_is_the_same_transform():
    base = CountingMarlEnv(batch=2, n_agents=None, obs_dim=3)
    layout = GroupLayout(
        group=None, obs_dim=3, n_agents=None, blocks=(Block("s", (Segment(1, 2),)),)
    )
    env = SeededTransformedEnv(base, DelayChannel(layout, FixedDelay(2)))
    check_env_specs(env)
    td = rollout(env, 6)
    t = td["next", "step"][..., 0]
    assert torch.equal(td["next", "observation"][..., 1], (t - 2).clamp_min(0).float())
    assert td["next", "packets", "value"].shape == (2, 6, 3, 2)
    assert td["next", "block_age"].shape == (2, 6, 1)


def test_seeded_by_env_set_seed():
    def run(seed):
        env = make_env(UniformDelay(0, 5), BernoulliLoss(0.3), batch=4)
        env.set_seed(seed)
        return rollout(env, 30)["next", "agents", "block_age"]

    assert torch.equal(run(1), run(1))
    assert not torch.equal(run(1), run(2))


def test_serial_env_workers_get_distinct_delay_streams():
    def make():
        return make_env(UniformDelay(0, 5), BernoulliLoss(0.3), batch=2)

    env = SerialEnv(2, make)
    env.set_seed(3)
    td = env.rollout(30, break_when_any_done=False)
    ages = td["next", "agents", "block_age"]
    assert not torch.equal(ages[0], ages[1])


def test_bad_inputs_give_clear_errors():
    with pytest.raises(ValueError, match="beyond the buffer"):
        DelayChannel(LAYOUT, UniformDelay(0, 9), max_delay=4)
    with pytest.raises(ValueError, match="unbounded"):
        DelayChannel(LAYOUT, PoissonDelay(2.0))
    with pytest.raises(ValueError, match="every packet would be lost"):
        DelayChannel(LAYOUT, FixedDelay(6), max_delay=4)
    wrong = GroupLayout(
        group="agents", obs_dim=5, n_agents=2, blocks=(Block("a", (Segment(1, 1),)),)
    )
    with pytest.raises(LayoutError, match=r"5 features .* shape \(3, 2, 4\)"):
        SeededTransformedEnv(CountingMarlEnv(batch=3), DelayChannel(wrong, FixedDelay(1)))
    other = GroupLayout(group="team", obs_dim=4, n_agents=2, blocks=(Block("a", (Segment(1, 1),)),))
    with pytest.raises(LayoutError, match="'team', 'observation'"):
        SeededTransformedEnv(CountingMarlEnv(batch=3), DelayChannel(other, FixedDelay(1)))


def test_without_packets_the_view_is_identical():
    with_packets = make_env(UniformDelay(0, 4), BernoulliLoss(0.2), seed=5)
    without = make_env(UniformDelay(0, 4), BernoulliLoss(0.2), seed=5, emit_packets=False)
    check_env_specs(without)
    for env in (with_packets, without):
        env.set_seed(9)
    a, b = rollout(with_packets, 20), rollout(without, 20)
    assert ("next", "agents", "packets") not in b.keys(True)
    assert torch.equal(a["next", "agents", "observation"], b["next", "agents", "observation"])
    assert torch.equal(a["next", "agents", "block_age"], b["next", "agents", "block_age"])


def test_more_bad_configurations_are_rejected_with_their_reason():
    with pytest.raises(ValueError, match="period must be a whole number of steps >= 1"):
        DelayChannel(LAYOUT, FixedDelay(1), period=0)
    with pytest.raises(KeyError, match="No delay model for group 'agents'"):
        DelayChannel(LAYOUT, {"team": FixedDelay(1)})
    with pytest.raises(ValueError, match=r"max_delay must be in \[0, 254\]"):
        DelayChannel(LAYOUT, PoissonDelay(2.0), max_delay=300)
    with pytest.raises(TypeError, match="must be a DelayModel"):
        DelayChannel(LAYOUT, "fixed 3")
    with pytest.raises(RuntimeError, match="only runs inside an env"):
        DelayChannel(LAYOUT, FixedDelay(1))(CountingMarlEnv().reset())


def test_stream_random_draws_do_not_depend_on_the_previous_steps_pattern():
    """Draws of one size are hashed as a run predicted from the previous step; a step that draws
    otherwise (other sizes, other order, normals between uniforms) gets the same numbers as a
    stream that never predicted anything, and as the hash written out by hand."""
    from torchrl_delay.channel import StreamRandom
    from torchrl_delay.channel.random import _GOLDEN, _M32, _mix

    def stream():
        rng = StreamRandom(11, 4, torch.device("cpu"))
        rng.new_episode(torch.ones(4, dtype=torch.bool))
        return rng

    step = torch.tensor([3, 1, 7, 2])
    pattern = [("u", (4, 3)), ("u", (4, 3)), ("n", (4, 2, 2)), ("u", (4, 3)), ("u", (4, 5))]
    results = []
    for warm_up in ([("u", (4, 3))] * 6, [("u", (4, 5)), ("n", (4, 3))], [], pattern):
        rng = stream()
        rng.begin(torch.tensor([1, 1, 1, 1]))
        for kind, shape in warm_up:
            (rng.rand if kind == "u" else rng.randn)(shape)
        rng.begin(step)
        results.append([(rng.rand if k == "u" else rng.randn)(s) for k, s in pattern])
    for other in results[1:]:
        assert all(torch.equal(x, y) for x, y in zip(results[0], other))
    # the first uniform draw of the step, by hand: 24 bits of the hash of (key, draw 0, element)
    rng = stream()
    rng.begin(step)
    element = torch.arange(3) * _GOLDEN + ((1 * _GOLDEN) & _M32)
    bits = _mix((rng._key.view(-1, 1) + element) & _M32)
    assert torch.equal(results[0][0], (bits >> 8).to(torch.float32) * 2.0**-24)


def test_stream_random_draws_depend_on_their_index_only_and_any_number_fits():
    from torchrl_delay.channel import StreamRandom

    def fresh():
        rng = StreamRandom(7, 3, torch.device("cpu"))
        rng.new_episode(torch.ones(3, dtype=torch.bool))
        rng.begin(torch.tensor([1, 2, 3]))
        return rng

    a, b = fresh(), fresh()
    draws = [a.rand((3, 2)) for _ in range(300)]  # hundreds of draws in one step
    assert all(((d >= 0) & (d < 1)).all() for d in draws)
    assert torch.equal(draws[0], b.rand((3, 2))) and torch.equal(draws[1], b.rand((3, 2)))
    assert not torch.equal(draws[0], draws[1]) and not torch.equal(draws[-1], draws[-2])
    # a new episode changes the draws of the same step
    a.new_episode(torch.tensor([True, False, False]))
    a.begin(torch.tensor([1, 2, 3]))
    again = a.rand((3, 2))
    assert not torch.equal(again[0], draws[0][0]) and torch.equal(again[1:], draws[0][1:])
