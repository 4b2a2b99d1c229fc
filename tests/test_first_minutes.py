"""What a user meets in the first minutes: fast ``--help``, quiet runs, re-runnable settings,
clear errors, and an installer that does not re-install a set-up venv."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import types
import warnings
from pathlib import Path

import pytest

from torchrl_delay.envs.resolve import callable_label, is_callable_spec, resolve_env_factory

ROOT = Path(__file__).resolve().parents[1]

CLI_MODULES = (
    "run_experiment",
    "paper_experiments",
    "train_world_model",
    "world_model_report",
    "train_policy",
    "evaluate_policies",
)

# ------------------------------------------------------------------------------------ --help


@pytest.mark.parametrize("module", CLI_MODULES)
def test_help_does_not_import_torchrl(module):
    """``--help`` builds its text from the config dataclasses alone: torchrl is never imported."""
    code = (
        "import sys\n"
        f"from torchrl_delay.cli import {module} as cli\n"
        "try:\n"
        "    cli.main(['--help'])\n"
        "except SystemExit as e:\n"
        "    assert e.code == 0, e.code\n"
        "print(sorted(m for m in sys.modules if m == 'torchrl' or m.startswith('torchrl.')))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "usage:" in out.stdout
    assert out.stdout.strip().splitlines()[-1] == "[]", f"{module} --help imported torchrl"


def test_lazy_package_names_still_import():
    import torchrl_delay
    from torchrl_delay.policies import MAPPOConfig
    from torchrl_delay.policies.mappo import MAPPOConfig as from_mappo
    from torchrl_delay.world_model import WorldModelTrainConfig
    from torchrl_delay.world_model.train import WorldModelTrainConfig as from_train

    assert MAPPOConfig is from_mappo and WorldModelTrainConfig is from_train
    assert torchrl_delay.DelayChannel.__name__ == "DelayChannel"
    assert "SeededTransformedEnv" in dir(torchrl_delay)
    with pytest.raises(AttributeError, match="no attribute 'NoSuchName'"):
        torchrl_delay.envs.NoSuchName  # noqa: B018


# -------------------------------------------------------------------------------- warnings


def _torchrl_warnings(record) -> list[str]:
    return [
        str(w.message)
        for w in record
        if "Nested TransformedEnvs" in str(w.message) or "InitTracker" in str(w.message)
    ]


def test_experiment_and_collection_do_not_warn(tmp_path, monkeypatch):
    """No "Nested TransformedEnvs" warning (the runner appends to the task's TransformedEnv) and no
    collector FutureWarning about a missing InitTracker."""
    import torchrl.envs.transforms._base as transforms_base

    from torchrl_delay.experiments import run_experiment
    from torchrl_delay.world_model import collect_streams

    # torchrl warns once per process: make this test see the first time
    monkeypatch.setattr(transforms_base, "_AUTO_UNWRAP_WARNING_EMITTED", False)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")  # pytest's config ignores UserWarning: override it
        run_experiment(
            {
                "methods": ["undelayed", "stale", "gru_kalman"],
                "settings": ["fixed:2"],
                "seeds": [0],
                "episodes": 2,
                "max_steps": 5,
                "progress": False,
                "out_dir": str(tmp_path / "run"),
            }
        )
        collect_streams("vmas/balance", None, num_envs=2, frames=20, max_steps=10)
    assert not _torchrl_warnings(record)


def test_example_collector_does_not_warn(monkeypatch):
    """The torchrl MAPPO recipe of ``examples/own_vmas.py`` passes the collector's
    ``auto_register_policy_transforms`` option (no FutureWarning about an InitTracker)."""
    pytest.importorskip("vmas")
    monkeypatch.syspath_prepend(str(ROOT))
    own_vmas = importlib.import_module("examples.own_vmas")
    monkeypatch.setattr(own_vmas, "MAX_STEPS", 5)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        own_vmas.train_policy(frames=20, num_envs=4)
    assert not _torchrl_warnings(record)


# --------------------------------------------------------------------------- SeededTransformedEnv


def test_seeded_transformed_env_takes_a_list_of_transforms():
    from torchrl.envs import Compose

    from torchrl_delay.channel import DelayChannel, UniformDelay
    from torchrl_delay.envs import make_env
    from torchrl_delay.layouts import get_layout
    from torchrl_delay.seeding import SeededTransformedEnv

    layout = get_layout("vmas/balance")
    ages = []
    for transforms in (
        [DelayChannel(layout, UniformDelay(0, 4))],
        (DelayChannel(layout, UniformDelay(0, 4)),),
        Compose(DelayChannel(layout, UniformDelay(0, 4))),
    ):
        env = SeededTransformedEnv(make_env("vmas/balance", num_envs=2, seed=0), transforms)
        assert isinstance(env.transform, Compose)
        env.set_seed(3)
        ages.append(env.rollout(6)["next", "agents", "block_age"])
    assert all((a == ages[0]).all() for a in ages)
    env = SeededTransformedEnv(
        base_env=make_env("vmas/balance", num_envs=2, seed=0),
        transform=[DelayChannel(layout, UniformDelay(0, 4))],
    )
    assert isinstance(env.transform, Compose)


# ------------------------------------------------------------------- factories of __main__


SCRIPT = """
from torchrl_delay.envs import make_env as _make_env


def make_env(num_envs, seed, max_steps):
    return _make_env("vmas/balance", num_envs=num_envs, seed=seed, max_steps=max_steps)


if __name__ == "__main__":
    raise SystemExit("the script's main block must not run when the factory is loaded")
"""


def _run_as_main(path: Path, monkeypatch) -> types.ModuleType:
    """``path`` executed as the ``__main__`` module (as ``python path`` would, minus the main
    block)."""
    module = types.ModuleType("__main__")
    module.__file__ = str(path)
    source = path.read_text().split('if __name__ == "__main__":')[0]
    exec(compile(source, str(path), "exec"), module.__dict__)
    monkeypatch.setitem(sys.modules, "__main__", module)
    return module


def test_factory_of_main_is_recorded_by_its_file(tmp_path, monkeypatch):
    """``settings.json`` names a ``__main__`` factory ``script.py:make_env``, which resolves."""
    from torchrl_delay.experiments import run_experiment
    from torchrl_delay.layouts import get_layout

    script = tmp_path / "my_experiment.py"
    script.write_text(SCRIPT)
    monkeypatch.chdir(tmp_path)
    main = _run_as_main(script, monkeypatch)
    assert callable_label(main.make_env) == "my_experiment.py:make_env"
    run_experiment(
        {
            "task": None,
            "methods": ["undelayed", "stale"],
            "settings": ["fixed:1"],
            "seeds": [0],
            "episodes": 2,
            "max_steps": 3,
            "progress": False,
            "out_dir": str(tmp_path / "run"),
            "policy": str(ROOT / "artifacts/policies/mappo_vmas_balance.pt"),
        },
        env=main.make_env,
        layout=get_layout("vmas/balance"),
    )
    settings = json.loads((tmp_path / "run" / "settings.json").read_text())
    assert settings["env"] == "my_experiment.py:make_env"
    factory = resolve_env_factory(settings["env"])  # loads the file: its main block does not run
    assert factory.__name__ == "make_env"
    assert factory(num_envs=2, seed=0, max_steps=3).batch_size == (2,)


def test_file_specs():
    assert is_callable_spec("path/to/script.py:make_env")
    assert is_callable_spec("script.py:Factory.build")
    assert not is_callable_spec("artifacts/policies/mappo_vmas_balance.pt")
    assert not is_callable_spec(".py:make_env")
    with pytest.raises(ImportError, match="no such file"):
        resolve_env_factory("no/such/file.py:make_env")


def test_unimportable_function_is_labelled_with_a_note():
    from torchrl_delay.experiments.runner import _label

    def local_factory(**kwargs):  # defined inside a function: no importable name
        return None

    assert callable_label(local_factory) is None
    assert "not importable" in _label(local_factory)


# ----------------------------------------------------------------------------- heuristics


def test_missing_heuristic_package_names_the_pip_command():
    if importlib.util.find_spec("cvxpy") and importlib.util.find_spec("cvxpylayers"):
        pytest.skip("cvxpy and cvxpylayers are installed")
    from torchrl_delay.policies import VmasHeuristicPolicy

    with pytest.raises(ModuleNotFoundError, match="pip install cvxpylayers"):
        VmasHeuristicPolicy("navigation")


# ------------------------------------------------------------------------------- installer


def _fake_venv(tmp_path: Path) -> tuple[Path, Path]:
    """A venv whose ``python`` only logs its arguments (so no real install runs)."""
    venv, log = tmp_path / "venv", tmp_path / "calls.log"
    (venv / "bin").mkdir(parents=True)
    fake = venv / "bin" / "python"
    fake.write_text(f'#!/usr/bin/env bash\necho "$*" >> {log}\n')
    fake.chmod(0o755)
    return venv, log


def _setup(venv: Path, **env) -> None:
    subprocess.run(
        ["bash", str(ROOT / "scripts/setup_env.sh")],
        env={**os.environ, "VENV": str(venv), "PYTHON": sys.executable, **env},
        check=True,
        timeout=60,
    )


def _pip_calls(log: Path) -> int:
    return (
        sum("pip install" in line for line in log.read_text().splitlines()) if log.exists() else 0
    )


def test_setup_skips_the_installs_of_a_set_up_venv(tmp_path):
    venv, log = _fake_venv(tmp_path)
    _setup(venv)
    assert _pip_calls(log) == 2  # torch, then the project
    assert (venv / ".torchrl_delay_setup").is_file()
    _setup(venv)
    assert _pip_calls(log) == 2, "a set-up venv was installed again"
    _setup(venv, TORCH_SPEC="torch")  # another torch spec: install again
    assert _pip_calls(log) == 4
    _setup(venv, TORCH_SPEC="torch", SETUP_FORCE="1")
    assert _pip_calls(log) == 6
    (venv / ".torchrl_delay_setup").write_text("stale\n")  # e.g. pyproject.toml changed
    _setup(venv, TORCH_SPEC="torch")
    assert _pip_calls(log) == 8
