"""The shared training loop: resume equals a straight run, outputs land under outputs/, the CLIs."""

from __future__ import annotations

import csv
import math

import pytest
import torch
import yaml
from test_policies import TINY
from test_qmix import TINY as QMIX_TESTS_TINY

from torchrl_delay.cli import evaluate_policies, train_policy
from torchrl_delay.policies import (
    QMIX,
    Trainer,
    evaluate_policy,
    load_policy,
    read_meta,
    train_mappo,
    train_qmix,
)

# the tiny configs of the MAPPO and QMIX tests, smaller still
MAPPO_TINY = {
    **TINY,
    **{"num_envs": 4, "frames_per_batch": 40, "total_frames": 80, "num_epochs": 1},
    **{"minibatch_size": 20, "env": {"max_steps": 10}, "eval_episodes": 2},
    **{"final_eval_episodes": 2, "actor": {"num_cells": [8]}, "critic": {"num_cells": [8]}},
}
QMIX_TINY = {
    **QMIX_TESTS_TINY,
    **{"algorithm": "qmix", "num_envs": 2, "total_frames": 20, "env": {"max_steps": 5}},
    **{"buffer_episodes": 8, "batch_episodes": 2, "updates_per_batch": 1, "eval_every": 2},
    **{"learning_starts_episodes": 2, "eval_episodes": 2, "final_eval_episodes": 2},
    **{"agent": {"num_cells": [8]}, "mixer": {"embed_dim": 4}},
}  # 2 iterations of 2 envs x 5 steps
OUTPUTS = (".pt", ".json", "_curve.csv", "_curve.png", "_train_state.pt")


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


