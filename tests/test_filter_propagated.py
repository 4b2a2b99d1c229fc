"""``BeliefFilter(rollout="propagated")``: equal to the exact roll-out where the identity (or the
model's own diagonal) Jacobian is exact, close to it with the GRU, one model step per control step."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from counting_env import CountingMarlEnv
from tensordict.nn import TensorDictModule
from test_channel import LAYOUT, ScriptedDelay, ScriptedLoss
from test_filter import OUTPUTS
from torchrl.envs import Compose
from torchrl.envs.utils import check_env_specs

from torchrl_delay.channel import DelayChannel, FixedDelay, ObservationNoise, UniformDelay
from torchrl_delay.envs import make_env
from torchrl_delay.envs.evaluate import first_episode_mask
from torchrl_delay.filtering import BeliefFilter, DampedKinematic, DiagonalLinear, ZeroOrderHold
from torchrl_delay.layouts import Block, GroupLayout, ObservationLayout, Segment, get_layout
from torchrl_delay.policies import VmasHeuristicPolicy
from torchrl_delay.seeding import SeededTransformedEnv

ROOT = Path(__file__).resolve().parents[1]
BALANCE_MODEL = ROOT / "artifacts/world_models/vmas_balance.pt"


def scripted_env(seed, rollout, model, *, layout=LAYOUT, signal=None, fifo=True, mode="kalman"):
    """Counting env with random scripted delays (bursts, an outage), loss, noise, partial resets."""
    g = torch.Generator().manual_seed(seed)
    T, B, max_delay = 40, 3, 5
    k = len(layout["agents"].block_sizes)
    delays = torch.randint(0, max_delay + 1, (T, B, 2, k), generator=g)
    burst = torch.rand(T, B, 1, 1, generator=g) < 0.2
    delays = torch.where(burst, torch.full_like(delays, max_delay), delays)  # multi-arrivals
    losses = torch.rand(T, B, 2, k, generator=g) < 0.25
    losses[12:22, 0] = True  # an outage longer than the window for env 0
    channel = DelayChannel(
        layout, ScriptedDelay(delays), ScriptedLoss(losses), max_delay=max_delay, fifo=fifo
    )
    base = CountingMarlEnv(batch=B, n_agents=2, obs_dim=4, done_prob=0.05, seed=seed, signal=signal)
    base.offset = torch.tensor([[0.0, 1.0, 2.0, 3.0], [0.5, -1.0, 0.0, 4.0]])
    filt = BeliefFilter(
        layout,
        model,
        process_noise=0.05,
        outputs=OUTPUTS,
        rollout=rollout,
        mode=mode,
        covariance_cap=8.0,  # reached in the outage: the cap is exercised too
    )
    noise = ObservationNoise(layout, 0.3, seed=seed)
    return SeededTransformedEnv(base, Compose(noise, channel, filt))


def both(seed, model, **kw):
    out = {}
    for rollout in ("exact", "propagated"):
        env = scripted_env(seed, rollout, model, **kw)
        out[rollout] = (env.rollout(40, break_when_any_done=False), env.transform[-1])
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("fifo", [True, False])
@pytest.mark.parametrize("mode", ["kalman", "standalone"])
@pytest.mark.parametrize(
    "model",
    [
        ZeroOrderHold(),
        DiagonalLinear(torch.ones(2, 2), torch.tensor([[0.3, 0.0], [-0.2, 0.7]])),  # x + c
        DiagonalLinear(torch.tensor([[0.9, 1.0], [1.05, 0.8]]), torch.full((2, 2), 0.1)),
    ],
    ids=["zoh", "x+c", "diag-linear"],
)
def test_propagated_equals_exact_when_the_jacobian_is_exact(seed, fifo, mode, model):
    runs = both(seed, model, fifo=fifo, mode=mode)
    (te, fe), (tp, fp) = runs["exact"], runs["propagated"]
    assert te["next", "done"].any(), "partial resets are exercised"
    assert (te["next", "agents", "packets", "mask"].sum(-2) > 1).any(), "multi-arrivals"
    for key in ("observation", "belief_var", "belief_age", "belief_error"):
        a, b = te["next", "agents", key], tp["next", "agents", key]
        assert torch.allclose(a, b, rtol=1e-5, atol=1e-5), (key, (a - b).abs().max())
    se, sp = fe.statistics()["agents"], fp.statistics()["agents"]
    assert sp["model_steps"] == sp["stream_steps"] < se["model_steps"]
    assert sp["propagated_steps"] > 0 and se["propagated_steps"] == 0


def test_propagated_equals_exact_on_a_circular_feature_across_its_wrap():
    group = GroupLayout(
        group="agents",
        obs_dim=4,
        n_agents=2,
        blocks=(Block("angle", (Segment(1, 1, period=math.pi),)), Block("b", (Segment(2, 2),))),
    )
    layout = ObservationLayout("circ", (group,))
    signal = lambda t: torch.remainder(0.7 * t, math.pi)  # noqa: E731
    model = DiagonalLinear(torch.ones(2, 2), torch.tensor([[0.7, 0.0], [0.1, 0.2]]))
    runs = both(4, model, layout=layout, signal=signal)
    a, b = runs["exact"][0]["next", "agents"], runs["propagated"][0]["next", "agents"]
    assert torch.allclose(a["belief_error"], b["belief_error"], atol=1e-5)
    # the estimate is returned in [0, pi): compare modulo the period
    diff = torch.remainder(a["observation"] - b["observation"] + math.pi / 2, math.pi) - math.pi / 2
    assert diff.abs().max() < 1e-5


def test_propagated_differs_from_exact_with_a_state_dependent_model():
    runs = both(0, DampedKinematic(0.8))
    a = runs["exact"][0]["next", "agents", "observation"]
    b = runs["propagated"][0]["next", "agents", "observation"]
    assert not torch.allclose(a, b, atol=1e-3)
    assert torch.isfinite(b).all()


def test_nan_packets_do_not_poison_the_propagated_chain():
    base = CountingMarlEnv(batch=2, n_agents=2, obs_dim=4)
    base.offset[0, 1] = float("nan")  # agent 0's block a is always NaN
    env = SeededTransformedEnv(
        base,
        Compose(
            DelayChannel(LAYOUT, UniformDelay(1, 4), seed=0),
            BeliefFilter(
                LAYOUT,
                DampedKinematic(0.9),
                process_noise=0.1,
                outputs=OUTPUTS,
                rollout="propagated",
            ),
        ),
    )
    td = env.rollout(30, break_when_any_done=False)
    assert torch.isfinite(td["next", "agents", "observation"][..., 1:]).all()
    assert torch.isfinite(td["next", "agents", "belief_var"]).all()
    assert env.transform[1].statistics()["agents"]["skipped_non_finite"] > 0


def test_invalid_rollout_is_a_clear_error():
    with pytest.raises(ValueError, match="rollout must be"):
        BeliefFilter(LAYOUT, ZeroOrderHold(), process_noise=0.1, rollout="fast")


# ----------------------------------------------------------------------------- the GRU, VMAS
def truth_policy() -> TensorDictModule:
    """The balance heuristic acting on the true observation: method-independent trajectories."""
    heuristic = VmasHeuristicPolicy("balance")
    return TensorDictModule(
        lambda obs: heuristic.heuristic.compute_action(obs.reshape(-1, obs.shape[-1]), 1.0).reshape(
            *obs.shape[:-1], 2
        ),
        in_keys=[("agents", "true_observation")],
        out_keys=[("agents", "action")],
    )


def balance_rmse(rollout: str | None, delay, num_envs: int = 16, steps: int = 80):
    """RMSE vs truth of the GRU filter (``rollout=None``: the stale channel output) on a delay-free
    heuristic rollout of VMAS balance; also the filter, its model-call trace and the env."""
    from torchrl_delay.world_model import load_world_model

    layout = get_layout("vmas/balance")
    transforms = [DelayChannel(layout, delay, max_delay=12, seed=0)]
    filt, trace = None, []
    if rollout is not None:
        model = load_world_model(BALANCE_MODEL, task="vmas/balance")
        filt = BeliefFilter(layout, model, rollout=rollout)
        filt.trace_model_batches = trace
        transforms.append(filt)
    env = SeededTransformedEnv(
        make_env("vmas/balance", num_envs=num_envs, seed=0, max_steps=steps), Compose(*transforms)
    )
    env.set_seed(0)
    with torch.no_grad():
        td = env.rollout(steps, truth_policy(), break_when_any_done=False)
    g = layout["agents"]
    live = first_episode_mask(td)
    est = g.to_absolute(td["next", "agents", "observation"])
    truth = g.to_absolute(td["next", "agents", "true_observation"])
    err = (g.wrap_difference(est - truth) ** 2)[live]
    return err.mean().sqrt().item(), filt, trace, env


@pytest.mark.skipif(not BALANCE_MODEL.exists(), reason="no shipped world model")
def test_gru_propagated_is_close_to_exact_and_costs_one_step_per_stream():
    torch.set_num_threads(1)
    stale, _, _, _ = balance_rmse(None, FixedDelay(6))
    exact, _, _, _ = balance_rmse("exact", FixedDelay(6))
    prop, filt, trace, env = balance_rmse("propagated", FixedDelay(6))
    # Measured (16 envs x 80 steps, fixed delay 6, the default R of a noise-free channel): stale
    # 0.0384, exact 0.0177, propagated 0.0312 (+77 %: a correction reaches neither the GRU's hidden
    # state nor its frozen increments; with R = 0.4 Q: exact 0.0179, propagated 0.0279). The
    # bounds pin that gap with some room, and that propagated still beats the stale view.
    assert exact < prop <= 2.0 * exact, (prop, exact)
    assert prop < 0.87 * stale, (prop, stale)
    s = filt.statistics()["agents"]
    assert s["model_steps"] == s["stream_steps"], "one GRU step per stream per control step"
    assert s["propagated_steps"] > 0
    streams = 16 * 3 * 2
    assert set(trace) == {streams}, "every model call is one batched step over all streams"
    check_env_specs(env)
