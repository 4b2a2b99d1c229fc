"""Fast paths of issue 7 against plain references, and a non-timed smoke test of the benchmark."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest
import torch
from counting_env import CountingMarlEnv
from test_channel import LAYOUT, ScriptedDelay, ScriptedLoss
from test_filter import OUTPUTS, reference_filter
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import step_mdp

from torchrl_delay.channel import DelayChannel, ObservationNoise, UniformDelay
from torchrl_delay.filtering import BeliefFilter
from torchrl_delay.layouts import Block, GroupLayout, ObservationLayout, Segment
from torchrl_delay.world_model import GRUWorldModel, load_world_model

ROOT = Path(__file__).resolve().parents[1]
G = LAYOUT["agents"]
BLOCK_FEATURES = {0: [0], 1: [1, 2]}


def small_gru(seed: int = 0, layers: int = 2) -> GRUWorldModel:
    torch.manual_seed(seed)
    m = GRUWorldModel(G.block_sizes, hidden_size=8, num_layers=layers)
    with torch.no_grad():
        for p in m.parameters():
            p.mul_(3.0)  # a model that moves, so a wrong hidden state shows
    m.set_normalization(
        torch.full((2, 2), 10.0), torch.full((2, 2), 5.0), torch.zeros(2, 2), torch.ones(2, 2)
    )
    return m.eval()


# ----------------------------------------------------------------------------- GRU fast step
@pytest.mark.parametrize("layers", [1, 3])
def test_fast_gru_step_equals_nn_gru(layers):
    m = GRUWorldModel((6, 3, 4), hidden_size=16, num_layers=layers)
    m.set_normalization(
        torch.randn(3, 6), torch.rand(3, 6) + 0.5, torch.randn(3, 6), torch.rand(3, 6)
    )
    x = torch.randn(11, 6) * m.valid[torch.arange(11) % 3]
    h, block = torch.randn(11, m.hidden_dim), torch.arange(11) % 3
    with torch.enable_grad():
        ref = m.step(x, h, block)  # nn.GRU path
    with torch.inference_mode():
        fast = m.step(x, h, block)
    for r, f in zip(ref, fast):
        torch.testing.assert_close(f, r.detach(), rtol=1e-5, atol=1e-5)
    # the cached weight tables follow in-place changes of the parameters and buffers
    with torch.no_grad():
        m.gru.weight_hh_l0.add_(0.5)
        m.x_mean.add_(1.0)
    with torch.enable_grad():
        ref = m.step(x, h, block)
    with torch.no_grad():
        fast = m.step(x, h, block)
    torch.testing.assert_close(fast[0], ref[0].detach(), rtol=1e-5, atol=1e-5)


def test_shipped_checkpoint_predictions_unchanged():
    m = load_world_model(ROOT / "artifacts/world_models/vmas_balance.pt", task="vmas/balance")
    g = torch.Generator().manual_seed(0)
    x = torch.randn(64, m.d, generator=g)
    h = torch.randn(64, m.hidden_dim, generator=g)
    block = torch.arange(64) % m.k
    with torch.enable_grad():
        ref = m.step(x, h, block)
    with torch.inference_mode():
        fast = m.step(x, h, block)
    for r, f in zip(ref, fast):
        torch.testing.assert_close(f, r.detach(), rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------- cached walk
def gru_env(delays, losses, max_delay, model, fifo=True, batch=3, mode="kalman"):
    channel = DelayChannel(
        LAYOUT, ScriptedDelay(delays), ScriptedLoss(losses), max_delay=max_delay, fifo=fifo
    )
    base = CountingMarlEnv(batch=batch, n_agents=2, obs_dim=4, done_prob=0.05, seed=1)
    base.offset = torch.tensor([[0.0, 1.0, 2.0, 3.0], [0.5, -1.0, 0.0, 4.0]])
    filt = BeliefFilter(
        LAYOUT, model, outputs=OUTPUTS, process_noise=0.05, measurement_ratio=0.4, mode=mode
    )
    return TransformedEnv(base, Compose(ObservationNoise(LAYOUT, 0.3, seed=1), channel, filt))


@pytest.mark.parametrize("fifo,mode", [(True, "kalman"), (False, "kalman"), (True, "standalone")])
def test_cached_walk_with_gru_equals_per_stream_reference(fifo, mode):
    """Random delays, bursts, loss, an outage and partial resets; a recurrent model (the cached
    predictions and per-stream walk must hand every step the right hidden state)."""
    g = torch.Generator().manual_seed(5)
    T, B, max_delay = 36, 3, 5
    delays = torch.randint(0, max_delay + 1, (T, B, 2, 2), generator=g)
    burst = torch.rand(T, B, 1, 1, generator=g) < 0.2
    delays = torch.where(burst, torch.full_like(delays, max_delay), delays)
    losses = torch.rand(T, B, 2, 2, generator=g) < 0.2
    losses[10:19, 1] = True
    model = small_gru()
    env = gru_env(delays, losses, max_delay, model, fifo=fifo, batch=B, mode=mode)
    td = env.rollout(T, break_when_any_done=False)
    assert td["next", "done"].any()
    pk = td["next", "agents", "packets"]
    M = pk["mask"].shape[-2]
    est = G.to_absolute(td["next", "agents", "observation"])
    q = torch.full((2,), 0.05)
    r, cap = 0.4 * q, 100.0 * q
    for b in range(B):
        for a in range(2):
            for k in (0, 1):
                feats = BLOCK_FEATURES[k]
                d = len(feats)  # the stream is padded to D = 2
                received: dict[int, torch.Tensor] = {}
                for i in range(T):
                    if i == 0 or bool(td["next", "done"][b, i - 1]):
                        received = {0: td["agents", "packets"][b, i, a]["value"][M - 1, feats]}
                    t = int(td["next", "agents", "step"][b, i, a, 0])
                    for m in range(M):
                        if pk["mask"][b, i, a, m, k]:
                            received[t - (M - 1) + m] = pk["value"][b, i, a, m, feats]
                    # padded model input: the stream's D = 2 features, zeros on padding
                    full = {s: torch.cat([v, v.new_zeros(2 - d)]) for s, v in received.items()}
                    with torch.enable_grad():  # the reference runs nn.GRU, not the fast step
                        # the filter's Q is 0.05 on the padding too (a float process_noise)
                        x, _ = reference_filter(full, t, model, k, q, r, cap, mode)
                    torch.testing.assert_close(
                        est[b, i, a, feats], x[:d].detach(), rtol=1e-4, atol=1e-4
                    )


def test_model_steps_per_stream_fixed_delay_and_outage():
    """Fixed delay d: d model steps per stream per control step (the cached prediction saves the
    (d+1)-th); no packet at all: one step (the roll-out is extended, not re-rolled)."""
    T, B, d = 20, 2, 4
    delays = torch.full((T, B, 2, 2), d)
    model = small_gru()
    env = gru_env(delays, torch.zeros(T, B, 2, 2, dtype=torch.bool), d, model, batch=B)
    env.base_env.done_prob = 0.0
    td = env.rollout(d + 2, break_when_any_done=False)  # past the start (stamps <= 0 not walked)
    st = env.transform[-1]._state["agents"]
    m0, s0 = st.model_steps, st.stream_steps
    env.rollout(6, auto_reset=False, tensordict=step_mdp(td[:, -1]), break_when_any_done=False)
    assert (st.model_steps - m0) / (st.stream_steps - s0) == d
    lossy = gru_env(delays, torch.ones(T, B, 2, 2, dtype=torch.bool), d, model, batch=B)
    lossy.base_env.done_prob = 0.0
    lossy.rollout(10, break_when_any_done=False)
    st = lossy.transform[-1]._state["agents"]
    assert st.model_steps == st.stream_steps  # one step per stream per control step


# ----------------------------------------------------------------------------- channel fast path
EQUAL = ObservationLayout(
    "counting_equal",
    (
        GroupLayout(
            group="agents",
            obs_dim=5,
            n_agents=2,
            blocks=(
                Block("a", (Segment(1, 1), Segment(2, 1)), source="entity:a"),
                Block("b", (Segment(3, 1, anchor=0), Segment(4, 1)), source="agent:other"),
            ),
        ),
    ),
)


@pytest.mark.parametrize("fifo", [True, False])
def test_sparse_packet_window_equals_dense_definition(fifo):
    """Equal block sizes take the sparse fill: every slot is the block at its stamp, or zeros."""
    g = EQUAL["agents"]
    base = CountingMarlEnv(batch=3, n_agents=2, obs_dim=5, done_prob=0.1, seed=3)
    base.offset = torch.randn(2, 5)
    env = TransformedEnv(
        base, DelayChannel(EQUAL, UniformDelay(0, 4), max_delay=6, fifo=fifo, seed=0)
    )
    td = env.rollout(40, break_when_any_done=False)
    pk = td["next", "agents", "packets"]
    M = pk["mask"].shape[-2]
    t = td["next", "agents", "step"][..., 0]  # [B, T, A]
    stamps = t.unsqueeze(-1) - (M - 1) + torch.arange(M)  # [B, T, A, M]
    obs_at = stamps.unsqueeze(-1).float() + base.offset.view(1, 1, 2, 1, 5)  # counting env
    expected = g.to_absolute(obs_at)  # [B, T, A, M, C]
    mask = pk["mask"].index_select(-1, g.comm_block)
    expected = torch.where(mask, expected, torch.zeros_like(expected))
    assert pk["mask"].any()
    torch.testing.assert_close(pk["value"], expected)


# ----------------------------------------------------------------------------- benchmark smoke
def test_benchmark_functions_run_untimed(tmp_path):
    spec = importlib.util.spec_from_file_location(
        "execution_cost", ROOT / "benchmarks/execution_cost.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    with torch.inference_mode():
        row = mod.balance_case(2, steps=2, repeats=1, device="cpu")
        assert row["gru_steps_per_stream"] > 0 and row["gru_floor_ms"] > 0
        assert "noop_transform_overhead_pct" in row
        sp = mod.steps_per_stream(2, steps=3, device="cpu")
        assert set(sp) == {"fixed 6", "uniform [3, 9]", "uniform [3, 9] + 30 % loss"}
        authors = mod.AuthorsStyleFilter(3, 4, hidden=8, layers=2, delay=2)
        assert len(authors.step([torch.zeros(4)] * 3)) == 3
        a = mod.mpe_case(3, hidden=8, layers=2, steps=2, repeats=1, device="cpu")
        # exact: 3 GRU steps per stream at delay 3, propagated: 1; the floors replay them
        assert a["model_steps_per_stream"] == 3.0 and a["prop_model_steps_per_stream"] == 1.0
        keys = (
            "gru_floor_ms",
            "gru_prop_floor_ms",
            "bound_authors_over_ours",
            "bound_authors_over_prop",
        )
        assert all(math.isfinite(a[k]) for k in keys)  # values are timings: not asserted
        f = mod.mpe_case(
            2, hidden=8, layers=1, steps=2, repeats=1, device="cpu", task=mod.TAG, joint=True
        )
        # a joint stream per predator: 2 GRU steps per stream at delay 2, on 3 streams
        assert f["model_steps_per_stream"] == 2.0 and f["task"] == mod.TAG and f["joint"]
        e = mod.task_runtime(ROOT / "configs/paper/vmas_balance.yaml", 2, 1, "cpu")
        assert (e["task"], e["streams"], e["gru"]) == ("vmas/balance", 6, "1 x 64")
        # a config of your own env (task: null, env, layout), as the pretrained-prey runs are
        own = ROOT / "configs/paper/mpe_simple_tag_v3_pretrained_prey_qmix_rnn.yaml"
        assert mod.task_runtime(own, 2, 1, "cpu")["streams"] == 18
    text = mod.markdown(
        {
            "machine": mod.machine(),
            "a": a,
            "e": [e],
            "f": [f],
            "b": {"rows": [row], "steps_envs": 2, "steps_per_stream": sp},
        }
    )
    assert (
        "VMAS balance" in text and "GRU floor" in text and "| vmas/balance | 6 | 1 x 64 |" in text
    )
    assert "| joint | 1 x 8 | 2 |" in text  # the reference's shapes (part f)
