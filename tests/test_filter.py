"""The belief filter: a from-scratch per-stream reference, exactness with known dynamics, regimes."""

from __future__ import annotations

import pytest
import torch
from counting_env import CountingMarlEnv
from test_channel import LAYOUT, ScriptedDelay, ScriptedLoss
from torchrl.collectors import Collector
from torchrl.envs import Compose, ParallelEnv
from torchrl.envs.utils import check_env_specs

from torchrl_delay.channel import (
    BernoulliLoss,
    DelayChannel,
    FixedDelay,
    ObservationNoise,
    UniformDelay,
)
from torchrl_delay.envs import make_env
from torchrl_delay.filtering import BeliefFilter, DampedKinematic, DiagonalLinear, ZeroOrderHold
from torchrl_delay.filtering.models import TransitionModel, known_inputs_of
from torchrl_delay.layouts import LayoutError, get_layout
from torchrl_delay.policies import VmasHeuristicPolicy
from torchrl_delay.seeding import SeededTransformedEnv

G = LAYOUT["agents"]
BLOCK_FEATURES = {0: [0], 1: [1, 2]}  # positions of each block in the communicated vector (C = 3)
OUTPUTS = ("variance", "age", "error")


def filtered_env(channel, model, *, batch=3, done_prob=0.0, noise=0.0, seed=0, signal=None, **filt):
    base = CountingMarlEnv(
        batch=batch, n_agents=2, obs_dim=4, done_prob=done_prob, seed=seed, signal=signal
    )
    base.offset = torch.tensor([[0.0, 1.0, 2.0, 3.0], [0.5, -1.0, 0.0, 4.0]])
    transforms = [ObservationNoise(LAYOUT, noise, seed=seed)] if noise else []
    transforms += [channel, BeliefFilter(LAYOUT, model, outputs=OUTPUTS, **filt)]
    return SeededTransformedEnv(base, Compose(*transforms))


def rollout(env, steps):
    return env.rollout(steps, break_when_any_done=False)


# ----------------------------------------------------------------------------- reference
def reference_filter(
    received: dict[int, torch.Tensor], t: int, model, k: int, q, r, cap, mode, local=None, act=None
):
    """Estimate at stamp t of one stream from every packet received so far, recomputed from scratch.

    ``local``: the receiver's local features per stamp, ``act`` its executed action into each stamp,
    for a model that reads them (its known inputs)."""
    parts = known_inputs_of(model)
    x = received[0].clone()
    P = r.clone()
    h = model.init_hidden(x.unsqueeze(0))[0]
    block = torch.tensor([k])
    for s in range(1, t + 1):
        pieces = ([local[s - 1], local[s]] if "local" in parts else []) + (
            [act[s]] if "action" in parts else []
        )
        ctx = torch.cat(pieces).unsqueeze(0) if pieces else None
        x_new, h_new = model.step(x.unsqueeze(0), h.unsqueeze(0), block, ctx)
        jac = model.jacobian_diag(x.unsqueeze(0), h.unsqueeze(0), block)
        P = P + q if jac is None else jac[0] ** 2 * P + q
        P = torch.minimum(P, cap)
        x, h = x_new[0], h_new[0]
        if s in received:
            z = received[s]
            if mode == "standalone":
                x, P = z.clone(), r.clone()
            else:
                gain = P / (P + r) if bool((P + r > 0).all()) else torch.ones_like(P)
                x, P = x + gain * (z - x), (1 - gain) * P
    return x, P


