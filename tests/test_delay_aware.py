"""Delay-aware training (DR, DR + H, DR + H + KD): inputs, trainers, checkpoints, the runner."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torchrl.envs import Compose
from torchrl.envs.utils import check_env_specs

from torchrl_delay.channel import DelayChannel, FixedDelay
from torchrl_delay.config import ConfigError, load_config
from torchrl_delay.envs import make_env
from torchrl_delay.experiments import ExperimentConfig, run_experiment
from torchrl_delay.layouts import get_layout
from torchrl_delay.policies import (
    DelayTrainingConfig,
    PolicyCheckpointError,
    QMIXConfig,
    load_policy,
    policy_input_transforms,
    train_mappo,
    train_qmix,
)
from torchrl_delay.policies.delay_aware import input_transforms, load_teacher, training_transforms
from torchrl_delay.seeding import SeededTransformedEnv

ROOT = Path(__file__).resolve().parents[1]
SPREAD = "mpe/simple_spread_v3"
SPREAD_TEACHER = str(ROOT / "artifacts/policies/qmix_mpe_simple_spread_v3.pt")
BALANCE_TEACHER = str(ROOT / "artifacts/policies/mappo_vmas_balance.pt")


def _env(task, transforms, num_envs=3, max_steps=25, seed=0):
    env = SeededTransformedEnv(
        make_env(task, num_envs=num_envs, seed=seed, max_steps=max_steps), Compose(*transforms)
    )
    env.set_seed(seed)
    return env


def test_history_and_ages_equal_a_per_step_reference():
    """The input is cat(ages / delay[1], the last k delayed views), the reset view repeated at the
    start of each episode; checked against a rollout of the same channel without the inputs."""
    layout = get_layout(SPREAD)
    cfg = DelayTrainingConfig(delay=[0, 4], history=4, ages=True)
    k, scale = 4, 4.0
    max_steps = 7  # episodes end inside the rollout: the history restarts at the reset
    ref_env = _env(SPREAD, [DelayChannel(layout, FixedDelay(3), emit_packets=False)], 2, max_steps)
    env = _env(
        SPREAD,
        [
            DelayChannel(layout, FixedDelay(3), emit_packets=False),
            *input_transforms(cfg, SPREAD, ["agent"]),
        ],
        2,
        max_steps,
    )
    assert env.observation_spec["agent", "observation"].shape[-1] == 18 * k + 5

    def policy(td):  # the same actions in both rollouts: move each agent in turn
        step = int(td["agent", "step"][0, 0]) if ("agent", "step") in td.keys(True) else 0
        return td.set(("agent", "action"), torch.full((2, 3), 1 + step % 4))

    ref = ref_env.rollout(17, policy, break_when_any_done=False)
    got = env.rollout(17, policy, break_when_any_done=False)
    views, ages = ref["agent", "observation"], ref["agent", "block_age"]
    inputs = got["agent", "observation"]
    assert bool(ref["next", "done"].any())
    # the first step of each episode (root entries: the reset observation starts an episode)
    starts = [0] + [t + 1 for t in range(16) if bool(ref["next", "done"][0, t])]
    for t in range(17):
        start = max(s for s in starts if s <= t)
        idx = [max(start, t - j) for j in range(k - 1, -1, -1)]  # oldest first
        want = torch.cat([ages[:, t].float() / scale, *[views[:, i] for i in idx]], -1)
        torch.testing.assert_close(inputs[:, t], want)
    check_env_specs(env)  # after the rollouts: it steps the env (and its RNG) itself


def test_training_transforms_randomise_the_delay():
    env = _env(SPREAD, training_transforms(DelayTrainingConfig(delay=[2, 5]), SPREAD, ["agent"]))
    td = env.rollout(20)
    ages = td["next", "agent", "block_age"][:, 6:]
    assert ages.min() >= 2 and ages.max() <= 12  # FIFO holds back: ages above 5 are possible
    assert len(ages.unique()) > 2  # random, not a fixed delay


def test_training_transforms_draw_rdc_delays():
    """``draws: rdc`` trains on RDC's draws (one age per receiver and block each step, at most one
    more than the last): ages stay in [low, high] and sit lower than with per-packet uniform draws,
    whose FIFO order holds newer packets behind older ones."""
    means = {}
    for draws in ("uniform", "rdc"):
        cfg = DelayTrainingConfig(delay=[3, 9], draws=draws)
        env = _env(SPREAD, training_transforms(cfg, SPREAD, ["agent"]), num_envs=8)
        ages = env.rollout(24)["next", "agent", "block_age"][:, 10:]  # one episode, past warm-up
        assert ages.min() >= 3 and ages.max() <= 9 and len(ages.unique()) > 2
        means[draws] = ages.float().mean().item()
    assert means["rdc"] < means["uniform"] - 1.0, means


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"delay": [5, 2]}, "0 <= low <= high"),
        ({"draws": "poisson"}, "draws"),
        ({"delay": [1.5, 2]}, "integer"),
        ({"delay": [3]}, r"\[low, high\]"),
        ({"history": 0}, "history"),
        ({"kd_coeff": 0.0}, "kd_coeff"),
        ({"kd_coeff": float("nan")}, "kd_coeff"),
    ],
)
def test_bad_delay_training_is_rejected(kwargs, match):
    with pytest.raises((ValueError, ConfigError), match=match):
        load_config(
            QMIXConfig,
            {"task": SPREAD, "env": {"max_steps": 25}, "delay_training": kwargs},
        )


TINY_QMIX = {
    "task": SPREAD,
    "num_envs": 4,
    "total_frames": 300,
    "env": {"max_steps": 25},
    "learning_starts_episodes": 4,
    "batch_episodes": 4,
    "updates_per_batch": 2,
    "eval_every": 1,
    "eval_episodes": 4,
    "final_eval_episodes": 4,
    "agent": {"num_cells": [128, 128]},
    "mixer": {"embed_dim": 8},
}


def _curve(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def test_qmix_dr_h_kd_trains_ships_and_runs_in_the_runner(tmp_path):
    cfg = {
        **TINY_QMIX,
        "delay_training": {"delay": [0, 6], "history": 3, "ages": True, "teacher": SPREAD_TEACHER},
    }
    summary = train_qmix(cfg, tmp_path, verbose=False)
    rows = _curve(Path(summary["curve"]))
    assert all(float(r["loss_extra"]) > 0 for r in rows if r.get("loss_extra"))
    assert any(r.get("loss_extra") for r in rows)
    policy = load_policy(summary["policy"])
    (spec,) = policy.policy_inputs
    assert (spec.config.history, spec.config.ages, spec.groups) == (3, True, ("agent",))
    assert len(policy_input_transforms(policy, SPREAD)) == 4  # CatFrames, cast, scale, cat
    # the mixer reads the true observations (privileged), the agents their delayed inputs
    from torchrl_delay.policies.qmix import make_loss_module

    env = _env(
        SPREAD,
        training_transforms(
            load_config(DelayTrainingConfig, cfg["delay_training"]), SPREAD, ["agent"]
        ),
    )
    loss = make_loss_module(load_config(QMIXConfig, cfg), env)
    assert ("agent", "true_observation") in loss.mixer_network.in_keys
    # the runner appends the policy's inputs after every method's transforms
    out = run_experiment(
        load_config(
            ExperimentConfig,
            {
                "task": SPREAD,
                "policy": summary["policy"],
                "methods": ["undelayed", "stale", "gru_kalman"],
                "settings": ["fixed:4", "fixed:4+noise:0.1"],
                "seeds": [0],
                "episodes": 3,
                "max_steps": 10,
                "out_dir": str(tmp_path / "run"),
                "progress": False,
            },
        )
    )
    assert len(out) == 5 and all(torch.isfinite(torch.tensor(r["mean_return"])) for r in out)


def test_policy_without_its_inputs_does_not_fit(tmp_path):
    cfg = {**TINY_QMIX, "total_frames": 100, "delay_training": {"history": 2}}
    summary = train_qmix(cfg, tmp_path, verbose=False)
    env = make_env(SPREAD, num_envs=2, seed=0, max_steps=25)
    policy = load_policy(summary["policy"])
    with pytest.raises(RuntimeError):  # 36 inputs expected, 18 given
        policy(env.reset())
    # a plain DR policy reads the delayed view as it is: no input transforms
    plain = train_qmix({**cfg, "name": "plain", "delay_training": {}}, tmp_path, verbose=False)
    assert policy_input_transforms(load_policy(plain["policy"]), SPREAD) == []


def test_mappo_distillation_and_privileged_critic(tmp_path):
    cfg = {
        "task": "vmas/balance",
        "env": {"max_steps": 10},
        "num_envs": 4,
        "frames_per_batch": 40,
        "total_frames": 80,
        "num_epochs": 1,
        "minibatch_size": 20,
        "eval_every": 1,
        "eval_episodes": 2,
        "final_eval_episodes": 2,
        "actor": {"num_cells": [256, 256]},
        "critic": {"num_cells": [8]},
        "delay_training": {"delay": [0, 6], "history": 2, "ages": True, "teacher": BALANCE_TEACHER},
    }
    summary = train_mappo(cfg, tmp_path, verbose=False)
    rows = _curve(Path(summary["curve"]))
    assert all(float(r["loss_extra"]) > 0 for r in rows)
    from torchrl_delay.policies.mappo import MAPPOConfig, build_critic

    conf = load_config(MAPPOConfig, cfg)
    env = _env(
        "vmas/balance", training_transforms(conf.delay_training, "vmas/balance", ["agents"]), 2, 10
    )
    assert build_critic(conf, env).in_keys == [("agents", "true_observation")]
    # a teacher of another task, or of another kind, is refused with what to do
    with pytest.raises(PolicyCheckpointError, match="is a policy for task"):
        train_mappo({**cfg, "delay_training": {"teacher": SPREAD_TEACHER}}, tmp_path, verbose=False)
    chase = str(ROOT / "artifacts/policies/chase_mpe_simple_tag_v3.pt")
    tag = {**cfg, "task": "mpe/simple_tag_v3", "env": {"max_steps": 25}}
    tag["delay_training"] = {"teacher": chase}
    with pytest.raises(ValueError, match="distils a teacher that does"):  # no action means
        load_teacher(load_config(MAPPOConfig, tag), ("loc",))


def test_distillation_pulls_the_student_to_the_teacher(tmp_path):
    """With distillation alone mattering (large kd_coeff), the student's Q values move towards the
    teacher's on the true observations of fresh episodes."""
    from torchrl_delay.policies.delay_aware import teacher_targets

    base = {**TINY_QMIX, "total_frames": 1600, "lr": 1e-3, "updates_per_batch": 8}
    dt = {"delay": [0, 0], "teacher": SPREAD_TEACHER, "kd_coeff": 100.0, "privileged_critic": False}
    kd = train_qmix({**base, "name": "kd", "delay_training": dt}, tmp_path, verbose=False)
    no = train_qmix(
        {**base, "name": "no", "delay_training": {"delay": [0, 0]}}, tmp_path, verbose=False
    )
    teacher = load_policy(SPREAD_TEACHER)
    env = _env(SPREAD, training_transforms(DelayTrainingConfig(delay=[0, 0]), SPREAD, ["agent"]))
    td = env.rollout(10)
    want = teacher_targets(teacher, td, ["agent"], "action_value")["agent"]

    def err(path):
        got = teacher_targets(load_policy(path), td, ["agent"], "action_value")["agent"]
        return float((got - want).pow(2).mean())

    assert err(kd["policy"]) < 0.5 * err(no["policy"])


