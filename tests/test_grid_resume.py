"""The experiment grid does no repeated work: the cell store, resuming, the undelayed baseline once.

Tiny runs of the shipped VMAS balance policy (2 episodes of 5 steps); jobs are counted by wrapping
the runner's ``_Context.evaluate`` (one call is one rollout of one job).
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

import pytest
import torch

from torchrl_delay.config import config_to_dict, load_config
from torchrl_delay.experiments import cells, runner, sweeps
from torchrl_delay.experiments.backends import map_jobs
from torchrl_delay.experiments.cells import CellStore, run_fingerprint
from torchrl_delay.experiments.config import ExperimentConfig
from torchrl_delay.experiments.runner import run_experiment
from torchrl_delay.experiments.settings import parse_setting

POLICY = "artifacts/policies/mappo_vmas_balance.pt"
needs_policy = pytest.mark.skipif(not os.path.exists(POLICY), reason="needs the balance policy")

TINY = {
    "task": "vmas/balance",
    "policy": POLICY,
    "methods": ["undelayed", "stale", "kinematic"],
    "settings": ["fixed:0", "fixed:3", "uniform:1:4+ge:0.2:2"],
    "seeds": [0, 1],
    "episodes": 2,
    "max_steps": 5,
    "progress": False,
}
#: jobs of TINY: per seed one undelayed, then 3 settings x 2 methods
N_JOBS = 2 * (1 + 3 * 2)


@pytest.fixture
def evaluations(monkeypatch) -> list[tuple[str, str, int]]:
    """Every rollout the runner makes in this process, as ``(method, setting, seed)``."""
    calls: list[tuple[str, str, int]] = []
    evaluate = runner._Context.evaluate

    def counted(self, method, setting, seed):
        calls.append((method, setting.name, seed))
        return evaluate(self, method, setting, seed)

    monkeypatch.setattr(runner._Context, "evaluate", counted)
    return calls


def _csv(out_dir) -> list[dict]:
    with open(Path(out_dir, "results.csv")) as f:
        return list(csv.DictReader(f))


def _table(out_dir) -> list[str]:
    """``table.md`` without its first line's run time."""
    lines = Path(out_dir, "table.md").read_text().splitlines()
    return [lines[0].rsplit(" (", 1)[0], *lines[1:]]


@needs_policy
def test_undelayed_does_not_depend_on_any_part_of_a_setting():
    """The reuse of one undelayed rollout per seed is sound: noise, loss, delay, command delay and
    channel options all leave it unchanged (and they do change the stale view)."""
    config = config_to_dict(load_config(ExperimentConfig, TINY))
    ctx = runner._Context(runner._with_task_defaults(config))
    settings = [
        "none",
        "fixed:6+noise:0.3",
        "uniform:2:6+ge:0.3:2+fifo:false+max:9",
        "action:fixed:3",
        "fixed:4+period:2+hold:0.5",
    ]
    undelayed = [ctx.evaluate("undelayed", parse_setting(s), 0).tolist() for s in settings]
    assert all(u == undelayed[0] for u in undelayed), undelayed
    stale = ctx.evaluate("stale", parse_setting("fixed:6+noise:0.3"), 0).tolist()
    assert stale != undelayed[0], (
        "the setting does change a delayed method, so equality means something"
    )


@needs_policy
def test_undelayed_once_per_seed_and_the_context_once_per_run(tmp_path, evaluations, monkeypatch):
    built = []
    init = runner._Context.__init__
    monkeypatch.setattr(
        runner._Context, "__init__", lambda self, *a, **k: built.append(1) or init(self, *a, **k)
    )
    rows = run_experiment({**TINY, "out_dir": str(tmp_path / "a")})
    assert len(rows) == len(evaluations) == N_JOBS
    undelayed = [e for e in evaluations if e[0] == "undelayed"]
    assert undelayed == [("undelayed", "none", 0), ("undelayed", "none", 1)], (
        "one undelayed rollout per seed for 3 settings"
    )
    assert len(built) == 1, "the context (policy, calibration rollout) is built once per run"
    assert [r["setting"] for r in rows if r["method"] == "undelayed"] == ["none", "none"]
    assert len(list((tmp_path / "a" / "cells").glob("*.json"))) == N_JOBS

    evaluations.clear()
    again = run_experiment({**TINY, "out_dir": str(tmp_path / "a")})
    assert evaluations == [] and len(built) == 1, "all jobs reused: no rollout, no context"
    assert again == rows