def check_against_reference(td, model, q_value, ratio, mode, cap_factor=100.0):
    B, T = td.shape
    pk = td["next", "agents", "packets"]
    M = pk["mask"].shape[-2]
    est = G.to_absolute(td["next", "agents", "observation"])  # the filter's view, back to absolute
    var = td["next", "agents", "belief_var"]
    q = torch.full((2,), q_value)
    r, cap = ratio * q, cap_factor * q
    checked = 0
    for b in range(B):
        for a in range(2):
            for k in (0, 1):
                feats = BLOCK_FEATURES[k]
                d = len(feats)
                received: dict[int, torch.Tensor] = {}
                local: dict[int, torch.Tensor] = {}  # the receiver's local features per stamp
                act: dict[int, torch.Tensor] = {}  # the receiver's action into each stamp
                for i in range(T):
                    if i == 0 or bool(
                        td["next", "done"][b, i - 1]
                    ):  # episode start: the reset packet
                        root = td["agents", "packets"][b, i, a]
                        received = {0: root["value"][M - 1, feats]}
                        local = {0: td["agents", "observation"][b, i, a, G.local_index]}
                    t = int(td["next", "agents", "step"][b, i, a, 0])
                    local[t] = td["next", "agents", "observation"][b, i, a, G.local_index]
                    act[t] = td["agents", "action"][b, i, a]
                    for m in range(M):
                        if pk["mask"][b, i, a, m, k]:
                            received[t - (M - 1) + m] = pk["value"][b, i, a, m, feats]
                    x, P = reference_filter(
                        received, t, model, k, q[:d], r[:d], cap[:d], mode, local, act
                    )
                    assert est[b, i, a, feats].tolist() == pytest.approx(x.tolist(), abs=1e-5), (
                        b,
                        i,
                        a,
                        k,
                    )
                    assert var[b, i, a, feats].tolist() == pytest.approx(P.tolist(), abs=1e-5), (
                        b,
                        i,
                        a,
                        k,
                    )
                    checked += 1
    return checked


@pytest.mark.parametrize("mode", ["kalman", "standalone"])
@pytest.mark.parametrize("fifo", [True, False])
def test_batched_filter_equals_from_scratch_reference(mode, fifo):
    g = torch.Generator().manual_seed(3)
    T, B, max_delay = 40, 3, 5
    delays = torch.randint(0, max_delay + 1, (T, B, 2, 2), generator=g)
    burst = torch.rand(T, B, 1, 1, generator=g) < 0.2
    delays = torch.where(burst, torch.full_like(delays, max_delay), delays)  # multi-arrivals
    losses = torch.rand(T, B, 2, 2, generator=g) < 0.2
    losses[12:22, 0] = True  # an outage longer than the window for env 0
    channel = DelayChannel(
        LAYOUT, ScriptedDelay(delays), ScriptedLoss(losses), max_delay=max_delay, fifo=fifo
    )
    model = DampedKinematic(0.8)
    env = filtered_env(
        channel,
        model,
        batch=B,
        done_prob=0.05,
        noise=0.3,
        seed=1,
        process_noise=0.05,
        measurement_ratio=0.4,
        mode=mode,
    )
    td = rollout(env, T)
    assert td["next", "done"].any()
    assert (td["next", "agents", "packets", "mask"].sum(-2) > 1).any()
    assert check_against_reference(td, model, 0.05, 0.4, mode) == B * T * 4


class ContextDrift(TransitionModel):
    """A test model driven by the receiver context: the block follows the receiver's local feature
    (its increment) plus a recurrent term of it; affine in ``x`` with ``h`` independent of ``x``."""

    context_dim = 2  # the counting layout has one local feature

    def init_hidden(self, x0):
        return x0.new_zeros(*x0.shape[:-1], 1)

    def step(self, x, h, block, context=None):
        h = 0.8 * h + context[:, 1:2]
        du = context[:, 1:2] - context[:, 0:1]
        return x + 0.5 * du + 0.1 * torch.tanh(h) * (block.view(-1, 1) + 1), h


def _reference_run(model, rollout_mode, seed):
    """Random delays, loss, multi-arrivals and partial resets; the filter checked against the
    from-scratch reference at every step of every stream."""
    g = torch.Generator().manual_seed(seed)
    T, B, max_delay = 30, 3, 4
    delays = torch.randint(0, max_delay + 1, (T, B, 2, 2), generator=g)
    losses = torch.rand(T, B, 2, 2, generator=g) < 0.2
    channel = DelayChannel(LAYOUT, ScriptedDelay(delays), ScriptedLoss(losses), max_delay=max_delay)
    env = filtered_env(
        channel,
        model,
        batch=B,
        done_prob=0.05,
        noise=0.3,
        seed=seed - 3,
        process_noise=0.05,
        measurement_ratio=0.4,  # the reference's R = 0.4 Q
        rollout=rollout_mode,
    )
    td = rollout(env, T)  # random actions in [-1, 1]
    assert td["next", "done"].any()
    assert check_against_reference(td, model, 0.05, 0.4, "kalman") == B * T * 4
    return td