def test_a_recurrent_teacher_reads_each_episode_as_it_acts():
    """A recurrent teacher (the shipped recurrent QMIX) is stepped along the batch's time axis from
    a zero state at every episode start: its targets equal the Q values it computed acting in the
    env, episodes ending inside the rows included; load_teacher accepts it."""
    from torchrl_delay.policies.delay_aware import teacher_targets

    rnn = str(ROOT / "artifacts/policies/qmix_rnn_mpe_simple_spread_v3.pt")
    teacher = load_policy(rnn)
    channel = training_transforms(DelayTrainingConfig(delay=[0, 0]), SPREAD, ["agent"])
    env = _env(SPREAD, [*channel, *policy_input_transforms(teacher, SPREAD)], 3, max_steps=7)
    with torch.no_grad():
        td = env.rollout(17, teacher, break_when_any_done=False)
    assert int(td["next", "done"].any(-1).sum()) >= 6  # two resets per row inside the rollout
    got = teacher_targets(teacher, td, ["agent"], "action_value")["agent"]
    torch.testing.assert_close(got, td["agent", "action_value"])
    # a zero state only at the rows' first step would read the later episodes differently
    once = td.clone()
    once["next", "done"] = torch.zeros_like(once["next", "done"])
    assert not torch.allclose(
        teacher_targets(teacher, once, ["agent"], "action_value")["agent"], got
    )
    config = load_config(
        QMIXConfig, {"task": SPREAD, "env": {"max_steps": 25}, "delay_training": {"teacher": rnn}}
    )
    assert load_teacher(config, ("action_value", "action"))[1] == "action_value"


