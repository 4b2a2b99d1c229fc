"""The second task of ``benchmarks/unseen_tasks.py`` (VMAS ``transport``): its env factory and
layout pass torchrl's spec check behind a delay channel, and its heuristic policy acts on the
delayed view."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_delay.channel import DelayChannel, FixedDelay

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "unseen_tasks.py"


def _benchmark():
    spec = importlib.util.spec_from_file_location("unseen_tasks_benchmark", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass looks its module up there
    spec.loader.exec_module(module)
    return module


def test_transport_env_and_layout_behind_the_channel():
    bench = _benchmark()
    layout = bench.make_transport_layout()
    base = bench.make_transport_env(num_envs=2, seed=0, max_steps=10)
    layout.validate(base.observation_spec)
    env = TransformedEnv(base, DelayChannel(layout, FixedDelay(3), seed=0))
    check_env_specs(env, seed=0)
    td = env.rollout(6, bench.transport_policy(tiny=False, seed=0), break_when_any_done=False)
    assert td["agents", "action"].shape == (2, 6, 4, 2)
    age = td["next", "agents", "block_age"]
    assert int(age[:, -1].min()) == 3  # the package block arrives three steps late
    assert {t.name for t in bench.TASKS} == {"wind_flocking", "transport"}