@pytest.mark.parametrize("rollout_mode", ["exact", "propagated"])
def test_filter_passes_the_receiver_context_at_every_stamp(rollout_mode):
    """The reference fed the receiver's local features per stamp: re-walks from old stamps see those
    stamps' context."""
    td = _reference_run(ContextDrift(), rollout_mode, seed=5)

    # the context matters: the same packets with the context zeroed give other estimates
    class Blind(ContextDrift):
        def step(self, x, h, block, context=None):
            return super().step(x, h, block, torch.zeros_like(context))

    with pytest.raises(AssertionError):
        check_against_reference(td, Blind(), 0.05, 0.4, "kalman")


class ActionDrift(ContextDrift):
    """Reads the receiver's local features and its action (1 feature): ``x += 0.3 a``."""

    context_dim = 3
    known_inputs = ("local", "action")

    def step(self, x, h, block, context=None):
        x_next, h_next = super().step(x, h, block, context[:, :2])
        return x_next + 0.3 * context[:, 2:3], h_next


@pytest.mark.parametrize("rollout_mode", ["exact", "propagated"])
def test_filter_passes_the_receivers_actions_at_every_stamp(rollout_mode):
    """The action ring against the from-scratch reference under random delays, loss and partial
    resets: a re-walk from an old stamp sees the action executed into that stamp."""
    td = _reference_run(ActionDrift(), rollout_mode, seed=7)

    class Shifted(ActionDrift):  # the action of the previous stamp instead
        known_inputs = ("local",)
        context_dim = 2

        def step(self, x, h, block, context=None):
            return ContextDrift.step(self, x, h, block, context)

    with pytest.raises(AssertionError):  # the actions matter
        check_against_reference(td, Shifted(), 0.05, 0.4, "kalman")


def test_an_action_model_needs_the_envs_action_width():
    class Wide(ActionDrift):
        context_dim = 5  # 2 local + 3 action features; the env's action has 1

    channel = DelayChannel(LAYOUT, FixedDelay(1))
    with pytest.raises(LayoutError, match=r"reads 3 action features.*encodes to 1"):
        filtered_env(channel, Wide(), process_noise=0.1).observation_spec  # noqa: B018


def test_context_model_for_another_layout_is_refused():
    class Wide(ContextDrift):
        context_dim = 6

    with pytest.raises(LayoutError, match=r"reads a context of 6 features.*L = 1"):
        BeliefFilter(LAYOUT, Wide(), process_noise=0.1)


def test_reference_check_catches_a_wrong_filter():
    channel = DelayChannel(LAYOUT, UniformDelay(0, 3), BernoulliLoss(0.2), seed=0)
    env = filtered_env(channel, DampedKinematic(0.8), noise=0.3, process_noise=0.05)
    td = rollout(env, 15)
    with pytest.raises(AssertionError):  # the filter used R = 0.4 Q, the reference assumes 0.2 Q
        check_against_reference(td, DampedKinematic(0.8), 0.05, 0.2, "kalman")


# ----------------------------------------------------------------------------- known dynamics
@pytest.mark.parametrize(
    "delay,loss",
    [(FixedDelay(1), None), (FixedDelay(6), None), (UniformDelay(0, 8), BernoulliLoss(0.3))],
)
def test_kinematic_recovers_constant_velocity_exactly_at_any_delay(delay, loss):
    channel = DelayChannel(LAYOUT, delay, loss, max_delay=8, seed=2)
    env = filtered_env(
        channel, DampedKinematic(1.0), batch=4, process_noise=0.01, measurement_ratio=0.0
    )
    td = rollout(env, 40)
    err = td["next", "agents", "belief_error"]
    # once two consecutive stamps have arrived the velocity is known and the estimate is exact
    pk = td["next", "agents", "packets"]
    B, T, A, M, K = pk["mask"].shape
    known = torch.zeros(B, T, A, K, dtype=torch.bool)
    for b in range(B):
        for a in range(A):
            for k in range(K):
                got = {0}
                for i in range(T):
                    t = int(td["next", "agents", "step"][b, i, a, 0])
                    got |= {t - (M - 1) + m for m in range(M) if pk["mask"][b, i, a, m, k]}
                    known[b, i, a, k] = any(s_ + 1 in got for s_ in got)
    age = td["next", "agents", "block_age"]
    known = known.index_select(-1, G.comm_block)
    assert (err[known] == 0).all()
    assert known.float().mean() > 0.6
    # whereas the stale view it was given is wrong by its age times the velocity
    stale_err = age.index_select(-1, G.comm_block).float()
    assert (stale_err[known] > 0).float().mean() > 0.5


