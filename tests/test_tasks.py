"""The seven benchmark tasks: env construction, specs, layouts and their meaning on real data."""

from __future__ import annotations

import functools

import pytest
import torch
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import check_env_specs

from torchrl_delay.envs import TASKS, ShareAgentFeatures, make_env
from torchrl_delay.envs.transforms import others_index
from torchrl_delay.layouts import GroupLayout, LayoutError, get_layout

ATOL = 1e-5

#: For each task: the extra it needs, and for each agent-sourced block (by name prefix) the slice of
#: the *sender's own* observation that the block carries (in the absolute frame).
SEMANTICS = {
    "vmas/balance": (None, {}),
    "vmas/buzz_wire": (None, {"teammate_": (0, 4)}),
    "mpe/simple_spread_v3": ("mpe2", {"other_": (2, 4)}),
    "mpe/simple_tag_v3": ("mpe2", {"adversary_": (2, 4), "prey_pos": (2, 4), "prey_vel": (0, 2)}),
    "mamujoco/Walker2d-2x3": ("gymnasium_robotics", {"neighbour": (4, 5)}),
    "mamujoco/Reacher-2x1": ("gymnasium_robotics", {"neighbour": (0, 2)}),
    "mujoco/InvertedPendulum-v5": ("gymnasium_robotics", {}),
}


def _require(task: str) -> None:
    extra = SEMANTICS[task][0]
    if extra is not None:
        pytest.importorskip(extra)


def _sender(name: str, groups: set[str]) -> tuple[str, int]:
    """``"agent:adversary_1"`` -> (group, index) in the tensordict."""
    agent = name.split(":", 1)[1]
    if agent in groups:  # one group per agent (Reacher)
        return agent, 0
    prefix, index = agent.rsplit("_", 1)
    group = prefix if prefix in groups else prefix + "s"  # VMAS names agents "agent_j" in "agents"
    assert group in groups, (name, groups)
    return group, int(index)


def _check_semantics(task: str, td) -> None:
    """Every block means what the layout says, on rollout data (root and next observations)."""
    layout = get_layout(task)
    sender_features = SEMANTICS[task][1]
    keys = td.keys(include_nested=True)  # (iterating a TensorDict itself walks its batch dim)
    groups = {
        k[0] for k in keys if isinstance(k, tuple) and k[-1] == "observation" and k[0] != "next"
    }
    obs = {g: torch.cat([td[g, "observation"], td["next", g, "observation"]]) for g in groups}
    for gl in layout:
        comm = gl.to_absolute(obs[gl.group])  # [T, ..., n, C]
        for block, sl in zip(gl.blocks, gl.block_slices):
            value = comm[..., sl]
            if block.source_of(0) == "self":
                # The receiver's own sensors: the block is its own (absolute) features.
                own = obs[gl.group][..., block.features]
                assert torch.allclose(value, own, atol=ATOL), block.name
                continue
            if block.source_of(0).startswith("entity:"):
                # Every receiver sees the same entity at the same step.
                assert torch.allclose(value, value[..., :1, :].expand_as(value), atol=ATOL), (
                    block.name
                )
                continue
            prefix = next(p for p in sender_features if block.name.startswith(p))
            start, stop = sender_features[prefix]
            for i in range(gl.n_agents):
                group, j = _sender(block.source_of(i), groups)
                own = obs[group][..., j, start:stop]
                assert not (group == gl.group and j == i), (
                    f"{block.name}: agent {i} is its own source"
                )
                assert torch.allclose(value[..., i, :], own, atol=ATOL), (block.name, i, group, j)


@pytest.mark.parametrize("task", TASKS)
def test_task_env_specs_layout_rollout_semantics(task):
    _require(task)
    torch.manual_seed(0)
    env = make_env(task, num_envs=2, seed=0)
    try:
        check_env_specs(env)
        layout = get_layout(task)
        layout.validate(env.observation_spec)
        for gl in layout:
            assert env.observation_spec[gl.obs_key].dtype == torch.float32
        td = env.rollout(6, break_when_any_done=False)  # (random actions topple the pendulum)
        assert td.batch_size[:2] == torch.Size([2, 6])
        _check_semantics(task, td)
    finally:
        env.close()


def test_balance_entities_identical_for_all_agents():
    # balance: the whole communicated vector (package and line state) is the same for every agent.
    env = make_env("vmas/balance", num_envs=2, seed=1)
    td = env.rollout(4)
    comm = get_layout("vmas/balance")["agents"].to_absolute(td["next", "agents", "observation"])
    assert torch.allclose(comm, comm[..., :1, :].expand_as(comm), atol=ATOL)


