"""The filter's measurement noise R: from the channel's observation noise, a floor, or given."""

from __future__ import annotations

import pytest
import torch
from test_channel import LAYOUT
from test_filter import filtered_env, rollout
from torchrl.envs import Compose

from torchrl_delay.channel import DelayChannel, FixedDelay, ObservationNoise, UniformDelay
from torchrl_delay.envs import make_env
from torchrl_delay.filtering import BeliefFilter, DampedKinematic, ZeroOrderHold
from torchrl_delay.filtering.noise import MEASUREMENT_FLOOR
from torchrl_delay.layouts import get_layout
from torchrl_delay.seeding import SeededTransformedEnv

G = LAYOUT["agents"]


def test_a_noise_free_channel_gets_the_floor():
    env = filtered_env(DelayChannel(LAYOUT, FixedDelay(2)), ZeroOrderHold(), process_noise=0.2)
    env.reset()
    R = env.transform[-1].measurement_noise_of(G)
    torch.testing.assert_close(R, torch.full_like(R, MEASUREMENT_FLOOR * 0.2))


@pytest.mark.parametrize("apply_to", ["blocks", "all"])
def test_r_is_the_variance_of_the_packet_error_the_channel_makes(apply_to):
    """R equals the empirical variance of (packet - true value) in the filter's absolute
    coordinates, measured on the channel's own packets; relative features carry the noise of the
    receiver's own position too when that is noisy (``apply_to="all"``)."""
    layout = get_layout("vmas/balance")
    g = layout["agents"]
    scale = torch.linspace(0.5, 2.0, g.obs_dim)
    noise = ObservationNoise(layout, 0.3, scale=scale, apply_to=apply_to, seed=1)
    filt = BeliefFilter(layout, ZeroOrderHold(), process_noise=1e-4)
    env = SeededTransformedEnv(
        make_env("vmas/balance", num_envs=64, seed=0),
        Compose(noise, DelayChannel(layout, FixedDelay(0)), filt),
    )
    env.set_seed(0)
    td = env.rollout(30, break_when_any_done=False)
    # the packet of the current stamp (delay 0) against the truth, both absolute
    pk = td["next", "agents", "packets", "value"][..., -1, :]  # [N, T, A, C]
    truth = g.to_absolute(td["next", "agents", "true_observation"])
    empirical = (pk - truth).reshape(-1, g.comm_dim).var(0)
    R = filt.measurement_noise_of(g)
    expected = filt._streams["agents"].to_comm(R.unsqueeze(0)).squeeze(0)  # [C]
    torch.testing.assert_close(empirical, expected, rtol=0.08, atol=1e-4)
    relative = g.comm_anchor >= 0
    assert relative.any()
    own = noise.variance("agents")[g.comm_anchor.clamp_min(0)]
    if apply_to == "all":  # the anchor's noise is part of R
        assert (expected[relative] > noise.variance("agents")[g.comm_index][relative]).all()
        assert (own[relative] > 0).all()


def test_given_r_ratio_and_bad_values():
    channel = DelayChannel(LAYOUT, FixedDelay(1))
    env = filtered_env(channel, ZeroOrderHold(), process_noise=0.1, measurement_noise=0.05)
    env.reset()
    R = env.transform[-1].measurement_noise_of(G)
    assert R[1].tolist() == pytest.approx([0.05, 0.05])
    env = filtered_env(
        DelayChannel(LAYOUT, FixedDelay(1)),
        ZeroOrderHold(),
        process_noise=0.1,
        measurement_ratio=0.4,
    )
    env.reset()
    assert env.transform[-1].measurement_noise_of(G)[1].tolist() == pytest.approx([0.04, 0.04])
    with pytest.raises(ValueError, match="not both"):
        BeliefFilter(
            LAYOUT, ZeroOrderHold(), process_noise=0.1, measurement_noise=0.1, measurement_ratio=0.4
        )
    with pytest.raises(ValueError, match="measurement_noise must be 'channel'"):
        BeliefFilter(LAYOUT, ZeroOrderHold(), process_noise=0.1, measurement_noise="chanel")
    with pytest.raises(KeyError, match="No measurement noise for groups"):
        BeliefFilter(LAYOUT, ZeroOrderHold(), process_noise=0.1, measurement_noise={"other": 1.0})
    env = filtered_env(
        DelayChannel(LAYOUT, FixedDelay(1)),
        ZeroOrderHold(),
        process_noise=0.1,
        measurement_noise=float("nan"),
    )
    with pytest.raises(ValueError, match="must be finite"):
        env.reset()
    with pytest.raises(ValueError, match="process_noise_scale"):
        BeliefFilter(LAYOUT, ZeroOrderHold(), process_noise=0.1, process_noise_scale=-1.0)


def test_exact_packets_make_the_kalman_update_the_standalone_reset():
    """On a noise-free channel the default R takes each packet (within the floor's 0.1 %), so
    GRU-Kalman cannot fall behind the GRU alone there; with R = 0.4 Q it keeps part of the
    prediction."""

    def estimates(**filt):
        channel = DelayChannel(LAYOUT, UniformDelay(0, 4), max_delay=4, seed=5)
        env = filtered_env(channel, DampedKinematic(0.5), batch=4, process_noise=0.3, **filt)
        env.set_seed(0)
        return G.to_absolute(rollout(env, 30)["next", "agents", "observation"])

    standalone = estimates(mode="standalone", measurement_ratio=0.0)
    default = estimates()
    ratio = estimates(measurement_ratio=0.4)
    gap_ratio = (ratio - standalone).abs().max()
    assert gap_ratio > 0.3  # the state moves by 1-3 per step
    assert (default - standalone).abs().max() < 0.01 * gap_ratio


def test_with_noise_the_channels_r_averages_the_packets():
    """A constant state seen through noisy packets, with its exact model (hold) and a tiny Q: the
    Kalman estimate with the channel's R averages the packets and ends much closer to the truth
    than the packets themselves (the standalone reset)."""

    def error(**filt):
        env = filtered_env(
            DelayChannel(LAYOUT, FixedDelay(2), seed=1),
            ZeroOrderHold(),
            batch=8,
            noise=0.5,
            seed=2,
            signal=lambda t: 0.0 * t,
            process_noise=1e-6,
            **filt,
        )
        env.set_seed(0)
        err = rollout(env, 40)["next", "agents", "belief_error"][:, 10:]
        return err.pow(2).mean().sqrt().item()

    kalman, standalone = error(), error(mode="standalone")
    assert kalman < 0.4 * standalone, (kalman, standalone)
