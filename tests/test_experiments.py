"""Experiment settings and the runner (on the shipped VMAS balance policy, tiny sizes)."""

from __future__ import annotations

import csv
import json
import math
import os
import statistics
import sys

import pytest
import torch
from tensordict import TensorDict

from torchrl_delay.channel import GilbertElliottLoss, RDCUniformDelay, UniformDelay
from torchrl_delay.envs import returns_from_rollout, reward_keys
from torchrl_delay.experiments import runner
from torchrl_delay.experiments.backends import map_jobs
from torchrl_delay.experiments.config import ExperimentConfig
from torchrl_delay.experiments.runner import recovery, run_experiment
from torchrl_delay.experiments.settings import parse_setting
from torchrl_delay.layouts import get_layout

POLICY = "artifacts/policies/mappo_vmas_balance.pt"
WORLD_MODEL = "artifacts/world_models/vmas_balance.pt"


def test_parse_settings():
    s = parse_setting("uniform:3:9+ge:0.3:4+noise:0.1")
    delay, loss = s.channel_models()
    assert isinstance(delay, UniformDelay) and isinstance(loss, GilbertElliottLoss)
    assert loss.loss_rate() == pytest.approx(0.3) and s.noise == 0.1 and s.max_delay == 9
    assert isinstance(parse_setting("rdc:6:12").channel_models()[0], RDCUniformDelay)
    assert parse_setting("fixed:6").fixed_delay == 6 and parse_setting("none").fixed_delay == 0
    assert parse_setting("fixed:6+bernoulli:0.1").fixed_delay is None
    assert parse_setting("poisson:4").max_delay >= 12
    for bad, match in [
        ("fixed", "takes 1"),
        ("fixed:2+uniform:1:3", "two delay"),
        ("lag:3", "unknown part"),
    ]:
        with pytest.raises(ValueError, match=match):
            parse_setting(bad)


def test_gap_noise_is_paired_over_seeds():
    from torchrl_delay.experiments.runner import gap_noise

    und = {0: 10.0, 1: 12.0, 2: 14.0}  # seeds differ a lot (std 2) ...
    stale = {0: 9.5, 1: 11.4, 2: 13.6}  # ... but every seed loses about 0.5
    noise = gap_noise(und, stale)
    gaps = [0.5, 0.6, 0.4]
    assert noise == pytest.approx(max(2 * statistics.stdev(gaps) / math.sqrt(3), 0.12))
    assert noise < 0.5 < 2.0  # measurable paired, not against the undelayed std of 2
    assert gap_noise({0: 1.0, 1: 3.0}, {5: 0.0}) == pytest.approx(statistics.stdev([1.0, 3.0]))
    # a clear but negligible gap (under 1 % of the return) is no cost
    assert gap_noise({0: 0.840, 1: 0.841}, {0: 0.845, 1: 0.846}) == pytest.approx(0.01 * 0.8405)


def test_recovery_ratio():
    assert recovery(8.0, 4.0, 12.0) == 0.5
    assert math.isnan(recovery(1.0, 3.0, 3.0))
    assert math.isnan(recovery(1.0, 3.0, 2.0)), "stale better than undelayed: no cost to recover"
    assert math.isnan(recovery(0.86, 0.85, 0.86, noise=0.03)), (
        "a gap within the noise gives no ratio"
    )


@pytest.mark.skipif(not os.path.exists(POLICY), reason="needs the shipped balance policy")
def test_runner_is_reproducible_and_writes_its_outputs(tmp_path):
    config = {
        "task": "vmas/balance",
        "policy": POLICY,
        "methods": ["undelayed", "stale", "kinematic"],
        "settings": ["fixed:0", "uniform:2:6+ge:0.2:3"],
        "seeds": [0, 1],
        "episodes": 4,
        "max_steps": 12,
        "progress": False,
    }
    rows = run_experiment({**config, "out_dir": str(tmp_path / "a")})
    again = run_experiment({**config, "out_dir": str(tmp_path / "b")})
    assert len(rows) == 2 * (1 + 2 * 2)
    assert [r["mean_return"] for r in rows] == [r["mean_return"] for r in again], (
        "same seeds, same numbers"
    )
    by = {(r["method"], r["setting"], r["seed"]): r["mean_return"] for r in rows}
    for seed in (0, 1):
        assert by[("stale", "fixed:0", seed)] == by[("undelayed", "none", seed)], (
            "no delay = undelayed"
        )
    assert by[("stale", "uniform:2:6+ge:0.2:3", 0)] != by[("undelayed", "none", 0)]
    for name in ("results.csv", "settings.json", "table.md", "return_by_setting.png"):
        assert (tmp_path / "a" / name).exists()
    with open(tmp_path / "a" / "results.csv") as f:
        assert len(list(csv.DictReader(f))) == len(rows)
    assert "ρ kinematic" in (tmp_path / "a" / "table.md").read_text()