def test_linear_system_with_its_true_model_gives_the_textbook_kalman_estimate():
    a, d, q, ratio = 0.9, 3, 0.02, 0.5
    signal = lambda t: 5.0 * a**t  # noqa: E731  x_{t+1} = a x_t exactly
    channel = DelayChannel(LAYOUT, FixedDelay(d), seed=0)
    model = DiagonalLinear(torch.full((2, 2), a))
    env = filtered_env(
        channel,
        model,
        batch=2,
        noise=0.2,
        seed=4,
        signal=signal,
        process_noise=q,
        measurement_ratio=ratio,
    )
    td = rollout(env, 25)
    est = G.to_absolute(td["next", "agents", "observation"])
    # textbook scalar Kalman filter on feature 0 (block a) of env 0, agent 0
    r = ratio * q
    x = td["agents", "packets", "value"][0, 0, 0, -1, 0].item()  # reset packet
    P = r
    zs = {0: x}
    for i in range(25):
        t = i + 1
        if t - d >= 1:
            zs[t - d] = td["next", "agents", "packets", "value"][0, i, 0, -1 - d, 0].item()
    filt = {}
    for s in range(1, 25):
        x, P = a * x, a * a * P + q
        if s in zs:
            k = P / (P + r)
            x, P = x + k * (zs[s] - x), (1 - k) * P
        filt[s] = (x, P)
    for i in range(d + 1, 25):
        t = i + 1
        xs, Ps = filt[t - d]
        for _ in range(d):  # predict from the verified stamp to now
            xs, Ps = a * xs, a * a * Ps + q
        assert est[0, i, 0, 0].item() == pytest.approx(xs, abs=1e-5)
        assert td["next", "agents", "belief_var"][0, i, 0, 0].item() == pytest.approx(Ps, abs=1e-6)


# ----------------------------------------------------------------------------- regimes
def test_regime_a_timely_packets_update_every_step():
    channel = DelayChannel(LAYOUT, FixedDelay(1))
    env = filtered_env(channel, ZeroOrderHold(), process_noise=0.1, measurement_ratio=0.0)
    td = rollout(env, 10)
    assert (td["next", "agents", "belief_age"][:, 1:] == 1).all()
    # zero-order hold with R = 0: the estimate is the packet of t - 1, one step behind the truth
    # (the counting env moves its absolute features by 1, 2 and 1 per step)
    err = td["next", "agents", "belief_error"][:, 1:]
    assert torch.equal(err, torch.tensor([-1.0, -2.0, -1.0]).expand_as(err))
    assert torch.allclose(td["next", "agents", "belief_var"][:, 1:], torch.tensor(0.1))


def test_regime_b_several_packets_in_one_step_are_processed_in_order():
    T = 6
    table = torch.zeros(T, 1, 2, 2, dtype=torch.long)
    table[:, 0, :, :] = torch.tensor([4, 3, 2, 1, 0, 0]).view(
        T, 1, 1
    )  # stamps 1..5 all arrive at t=5
    channel = DelayChannel(LAYOUT, ScriptedDelay(table), max_delay=4)
    model = DampedKinematic(1.0)
    env = filtered_env(
        channel, model, batch=1, noise=0.5, seed=3, process_noise=0.05, measurement_ratio=0.4
    )
    td = rollout(env, T)
    assert td["next", "agents", "packets", "mask"][0, 4, 0, :, 0].sum() == 5
    assert (td["next", "agents", "belief_age"][0, 4] == 0).all()
    assert check_against_reference(td, model, 0.05, 0.4, "kalman") == T * 4
    # processing only the newest packet of the burst would give another estimate
    received = {
        0: td["agents", "packets", "value"][0, 0, 0, -1, [0]],
        5: td["next", "agents", "packets", "value"][0, 4, 0, -1, [0]],
    }
    q = torch.full((1,), 0.05)
    newest_only, _ = reference_filter(received, 5, model, 0, q, 0.4 * q, 100 * q, "kalman")
    assert (
        abs(G.to_absolute(td["next", "agents", "observation"])[0, 4, 0, 0] - newest_only[0]) > 1e-3
    )