@needs_policy
def test_runs_that_differ_in_the_world_model_share_the_jobs_that_do_not_run_it(
    tmp_path, evaluations
):
    """A ``*_per_block`` run beside the task's default (same store, another world model): its
    undelayed, stale and kinematic jobs are the default run's cells, with the same numbers as run
    alone; its GRU jobs run, and differ."""
    models = [
        "artifacts/world_models/vmas_balance.pt",
        "artifacts/world_models/vmas_balance_joint.pt",
    ]
    if not all(os.path.exists(m) for m in models):
        pytest.skip("needs the balance world models")
    base = {
        **TINY,
        "methods": ["undelayed", "stale", "kinematic", "gru_kalman"],
        "settings": ["fixed:3"],
        "cells_dir": str(tmp_path / "cells"),
    }
    first = run_experiment({**base, "world_model": models[0], "out_dir": str(tmp_path / "a")})
    evaluations.clear()
    second = run_experiment({**base, "world_model": models[1], "out_dir": str(tmp_path / "b")})
    assert sorted(evaluations) == [("gru_kalman", "fixed:3", 0), ("gru_kalman", "fixed:3", 1)]
    evaluations.clear()
    alone = run_experiment(
        {**base, "world_model": models[1], "out_dir": str(tmp_path / "c"), "resume": False}
    )
    assert len(evaluations) == 2 * 4, "resume=false: every job of the run"
    assert alone == second, "reused cells: same numbers"

    def by_method(rows, method):
        return [r["mean_return"] for r in rows if r["method"] == method]

    for method in ("undelayed", "stale", "kinematic"):
        assert by_method(first, method) == by_method(second, method), method
    assert by_method(first, "gru_kalman") != by_method(second, "gru_kalman")


@needs_policy
def test_paper_experiments_of_a_task_share_the_jobs_they_have_in_common(
    tmp_path, evaluations, monkeypatch
):
    """Two experiments of one task (the paper's command): the undelayed baseline of a seed and a job
    both list (stale at fixed:3) run once; each experiment's outputs are those of a run alone."""
    from torchrl_delay.cli import paper_experiments

    monkeypatch.setitem(
        sweeps.EXPERIMENTS,
        "a_fixed_delay",
        {"settings": ["fixed:0", "fixed:3"], "methods": TINY["methods"]},
    )
    monkeypatch.setitem(
        sweeps.EXPERIMENTS,
        "c_noise",
        {"settings": ["fixed:3", "fixed:3+noise:0.2"], "methods": ["undelayed", "stale"]},
    )
    task = tmp_path / "task.yaml"
    task.write_text(json.dumps({k: v for k, v in TINY.items() if k not in ("methods", "settings")}))
    out = tmp_path / "paper"
    argv = ["--task-config", str(task), "--experiments", "a_fixed_delay,c_noise", "--out", str(out)]
    paper_experiments.main(argv)
    assert sorted(e for e in evaluations if e[0] == "undelayed") == [
        ("undelayed", "none", 0),
        ("undelayed", "none", 1),
    ], "one undelayed rollout per seed for both experiments"
    assert evaluations.count(("stale", "fixed:3", 0)) == 1
    assert len(evaluations) == 2 * (1 + 2 * 2) + 2 * 1, "c_noise ran only its noise setting"
    assert (out / "cells").is_dir(), "one store for every run under --out"

    evaluations.clear()
    for name in ("a_fixed_delay", "c_noise"):  # each alone, nothing reused
        config = sweeps.experiment_config(
            load_config(ExperimentConfig, task),
            name,
            str(tmp_path / "alone"),
            ["resume=false"],
        )
        run_experiment(config)
        alone = tmp_path / "alone" / "vmas_balance" / name
        assert _csv(alone) == _csv(out / "vmas_balance" / name), name
        assert _table(alone) == _table(out / "vmas_balance" / name), name
    assert len(evaluations) == 2 * (1 + 2 * 2) + 2 * (1 + 2), "resume=false runs every job"

    evaluations.clear()
    paper_experiments.main(argv)  # the same command again: everything is done
    assert evaluations == []


