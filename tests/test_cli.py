"""Console entry points, the shipped config files, and default output folders."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import pytest

from torchrl_delay.cli import paper_experiments, run_experiment, world_model_report
from torchrl_delay.cli.train_world_model import WorldModelJobConfig
from torchrl_delay.cli.train_world_model import main as train_world_model_main
from torchrl_delay.config import config_to_dict, load_config
from torchrl_delay.experiments import ExperimentConfig

ROOT = Path(__file__).resolve().parents[1]

SCRIPTS = {
    "torchrl-delay-experiment": "torchrl_delay.cli.run_experiment:main",
    "torchrl-delay-paper": "torchrl_delay.cli.paper_experiments:main",
    "torchrl-delay-train-world-model": "torchrl_delay.cli.train_world_model:main",
    "torchrl-delay-world-model-report": "torchrl_delay.cli.world_model_report:main",
    "torchrl-delay-train-policy": "torchrl_delay.cli.train_policy:main",
    "torchrl-delay-evaluate-policies": "torchrl_delay.cli.evaluate_policies:main",
}

EXPERIMENT_CONFIGS = sorted(
    [
        ROOT / "configs/quickstart.yaml",
        *ROOT.glob("configs/balance_*.yaml"),
        *ROOT.glob("configs/paper/*.yaml"),
    ]
)
WORLD_MODEL_CONFIGS = sorted(ROOT.glob("configs/world_model/*.yaml"))


def project_scripts() -> dict[str, str]:
    """``[project.scripts]`` of ``pyproject.toml`` (``name = "module:function"`` lines)."""
    text = (ROOT / "pyproject.toml").read_text().split("[project.scripts]\n", 1)[1]
    lines = text.split("\n[", 1)[0].strip().splitlines()
    return dict(
        (k.strip(), v.strip().strip('"')) for k, _, v in (line.partition("=") for line in lines)
    )


def test_project_scripts():
    scripts = project_scripts()
    assert {k: v for k, v in scripts.items() if k in SCRIPTS} == SCRIPTS
    for target in scripts.values():
        module, _, name = target.partition(":")
        spec = importlib.util.find_spec(module)
        if spec is None:  # a module another part of the package provides
            continue
        assert callable(getattr(importlib.import_module(module), name))


@pytest.mark.parametrize("path", EXPERIMENT_CONFIGS, ids=lambda p: str(p.relative_to(ROOT)))
def test_shipped_experiment_configs_load(path):
    cfg = load_config(ExperimentConfig, path)
    paths = [cfg.policy] + (
        list(cfg.world_model.values()) if isinstance(cfg.world_model, dict) else [cfg.world_model]
    )
    for p in paths:
        assert (ROOT / p).is_file(), f"{path.name}: {p} does not exist"
    assert not Path(cfg.out_dir).is_absolute()


@pytest.mark.parametrize("path", WORLD_MODEL_CONFIGS, ids=lambda p: p.name)
def test_world_model_configs_reproduce_the_shipped_models(path):
    """Each config's settings are those recorded in the shipped model's ``*_curves.json``."""
    cfg = load_config(WorldModelJobConfig, path)
    sub = Path(cfg.out_dir).relative_to("outputs/world_models")
    stem = cfg.name or cfg.task.replace("/", "_")
    folder = ROOT / "artifacts/world_models" / sub
    curves = [
        p
        for p in folder.glob(f"{stem}*_curves.json")
        if p.name == f"{stem}_curves.json" or p.name.startswith(f"{stem}_agent")
    ]
    assert curves, f"{path.name}: no shipped model {folder / stem}*_curves.json"
    for p in curves:
        h = json.loads(p.read_text())
        assert (ROOT / p.with_name(p.name.replace("_curves.json", ".pt"))).is_file()
        recorded, train = h["config"], cfg.train
        for key in (
            "hidden_size",
            "num_layers",
            "epochs",
            "slice_len",
            "num_slices",
            "lr",
            "val_fraction",
            "patience",
            "open_loop_steps",
            "open_loop_weight",
            "open_loop_horizon",
            "select_on",
            "seed",
        ):
            assert recorded[key] == getattr(train, key), (p.name, key)
        assert bool(recorded.get("context_dim")) == (train.context or train.actions)
        known = ["local"] * train.context + ["action"] * train.actions
        assert recorded.get("known_inputs", known) == known, p.name
        if "job" in h:  # the full job config of the run (its out_dir may be given on the CLI)
            # a field added after the model was trained takes its default
            recorded_job = config_to_dict(load_config(WorldModelJobConfig, h["job"]))
            job = {k: v for k, v in recorded_job.items() if k != "out_dir"}
            expected = {k: v for k, v in config_to_dict(cfg).items() if k != "out_dir"}
            assert job == expected, p.name
            continue
        args = h["args"]  # models trained before the job config was recorded
        for key in ("frames", "num_envs", "max_steps", "keep_last_fraction", "seed"):
            assert args[key] == getattr(cfg.data, key), (p.name, key)
        assert (args["policy"] or "heuristic") == cfg.policy == h["policy"]
        assert args["task"] == cfg.task and args["steps_per_epoch"] == train.steps_per_epoch


def test_default_outputs_are_under_outputs():
    assert ExperimentConfig().out_dir.startswith("outputs/")
    assert WorldModelJobConfig().out_dir.startswith("outputs/")
    assert paper_experiments.build_parser().get_default("out").startswith("outputs/")
    for path in EXPERIMENT_CONFIGS + WORLD_MODEL_CONFIGS:
        out = load_config(
            ExperimentConfig if path in EXPERIMENT_CONFIGS else WorldModelJobConfig, path
        ).out_dir
        assert out.startswith("outputs/"), f"{path.name} writes to {out}"


def test_help_lists_config_fields(capsys):
    with pytest.raises(SystemExit) as e:
        run_experiment.main(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert "--config FILE" in text and "KEY=VALUE" in text
    assert "episodes (int, default: 32)" in text
    assert "episodes per (method, setting, seed)" in text
    help_text = paper_experiments.build_parser().format_help()
    assert (
        "--task-config FILE" in help_text and "gamma_kinematic (float, default: 0.5)" in help_text
    )


def test_bad_override_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as e:
        run_experiment.main(["episode=3"])
    assert e.value.code == 2
    assert "did you mean 'episodes'" in capsys.readouterr().err


def test_train_world_model_and_report_end_to_end(tmp_path):
    """A tiny run of the shipped balance config, then the report over its output folder."""
    out = tmp_path / "wm"
    train_world_model_main(
        [
            "--config",
            str(ROOT / "configs/world_model/vmas_balance_heuristic.yaml"),
            f"out_dir={out}",
            "data.num_envs=4",
            "data.frames=120",
            "data.max_steps=30",
            "train.epochs=1",
            "train.hidden_size=8",
            "train.slice_len=10",
        ]
    )
    assert (out / "vmas_balance.pt").is_file()
    h = json.loads((out / "vmas_balance_curves.json").read_text())
    assert h["policy"] == "heuristic" and h["job"]["data"]["frames"] == 120
    assert load_config(WorldModelJobConfig, h["job"]).train.epochs == 1
    report = tmp_path / "report"
    world_model_report.main(["--dir", str(out), "--out", str(report)])
    summary = (report / "summary.md").read_text()
    assert "vmas/balance" in summary
    assert "Validation open-loop RMSE per block" in summary and "package " in summary
    assert set(h["val_open_loop_rmse_blocks"]) == {"package", "line"}
    assert (report / "convergence_all.png").is_file()


def test_run_experiment_cli(tmp_path):
    run_experiment.main(
        [
            "--config",
            str(ROOT / "configs/quickstart.yaml"),
            "--threads",
            "1",
            "methods=[undelayed, stale]",
            "settings=[fixed:2]",
            "seeds=[0]",
            "episodes=2",
            "max_steps=5",
            "progress=false",
            f"out_dir={tmp_path}",
        ]
    )
    rows = (tmp_path / "results.csv").read_text().splitlines()
    assert [r.split(",")[1] for r in rows[1:]] == ["undelayed", "stale"]
    settings = json.loads((tmp_path / "settings.json").read_text())
    assert load_config(ExperimentConfig, settings).episodes == 2


def test_run_experiment_cli_with_your_own_env(tmp_path):
    pytest.importorskip("gymnasium")
    run_experiment.main(
        [
            "task=null",
            "env=examples.gym_single_agent:make_env",
            "layout=examples.gym_single_agent:make_layout",
            "policy=examples.gym_single_agent:make_policy",
            "methods=[undelayed, stale]",
            "settings=[fixed:2]",
            "seeds=[0]",
            "episodes=2",
            "max_steps=10",
            "progress=false",
            f"out_dir={tmp_path}",
        ]
    )
    rows = (tmp_path / "results.csv").read_text().splitlines()
    assert [r.split(",")[:2] for r in rows[1:]] == [
        ["examples.gym_single_agent:make_env", "undelayed"],
        ["examples.gym_single_agent:make_env", "stale"],
    ]


def test_overrides_may_follow_options():
    args = paper_experiments.build_parser().parse_intermixed_args(
        ["--task-config", "t.yaml", "seeds=[0]", "--out", "o", "episodes=2", "--task-config", "u"]
    )
    assert (args.config, args.out) == (["t.yaml", "u"], "o")
    assert args.overrides == ["seeds=[0]", "episodes=2"]


def test_world_model_report_labels_known_inputs():
    """A model's known inputs name its row: the receiver context, its own actions, or both."""
    base = {"task": "mujoco/InvertedPendulum-v5", "group": "agent", "_name": "m"}
    rows = {
        (): {"context_dim": 0},
        ("receiver context",): {"context_dim": 3},  # a checkpoint without known_inputs
        ("own actions",): {"context_dim": 1, "known_inputs": ["action"]},
        ("receiver context", "own actions"): {
            "context_dim": 5,
            "known_inputs": ["local", "action"],
        },
    }
    for names, config in rows.items():
        label = world_model_report.label({**base, "config": config})
        assert label == "mujoco/InvertedPendulum-v5" + "".join(f" + {n}" for n in names)
    joint = world_model_report.label({**base, "config": {"context_dim": 3, "joint": True}})
    assert joint == "mujoco/InvertedPendulum-v5 joint + receiver context"