def _curve(path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize(
    ("train", "tiny"), [(train_mappo, MAPPO_TINY), (train_qmix, QMIX_TINY)], ids=["mappo", "qmix"]
)
def test_resume_to_2n_matches_a_straight_run_of_2n(tmp_path, train, tiny):
    n = tiny["total_frames"]
    first = train(tiny, tmp_path / "resumed", verbose=False)
    resumed = train(
        {**tiny, "total_frames": 2 * n}, tmp_path / "resumed", resume=True, verbose=False
    )
    straight = train({**tiny, "total_frames": 2 * n}, tmp_path / "straight", verbose=False)
    assert first["frames"] == n and resumed["frames"] == straight["frames"] == 2 * n
    assert resumed["iterations"] == straight["iterations"] == 2 * first["iterations"]
    curves = [_curve(tmp_path / d / f"{tiny['name']}_curve.csv") for d in ("resumed", "straight")]
    assert len(curves[0]) == len(curves[1]) == resumed["iterations"]
    assert [r["frames"] for r in curves[0]] == [r["frames"] for r in curves[1]]
    # the first n frames are the same run, number for number
    half = first["iterations"]
    keys = ("frames", "train_episode_reward", "eval_return")
    assert [[r[k] for k in keys] for r in curves[0][:half]] == [
        [r[k] for k in keys] for r in curves[1][:half]
    ]
    for d in ("resumed", "straight"):
        for suffix in OUTPUTS:
            assert (tmp_path / d / f"{tiny['name']}{suffix}").exists(), (d, suffix)
        assert (tmp_path / d / f"{tiny['name']}_logs" / "scalars" / "frames.csv").exists()
    assert "updates" not in resumed or resumed["updates"] == straight["updates"]


def test_the_curve_evaluation_changes_neither_training_nor_selection(tmp_path):
    """``curve_episodes``: every evaluation row gains ``curve_return`` (the shipped iteration's is
    the shipped policy's return on curve_episodes episodes of seed eval_seed + 2), and the run
    trains, selects and ships exactly what the same run without it does."""
    from torchrl_delay.policies import evaluate_policy, load_policy

    tiny = {**QMIX_TINY, "total_frames": 40, "eval_seed": 5}
    plain = train_qmix(tiny, tmp_path / "plain", verbose=False)
    curved = train_qmix({**tiny, "curve_episodes": 3}, tmp_path / "curved", verbose=False)
    rows = [_curve(tmp_path / d / f"{tiny['name']}_curve.csv") for d in ("plain", "curved")]
    keys = ("frames", "train_episode_reward", "eval_return")
    assert [[r[k] for k in keys] for r in rows[0]] == [[r[k] for k in keys] for r in rows[1]]
    assert all(bool(r["curve_return"]) == bool(r["eval_return"]) for r in rows[1])
    assert "curve_return" not in rows[0][0]
    assert plain["best"] == curved["best"]
    policies = [load_policy(tmp_path / d / f"{tiny['name']}.pt") for d in ("plain", "curved")]
    for a, b in zip(policies[0].state_dict().values(), policies[1].state_dict().values()):
        assert torch.equal(a, b)
    shipped = next(r for r in rows[1] if int(r["iteration"]) == curved["best"]["iteration"])
    rets = evaluate_policy(policies[1], tiny["task"], 3, tiny["eval_seed"] + 2, tiny["env"])
    assert float(shipped["curve_return"]) == pytest.approx(float(rets.mean()), abs=1e-6)
    with pytest.raises(ValueError, match="curve_episodes must be 0"):
        train_qmix({**tiny, "curve_episodes": 1}, tmp_path / "bad", verbose=False)


def test_outputs_default_to_outputs_policies(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    summary = train_mappo({**MAPPO_TINY, "total_frames": 40}, verbose=False)
    out = tmp_path / "outputs" / "policies"
    assert summary["policy"] == str(out.relative_to(tmp_path) / "tiny.pt")
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["tiny_logs", *(f"tiny{s}" for s in OUTPUTS)]
    )
    meta = read_meta(out / "tiny.json")
    assert meta["cpu_time_s"] >= 0 and meta["frames"] == 40 and "git_commit" in meta
    assert meta["eval_kind"].startswith("final") and "random_return_mean" in meta


def test_train_policy_cli_dispatches_overrides_and_resumes(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    cfg = tmp_path / "q.yaml"
    cfg.write_text(yaml.safe_dump(QMIX_TINY))
    summary = train_policy.train(["--config", str(cfg), "--quiet", "total_frames=10"])
    assert summary["frames"] == 10
    meta = read_meta(tmp_path / "outputs" / "policies" / "tiny_qmix.json")
    assert meta["algorithm"] == "qmix"
    # KEY=VALUE overrides: YAML values, 1e-4 as a float, a.b for a nested key
    argv = [
        "--config",
        str(cfg),
        "--out",
        "o2",
        "--quiet",
        "name=over",
        "lr=1e-4",
        "env.max_steps=4",
    ]
    train_policy.train(argv)
    meta = read_meta(tmp_path / "o2" / "over.json")
    assert meta["config"]["lr"] == 1e-4 and meta["config"]["env"]["max_steps"] == 4
    resumed = train_policy.train([*argv, "--resume", "total_frames=16"])
    assert resumed["frames"] == 16 and resumed["iterations"] == 2
    capsys.readouterr()
    for bad in (["lr=-1"], ["lrr=1"], ["lr"]):
        with pytest.raises(SystemExit) as err:
            train_policy.train(["--config", str(cfg), *bad])
        assert err.value.code == 2
    assert "lr must be > 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_policy.main(["--help"])
    help_text = capsys.readouterr().out
    for field in ("frames_per_batch", "buffer_episodes", "lead", "--resume-from"):
        assert field in help_text, field


def test_evaluate_policies_cli_writes_under_outputs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    train_mappo({**MAPPO_TINY, "total_frames": 40}, "shipped", verbose=False)
    rows = evaluate_policies.evaluate(["--dir", "shipped", "--episodes", "100"])
    table = (tmp_path / "outputs" / "policies" / "quality.md").read_text()
    assert [r["policy"] for r in rows] == [
        "tiny",
        "random",
        "zero action (stand still)",
        "heuristic (VMAS built-in)",
    ]
    assert "| vmas/balance | tiny |" in table
    evaluate_policies.evaluate(["--dir", "shipped", "--episodes", "100", "--write", "q.md"])
    assert (tmp_path / "q.md").read_text() == table


def test_curve_collapse_reads_a_rise_a_plateau_and_a_fall_on_either_sign(capsys):
    """benchmarks/curve_collapse.py: a plateau within the tolerance passes, a fall past it does
    not, negative returns read as positive ones shifted, and the shipped Spread curve's largest
    fall is the one its diagnosis reports."""
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("curve", root / "benchmarks/curve_collapse.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    frames = list(range(8))
    rise = [0.0, 5.0, 9.0, 9.5, 9.2, 10.0, 9.4, 9.8]
    steady = mod.collapse(frames, rise, random=0.0)
    assert not steady["collapsed"] and steady["largest_fall"] == pytest.approx(0.6)
    fall = mod.collapse(frames, [*rise[:6], 7.0, 7.5], random=0.0)
    assert fall["collapsed"] and fall["fall_frames"] == 6
    shifted = mod.collapse(frames, [v - 30.0 for v in rise], random=-30.0)
    assert shifted["largest_fall"] == pytest.approx(steady["largest_fall"])
    assert shifted["start_frames"] == steady["start_frames"]
    with pytest.raises(ValueError, match="finite"):
        mod.collapse(frames, [*rise[:7], math.nan], random=0.0)
    mod.main([str(root / "artifacts/policies/qmix_rnn_mpe_simple_spread_v3_curve.csv")])
    assert "largest fall below the running best is 1.93" in capsys.readouterr().out


def test_replay_curve_replays_a_resumed_run_and_finds_an_unlisted_resume(tmp_path, capsys):
    """benchmarks/replay_curve.py on a tiny run resumed once: replayed with its resume iteration
    it is the same run (with the curve evaluation added); without it the replay stops at the
    first iteration after the resume."""
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("replay", root / "benchmarks/replay_curve.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    tiny = {**QMIX_TINY, "total_frames": 20}  # 2 iterations, then resumed to 4
    train_qmix(tiny, tmp_path / "shipped", verbose=False)
    train_qmix({**tiny, "total_frames": 40}, tmp_path / "shipped", resume=True, verbose=False)
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(tiny))
    shipped = tmp_path / "shipped" / f"{tiny['name']}_curve.csv"
    argv = ["--config", str(config), "--shipped", str(shipped), "--curve-episodes", "3"]
    mod.main([*argv, "--resume-at", "2", "--out", str(tmp_path / "replay")])
    assert "iterations 3..4: the same run as shipped" in capsys.readouterr().out
    replay = _curve(tmp_path / "replay" / f"{tiny['name']}_curve.csv")
    assert [r["curve_return"] != "" for r in replay] == [r["eval_return"] != "" for r in replay]
    with pytest.raises(SystemExit, match="differs from the shipped run at iteration 3"):
        mod.main([*argv, "--out", str(tmp_path / "unlisted")])
    # --write-shipped: the curve columns go into the shipped curve, every other value as shipped
    before = _curve(shipped)
    mod.main([*argv, "--resume-at", "2", "--out", str(tmp_path / "replay"), "--write-shipped"])
    after = _curve(shipped)
    assert [r["curve_return"] for r in after] == [r["curve_return"] for r in replay]
    assert [{k: v for k, v in r.items() if not k.startswith("curve_")} for r in after] == before
    assert shipped.with_suffix(".png").stat().st_size > 0


def test_resume_applies_the_configs_learning_rate(tmp_path):
    """A resumed run trains at the ``lr`` of its config, not at the rate stored with the optimiser
    state (torch's ``load_state_dict`` restores it): the same resume at another ``lr`` learns
    differently from the first update on, and at the stored rate exactly as before."""
    tiny = {**QMIX_TINY, "total_frames": 20}
    for name in ("same", "other"):
        train_qmix(tiny, tmp_path / name, verbose=False)
    stored = read_meta(tmp_path / "same" / f"{tiny['name']}.pt")["config"]["lr"]
    rates = {}
    for name, lr in (("same", stored), ("other", 0.05)):
        algo = QMIX({**tiny, "total_frames": 40, "lr": lr})
        trainer = Trainer(algo, tmp_path / name, resume=True, verbose=False)
        trainer.run()
        rates[name] = [g["lr"] for g in algo.optim.param_groups]
    assert rates == {"same": [stored], "other": [0.05]}
    same, other = (
        _curve(tmp_path / "same" / f"{tiny['name']}_curve.csv"),
        _curve(tmp_path / "other" / f"{tiny['name']}_curve.csv"),
    )
    assert [r["loss"] for r in same[:2]] == [r["loss"] for r in other[:2]]  # before the resume
    assert same[3]["loss"] != other[3]["loss"]  # the second update after it


def test_the_averaged_policy_is_evaluated_and_shipped_and_training_is_unchanged(tmp_path):
    """``averaged_policy_decay``: the online weights train exactly as without it; what is evaluated
    and shipped is the exponential moving average of the online weights after each iteration
    (checked against a plain per-iteration recursion), and a resumed run continues the average."""
    tiny = {**QMIX_TINY, "total_frames": 60, "eval_every": 1, "eval_seed": 5}
    decay = 0.6

    def run(config, out, resume=None):
        algo = QMIX(config)
        snapshots = []
        update = algo.update

        def recorded(batch, frames):
            stats = update(batch, frames)
            snapshots.append({k: v.detach().clone() for k, v in algo.actor.state_dict().items()})
            return stats

        algo.update = recorded
        trainer = Trainer(algo, tmp_path / out, resume=resume, verbose=False)
        return trainer, trainer.run(), snapshots

    _, _, online = run(tiny, "plain")
    trainer, averaged, online_avg = run({**tiny, "averaged_policy_decay": decay}, "averaged")
    assert len(online) == len(online_avg) == 6
    for a, b in zip(online, online_avg):  # the averaging takes no part in training
        assert all(torch.equal(a[k], b[k]) for k in a)

    def moving_average(snapshots):
        ema, out = None, []
        for weights in snapshots:
            if ema is None:
                ema = dict(weights)
            else:
                ema = {k: decay * ema[k] + (1 - decay) * weights[k] for k in ema}
            out.append(ema)
        return out

    reference = moving_average(online)
    for k, v in trainer.averaged.module.state_dict().items():
        torch.testing.assert_close(v, reference[-1][k])
    assert any(not torch.equal(reference[-1][k], online[-1][k]) for k in online[-1])
    shipped = load_policy(tmp_path / "averaged" / f"{tiny['name']}.pt").state_dict()
    best = reference[averaged["best"]["iteration"] - 1]
    for k, v in shipped.items():
        torch.testing.assert_close(v, best[k])
    rows = _curve(tmp_path / "averaged" / f"{tiny['name']}_curve.csv")
    shipped_row = next(r for r in rows if int(r["iteration"]) == averaged["best"]["iteration"])
    policy = load_policy(tmp_path / "averaged" / f"{tiny['name']}.pt")
    rets = evaluate_policy(policy, tiny["task"], 2, tiny["eval_seed"], tiny["env"])
    assert float(shipped_row["eval_return"]) == pytest.approx(float(rets.mean()), abs=1e-6)
    # resumed half way (QMIX refills its replay first): the average goes on over both parts
    _, _, first = run({**tiny, "total_frames": 30, "averaged_policy_decay": decay}, "resumed")
    resumed, _, second = run({**tiny, "averaged_policy_decay": decay}, "resumed", resume=True)
    assert len(first) == len(second) == 3
    continued = moving_average(first + second)[-1]
    for k, v in resumed.averaged.module.state_dict().items():
        torch.testing.assert_close(v, continued[k])
    with pytest.raises(ValueError, match=r"averaged_policy_decay must be in \[0, 1\)"):
        QMIX({**tiny, "averaged_policy_decay": 1.0})