def test_regime_c_outage_predicts_open_loop_with_bounded_covariance():
    T = 60
    lost = torch.zeros(T, 2, 2, 2, dtype=torch.bool)
    lost[5:] = True  # nothing arrives after step 5
    channel = DelayChannel(LAYOUT, FixedDelay(1), ScriptedLoss(lost))
    env = filtered_env(
        channel,
        DampedKinematic(1.0),
        batch=2,
        process_noise=0.01,
        measurement_ratio=0.0,
        covariance_cap=20.0,
    )
    td = rollout(env, T)
    err = td["next", "agents", "belief_error"]
    assert (err[:, 0] != 0).any(), "at t = 1 the velocity is still unknown"
    assert (err[:, 1:] == 0).all(), "then constant velocity: the open loop stays exact"
    age = td["next", "agents", "belief_age"]
    assert age[:, -1].min() == T - 5
    var = td["next", "agents", "belief_var"]
    assert var.max() == pytest.approx(20 * 0.01)  # capped at covariance_cap * Q
    assert (var[:, 1:] >= var[:, :-1] - 1e-7)[:, 6:].all()


def test_standalone_differs_from_kalman_only_where_packets_arrive():
    def run(mode, ratio=0.4):
        channel = DelayChannel(LAYOUT, FixedDelay(4), seed=0)
        env = filtered_env(
            channel,
            DampedKinematic(0.9),
            noise=0.5,
            seed=7,
            process_noise=0.05,
            measurement_ratio=ratio,
            mode=mode,
        )
        env.set_seed(7)
        return rollout(env, 20)["next", "agents", "observation"]

    kalman, standalone = run("kalman"), run("standalone")
    # before the first packet after the reset arrives (t <= 4) both only predict: identical
    assert torch.equal(kalman[:, :4], standalone[:, :4])
    assert not torch.equal(kalman[:, 4:], standalone[:, 4:])
    # with R = 0 a Kalman update is a reset to the packet: the modes coincide everywhere
    assert torch.allclose(run("kalman", 0.0), run("standalone", 0.0))


# ----------------------------------------------------------------------------- robustness, envs
def test_nan_packets_are_skipped_and_counted():
    base = CountingMarlEnv(batch=2, n_agents=2, obs_dim=4)
    base.offset[0, 1] = float("nan")  # agent 0's block a is always NaN
    env = SeededTransformedEnv(
        base,
        Compose(
            DelayChannel(LAYOUT, FixedDelay(1)),
            BeliefFilter(LAYOUT, DampedKinematic(0.9), process_noise=0.1, outputs=OUTPUTS),
        ),
    )
    td = rollout(env, 10)
    obs = td["next", "agents", "observation"]
    assert torch.isfinite(obs[..., 1:]).all(), "the NaN stream keeps a finite (open-loop) estimate"
    assert torch.isfinite(obs[:, :, 1]).all()
    # 2 envs x (the reset packet + 9 arrivals of delay 1 in 10 steps)
    assert env.transform[1].statistics()["agents"]["skipped_non_finite"] == 2 * 10
    assert (td["next", "agents", "belief_age"][:, :, 1] <= 1).all()


def test_missing_channel_and_bad_noise_give_clear_errors():
    from torchrl_delay.layouts import LayoutError

    with pytest.raises(ValueError, match="no process noise"):
        BeliefFilter(LAYOUT, DampedKinematic())
    with pytest.raises(ValueError, match=r"\[K, D\] = \[2, 2\]"):
        BeliefFilter(LAYOUT, DampedKinematic(), process_noise=torch.ones(3))
    with pytest.raises(LayoutError, match="DelayChannel"):  # when the filter is put in the env
        SeededTransformedEnv(
            CountingMarlEnv(), BeliefFilter(LAYOUT, DampedKinematic(), process_noise=0.1)
        )