def test_evaluate_policies_runs_a_recurrent_policy_through_its_inputs():
    """The quality table's evaluation of a recurrent QMIX equals evaluate_policy with its inputs."""
    import torch

    from torchrl_delay.cli.evaluate_policies import evaluate_with_outcome
    from torchrl_delay.layouts import get_layout
    from torchrl_delay.policies import evaluate_policy, load_policy, policy_input_transforms

    task = "mpe/simple_spread_v3"
    policy = load_policy("artifacts/policies/qmix_rnn_mpe_simple_spread_v3.pt")
    assert policy_input_transforms(policy, get_layout(task))  # it reads a recurrent state
    env_kwargs = {"max_steps": 10}
    rets, _ = evaluate_with_outcome(policy, task, 4, 7, env_kwargs)
    inputs = lambda: policy_input_transforms(policy, get_layout(task))  # noqa: E731
    expected = evaluate_policy(policy, task, 4, 7, env_kwargs, transforms=inputs)
    assert torch.allclose(rets, expected)


def test_evaluate_policy_runs_a_recurrent_policy_through_its_own_inputs_by_default():
    """Without ``transforms`` a shipped recurrent QMIX evaluates as with its input transforms (it
    used to stop with a missing-key error for its hidden state), and a feed-forward policy's
    numbers do not change."""
    import torch

    from torchrl_delay.layouts import get_layout
    from torchrl_delay.policies import evaluate_policy, load_policy, policy_input_transforms

    task, env_kwargs = "mpe/simple_spread_v3", {"max_steps": 10}
    policy = load_policy("artifacts/policies/qmix_rnn_mpe_simple_spread_v3.pt")
    inputs = lambda: policy_input_transforms(policy, get_layout(task))  # noqa: E731
    default = evaluate_policy(policy, task, 4, 7, env_kwargs)
    assert torch.equal(default, evaluate_policy(policy, task, 4, 7, env_kwargs, transforms=inputs))
    feed_forward = load_policy("artifacts/policies/qmix_mpe_simple_spread_v3.pt")
    assert not policy_input_transforms(feed_forward, get_layout(task))
    plain = evaluate_policy(feed_forward, task, 4, 7, env_kwargs)
    assert torch.equal(
        plain, evaluate_policy(feed_forward, task, 4, 7, env_kwargs, transforms=list)
    )
