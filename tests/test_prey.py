"""EPyMARL's pretrained simple_tag prey: same actions as the published network, in the env, licensed.

``data/epymarl_tag_prey_fixture.pt`` holds 1,400 prey observations (1,200 from simple_tag roll-outs
with random predators, 200 perturbed off that distribution) and the greedy actions that EPyMARL's own
``DDPG`` module computed for them from the published ``prey_params.pt``.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_delay.envs import make_env
from torchrl_delay.envs.prey import PREY_WEIGHTS, PretrainedPrey

FIXTURE = "tests/data/epymarl_tag_prey_fixture.pt"


@pytest.fixture(scope="module")
def fixture():
    data = torch.load(FIXTURE, weights_only=True)
    return data["observation"].numpy(), data["action"].numpy()


def test_actions_equal_the_published_network(fixture):
    obs, actions = fixture
    prey = PretrainedPrey()
    assert np.array_equal(prey.act(obs), actions)
    assert [prey(o) for o in obs[:50]] == actions[:50].tolist()
    assert len(set(actions.tolist())) == 5  # the fixture exercises every action


def test_licence_and_notice_ship_beside_the_weights():
    assets = PREY_WEIGHTS.parent
    assert "Apache License" in (assets / "epymarl_tag_prey.LICENSE").read_text()
    notice = (assets / "NOTICE").read_text()
    assert "uoe-agents/epymarl" in notice and "epymarl_tag_prey.pt" in notice


def test_tag_env_with_the_pretrained_prey():
    """The env's prey plays as EPyMARL's ``PretrainedTag``: greedy on its current observation."""
    from torchrl_delay.envs.batched import MPEInstance
    from torchrl_delay.envs.factory import _mpe_module

    env = make_env("mpe/simple_tag_v3", num_envs=2, seed=0, prey="pretrained")
    assert isinstance(env.batch.scripted["agent_0"], PretrainedPrey)  # MPEBatch's worlds
    module, prey = _mpe_module("simple_tag"), PretrainedPrey()
    rng = np.random.default_rng(0)
    predator_actions = rng.integers(0, 5, size=(25, 3))
    # the reference: PettingZoo's parallel API, the prey acting on its last observation
    reference = module.parallel_env(max_cycles=25)
    obs, _ = reference.reset(seed=7)
    instance = MPEInstance(module.raw_env(max_cycles=25), scripted={"agent_0": prey})
    ours = instance.reset(seed=7)
    prey_actions = []
    for t in range(25):
        actions = {f"adversary_{k}": int(predator_actions[t, k]) for k in range(3)}
        actions["agent_0"] = prey(obs["agent_0"])
        prey_actions.append(actions["agent_0"])
        obs, *_ = reference.step(actions)
        ours, *_ = instance.step(predator_actions[t])
        assert np.allclose(ours[-1], obs["agent_0"], atol=1e-6)
        assert np.allclose(ours[0], obs["adversary_0"], atol=1e-6)
    assert len(set(prey_actions)) > 1  # the prey really moved by its network
    # the flee rule is another prey: the same predator actions give other episodes
    flee = MPEInstance(
        module.raw_env(max_cycles=25),
        scripted=dict(make_env("mpe/simple_tag_v3", num_envs=1).batch.scripted),
    )
    flee.reset(seed=7)
    for t in range(25):
        other, *_ = flee.step(predator_actions[t])
    assert not np.allclose(other[-1], ours[-1])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"prey": "smart"}, "prey must be one of"),
        ({"prey": "pretrained", "num_adversaries": 4}, "3 predators, 1 prey and 2 obstacles"),
    ],
)
def test_bad_prey_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_env("mpe/simple_tag_v3", num_envs=1, **kwargs)


def test_corrupted_weights_are_refused(tmp_path):
    state = torch.load(PREY_WEIGHTS, weights_only=True)
    cases = {
        "nan": {**state, "fc2.bias": torch.full_like(state["fc2.bias"], float("nan"))},
        "int": {**state, "fc1.weight": state["fc1.weight"].long()},
        "missing": {k: v for k, v in state.items() if k != "fc3.bias"},
        "shape": {**state, "fc2.weight": state["fc2.weight"][:, :64]},
        "var": {**state, "in_fn.running_var": -state["in_fn.running_var"]},
    }
    matches = {
        "nan": "NaN or infinite",
        "int": "floating-point",
        "missing": "missing",
        "shape": "do not follow",
        "var": "positive",
    }
    for name, bad in cases.items():
        path = tmp_path / f"{name}.pt"
        torch.save(bad, path)
        with pytest.raises(ValueError, match=matches[name]):
            PretrainedPrey(path)
    with pytest.raises(ValueError, match="no prey weights"):
        PretrainedPrey(tmp_path / "absent.pt")
    with pytest.raises(ValueError, match="14-feature"):
        PretrainedPrey().act(np.zeros((2, 16), dtype=np.float32))