def test_filter_on_vmas_specs_parallel_and_collector():
    task = "vmas/balance"
    layout = get_layout(task)

    def make():
        return SeededTransformedEnv(
            make_env(task, num_envs=4, seed=0, max_steps=15),
            Compose(
                DelayChannel(layout, UniformDelay(2, 6)),
                BeliefFilter(layout, DampedKinematic(0.9), process_noise=1e-3, outputs=("error",)),
            ),
        )

    env = make()
    check_env_specs(env)
    policy = VmasHeuristicPolicy("balance")
    collector = Collector(
        env,
        policy,
        frames_per_batch=4 * 20,
        total_frames=4 * 40,
        auto_register_policy_transforms=False,  # a feed-forward policy needs no InitTracker
    )
    for batch in collector:
        assert batch["next", "agents", "belief_error"].shape == (4, 20, 3, 12)
        assert torch.isfinite(batch["next", "agents", "observation"]).all()
    collector.shutdown()
    penv = ParallelEnv(2, make)
    td = penv.rollout(5, policy, break_when_any_done=False)
    penv.close()
    assert td["next", "agents", "belief_error"].shape == (2, 4, 5, 3, 12)


def test_circular_feature_is_tracked_through_its_wrap():
    import math

    from torchrl_delay.layouts import Block, GroupLayout, Segment

    def layout(period):
        return GroupLayout(
            group="agents",
            obs_dim=4,
            n_agents=2,
            blocks=(Block("angle", (Segment(1, 1, period=period),)),),
        )

    def errors(period):
        base = CountingMarlEnv(
            batch=2, n_agents=2, obs_dim=4, signal=lambda t: torch.remainder(0.7 * t, math.pi)
        )
        g = layout(period)
        env = SeededTransformedEnv(
            base,
            Compose(
                DelayChannel(g, FixedDelay(3)),
                BeliefFilter(
                    g,
                    DampedKinematic(1.0),
                    process_noise=0.01,
                    measurement_ratio=0.0,
                    outputs=("error",),
                ),
            ),
        )
        td = rollout(env, 30)
        return td["next", "agents", "belief_error"][:, 5:], td["next", "agents", "observation"][
            :, 5:, :, 1
        ]

    err, est = errors(math.pi)
    assert err.abs().max() < 1e-4, "constant angular velocity: exact modulo pi, across the wraps"
    assert ((est >= 0) & (est < math.pi)).all(), "estimates are returned in the observed range"
    err_plain, _ = errors(None)
    assert err_plain.abs().max() > 0.5, "without the period the wrap breaks the extrapolation"


def test_one_model_per_group():
    from torchrl_delay.layouts import ObservationLayout

    two = ObservationLayout("two", (G,))
    f = BeliefFilter(two, {"agents": ZeroOrderHold()}, process_noise=0.1)
    assert isinstance(f.model_of(G), ZeroOrderHold)
    with pytest.raises(KeyError, match="No transition model for groups"):
        BeliefFilter(two, {"team": ZeroOrderHold()}, process_noise=0.1)


