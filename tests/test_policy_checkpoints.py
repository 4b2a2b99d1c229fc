"""Policy configs and checkpoints: every config file mirrors its dataclass, every shipped checkpoint
loads through its config dataclass and acts as recorded, and every broken checkpoint raises
PolicyCheckpointError naming the file."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest
import torch
import yaml
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_delay.config import ConfigError, load_config
from torchrl_delay.envs import make_env
from torchrl_delay.policies import (
    ChaseConfig,
    MAPPOConfig,
    PolicyCheckpointError,
    QMIXConfig,
    build_actor,
    load_policy,
    read_meta,
    save_policy,
)
from torchrl_delay.policies.inputs import RecurrentState

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = {"mappo": MAPPOConfig, "qmix": QMIXConfig, "chase": ChaseConfig}
CONFIG_FILES = sorted(p for a in CONFIGS for p in (ROOT / "configs").glob(f"{a}_*.yaml"))
SHIPPED = sorted(
    p
    for p in (ROOT / "artifacts" / "policies").rglob("*.pt")
    if not p.stem.endswith("_train_state")
)
#: deterministic actions of every shipped policy on fixed random observations
RECORDED = ROOT / "tests" / "data" / "shipped_policy_actions.json"
REFERENCE = json.loads(RECORDED.read_text())
TASK = "vmas/balance"
TINY = {"task": TASK, "env": {"max_steps": 10}, "actor": {"num_cells": [8]}}


def _field_names(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


@pytest.mark.parametrize("path", CONFIG_FILES, ids=lambda p: p.name)
def test_config_file_mirrors_its_dataclass_field_for_field(path):
    raw = yaml.safe_load(path.read_text())
    cls = CONFIGS[raw["algorithm"]]
    config = load_config(cls, path)
    assert list(raw) == _field_names(cls), "top-level keys in dataclass order"
    for key, value in raw.items():
        sub = getattr(config, key)
        if dataclasses.is_dataclass(sub):
            assert list(value) == _field_names(type(sub)), key
    assert config.name == path.stem and config.algorithm == raw["algorithm"]
    for line in path.read_text().splitlines():  # product text: no development history
        assert not any(w in line.lower() for w in ("session", "stage ", "issue")), line


def test_configs_are_validated():
    with pytest.raises(ConfigError, match="lr must be > 0"):
        load_config(MAPPOConfig, {**TINY, "lr": -1.0})
    with pytest.raises(ConfigError, match="must be a finite number"):
        load_config(MAPPOConfig, {**TINY, "gamma": float("inf")})
    with pytest.raises(ConfigError, match=r"minibatch_size must be in \[1, 100\]"):
        load_config(MAPPOConfig, {**TINY, "frames_per_batch": 100, "minibatch_size": 400})
    with pytest.raises(ConfigError, match=r"env\.max_steps"):
        load_config(MAPPOConfig, {"task": TASK})
    with pytest.raises(ConfigError, match="task must be one of"):
        load_config(MAPPOConfig, {**TINY, "task": "vmas/balancee"})
    with pytest.raises(ConfigError, match="has algorithm 'mappo', got 'qmix'"):
        load_config(MAPPOConfig, {**TINY, "algorithm": "qmix"})
    with pytest.raises(ConfigError, match="activation: must be one of"):
        load_config(MAPPOConfig, {**TINY, "actor": {"activation": "gelu"}})
    config = load_config(
        MAPPOConfig, TINY, ["terminal_bonus.value=1", "terminal_bonus.min_reward=-5"]
    )
    assert config.terminal_bonus.min_reward == -5.0 and config.group == "agents"
    assert config.name == "mappo_vmas_balance" and config.actor.activation == "tanh"


def fixture_actions(path: Path) -> dict[str, list]:
    """Deterministic actions of the shipped policy at ``path`` on fixed random observations
    (4 per group, ``torch.randn`` from seed 0; a recurrent policy at its first step)."""
    meta = read_meta(path)
    policy = load_policy(path, task=meta["task"])
    generator = torch.Generator().manual_seed(0)
    obs = {
        g: torch.randn(4, d["n_agents"], d["obs_dim"], generator=generator)
        for g, d in meta["dims"].items()
    }
    td = TensorDict({g: {"observation": o} for g, o in obs.items()}, [4])
    for spec in getattr(policy, "policy_inputs", []):
        if isinstance(spec, RecurrentState):  # a recurrent policy at the first step of an episode
            td.set(spec.key, torch.zeros(4, spec.n_agents, spec.hidden))
            td.set("is_init", torch.ones(4, 1, dtype=torch.bool))
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        out = policy(td)
    return {g: out[g, "action"].tolist() for g in meta["dims"]}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_checkpoint_loads_through_its_config_and_acts_as_recorded(path):
    meta = read_meta(path)
    load_config(CONFIGS[meta["algorithm"]], meta["config"])  # the stored dict is a valid config
    if path.stem not in REFERENCE:
        pytest.fail(
            f"{path.stem} has no recorded actions in {RECORDED.name}: after checking the policy, "
            f"record them with `python tests/test_policy_checkpoints.py {path.relative_to(ROOT)}`"
        )
    have = fixture_actions(path)
    assert set(have) == set(REFERENCE[path.stem]), "groups"
    for group, want in REFERENCE[path.stem].items():
        torch.testing.assert_close(torch.tensor(have[group]), torch.tensor(want), atol=1e-6, rtol=0)


@pytest.fixture
def tiny_policy(tmp_path):
    env = make_env(TASK, num_envs=2, seed=0, max_steps=10)
    save_policy(
        build_actor(TINY, env), tmp_path / "p", {"task": TASK, "algorithm": "mappo", "config": TINY}
    )
    return tmp_path / "p.pt", tmp_path / "p.json"


def _raises_naming(path: Path, match: str, load_path=None):
    with pytest.raises(PolicyCheckpointError, match=match) as err:
        load_policy(load_path or path)
    assert str(path) in str(err.value), err.value
    return str(err.value)


def test_a_text_file_as_weights_names_the_file(tiny_policy):
    pt, _ = tiny_policy
    pt.write_text("version https://git-lfs.github.com/spec/v1\noid sha256:0\nsize 1\n")
    _raises_naming(pt, "Git LFS pointer")
    pt.write_text("not a checkpoint\n")
    _raises_naming(pt, "a text file")


def test_truncated_weights_name_the_file(tiny_policy):
    pt, _ = tiny_policy
    pt.write_bytes(pt.read_bytes()[:100])
    _raises_naming(pt, "truncated or corrupt")


def test_bad_or_missing_metadata_names_the_file(tiny_policy):
    pt, js = tiny_policy
    text = js.read_text()
    js.write_text(text[:-20])
    _raises_naming(js, "not valid JSON", pt)
    js.write_text(json.dumps({"task": TASK}))
    _raises_naming(js, r"lacks \['algorithm', 'config'\]", pt)
    js.unlink()
    _raises_naming(js, "No policy metadata", pt)


def test_missing_weights_name_the_file(tiny_policy):
    pt, _ = tiny_policy
    pt.unlink()
    _raises_naming(pt, "No policy weights")


def test_unknown_algorithm_and_invalid_config_name_the_file(tiny_policy):
    pt, js = tiny_policy
    meta = json.loads(js.read_text())
    js.write_text(json.dumps({**meta, "algorithm": "dqn"}))
    assert "register_policy_builder" in _raises_naming(js, "algorithm 'dqn'", pt)
    js.write_text(json.dumps({**meta, "config": {**meta["config"], "lr": "fast"}}))
    _raises_naming(js, "not a valid MAPPOConfig", pt)


def test_weights_of_another_network_name_the_file(tiny_policy, tmp_path):
    _, js = tiny_policy
    other = tmp_path / "other"
    shutil.copy(js, other.with_suffix(".json"))
    env = make_env(TASK, num_envs=2, seed=0, max_steps=10)
    wide = {**TINY, "actor": {"num_cells": [16]}}
    torch.save(build_actor(wide, env).state_dict(), other.with_suffix(".pt"))
    _raises_naming(other.with_suffix(".pt"), "do not fit")


if __name__ == "__main__":  # record the fixture actions of newly shipped policies
    import sys

    for arg in sys.argv[1:]:
        REFERENCE[Path(arg).stem] = fixture_actions(Path(arg).resolve())
        print("recorded", Path(arg).stem)
    RECORDED.write_text(json.dumps(REFERENCE, sort_keys=True) + "\n")