@needs_policy
def test_a_grid_of_two_tasks_runs_in_one_pool_as_each_run_alone(tmp_path, monkeypatch):
    """run_grid: two experiments of different configs in one process pool write what each writes
    run alone, and re-running the grid finds everything done; the experiments must agree on where
    the pool runs."""
    other = {**TINY, "episodes": 3, "settings": ["fixed:2"], "seeds": [3]}
    configs = [
        {**TINY, "out_dir": str(tmp_path / "grid" / "a"), "backend": "process", "workers": 2},
        {**other, "out_dir": str(tmp_path / "grid" / "b"), "backend": "process", "workers": 2},
    ]
    pools = []  # the job lists handed to a pool: the grid's, then the experiments' (all done)
    real_map_jobs = runner.map_jobs

    def counted_map_jobs(fn, jobs, *args, **kwargs):
        pools.append(list(jobs))
        return real_map_jobs(fn, pools[-1], *args, **kwargs)

    monkeypatch.setattr(runner, "map_jobs", counted_map_jobs)
    rows = runner.run_grid(configs)
    assert [len(r) for r in rows] == [N_JOBS, 1 + 2]
    assert [len(p) for p in pools] == [N_JOBS + 1 + 2, 0, 0], "one pool for every job"
    for name, config in zip("ab", (TINY, other), strict=True):
        alone = tmp_path / "alone" / name
        run_experiment({**config, "out_dir": str(alone)})
        assert _csv(alone) == _csv(tmp_path / "grid" / name), name
        assert _table(alone) == _table(tmp_path / "grid" / name), name
    with pytest.raises(ValueError, match="must agree on"):
        runner.run_grid([configs[0], {**configs[1], "workers": 1}])


@needs_policy
def test_a_grid_counts_the_jobs_done_before_and_shared(tmp_path, evaluations):
    """A job two experiments of one store share runs once; a re-run of the grid runs nothing."""
    cells_dir = str(tmp_path / "cells")
    first = {**TINY, "out_dir": str(tmp_path / "a"), "cells_dir": cells_dir}
    second = {**first, "out_dir": str(tmp_path / "b"), "settings": ["fixed:3", "fixed:5"]}
    runner.run_grid([first, second])
    shared = [("undelayed", "none", 0), ("undelayed", "none", 1), ("stale", "fixed:3", 0)]
    for job in shared:
        assert evaluations.count(job) == 1, job
    assert len(evaluations) == N_JOBS + 2 * 2  # second adds fixed:5 for both methods and seeds
    evaluations.clear()
    runner.run_grid([first, second])
    assert evaluations == []


class _Interrupted(Exception):
    pass


@needs_policy
def test_an_interrupted_grid_resumes_with_the_remaining_jobs(tmp_path, evaluations, monkeypatch):
    reference = tmp_path / "reference"
    run_experiment({**TINY, "out_dir": str(reference)})
    k = 5
    evaluate = runner._Context.evaluate

    def dies_after_k(self, method, setting, seed):
        if len(evaluations) >= k:
            raise _Interrupted(f"killed after {k} jobs")
        return evaluate(self, method, setting, seed)

    out = tmp_path / "interrupted"
    evaluations.clear()
    monkeypatch.setattr(runner._Context, "evaluate", dies_after_k)
    with pytest.raises(_Interrupted):
        run_experiment({**TINY, "out_dir": str(out)})
    assert len(list((out / "cells").glob("*.json"))) == k, "each finished job stored at once"
    assert not (out / "results.csv").exists()
    (out / "cells" / ".half-written.tmp").write_text('{"format": 1, "key"')  # a kill mid-write

    monkeypatch.setattr(runner._Context, "evaluate", evaluate)
    ran = []
    monkeypatch.setattr(runner, "_run_batch", _recording(runner._run_batch, ran))
    run_experiment({**TINY, "out_dir": str(out)})
    jobs = [(m, s.name, seed) for m, s, seed in runner._jobs(TINY)]
    assert ran == jobs[k:], "only the jobs not finished before run, in job order"
    assert _csv(out) == _csv(reference), "the outputs of an uninterrupted run"
    assert _table(out) == _table(reference)


def _recording(run_batch, ran: list):
    def record(run, batch):
        ran.extend((job[0], job[1].name, job[2]) for job in batch)
        return run_batch(run, batch)

    return record