@pytest.mark.parametrize("horizon", [0, 2])
def test_horizon_caps_the_prediction_at_newest_packet_plus_horizon(horizon):
    """With ``horizon=H`` the shown estimate is the from-scratch reference at stamp
    ``min(t, newest + H)``, and the last one is held once that stamp has left the ring."""
    model = DampedKinematic(0.7)
    channel = DelayChannel(LAYOUT, UniformDelay(0, 5), BernoulliLoss(0.7), max_delay=5, seed=3)
    env = filtered_env(
        channel, model, batch=2, process_noise=0.02, measurement_ratio=0.4, horizon=horizon
    )
    td = rollout(env, 40)
    pk = td["next", "agents", "packets"]
    B, T = td.shape
    M = pk["mask"].shape[-2]
    est = G.to_absolute(td["next", "agents", "observation"])
    var = td["next", "agents", "belief_var"]
    q = torch.full((2,), 0.02)
    r, cap = 0.4 * q, 100.0 * q
    capped = held = 0
    for b in range(B):
        for a in range(2):
            for k in (0, 1):
                feats = BLOCK_FEATURES[k]
                d = len(feats)
                received = {0: td["agents", "packets"][b, 0, a]["value"][M - 1, feats]}
                last = None
                for i in range(T):
                    t = int(td["next", "agents", "step"][b, i, a, 0])
                    for m in range(M):
                        if pk["mask"][b, i, a, m, k]:
                            received[t - (M - 1) + m] = pk["value"][b, i, a, m, feats]
                    stamp = min(t, max(received) + horizon)
                    if t - stamp > M:  # left the ring (M + 1 stamps): the last shown is held
                        x, P = last
                        held += 1
                    else:
                        x, P = reference_filter(
                            received, stamp, model, k, q[:d], r[:d], cap[:d], "kalman"
                        )
                        capped += stamp < t
                    last = (x, P)
                    assert est[b, i, a, feats].tolist() == pytest.approx(x.tolist(), abs=1e-5)
                    assert var[b, i, a, feats].tolist() == pytest.approx(P.tolist(), abs=1e-5)
    assert capped > 50 and held > 0


def test_horizon_lags_a_constant_velocity_estimate_by_delay_minus_horizon():
    def errors(horizon):
        channel = DelayChannel(LAYOUT, FixedDelay(4), max_delay=4)
        env = filtered_env(
            channel,
            DampedKinematic(1.0),
            process_noise=0.01,
            measurement_ratio=0.0,
            horizon=horizon,
        )
        return rollout(env, 20)["next", "agents", "belief_error"][:, 6:]

    unit = errors(3)  # one step behind: minus one step of motion
    assert (unit != 0).any()
    for h in (0, 1, 2):
        assert torch.equal(errors(h), (4 - h) * unit)
    assert (errors(4) == 0).all() and (errors(None) == 0).all()
    with pytest.raises(ValueError, match="horizon"):
        BeliefFilter(LAYOUT, ZeroOrderHold(), process_noise=0.1, horizon=-1)


def test_a_world_model_with_zero_action_weights_gives_the_estimates_without_actions():
    from torchrl_delay.world_model import GRUWorldModel

    torch.manual_seed(0)
    sizes = G.block_sizes
    plain = GRUWorldModel(sizes, hidden_size=8, context_dim=2)
    acting = GRUWorldModel(sizes, hidden_size=8, context_dim=3, known_inputs=("local", "action"))
    state = plain.state_dict()
    for name, value in acting.state_dict().items():
        if name == "gru.weight_ih_l0":  # inputs [x, onehot, local(s-1), local(s), action]
            value = torch.cat([state[name], torch.zeros(value.shape[0], 1)], 1)
        elif name in ("context_mean", "context_std"):
            value = torch.cat([state[name], torch.tensor([0.0 if "mean" in name else 1.0])])
        else:
            value = state[name]
        acting.state_dict()[name].copy_(value)
    for m in (plain, acting):
        m.set_process_noise(torch.full((len(sizes), max(sizes)), 0.05))
        m.eval()
    outs = []
    for model in (plain, acting):
        channel = DelayChannel(LAYOUT, UniformDelay(0, 3), BernoulliLoss(0.2), seed=0)
        env = filtered_env(channel, model, batch=3, done_prob=0.05, seed=1)
        env.set_seed(4)
        torch.manual_seed(4)  # the same random actions
        outs.append(rollout(env, 20)["next", "agents", "observation"])
    assert torch.equal(outs[0], outs[1])
    # the action input is live: a non-zero action weight changes the estimates
    with torch.no_grad():
        acting.gru.weight_ih_l0[:, -1] = 1.0
    channel = DelayChannel(LAYOUT, UniformDelay(0, 3), BernoulliLoss(0.2), seed=0)
    env = filtered_env(channel, acting, batch=3, done_prob=0.05, seed=1)
    env.set_seed(4)
    torch.manual_seed(4)
    assert not torch.equal(rollout(env, 20)["next", "agents", "observation"], outs[0])