# ----------------------------------------------------------------------------- multi-group returns
def _rollout(rewards: dict, done_at: list[int | None], steps: int):
    """A fake ``[B, T]`` rollout: ``rewards`` maps group → ``[B, T, n_agents, 1]``; env ``b`` is done
    at step ``done_at[b]`` (``None``: never)."""
    done = torch.zeros(len(done_at), steps, 1, dtype=torch.bool)
    for b, t in enumerate(done_at):
        if t is not None:
            done[b, t:] = True
    nxt = {group: {"reward": r} for group, r in rewards.items()}
    return TensorDict({"next": {**nxt, "done": done}}, batch_size=[len(done_at), steps])


def test_returns_average_over_all_agents_of_all_groups():
    # group a: 2 agents, rewards 1 and 3 per step; group b: 1 agent, reward 8 per step -> mean 4 per step
    steps = 4
    a = torch.tensor([1.0, 3.0]).view(1, 1, 2, 1).expand(2, steps, 2, 1)
    b = torch.full((2, steps, 1, 1), 8.0)
    td = _rollout({"a": a, "b": b}, done_at=[None, 1], steps=steps)
    both = returns_from_rollout(td, [("a", "reward"), ("b", "reward")])
    assert both.tolist() == [16.0, 8.0], "4 per step: 4 steps, and 2 steps up to the first done"
    # not the first group only (the old behaviour), and not the mean of the group means ((2 + 8) / 2)
    assert returns_from_rollout(td, ("a", "reward")).tolist() == [8.0, 4.0]
    assert both.tolist() != [20.0, 10.0]


def test_team_reward_return_is_the_team_reward_and_layout_gives_every_group():
    layout = get_layout("mamujoco/Reacher-2x1")
    assert reward_keys(layout) == [("agent_0", "reward"), ("agent_1", "reward")]
    team = torch.arange(3.0).view(1, 3, 1, 1).expand(2, 3, 1, 1)  # 0, 1, 2 per step
    td = _rollout({"agent_0": team, "agent_1": team.clone()}, done_at=[None, None], steps=3)
    assert returns_from_rollout(td, layout).tolist() == [3.0, 3.0], "team reward, not doubled"
    # single group: identical to the mean over the group's agents (what the runner always reported)
    balance = get_layout("vmas/balance")
    r = torch.rand(3, 5, 3, 1)
    td = _rollout({"agents": r}, done_at=[None, 2, 0], steps=5)
    mask = torch.tensor([[1, 1, 1, 1, 1], [1, 1, 1, 0, 0], [1, 0, 0, 0, 0]], dtype=torch.bool)
    expected = (r.mean((-2, -1)) * mask).sum(-1)
    assert torch.equal(returns_from_rollout(td, balance), expected)
    with pytest.raises(ValueError, match="No reward keys"):
        reward_keys([])


# ----------------------------------------------------------------------------- backends
def test_map_jobs_keeps_job_order_and_shows_progress(capsys):
    out = map_jobs(
        math.factorial, [5, 1, 3], desc="bar", describe=lambda job, res: f"job {job} -> {res}"
    )
    assert out == [120, 1, 6]
    err = capsys.readouterr().err
    assert "bar" in err and "3/3" in err and "job 3 -> 6" in err, err
    with pytest.raises(ValueError, match="unknown backend"):
        map_jobs(math.factorial, [1], "threads")
    with pytest.raises(ValueError, match="workers"):
        map_jobs(math.factorial, [1], "process", workers=0)


def test_process_backend_raises_a_failing_job():
    # math.factorial: picklable by reference (the worker does not import this test module) and a
    # job that fails in the worker (ValueError on a negative number)
    with pytest.raises(ValueError, match="negative"):
        map_jobs(math.factorial, [1, -1, 2], "process", workers=1, progress=False)


class _FakeRay:
    """Stands in for the ``ray`` module: records ``ray.init`` and runs tasks inline."""

    def __init__(self, initialized: bool = False) -> None:
        self.initialized, self.inits, self.shutdowns = initialized, [], 0

    def is_initialized(self):
        return self.initialized

    def init(self, address=None, **kwargs):
        self.inits.append({"address": address, **kwargs})
        self.initialized = True

    def shutdown(self):
        self.shutdowns += 1
        self.initialized = False

    def remote(self, **options):
        assert options == {"num_cpus": 1}
        return lambda f: type("Task", (), {"remote": staticmethod(lambda *a: ("ref", f(*a)))})

    def put(self, obj):
        return obj

    def wait(self, refs, num_returns=1):
        return refs[:num_returns], refs[num_returns:]

    def get(self, ref):
        return ref[1]

    def cancel(self, ref):
        pass