def test_unknown_task_lists_known_tasks():
    with pytest.raises(ValueError, match="Known tasks") as err:
        make_env("vmas/nope")
    assert all(t in str(err.value) for t in TASKS)


def test_get_layout_uses_size_kwargs():
    pytest.importorskip("mpe2")
    env = make_env("mpe/simple_spread_v3", N=4, max_cycles=10)
    layout = get_layout("mpe/simple_spread_v3", N=4, max_cycles=10)
    layout.validate(env.observation_spec)
    assert layout["agent"].obs_dim == 24 and layout["agent"].n_blocks == 4 + 3
    env = make_env("mpe/simple_tag_v3", num_adversaries=2, num_obstacles=1)
    get_layout("mpe/simple_tag_v3", num_adversaries=2, num_obstacles=1).validate(
        env.observation_spec
    )
    with pytest.raises(ValueError, match=r"fixed entity slots; \['num_agent_neighbors'\]"):
        get_layout("mpe/simple_spread_v3", num_agent_neighbors=1)
    with pytest.raises(KeyError, match="Known tasks"):
        get_layout("vmas/nope")


def test_wrong_layout_raises_layout_error():
    pytest.importorskip("mpe2")
    tag = make_env("mpe/simple_tag_v3")
    # The spread layout describes group "agent" with 18 features; tag's prey group has 14.
    with pytest.raises(LayoutError, match=r"\('agent', 'observation'\).*18.*14"):
        get_layout("mpe/simple_spread_v3").validate(tag.observation_spec)
    balance = make_env("vmas/balance")
    wrong = GroupLayout(group="agents", obs_dim=15, n_agents=3, blocks=())
    with pytest.raises(LayoutError, match=r"\('agents', 'observation'\).*15.*16"):
        wrong.validate(balance.observation_spec)
    with pytest.raises(LayoutError, match="adversary"):
        get_layout("mpe/simple_tag_v3").validate(balance.observation_spec)


def test_episode_length_and_seeding():
    pytest.importorskip("mpe2")
    env = make_env("mpe/simple_spread_v3", max_steps=3)
    assert env.batch_size == torch.Size([1])
    assert env.rollout(10).shape == torch.Size([1, 3])
    a = make_env("mpe/simple_spread_v3", num_envs=2, seed=3).reset()["agent", "observation"]
    b = make_env("mpe/simple_spread_v3", num_envs=2, seed=3).reset()["agent", "observation"]
    assert torch.equal(a, b)
    assert not torch.equal(a[0], a[1])  # instances are seeded distinctly


def test_parallel_env_spread_rollout():
    pytest.importorskip("mpe2")
    env = ParallelEnv(2, functools.partial(make_env, "mpe/simple_spread_v3", num_envs=2))
    env.set_seed(0)
    try:
        td = env.rollout(3)
        assert td.batch_size == torch.Size([2, 2, 3])
        get_layout("mpe/simple_spread_v3").validate(env.observation_spec)
        _check_semantics("mpe/simple_spread_v3", td)
    finally:
        env.close()


def test_share_agent_features_order_and_spec():
    assert others_index(3).tolist() == [1, 2, 0, 2, 0, 1]
    t = ShareAgentFeatures(group="agents", features=(1, 3))
    obs = torch.arange(2 * 3 * 4, dtype=torch.float32).reshape(2, 3, 4)
    out = t._apply_transform(obs)
    assert out.shape == (2, 3, 4 + 2 * 2)
    assert torch.equal(out[..., :4], obs)
    for i in range(3):
        others = [j for j in range(3) if j != i]
        expected = torch.cat([obs[:, j, 1:3] for j in others], dim=-1)
        assert torch.equal(out[:, i, 4:], expected)


def test_vmas_time_limit_is_truncation_with_the_native_dynamics():
    """The StepCounter time limit: ``truncated`` (not ``terminated``) at ``max_steps``, and the
    trajectory is the one VMAS's own ``max_steps`` gives for the same seed and actions."""
    from torchrl.envs.libs.vmas import VmasEnv

    actions = torch.rand(8, 3, 3, 2) * 2 - 1
    builders = (
        lambda: make_env("vmas/balance", num_envs=3, seed=5, max_steps=6),
        lambda: VmasEnv("balance", num_envs=3, seed=5, max_steps=6, continuous_actions=True),
    )
    out = []
    for build in builders:  # VMAS draws from torch's global RNG: build and run one at a time
        e = build()
        td = e.reset()
        steps = []
        for a in actions:
            td["agents", "action"] = a
            stepped, td = e.step_and_maybe_reset(td)
            steps.append(stepped["next"])
        out.append(steps)
    for ours, theirs in zip(*out):
        torch.testing.assert_close(ours["agents", "observation"], theirs["agents", "observation"])
        assert torch.equal(ours["done"], theirs["done"])
    last = out[0][5]
    assert last["truncated"].all() and last["done"].all() and not last["terminated"].any()
    assert out[1][5]["terminated"].all()  # what VMAS itself reports
    assert not out[0][4]["done"].any()