@needs_policy
def test_a_changed_number_field_code_or_checkpoint_runs_the_jobs_again(
    tmp_path, evaluations, monkeypatch
):
    out = str(tmp_path / "run")
    first = run_experiment({**TINY, "out_dir": out})
    evaluations.clear()
    # execution fields never change a number: a new out_dir (same cells), progress, workers
    run_experiment(
        {**TINY, "out_dir": str(tmp_path / "elsewhere"), "cells_dir": os.path.join(out, "cells")}
    )
    run_experiment({**TINY, "out_dir": out, "progress": True, "workers": 3})
    assert evaluations == []
    # more seeds: only the new seed's jobs
    run_experiment({**TINY, "seeds": [0, 1, 2], "out_dir": out})
    assert {e[2] for e in evaluations} == {2} and len(evaluations) == N_JOBS // 2
    evaluations.clear()
    for field, value in (("max_steps", 6), ("gamma_kinematic", 0.7), ("calibration_seed", 3)):
        run_experiment({**TINY, field: value, "out_dir": out})
        assert len(evaluations) == N_JOBS, f"{field} changes numbers: every job runs again"
        evaluations.clear()
    monkeypatch.setattr(cells, "_own_digest", lambda: "edited code")
    rows = run_experiment({**TINY, "out_dir": out})
    assert len(evaluations) == N_JOBS, "changed code: every job runs again"
    assert rows == first
    monkeypatch.undo()
    evaluations.clear()
    monkeypatch.setattr(runner._Context, "evaluate", lambda *a: pytest.fail("reused"))
    assert run_experiment({**TINY, "out_dir": out, "resume": True}) == first


def test_the_fingerprint_follows_the_checkpoint_files_and_not_the_grid(tmp_path):
    policy, model = tmp_path / "policy.pt", tmp_path / "model.pt"
    policy.write_bytes(b"weights 1")
    model.write_bytes(b"model 1")
    config = runner._with_task_defaults(
        config_to_dict(
            load_config(
                ExperimentConfig,
                {"policy": str(policy), "world_model": str(model), "seeds": [0]},
            )
        )
    )
    job = ("stale", parse_setting("fixed:6"), 0)

    def key(**changes) -> str:
        return CellStore(tmp_path, run_fingerprint({**config, **changes})).key(job)

    base = key()
    assert key(seeds=[0, 1, 2], settings=["fixed:1"], out_dir="x", backend="process") == key(
        backend="process"
    ), "the grid axes and execution fields are not in a job's fingerprint"
    assert key(episodes=5) != base and key(task="vmas/buzz_wire") != base
    policy.write_bytes(b"weights 2")
    assert key() != base, "new policy weights: a new fingerprint"
    policy.write_bytes(b"weights 1")
    assert key() == base

    def gru_key(**changes) -> str:
        store = CellStore(tmp_path, run_fingerprint({**config, **changes}))
        return store.key(("gru_kalman", parse_setting("fixed:6"), 0))

    gru_base = gru_key()
    model.write_bytes(b"model 2")
    assert gru_key() != gru_base, "new world-model weights: a new fingerprint of a GRU job"
    assert key() == base, "... and the same one of a job without the world model"
    no_gru = ["undelayed", "stale"]
    assert key(methods=no_gru) == key(methods=no_gru, world_model="other.pt"), (
        "an unused world model is not an input"
    )
    other = tmp_path / "other.pt"
    other.write_bytes(b"model 3")
    assert key() == key(world_model=str(other)), "a job without the world model: not an input"
    assert gru_key() != gru_key(world_model=str(other)), "a GRU job: the world model is an input"
    store = CellStore(tmp_path, run_fingerprint(config))
    trace = "artifacts/network/n6_50hz_load.npz"
    if os.path.exists(trace):
        setting = parse_setting(f"trace:{trace}:offset=random+max:12")
        assert store.fingerprint(("stale", setting, 0))["setting_files"][trace] == (
            cells.file_digest(trace)
        )


def test_objects_are_fingerprinted_by_content_or_turn_the_store_off():
    config = runner._with_task_defaults(
        config_to_dict(load_config(ExperimentConfig, {"policy": "<Linear>"}))
    )
    torch.manual_seed(0)
    a, b = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
    assert run_fingerprint(config, {"policy": a}) == run_fingerprint(config, {"policy": a})
    assert run_fingerprint(config, {"policy": a}) != run_fingerprint(config, {"policy": b})
    factory = run_fingerprint(config, {"env": runner.resolve_policy})
    assert (
        factory["objects"]["env"]["callable"] == "torchrl_delay.experiments.runner:resolve_policy"
    )
    with pytest.warns(UserWarning, match="cannot be fingerprinted"):
        assert run_fingerprint(config, {"policy": lambda env: a}) is None