def test_ray_backend_address_and_lifecycle(monkeypatch):
    fake = _FakeRay()
    monkeypatch.setitem(sys.modules, "ray", fake)
    assert map_jobs(math.factorial, [2, 3], "ray", workers=3, progress=False) == [2, 6]
    assert fake.inits == [{"address": None, "num_cpus": 3, "include_dashboard": False}]
    assert fake.shutdowns == 1, "a local instance started for the sweep is shut down"
    fake = _FakeRay()
    monkeypatch.setitem(sys.modules, "ray", fake)
    env = {"working_dir": "."}
    map_jobs(
        math.factorial,
        [2],
        "ray",
        ray_address="auto",
        ray_init_kwargs={"runtime_env": env},
        progress=False,
    )
    assert fake.inits == [{"address": "auto", "runtime_env": env}], "no local options for a cluster"
    assert fake.shutdowns == 1, "our connection is closed (ray.shutdown only disconnects a driver)"
    fake = _FakeRay(initialized=True)
    monkeypatch.setitem(sys.modules, "ray", fake)
    map_jobs(math.factorial, [2], "ray", progress=False)
    assert fake.inits == [] and fake.shutdowns == 0, "an initialised Ray is used as is"


def test_context_is_built_once_per_process_and_run(monkeypatch):
    built = []
    monkeypatch.setattr(
        runner, "_Context", lambda config, objects=None: built.append(config) or object()
    )
    first = runner._context("run-1", {"x": 1})
    assert runner._context("run-1", {"x": 1}) is first and len(built) == 1
    assert runner._context("run-2", {"x": 1}) is not first and len(built) == 2
    assert list(runner._CONTEXTS) == ["run-2"], "one context per process"
    runner._CONTEXTS.clear()


TINY = {
    "task": "vmas/balance",
    "policy": POLICY,
    "world_model": WORLD_MODEL,
    "methods": ["stale", "gru_kalman"],
    "settings": ["fixed:4+bernoulli:0.2"],
    "seeds": [0, 1],
    "episodes": 2,
    "max_steps": 6,
    "progress": False,
}
needs_checkpoints = pytest.mark.skipif(
    not (os.path.exists(POLICY) and os.path.exists(WORLD_MODEL)),
    reason="needs the shipped balance policy and world model",
)


def _csv_rows(out_dir) -> list[dict]:
    with open(os.path.join(out_dir, "results.csv")) as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def sequential_rows(tmp_path_factory) -> list[dict]:
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("sequential")
    run_experiment({**TINY, "out_dir": str(out)})
    return _csv_rows(out)


@needs_checkpoints
def test_process_backend_gives_the_sequential_rows(sequential_rows, tmp_path, capsys):
    assert len(sequential_rows) == 2 * 2
    config = {**TINY, "backend": "process", "workers": 2, "progress": True}
    run_experiment({**config, "out_dir": str(tmp_path)})
    assert _csv_rows(tmp_path) == sequential_rows, "rows in job order, the same numbers"
    assert "4/4" in capsys.readouterr().err, "progress over completed jobs of the pool"
    by = {(r["method"], r["seed"]): r["mean_return"] for r in sequential_rows}
    assert by[("stale", "0")] != by[("gru_kalman", "0")], (
        "the methods differ, so equality means something"
    )


@needs_checkpoints
def test_ray_backend_tiny_sweep_on_a_local_instance(sequential_rows, tmp_path, capsys):
    ray = pytest.importorskip("ray")
    config = {**TINY, "backend": "ray", "workers": 2, "progress": True, "out_dir": str(tmp_path)}
    run_experiment(config)
    assert not ray.is_initialized(), "the local instance is shut down after the sweep"
    assert _csv_rows(tmp_path) == sequential_rows
    assert "4/4" in capsys.readouterr().err, "progress over completed Ray tasks"


@needs_checkpoints
def test_world_model_per_group_mapping(sequential_rows, tmp_path):
    run_experiment({**TINY, "world_model": {"agents": WORLD_MODEL}, "out_dir": str(tmp_path)})
    assert _csv_rows(tmp_path) == sequential_rows, "the mapping form loads the same model"
    models = runner._load_world_models(
        {"agents": WORLD_MODEL}, TINY["task"], get_layout(TINY["task"])
    )
    assert list(models) == ["agents"] and type(models["agents"]).__name__ == "GRUWorldModel"
    for bad, match in [
        ({"adversary": WORLD_MODEL}, r"no path for \['agents'\]"),
        (3, r"world_model: expected str \| dict\[str, str\] \| None, got 3"),
    ]:
        with pytest.raises((ValueError, TypeError), match=match):
            run_experiment({**TINY, "world_model": bad, "out_dir": str(tmp_path / "bad")})