def test_resolve_callable_imports_and_passes_callables_through():
    from torchrl_delay.envs.resolve import resolve_callable

    assert resolve_callable("torchrl_delay.envs:make_env") is make_env
    assert resolve_callable("os.path:join.__call__")("a", "b").endswith("b")  # dotted attribute
    assert resolve_callable(make_env) is make_env


@pytest.mark.parametrize(
    "spec, error, words",
    [
        ("vmas/balance", ValueError, "module:function"),
        ("no_such_module_xyz:f", ImportError, "no_such_module_xyz"),
        ("torchrl_delay.envs:no_such_fn", AttributeError, "no_such_fn"),
        ("torchrl_delay.envs:TASKS", TypeError, "not a callable"),
        (3, TypeError, "int"),
    ],
)
def test_resolve_callable_errors_name_the_problem(spec, error, words):
    from torchrl_delay.envs.resolve import resolve_callable

    with pytest.raises(error, match=words):
        resolve_callable(spec)


def test_resolve_layout_and_env_factory():
    from torchrl_delay.envs import resolve_env_factory, resolve_layout
    from torchrl_delay.layouts import Block, ObservationLayout, Segment

    group = GroupLayout(None, 3, None, (Block("angle", (Segment(0, 2),)),))
    assert resolve_layout(group) == ObservationLayout("observation", (group,))
    assert resolve_layout(lambda: group)[None] == group
    assert resolve_layout("vmas/balance") == get_layout("vmas/balance")
    with pytest.raises(TypeError, match="must return an ObservationLayout or a GroupLayout"):
        resolve_layout(lambda: 3)
    with pytest.raises(KeyError, match="Known tasks"):
        resolve_layout("vmas/balancee")
    assert resolve_env_factory("vmas/balance").func is make_env
    with pytest.raises(ValueError, match="neither a registered task"):
        resolve_env_factory("vmas/balancee")


def test_inverted_pendulum_is_gymnasiums_task_without_smoothing():
    """``mujoco/InvertedPendulum-v5``: the observation is Gymnasium's ``(qpos, qvel)``, the action is
    executed as given (no actuation smoothing), a fall is ``terminated`` and the time limit
    ``truncated``."""
    pytest.importorskip("gymnasium_robotics")
    task = "mujoco/InvertedPendulum-v5"
    env = make_env(task, num_envs=2, seed=0, max_steps=5)
    assert get_layout(task)["agent"].local_index.numel() == 0  # every feature is delayed
    td = env.reset()
    gym_env = env.batch.instances[0].env.single_agent_env.unwrapped
    assert gym_env.spec.id == "InvertedPendulum-v5"
    action = torch.tensor([[[0.7]], [[-0.3]]])
    td["agent", "action"] = action
    nxt = env.step(td)["next"]
    state = torch.as_tensor(gym_env._get_obs(), dtype=torch.float32)
    torch.testing.assert_close(nxt["agent", "observation"][0, 0], state)
    assert gym_env.data.ctrl[0] == pytest.approx(0.7)
    # Holding the pole still for 5 steps reaches the time limit: truncated, not terminated.
    td = env.rollout(10, lambda t: t.set(("agent", "action"), torch.zeros(2, 1, 1)))
    assert td.shape[-1] == 5 and td["next", "truncated"][:, -1].all()
    assert not td["next", "terminated"].any()
    # Pushing hard one way topples the pole within the limit: terminated.
    env = make_env(task, num_envs=1, seed=0, max_steps=300)
    td = env.rollout(300, lambda t: t.set(("agent", "action"), torch.full((1, 1, 1), 3.0)))
    assert td.shape[-1] < 300 and td["next", "terminated"][:, -1].all()
    reward = td["next", "agent", "reward"].flatten()
    assert (reward[:-1] == 1).all() and reward[-1] == 0  # v5: +1 per step the pole stays up