def test_a_cell_is_whole_or_missing(tmp_path):
    store = CellStore(tmp_path, {"config": {}})
    job = ("stale", "fixed:2", 0)
    store.store(job, {"mean_return": math.pi, "std_return": 0.0, "episodes": 3}, seconds=1.0)
    assert store.load(job)["result"]["mean_return"] == math.pi, "floats round-trip exactly"
    assert [p.name for p in tmp_path.iterdir()] == [store.path(job).name], "no temporary file left"
    store.path(job).write_text(store.path(job).read_text()[:40])  # cut short
    assert store.load(job) is None
    cell = {"format": cells.CELL_FORMAT, "key": "another", "result": {}, "seconds": 0}
    store.path(job).write_text(json.dumps(cell))
    assert store.load(job) is None, "a cell of another key is not this job's"


def test_progress_counts_reused_jobs_as_done_and_times_only_the_jobs_run(monkeypatch, capsys):
    import tqdm.std

    clock = [1000.0]
    monkeypatch.setattr(tqdm.std, "time", lambda: clock[0])

    def job(x: int) -> int:
        clock[0] += 10.0  # every job takes 10 s
        return x

    stored = []
    out = map_jobs(job, [1, 2], desc="grid", initial=3, on_result=lambda j, r: stored.append(j))
    assert out == [1, 2] and stored == [1, 2]
    err = capsys.readouterr().err
    assert "3/5" in err, err
    # 1 job in 10 s (not 4 done in 10 s): 1 job left, 10 s to go
    assert "4/5 [00:10<00:10" in err, err
    assert "5/5" in err
    with pytest.raises(ValueError, match="initial"):
        map_jobs(job, [1], initial=-1)


def test_a_failing_job_keeps_the_results_finished_before(tmp_path):
    stored = []
    with pytest.raises(ValueError, match="negative"):
        map_jobs(
            math.factorial, [1, 2, -1, 3], on_result=lambda j, r: stored.append(j), progress=False
        )
    assert stored == [1, 2]
    stored.clear()
    with pytest.raises(ValueError, match="negative"):
        map_jobs(
            math.factorial,
            [1, -1],
            "process",
            workers=1,
            progress=False,
            on_result=lambda j, r: stored.append(j),
        )
    assert stored == [1]


#: a task whose envs can be seeded by segments (MultiAgentBatchEnv), with a recurrent policy and
#: every filter, noise and loss (Tag against the pretrained prey: an env factory of its own)
SEGMENTED = {
    "methods": ["undelayed", "stale", "kinematic", "gru_kalman"],
    "settings": ["fixed:4", "uniform:1:5+ge:0.2:2+noise:0.1"],
    "seeds": [0, 1, 2],
    "episodes": 3,
    "max_steps": 8,
    "progress": False,
}


def _segmented_config() -> dict:
    import yaml

    with open("configs/paper/mpe_simple_tag_v3_pretrained_prey_qmix_rnn.yaml") as f:
        return {**yaml.safe_load(f), **SEGMENTED}