def test_a_scripted_teacher_is_distilled_through_its_actions(tmp_path):
    """QMIX distils the scripted Tag predators (no Q values) by cross-entropy on their actions:
    with a large kd_coeff the student's greedy actions agree with the teacher's far above chance."""
    chase = str(ROOT / "artifacts/policies/chase_mpe_simple_tag_v3.pt")
    cfg = {
        **TINY_QMIX,
        "task": "mpe/simple_tag_v3",
        "total_frames": 2400,
        "lr": 1e-3,
        "updates_per_batch": 8,
        "delay_training": {"delay": [0, 0], "teacher": chase, "kd_coeff": 10.0},
    }
    summary = train_qmix(cfg, tmp_path, verbose=False)
    teacher, student = load_policy(chase), load_policy(summary["policy"])
    env = _env("mpe/simple_tag_v3", [], 8, 25, seed=5)
    td = env.rollout(25, teacher)
    with torch.no_grad():
        want = teacher(td.clone())["adversary", "action"]
        got = student(td.clone())["adversary", "action"]
    assert float((want == got).float().mean()) > 0.6  # chance: about 0.2 (5 actions)


def test_retraining_configs_are_up_to_date():
    out = subprocess.run(
        [sys.executable, "benchmarks/retrained_configs.py", "--check"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_every_retraining_config_is_a_row_of_one_study():
    """The side-by-side evaluation covers every retraining config once, and every retrained row it
    evaluates has its config and paper config (so no run is trained and never compared)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import retrained
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    rows = {}
    for study, spec in retrained.STUDIES.items():
        assert (ROOT / spec.paper).exists(), spec.paper
        for name, row in retrained.policies(study).items():
            if row.variant is None:
                continue
            assert name not in rows, f"{name} is a row of {rows[name]} and of {study}"
            rows[name] = study
            assert row.checkpoint == f"{retrained.RETRAINED}/{name}.pt"
    configs = {p.stem for p in (ROOT / "configs" / "retrained").glob("*.yaml")}
    assert configs == set(rows), (sorted(configs - set(rows)), sorted(set(rows) - configs))


def test_an_unfinished_retraining_run_is_recognised_by_its_metadata(tmp_path):
    """A retrained checkpoint whose metadata holds only a model-selection evaluation is a run in
    progress, which the side-by-side evaluation skips and the summary's cost table marks instead
    of a partial CPU time; with the final held-out evaluation it is a finished run, whether or
    not its resume state is beside it."""
    from torchrl_delay.policies.evaluation import FINAL_EVAL_KIND

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import retrained
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    policy = tmp_path / "p.pt"
    policy.write_bytes(b"")
    (tmp_path / "p_train_state.pt").write_bytes(b"")
    (tmp_path / "p.json").write_text(json.dumps({"eval_kind": "model selection"}))
    assert retrained._training(str(policy))
    (tmp_path / "p.json").write_text(json.dumps({"eval_kind": FINAL_EVAL_KIND}))
    assert not retrained._training(str(policy))


def test_recurrent_qmix_acts_as_it_learns(tmp_path):
    """The recurrent agent's state travels through the env (primer, is_init) and the Q values of
    a rollout in step mode equal the loss's unroll of the same episodes; the runner evaluates it."""
    from torchrl_delay.policies.qmix import hidden_key

    tag = {
        **TINY_QMIX,
        "task": "mpe/simple_tag_v3",
        "total_frames": 200,
        "agent": {"num_cells": [32], "activation": "relu", "rnn_hidden_dim": 16},
        "target_update": "hard",
    }
    summary = train_qmix(tag, tmp_path, verbose=False)
    policy = load_policy(summary["policy"])
    names = [type(t).__name__ for t in policy_input_transforms(policy, "mpe/simple_tag_v3")]
    assert names == ["InitTracker", "TensorDictPrimer"]
    env = _env("mpe/simple_tag_v3", policy_input_transforms(policy, "mpe/simple_tag_v3"), 2, 6)
    check_env_specs(env)
    td = env.rollout(9, policy, break_when_any_done=False)
    key = hidden_key("adversary")
    assert td[key][:, 0].abs().sum() == 0 and td["next", key][:, 0].abs().sum() > 0
    torch.testing.assert_close(td[key][:, 1:6], td["next", key][:, :5])  # carried by step_mdp
    assert bool(td["is_init"][:, 6].all()) and td[key][:, 6].abs().sum() == 0  # reset at step 6
    net = policy[0].module
    q, _ = net.unroll(td["adversary", "observation"], td["is_init"])
    torch.testing.assert_close(q, td["adversary", "action_value"])
    # each step's Q values come from the carried state (a reference GRU step from it), and that
    # state matters: the same observations from a zero state give other values
    obs = td["adversary", "observation"]
    with torch.no_grad():
        ref = net._cell(obs[:, 1:6], td[key][:, 1:6])[0]
        cold = net._cell(obs[:, 1:6], torch.zeros_like(td[key][:, 1:6]))[0]
    torch.testing.assert_close(ref, td["adversary", "action_value"][:, 1:6])
    assert not torch.allclose(ref, cold)
    out = run_experiment(
        load_config(
            ExperimentConfig,
            {
                "task": "mpe/simple_tag_v3",
                "policy": summary["policy"],
                "world_model": str(ROOT / "artifacts/world_models/mpe_simple_tag_v3.pt"),
                "methods": ["undelayed", "stale", "gru_kalman"],
                "settings": ["fixed:3"],
                "seeds": [0],
                "episodes": 3,
                "max_steps": 10,
                "out_dir": str(tmp_path / "run"),
                "progress": False,
            },
        )
    )
    assert len(out) == 3
    # world-model data collected with it: the CLI's factory adds the policy's inputs
    from torchrl_delay.policies import with_policy_inputs
    from torchrl_delay.world_model import collect_streams

    layout = get_layout("mpe/simple_tag_v3")

    def factory(num_envs, seed, max_steps):
        return make_env("mpe/simple_tag_v3", num_envs=num_envs, seed=seed, max_steps=max_steps)

    buffer = collect_streams(
        with_policy_inputs(factory, policy, layout),
        policy=policy,
        num_envs=2,
        frames=50,
        seed=0,
        max_steps=25,
        layout=layout,
        group="adversary",
    )
    assert len(buffer) > 0
    # without them the policy cannot act: refused before collecting, with the fix named
    with pytest.raises(ValueError, match=r"is_init.*with_policy_inputs"):
        collect_streams(
            factory,
            policy=policy,
            num_envs=2,
            frames=50,
            seed=0,
            max_steps=25,
            layout=layout,
            group="adversary",
        )