def test_paper_sweep_summary_recovery_ratios(tmp_path):
    from torchrl_delay.experiments.sweeps import experiment_config, recovery_by_delay, summary_table

    rows = []
    for seed, und in ((0, 10.0), (1, 10.2)):
        rows.append(
            {
                "task": "t/x",
                "method": "undelayed",
                "setting": "none",
                "seed": seed,
                "mean_return": und,
            }
        )
        for d, stale, gru in ((1, 10.1, 10.1), (6, 4.0, 9.0), (12, 0.0, 5.0)):
            rows.append(
                {
                    "task": "t/x",
                    "method": "stale",
                    "setting": f"fixed:{d}",
                    "seed": seed,
                    "mean_return": stale,
                }
            )
            rows.append(
                {
                    "task": "t/x",
                    "method": "gru_kalman",
                    "setting": f"fixed:{d}",
                    "seed": seed,
                    "mean_return": gru,
                }
            )
    rho = recovery_by_delay([{**r, "mean_return": str(r["mean_return"])} for r in rows])
    assert rho["gru_kalman"][6] == pytest.approx((9.0 - 4.0) / (10.1 - 4.0))
    assert rho["gru_kalman"][12] == pytest.approx(5.0 / 10.1)
    assert math.isnan(rho["gru_kalman"][1])  # the delay costs less than the undelayed seed std
    folder = tmp_path / "t_x" / "a_fixed_delay"
    folder.mkdir(parents=True)
    with open(folder / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    table = summary_table(str(tmp_path))
    mean = (rho["gru_kalman"][6] + rho["gru_kalman"][12]) / 2
    assert (
        f"| t/x | ? | {rho['gru_kalman'][6]:.2f} / {rho['gru_kalman'][12]:.2f} / {mean:.2f} |"
        in table
    )
    assert table.splitlines()[2].endswith("| – |")  # no published figures for this task
    # an MPE task's row ends with RDC's ρ from its published returns
    for r in rows:
        r["task"] = "mpe/simple_spread_v3"
    (tmp_path / "t_x").rename(tmp_path / "mpe_simple_spread_v3")
    with open(tmp_path / "mpe_simple_spread_v3" / "a_fixed_delay" / "results.csv", "w") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    rdc6, rdc12 = (-32.3 + 48.8) / (-33.1 + 48.8), (-33.2 + 67.2) / (-33.1 + 67.2)
    last = summary_table(str(tmp_path)).splitlines()[2]
    assert last.endswith(f"| RDC {rdc6:.2f} / {rdc12:.2f} |")
    own = "examples.gym_single_agent:make_env"  # a label task is one of your own env
    task_config = ExperimentConfig(
        task="t/x", env=own, layout=own, policy=own, world_model="wm.pt", seeds=[0]
    )
    config = experiment_config(task_config, "c_noise", "out", ["seeds=[3]"])
    assert config.seeds == [3] and "kinematic" not in config.methods
    # a run override names the run's folders as the task config's run would
    second = experiment_config(task_config, "c_noise", "out", ["run=second_seed_set"])
    assert second.out_dir == os.path.join("out", "second_seed_set", "c_noise")
    assert second.cells_dir == os.path.join("out", "cells"), "one store for all runs under out"
    moved = experiment_config(task_config, "c_noise", "out", ["run=x", "out_dir=elsewhere"])
    assert moved.out_dir == "elsewhere" and moved.run == "x"
    assert config.out_dir == "out/t_x/c_noise"


def test_parse_method_and_horizon_errors():
    from torchrl_delay.experiments.settings import parse_method

    assert parse_method("gru_kalman").horizon is None
    m = parse_method("kinematic:h=0")
    assert (m.base, m.horizon, m.name) == ("kinematic", 0, "kinematic:h=0")
    for bad, match in [
        ("gru", "unknown method"),
        ("gru_kalman:k=3", "the options are h=<horizon> and a=<lookahead>"),
        ("gru_kalman:h=-1", "the options are h=<horizon> and a=<lookahead>"),
        ("stale:h=2", "no filter"),
    ]:
        with pytest.raises(ValueError, match=match):
            parse_method(bad)
    with pytest.raises(ValueError, match="unknown method"):
        run_experiment({"methods": ["stale", "gru-kalman"], "progress": False})


@pytest.mark.skipif(not os.path.exists(POLICY), reason="needs the shipped balance policy")
def test_runner_horizon_zero_and_full_bracket_the_horizons(tmp_path):
    """``h=0`` shows the newest packet's filtered state; at ``h >= d`` it is the full method."""
    config = {
        "task": "vmas/balance",
        "policy": POLICY,
        "world_model": WORLD_MODEL,
        "methods": ["stale", "gru_kalman:h=0", "gru_kalman:h=4", "gru_kalman"],
        "settings": ["fixed:4"],
        "seeds": [0],
        "episodes": 4,
        "max_steps": 30,
        "out_dir": str(tmp_path),
        "progress": False,
    }
    r = {row["method"]: row["mean_return"] for row in run_experiment(config)}
    assert r["gru_kalman:h=4"] == r["gru_kalman"]
    assert r["gru_kalman:h=0"] != r["gru_kalman"]
    with open(tmp_path / "table.md") as f:
        table = f.read()
    assert "gru_kalman:h=0" in table
    (tmp_path / "table.md").write_text(table.replace("| fixed:4 |", "| edited |"))
    runner.rewrite_outputs(tmp_path)  # from results.csv + settings.json: the same table again
    assert (tmp_path / "table.md").read_text() == table


def _write_run(folder, config: dict, rows: list[dict]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "settings.json").write_text(json.dumps(config))
    with open(folder / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def test_runner_table_shows_rdc_scale_and_published_figures_on_mpe(tmp_path):
    """MPE tables give every return on RDC's scale (3 x ours) and RDC's published figures beside
    each setting RDC publishes; other tasks' tables have neither."""
    config = {
        "task": None,
        "run": "tag_other_prey",
        "env": "my_envs:make_tag",
        "layout": "mpe/simple_tag_v3",  # the reference is found through the layout
        "policy": "p.pt",
        "methods": ["undelayed", "stale", "gru_kalman"],
        "settings": ["fixed:5", "fixed:6", "rdc:3:9"],
        "seeds": [0, 1],
        "episodes": 4,
        "max_steps": 25,
    }
    rows = []
    for seed, shift in ((0, 0.0), (1, 2.0)):
        rows.append(("undelayed", "none", seed, 70.0 + shift))
        for setting, stale, kalman in (
            ("fixed:5", 30.0, 50.0),
            ("fixed:6", 28.0, 48.0),
            ("rdc:3:9", 33.0, 60.0),
        ):
            rows += [
                ("stale", setting, seed, stale + shift),
                ("gru_kalman", setting, seed, kalman + shift),
            ]
    rows = [
        {
            "task": "tag_other_prey",
            "method": m,
            "setting": s,
            "seed": seed,
            "mean_return": r,
            "std_return": 1.0,
            "episodes": 4,
        }
        for m, s, seed, r in rows
    ]
    _write_run(tmp_path / "tag", config, rows)
    runner.rewrite_outputs(tmp_path / "tag")
    table = (tmp_path / "tag" / "table.md").read_text()
    assert "undelayed (ceiling): 71.00 ± 1.41 (213.0)" in table
    assert "| RDC oracle | RDC best | ρ RDC |" in table
    rdc6 = (182.9 - 84.5) / (213.4 - 84.5)
    rho6 = (49.0 - 29.0) / (71.0 - 29.0)
    assert (
        f"| fixed:6 | 29.00 ± 1.41 (87.0) | 49.00 ± 1.41 (147.0) | {rho6:.2f} | 84.50 | 182.90 | "
        f"{rdc6:.2f} |" in table
    )
    assert "| rdc:3:9 | 34.00 ± 1.41 (102.0) |" in table and "| 92.30 | 189.20 | 0.80 |" in table
    assert "| – | – | – |" in table  # fixed:5: RDC publishes no figure
    # the same run on a task without a published reference: neither the scale nor the columns
    _write_run(tmp_path / "balance", {**config, "layout": "vmas/balance"}, rows)
    runner.rewrite_outputs(tmp_path / "balance")
    table = (tmp_path / "balance" / "table.md").read_text()
    assert "RDC" not in table and "(213.0)" not in table
    assert "| fixed:6 | 29.00 ± 1.41 | 49.00 ± 1.41 |" in table
    # a policy evaluated on its own delayed view only (a retrained one): no empty ρ column
    only_stale = [r for r in rows if r["method"] != "gru_kalman"]
    _write_run(tmp_path / "own", {**config, "methods": ["undelayed", "stale"]}, only_stale)
    runner.rewrite_outputs(tmp_path / "own")
    table = (tmp_path / "own" / "table.md").read_text()
    assert "| setting | stale | RDC oracle | RDC best | ρ RDC |" in table
    assert "| fixed:6 | 29.00 ± 1.41 (87.0) | 84.50 | 182.90 |" in table


def test_horizon_table_gives_rho_per_horizon_and_rdc_beside(tmp_path):
    from torchrl_delay.experiments.sweeps import HORIZONS, default_experiments, horizon_table

    assert "d_horizon" in default_experiments("mpe/simple_tag_v3")
    assert "d_horizon" not in default_experiments("vmas/balance")
    rows = [
        {"task": "mpe/simple_tag_v3", "method": "undelayed", "setting": "none", "mean_return": "10"}
    ]
    for d in (6, 12):
        rows.append(
            {
                "task": "mpe/simple_tag_v3",
                "method": "stale",
                "setting": f"fixed:{d}",
                "mean_return": "2",
            }
        )
        for i, h in enumerate(HORIZONS):
            name = "gru_kalman" if h is None else f"gru_kalman:h={h}"
            rows.append(
                {
                    "task": "mpe/simple_tag_v3",
                    "method": name,
                    "setting": f"fixed:{d}",
                    "mean_return": str(2 + i),
                }
            )
    folder = tmp_path / "mpe_simple_tag_v3" / "d_horizon"
    folder.mkdir(parents=True)
    with open(folder / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    table = horizon_table(str(tmp_path))
    expected = " | ".join(f"{i / 8:.2f}" for i in range(len(HORIZONS)))
    rdc6 = (182.9 - 84.5) / (213.4 - 84.5)
    assert f"| mpe/simple_tag_v3 | 6 | {expected} | {rdc6:.2f} |" in table
    # a second policy on the same task is its own run, labelled with it, RDC still beside
    (tmp_path / "mpe_simple_tag_v3_chase").mkdir()
    (folder).rename(tmp_path / "mpe_simple_tag_v3_chase" / "d_horizon")
    table = horizon_table(str(tmp_path))
    assert f"| mpe/simple_tag_v3 [mpe_simple_tag_v3_chase] | 6 | {expected} | {rdc6:.2f} |" in table
    # a user's env (another prey) runs with a label as task: RDC is beside through its layout
    for row in rows:
        row["task"] = "tag_other_prey"
    other = tmp_path / "tag_other_prey" / "d_horizon"
    other.mkdir(parents=True)
    with open(other / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    assert f"| tag_other_prey | 6 | {expected} | – |" in horizon_table(str(tmp_path))
    (other / "settings.json").write_text(json.dumps({"layout": "mpe/simple_tag_v3"}))
    assert f"| tag_other_prey | 6 | {expected} | {rdc6:.2f} |" in horizon_table(str(tmp_path))
    from torchrl_delay.experiments.sweeps import experiment_config

    config = experiment_config(ExperimentConfig("mpe/simple_tag_v3", run="x"), "d_horizon", "out")
    assert config.out_dir == os.path.join("out", "x", "d_horizon") and config.run == "x"


@needs_checkpoints
def test_merge_runs_split_over_seeds_gives_the_single_run(sequential_rows, tmp_path):
    import json
    import shutil

    first, second = tmp_path / "seed0", tmp_path / "seed1"
    run_experiment({**TINY, "seeds": [0], "out_dir": str(first)})
    run_experiment({**TINY, "seeds": [1], "out_dir": str(second)})
    runner.merge_runs(first, second)
    assert _csv_rows(first) == sequential_rows, "seeds joined, rows in the single run's job order"
    merged = json.loads((first / "settings.json").read_text())
    assert merged["seeds"] == [0, 1] and merged["settings"] == TINY["settings"]
    assert "2 seeds x 2 episodes" in (first / "table.md").read_text()

    # a run of another setting (numbers copied: only the bookkeeping is under test here)
    other = tmp_path / "other_setting"
    shutil.copytree(second, other)
    config = json.loads((other / "settings.json").read_text())
    (other / "settings.json").write_text(json.dumps({**config, "settings": ["fixed:2"]}))
    csv_text = (other / "results.csv").read_text()
    (other / "results.csv").write_text(csv_text.replace(TINY["settings"][0], "fixed:2"))
    with pytest.raises(ValueError, match=r"incomplete: 2 .* jobs missing"):
        runner.merge_runs(first, other)  # fixed:2 has seed 1 only
    assert _csv_rows(first) == sequential_rows, "a failed merge writes nothing"

    # a job computed twice must agree exactly; any other config key must be equal
    tampered = tmp_path / "tampered"
    shutil.copytree(second, tampered)
    row = _csv_rows(tampered)[0]
    (tampered / "results.csv").write_text(
        (tampered / "results.csv").read_text().replace(row["mean_return"], "123.0", 1)
    )
    with pytest.raises(ValueError, match="not the same computation"):
        runner.merge_runs(first, tampered)
    (tampered / "settings.json").write_text(json.dumps({**config, "episodes": 3}))
    with pytest.raises(ValueError, match="'episodes' differs"):
        runner.merge_runs(first, tampered)
    runner.merge_runs(first, second)  # merging a run again is a no-op
    assert _csv_rows(first) == sequential_rows

    # split over settings: the settings in the order first seen
    both = tmp_path / "fixed2_both_seeds"
    shutil.copytree(first, both)
    (both / "settings.json").write_text(json.dumps({**merged, "settings": ["fixed:2"]}))
    (both / "results.csv").write_text(
        (both / "results.csv").read_text().replace(TINY["settings"][0], "fixed:2")
    )
    rows = runner.merge_runs(first, both)
    settings = json.loads((first / "settings.json").read_text())["settings"]
    assert settings == [TINY["settings"][0], "fixed:2"]
    assert [(r["seed"], r["setting"]) for r in rows[:3]] == [
        (0, TINY["settings"][0]),
        (0, TINY["settings"][0]),
        (0, "fixed:2"),
    ]
    assert len(rows) == 8 and "| fixed:2 |" in (first / "table.md").read_text()
    # a sweep of plain fixed delays (split over delays) is ordered by delay
    for name in ("fixed:9", "fixed:3"):
        shutil.copytree(second, tmp_path / name)
        (tmp_path / name / "settings.json").write_text(json.dumps({**config, "settings": [name]}))
        text = (tmp_path / name / "results.csv").read_text()
        (tmp_path / name / "results.csv").write_text(text.replace(TINY["settings"][0], name))
    runner.merge_runs(tmp_path / "fixed:9", tmp_path / "fixed:3")
    merged = json.loads((tmp_path / "fixed:9" / "settings.json").read_text())
    assert merged["settings"] == ["fixed:3", "fixed:9"] and merged["seeds"] == [1]


# ----------------------------------------------------------------------------- your own env
def test_own_env_config_errors_say_what_to_give():
    with pytest.raises(ValueError, match=r"give task .* or env"):
        ExperimentConfig(task=None)
    with pytest.raises(ValueError, match="set task to null"):
        ExperimentConfig(env="examples.gym_single_agent:make_env")
    with pytest.raises(ValueError, match="give layout and policy and world_model"):
        ExperimentConfig(task=None, env="examples.gym_single_agent:make_env")
    with pytest.raises(ValueError, match="neither a registered task"):
        runner.resolve_env_factory("vmas/balancee")


@needs_checkpoints
def test_registered_task_through_the_own_env_path_gives_the_same_numbers(tmp_path):
    """A task is a user of the general path: its factory, layout and checkpoints named
    explicitly (no ``task``) give the numbers of the task run."""
    config = {**TINY, "methods": ["undelayed", "stale", "gru_kalman"], "seeds": [0]}
    by_task = run_experiment({**config, "out_dir": str(tmp_path / "task")})
    explicit = {"task": None, "env": "vmas/balance", "layout": "vmas/balance"}
    by_parts = run_experiment({**config, **explicit, "out_dir": str(tmp_path / "parts")})
    assert [r["mean_return"] for r in by_parts] == [r["mean_return"] for r in by_task]
    defaults = run_experiment(
        {**config, "policy": None, "world_model": None, "out_dir": str(tmp_path / "defaults")}
    )
    assert [r["mean_return"] for r in defaults] == [r["mean_return"] for r in by_task]
    settings = json.loads((tmp_path / "defaults" / "settings.json").read_text())
    assert (settings["policy"], settings["world_model"]) == (POLICY, WORLD_MODEL), (
        "the shipped checkpoints are recorded"
    )


@needs_checkpoints
def test_policy_factory_and_objects(tmp_path):
    from torchrl_delay.policies import load_policy

    config = {**TINY, "methods": ["stale"], "seeds": [0], "world_model": None}
    reference = run_experiment({**config, "out_dir": str(tmp_path / "a")})
    policy = load_policy(POLICY, task="vmas/balance")
    by_object = run_experiment({**config, "out_dir": str(tmp_path / "b")}, policy=policy)
    assert [r["mean_return"] for r in by_object] == [r["mean_return"] for r in reference]
    assert json.loads((tmp_path / "b" / "settings.json").read_text())["policy"] == (
        "<ProbabilisticActor>"
    )
    with pytest.raises(TypeError, match="must return a TensorDict module"):
        run_experiment({**config, "out_dir": str(tmp_path / "c")}, policy=lambda env: 3)


def test_paper_sweeps_of_your_own_env():
    from torchrl_delay.experiments.sweeps import default_experiments, experiment_config

    own = ExperimentConfig(
        task=None,
        env="examples.gym_single_agent:make_env",
        layout="examples.gym_single_agent:make_layout",
        policy="examples.gym_single_agent:make_policy",
        world_model="outputs/pendulum.pt",
    )
    assert "d_horizon" not in default_experiments(own.task), "the MPE-only sweep stays MPE's"
    config = experiment_config(own, "a_fixed_delay", "out")
    assert config.out_dir == os.path.join(
        "out", "examples.gym_single_agent_make_env", "a_fixed_delay"
    )
    assert config.env == own.env and config.settings[-1] == "fixed:12"


def test_recovery_interval_matches_a_per_resample_reference():
    from torchrl_delay.experiments.runner import recovery, recovery_interval

    gen = torch.Generator().manual_seed(3)
    for case in range(5):
        n = 3 + case
        und = {s: 10 + float(torch.randn((), generator=gen)) for s in range(n)}
        stale = {s: 2 + float(torch.randn((), generator=gen)) for s in range(n)}
        filt = {s: 6 + 2 * float(torch.randn((), generator=gen)) for s in range(n)}
        rho, low, high = recovery_interval(filt, stale, und, level=0.8, n_boot=500, seed=case)
        mean = [statistics.fmean(x.values()) for x in (filt, stale, und)]
        assert rho == pytest.approx(recovery(mean[0], mean[1], mean[2]))
        # the reference: one resample at a time, the same seed draws
        draws = torch.randint(n, (500, n), generator=torch.Generator().manual_seed(case))
        boot = []
        for row in draws.tolist():
            m, st, u = (statistics.fmean(x[s] for s in row) for x in (filt, stale, und))
            if u - st > 0:
                boot.append((m - st) / (u - st))
        boot = torch.tensor(boot, dtype=torch.float64)
        ref = torch.quantile(boot, torch.tensor([0.1, 0.9], dtype=torch.float64))
        assert (low, high) == pytest.approx(ref.tolist(), rel=1e-9)
        assert low <= rho <= high or not math.isfinite(low)


def test_recovery_interval_without_a_measurable_cost():
    from torchrl_delay.experiments.runner import recovery_interval

    same = {0: 5.0, 1: 6.0, 2: 7.0}
    assert all(math.isnan(v) for v in recovery_interval(same, same, same))
    # a cost just above the paired noise (2.01 standard errors): measurable, so ρ = 0.5, but with
    # more than 1 % of the resamples at no cost, a 99 % interval cannot be given
    gaps = [3, -1, 2, -0.5, 3, -0.5, 2, 1.2]
    und = {s: 10 + g for s, g in enumerate(gaps)}
    stale = dict.fromkeys(range(8), 10.0)
    half = {s: 10 + 0.5 * g for s, g in enumerate(gaps)}
    rho, low, high = recovery_interval(half, stale, und, level=0.99)
    assert rho == pytest.approx(0.5) and (low, high) == (-math.inf, math.inf)
    rho, low, high = recovery_interval(half, stale, und, level=0.9)
    assert (low, high) == pytest.approx((0.5, 0.5))  # the method recovers half of every seed's cost
    with pytest.raises(ValueError, match="common"):
        recovery_interval({0: 1.0}, {1: 1.0}, {2: 1.0})
    with pytest.raises(ValueError, match="level"):
        recovery_interval(same, {0: 1.0, 1: 1.0, 2: 1.0}, same, level=1.5)


def test_the_filter_options_reach_every_filter_of_the_runner(tmp_path, monkeypatch):
    """``filter:`` of the config is what the kinematic and gru_* filters are built with; R changes
    the Kalman rows only (stale and the GRU alone, which resets to each packet, stay)."""
    built = []
    original = runner.BeliefFilter

    def recording(*args, **kwargs):
        built.append(kwargs)
        return original(*args, **kwargs)

    monkeypatch.setattr(runner, "BeliefFilter", recording)
    config = {
        "task": "vmas/balance",
        "policy": POLICY,
        "world_model": WORLD_MODEL,
        "methods": ["stale", "kinematic", "gru_alone", "gru_kalman"],
        "settings": ["fixed:4"],
        "seeds": [0],
        "episodes": 4,
        "max_steps": 30,
        "progress": False,
    }
    options = {
        "measurement_ratio": 0.4,
        "process_noise_scale": 2.0,
        "rollout": "propagated",
        "covariance_cap": 50.0,
        "block_models": "world_model",
    }
    rows = {}
    for name, filt in (("default", {}), ("options", options)):
        out = {**config, "out_dir": str(tmp_path / name), "filter": filt}
        rows[name] = {row["method"]: row["mean_return"] for row in run_experiment(out)}
    assert len(built) == 6 and all(b["measurement_noise"] == "channel" for b in built)
    assert all(b["measurement_ratio"] is None for b in built[:3])
    for b in built[3:]:
        assert {k: b[k] for k in options if k != "block_models"} == {
            k: v for k, v in options.items() if k != "block_models"
        }
    # the default chooses gru_kalman's model per block and reports it; world_model does not
    with open(tmp_path / "default" / "model_choice.json") as f:
        choice = json.load(f)["agents"]
    blocks = {b.name for b in get_layout("vmas/balance")["agents"].blocks}
    assert set(choice["choice_by_horizon"]["4"]) == blocks  # fixed:4 asks for 1..4 steps
    errors = choice["open_loop_error_by_step"]["package"]
    assert set(errors) == {"world_model", "kinematic", "hold"}
    assert len(errors["hold"]) == 12 and errors["hold"][3] > errors["hold"][0]
    assert not (tmp_path / "options" / "model_choice.json").exists()
    assert rows["default"]["stale"] == rows["options"]["stale"]
    assert rows["default"]["gru_kalman"] != rows["options"]["gru_kalman"]
    with pytest.raises(Exception, match="not both"):
        run_experiment({**config, "filter": {"measurement_ratio": 0.4, "measurement_noise": 0.1}})