@pytest.mark.skipif(
    not os.path.exists("artifacts/policies/qmix_rnn_mpe_simple_tag_v3_pretrained_prey.pt"),
    reason="needs the recurrent Tag policy",
)
def test_seeds_batched_in_one_env_give_each_seeds_own_numbers(tmp_path, monkeypatch):
    """seed_batch: the seeds of one (method, setting) run in one env of seeds x episodes
    instances (one roll-out per group of seeds), every row equal to the row of that seed run
    alone up to float rounding; a result is stored under its group, so another grouping of the
    same seeds runs again and the same grouping is reused."""
    rollouts = []
    rollout_returns = runner._Context._rollout_returns

    def counted(self, method, setting, seeds):
        rollouts.append((method, setting.name, tuple(seeds)))
        return rollout_returns(self, method, setting, seeds)

    monkeypatch.setattr(runner._Context, "_rollout_returns", counted)
    config = {**_segmented_config(), "cells_dir": str(tmp_path / "cells")}
    alone = run_experiment({**config, "out_dir": str(tmp_path / "alone")})
    assert len(rollouts) == len(alone) == 3 * (1 + 2 * 3)
    rollouts.clear()
    batched = run_experiment({**config, "seed_batch": 2, "out_dir": str(tmp_path / "batched")})
    assert rollouts[:2] == [("undelayed", "none", (0, 1)), ("stale", "fixed:4", (0, 1))]
    assert len(rollouts) == 2 * (1 + 2 * 3), "one roll-out per batch: seeds (0, 1), then (2,)"
    for a, b in zip(_csv(tmp_path / "alone"), _csv(tmp_path / "batched"), strict=True):
        assert {k: a[k] for k in ("method", "setting", "seed")} == {
            k: b[k] for k in ("method", "setting", "seed")
        }
        assert math.isclose(float(a["mean_return"]), float(b["mean_return"]), abs_tol=1e-4)
    # the seeds differ: equal rows would not show that each segment got its own seed
    by_seed = {
        seed: tuple((r["mean_return"], r["std_return"]) for r in batched if r["seed"] == seed)
        for seed in SEGMENTED["seeds"]
    }
    assert len(set(by_seed.values())) == len(by_seed)
    rollouts.clear()
    run_experiment({**config, "seed_batch": 2, "seeds": [0, 1], "out_dir": str(tmp_path / "c")})
    assert rollouts == [], "the group (0, 1) again: its stored results"
    run_experiment({**config, "seed_batch": 2, "seeds": [1, 2], "out_dir": str(tmp_path / "d")})
    assert {r[2] for r in rollouts} == {(1, 2)}, "a new group runs, though each seed ran before"


@needs_policy
def test_an_env_that_cannot_be_seeded_by_segments_runs_a_batch_seed_by_seed(tmp_path, evaluations):
    # VMAS draws every env's reset from torch's global RNG: a batch of seeds runs one by one
    rows = run_experiment({**TINY, "seed_batch": 2, "out_dir": str(tmp_path / "b")})
    assert sorted(evaluations) == sorted((r["method"], r["setting"], r["seed"]) for r in rows)
    run_experiment({**TINY, "out_dir": str(tmp_path / "a")})
    assert _csv(tmp_path / "a") == _csv(tmp_path / "b")


@needs_policy
def test_grid_time_splits_a_grids_cells_over_its_task_configs(tmp_path, capsys):
    """benchmarks/grid_time.py: every cell of a grid of two task configs counts once, for the
    config it belongs to, and the rows add up to the cells' seconds."""
    import importlib.util

    import yaml

    spec = importlib.util.spec_from_file_location(
        "grid_time", Path(__file__).resolve().parents[1] / "benchmarks" / "grid_time.py"
    )
    grid_time = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(grid_time)
    other = {**TINY, "episodes": 3, "settings": ["fixed:2"], "seeds": [3]}
    paths = []
    for name, config in (("tiny", TINY), ("other", other)):
        paths.append(tmp_path / f"{name}.yaml")
        paths[-1].write_text(yaml.safe_dump(config))
    cells_dir = tmp_path / "grid" / "cells"
    runner.run_grid(
        [
            {**TINY, "out_dir": str(tmp_path / "grid" / "a"), "cells_dir": str(cells_dir)},
            {**other, "out_dir": str(tmp_path / "grid" / "b"), "cells_dir": str(cells_dir)},
        ]
    )
    stored = [json.loads(p.read_text()) for p in cells_dir.glob("*.json")]
    assert len(stored) == N_JOBS + 1 + 2
    out = tmp_path / "grid_time.md"
    argv = ["--out", str(tmp_path / "grid"), "--wall", "12", "--command", "the grid's command"]
    grid_time.main([*argv, "--configs", *map(str, paths), "--write", str(out)])
    text = out.read_text()
    rows = [line.split(" | ") for line in text.splitlines() if line.startswith("| `")]
    assert [int(r[2]) for r in rows] == [N_JOBS, 1 + 2], "jobs per config"
    assert [r[3] for r in rows] == [f"{N_JOBS * 2 * 5:,}", f"{3 * 3 * 5:,}"], "instance-steps"
    total = sum(c["seconds"] for c in stored)
    assert f"Cells' seconds in all: {total:.0f} s" in text
    assert "cells of no listed config: 0" in text and "the grid's command" in text
