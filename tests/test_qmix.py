"""QMIX: a tiny run end to end (+ resume), checkpoints, valid actions, the loss learns, wrong task."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_delay.config import ConfigError, load_config
from torchrl_delay.envs import make_env
from torchrl_delay.policies import PolicyCheckpointError, load_policy, read_meta, save_policy
from torchrl_delay.policies.qmix import (
    QMIXConfig,
    build_actor,
    build_exploration_policy,
    epsilon_at,
    make_loss_module,
    qmix_update,
    team_transitions,
    train_qmix,
)

TASK = "mpe/simple_spread_v3"
GROUP = "agent"
OBS, ACTION = (GROUP, "observation"), (GROUP, "action")
TINY = {
    "task": TASK,
    "name": "tiny_qmix",
    "num_envs": 4,
    "total_frames": 200,  # 2 iterations of 4 envs x 25 steps
    "env": {"max_steps": 25},
    "buffer_episodes": 64,
    "batch_episodes": 4,
    "updates_per_batch": 2,
    "learning_starts_episodes": 4,
    "eps_anneal_frames": 400,
    "target_update_interval": 2,
    "eval_every": 1,
    "eval_episodes": 4,
    "final_eval_episodes": 6,
    "agent": {"num_cells": [16]},
    "mixer": {"embed_dim": 8},
}


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """Two iterations of QMIX, then a resume for a third one."""
    out = tmp_path_factory.mktemp("qmix")
    first = train_qmix(TINY, out, verbose=False)
    second = train_qmix({**TINY, "total_frames": 300}, out, resume=True, verbose=False)
    return out, first, second


def _greedy(policy, td):
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        return policy(td.clone())[ACTION]


def test_tiny_run_ships_a_policy_that_loads_and_acts(tiny_run):
    out, first, second = tiny_run
    assert first["iterations"] == 2 and first["frames"] == 200 and first["updates"] == 4
    assert second["iterations"] == 3 and second["frames"] == 300  # resumed, not restarted
    for suffix in (".pt", ".json", "_curve.csv", "_curve.png", "_train_state.pt"):
        assert (out / f"tiny_qmix{suffix}").exists(), suffix
    assert (out / "tiny_qmix_logs" / "scalars" / "train_episode_reward.csv").exists()
    meta = read_meta(out / "tiny_qmix.json")
    for key in ("task", "algorithm", "config", "frames", "wall_time_s", "git_commit"):
        assert key in meta, key
    assert meta["task"] == TASK and meta["algorithm"] == "qmix" and meta["group"] == GROUP
    assert meta["eval_episodes"] == 6 and meta["eval_kind"].startswith("final")
    assert meta["dims"] == {GROUP: {"n_agents": 3, "obs_dim": 18, "action_dim": 5}}
    assert meta["eval_return_mean_rdc_scale"] == pytest.approx(3 * meta["eval_return_mean"])
    assert isinstance(torch.load(out / "tiny_qmix.pt", weights_only=True), dict)

    policy = load_policy(out / "tiny_qmix.pt", task=TASK)
    assert list(policy.in_keys) == [OBS]
    env = make_env(TASK, num_envs=4, seed=1, max_steps=25)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(25, policy, break_when_any_done=False)
    action = td[ACTION]
    assert action.shape == (4, 25, 3) and action.dtype == torch.int64
    spec = env.full_action_spec[ACTION]
    assert spec.is_in(td[:, 0][ACTION])  # valid categorical indices of the env's spec
    assert int(action.min()) >= 0 and int(action.max()) < 5


def test_round_trip_gives_identical_greedy_actions(tmp_path):
    torch.manual_seed(0)
    env = make_env(TASK, num_envs=6, seed=3, max_steps=25)
    actor = build_actor(TINY, env)
    save_policy(actor, tmp_path / "rt", {"task": TASK, "algorithm": "qmix", "config": TINY})
    loaded = load_policy(tmp_path / "rt.json", env=env)
    td = env.rollout(5, actor, break_when_any_done=False)[:, -1]  # not just reset states
    a0 = _greedy(actor, td)
    assert torch.equal(a0, _greedy(loaded, td))
    assert torch.equal(a0, _greedy(loaded, td))  # deterministic across calls
    # The greedy action is the argmax of the Q values the policy writes.
    out = loaded(td.clone())
    assert torch.equal(out[ACTION], out[GROUP, "action_value"].argmax(-1))


def test_exploration_follows_epsilon():
    config = load_config(QMIXConfig, TINY)
    env = make_env(TASK, num_envs=64, seed=0, max_steps=25)
    actor = build_actor(config, env)
    policy, egreedy = build_exploration_policy(config, env, actor)
    td = env.reset()
    greedy = _greedy(actor, td)
    egreedy.eps.fill_(0.0)
    with set_exploration_type(ExplorationType.RANDOM):
        assert torch.equal(policy(td.clone())[ACTION], greedy)
        egreedy.eps.fill_(1.0)
        explored = policy(td.clone())[ACTION]
    assert (explored != greedy).float().mean() > 0.5  # uniform: 80 % differ in expectation
    assert epsilon_at(config, 0) == 1.0
    assert epsilon_at(config, 10**9) == pytest.approx(config.eps_end)


def test_the_loss_learns_the_action_that_pays():
    """Team reward 1 when agent 0 takes action 2, episodes ending at every step: a bandit.

    The target is then the reward itself, so the mixed Q must fit it and agent 0's greedy action must
    become 2; wrong action indexing, reward key or done handling breaks this.
    """
    torch.manual_seed(0)
    config = load_config(QMIXConfig, {**TINY, "lr": 3e-3, "agent": {"num_cells": [32]}})
    env = make_env(TASK, num_envs=16, seed=0, max_steps=25)
    loss = make_loss_module(config, env)
    collector = Collector(
        env, None, frames_per_batch=400, total_frames=400, auto_register_policy_transforms=False
    )
    batch = next(iter(collector))
    collector.shutdown()
    pays = (batch[ACTION][..., 0] == 2).float().unsqueeze(-1)  # [16, 25, 1]
    batch.set(("next", GROUP, "reward"), pays.unsqueeze(-2).expand(16, 25, 3, 1).clone())
    ones = torch.ones(16, 25, 1, dtype=torch.bool)
    batch.set(("next", "done"), ones)
    batch.set(("next", "terminated"), ones)
    rb = ReplayBuffer(storage=LazyTensorStorage(16), batch_size=16)
    rb.extend(team_transitions(batch, GROUP))
    assert torch.equal(rb[:]["next", "reward"], pays)
    optim = torch.optim.Adam(loss.parameters(), lr=config.lr)
    first = qmix_update(loss, optim, rb, 1, 10.0)["loss"]
    qmix_update(loss, optim, rb, 300, 10.0)
    last = qmix_update(loss, optim, rb, 5, 10.0)["loss"]
    assert last < 0.2 * first
    greedy = _greedy(loss.local_value_network, batch.reshape(-1))
    assert (greedy[:, 0] == 2).float().mean() > 0.9


def test_checkpoint_for_another_task_raises(tiny_run):
    out = tiny_run[0]
    with pytest.raises(PolicyCheckpointError, match=r"not 'mpe/simple_tag_v3'"):
        load_policy(out / "tiny_qmix.pt", task="mpe/simple_tag_v3")
    tag = make_env("mpe/simple_tag_v3", num_envs=2, seed=0, max_steps=5)
    with pytest.raises(PolicyCheckpointError):
        load_policy(out / "tiny_qmix.pt", env=tag)


def test_config_validation():
    with pytest.raises(ConfigError, match="unknown key 'epochs'"):
        load_config(QMIXConfig, {**TINY, "epochs": 3})
    with pytest.raises(ConfigError, match="value_estimator: must be one of"):
        load_config(QMIXConfig, {**TINY, "value_estimator": "gae"})
    with pytest.raises(ConfigError, match="QMIX acts for one group"):
        load_config(QMIXConfig, {**TINY, "task": "mamujoco/Reacher-2x1"})
    with pytest.raises(ConfigError, match=r"target_tau must be in \(0, 1\]"):
        load_config(QMIXConfig, {**TINY, "target_tau": 0.0})
    with pytest.raises(ConfigError, match="must be a finite number"):
        load_config(QMIXConfig, {**TINY, "gamma": float("nan")})
    defaults = load_config(QMIXConfig, {"task": TASK, "env": {"max_steps": 25}})
    assert defaults.name == "qmix_mpe_simple_spread_v3" and defaults.group == GROUP


def test_tag_policy_acts_for_the_adversaries_only(tmp_path):
    """Tag exposes only the adversary group (the prey is scripted inside the env)."""
    tag = "mpe/simple_tag_v3"
    config = {**TINY, "task": tag, "group": "adversary", "name": "tiny_tag"}
    summary = train_qmix({**config, "total_frames": 100}, tmp_path, verbose=False)
    assert summary["frames"] == 100
    meta = read_meta(tmp_path / "tiny_tag.json")
    assert meta["dims"] == {"adversary": {"n_agents": 3, "obs_dim": 16, "action_dim": 5}}
    policy = load_policy(tmp_path / "tiny_tag.pt", task=tag)
    env = make_env(tag, num_envs=3, seed=2, max_steps=25)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(25, policy, break_when_any_done=False)
    assert td["adversary", "action"].shape == (3, 25, 3)
    assert env.full_action_spec["adversary", "action"].is_in(td[:, 0]["adversary", "action"])


def test_potential_shaping_adds_gamma_phi_next_minus_phi():
    from torchrl_delay.policies.qmix import distance_potential

    env = make_env("mpe/simple_tag_v3", num_envs=3, seed=0, max_steps=6)
    batch = env.rollout(6, break_when_any_done=False)
    phi = distance_potential("mpe/simple_tag_v3", "adversary", "prey_pos", 0.5)
    plain = team_transitions(batch, "adversary", 0.1)
    shaped = team_transitions(batch, "adversary", 0.1, phi, gamma=0.9)
    obs, nxt = batch["adversary", "observation"], batch["next", "adversary", "observation"]
    dist = obs[..., 12:14].norm(dim=-1).mean(-1, keepdim=True)
    dist_next = nxt[..., 12:14].norm(dim=-1).mean(-1, keepdim=True)
    expected = plain["next", "reward"] + 0.9 * (-0.5 * dist_next) - (-0.5 * dist)
    torch.testing.assert_close(shaped["next", "reward"], expected)
    with pytest.raises(ValueError, match="not in"):
        distance_potential("mpe/simple_tag_v3", "adversary", "prey", 0.5)


def test_two_layer_hypernetworks_are_pymarls_and_mix_monotonically():
    """``mixer.hypernet_layers: 2``: |W1(s)| and |w2(s)| from a ReLU hidden layer of
    ``hypernet_embed`` units (pymarl's mixer); the mixed value never decreases in any agent's Q."""
    from torchrl_delay.policies.qmix import HyperQMixer

    config = {**TINY, "mixer": {"embed_dim": 8, "hypernet_layers": 2, "hypernet_embed": 12}}
    env = make_env(TASK, num_envs=2, seed=0, max_steps=5)
    mixer = make_loss_module(config, env).mixer_network.module
    assert isinstance(mixer, HyperQMixer)
    assert [m.out_features for m in mixer.hyper_w_1 if isinstance(m, torch.nn.Linear)] == [12, 24]
    assert [m.out_features for m in mixer.hyper_w_final if isinstance(m, torch.nn.Linear)] == [
        12,
        8,
    ]
    torch.manual_seed(0)
    state = 3.0 * torch.randn(64, 3, 18)
    q = torch.randn(64, 3, 1, requires_grad=True)
    mixer(q, state).sum().backward()
    assert (q.grad >= 0).all()  # monotonic in every agent's value
    plain = make_loss_module(TINY, env).mixer_network.module
    assert type(plain).__name__ == "QMixer" and isinstance(plain.hyper_w_1, torch.nn.Linear)


def test_reward_standardisation_is_a_running_mean_and_std(tmp_path):
    """``standardise_rewards``: the loss sees (r - running mean) / running std, the statistics
    accumulated over every sampled batch (pymarl's RunningMeanStd), and they resume."""
    from torchrl_delay.policies.qmix import RewardStandardiser

    torch.manual_seed(0)
    norm = RewardStandardiser()
    batches = [2.0 * torch.randn(8, 25, 1) - 3.0 for _ in range(4)]
    outs = [norm(b) for b in batches]
    seen = torch.cat([b.reshape(-1) for b in batches]).double()
    assert float(norm.mean) == pytest.approx(float(seen.mean()), rel=1e-3)
    assert float(norm.var) == pytest.approx(float(seen.var(unbiased=False)), rel=1e-3)
    expected = (batches[-1] - norm.mean) / norm.var.sqrt()
    torch.testing.assert_close(outs[-1], expected.float())
    config = {**TINY, "name": "tiny_std", "standardise_rewards": True}
    train_qmix(config, tmp_path, verbose=False)
    state = torch.load(tmp_path / "tiny_std_train_state.pt", weights_only=False)
    stats = state["algorithm"]["reward_norm"]
    assert float(stats["count"]) > 100  # updated with the sampled batches: 4 updates x 4 x 25


def test_td_lambda_target_is_pymarls_lambda_return():
    """The loss's TD(λ) target: G_t = r_t + γ((1 - λ) V_{t+1} + λ G_{t+1}), cut where an episode ends
    (one-step bootstrap at a time limit, no bootstrap where terminated): pymarl's
    ``build_td_lambda_targets``."""
    torch.manual_seed(0)
    env = make_env(TASK, num_envs=2, seed=0, max_steps=25)
    loss = make_loss_module({**TINY, "gamma": 0.9, "lmbda": 0.6}, env)
    b, t, g, lam = 4, 25, 0.9, 0.6
    reward, value = torch.randn(b, t, 1), torch.randn(b, t, 1)
    done = torch.zeros(b, t, 1, dtype=torch.bool)
    done[:, -1] = True
    done[1, 10] = True  # a row spanning two episodes
    terminated = torch.zeros_like(done)
    terminated[2, -1] = True
    td = TensorDict({"next": {"reward": reward, "done": done, "terminated": terminated}}, [b, t])
    target = loss.value_estimator.value_estimate(td, next_value=value)
    expected = torch.zeros(b, t, 1)
    for row in range(b):
        for step in reversed(range(t)):
            boot = 0.0 if terminated[row, step] else value[row, step]
            if done[row, step]:
                expected[row, step] = reward[row, step] + g * boot
            else:
                mix = (1 - lam) * boot + lam * expected[row, step + 1]
                expected[row, step] = reward[row, step] + g * mix
    torch.testing.assert_close(target, expected)


def test_time_limit_ends_the_value_when_not_bootstrapped():
    """``bootstrap_time_limit: false`` stores ``terminated = done`` (pymarl/RDC's MPE runner), so the
    TD target stops at the 25-step limit; the default keeps MPE's ``terminated`` (always false)."""
    env = make_env(TASK, num_envs=2, seed=0, max_steps=5)
    batch = env.rollout(10, break_when_any_done=False)
    done = batch["next", "done"]
    assert done.any() and not batch["next", "terminated"].any()  # MPE: truncation only
    assert not team_transitions(batch, GROUP)["next", "terminated"].any()
    cut = team_transitions(batch, GROUP, bootstrap_time_limit=False)
    assert torch.equal(cut["next", "terminated"], done)
    assert not batch["next", "terminated"].any()  # the collected batch is left as it is
