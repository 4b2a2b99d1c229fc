"""A batched TorchRL env over several single-instance multi-agent envs (mpe2, MaMuJoCo).

TorchRL's ``PettingZooWrapper`` runs 3-7x slower than the raw envs here (its ``__getattr__``
forwarding and per-step spec bookkeeping), crashes on MaMuJoCo's step infos, and a ``SerialEnv`` of
them adds a tensordict round trip per instance. :class:`MultiAgentBatchEnv` is a plain
:class:`~torchrl.envs.EnvBase` of batch ``[num_envs]`` that steps ``num_envs`` instances in one Python
loop and writes preallocated numpy buffers, so one step costs one tensordict, not ``num_envs``.

Keys follow ``PettingZooWrapper`` (so policies, layouts and losses see the same thing): per group
``(group, "observation")`` ``[N, n_agents, obs]``, ``(group, "action")`` (``Categorical`` indices
``[N, n_agents]`` for discrete spaces, ``Bounded`` ``[N, n_agents, act]`` for boxes),
``(group, "reward")`` and ``(group, "done" | "terminated" | "truncated")`` ``[N, n_agents, 1]``, and the
env-level ``"done" | "terminated" | "truncated"`` ``[N, 1]``. *Decision*: an instance's episode ends
when any of its agents is done (mpe2 and MaMuJoCo end all agents together anyway), and every agent of
it carries the env-level flags. Partial resets (``"_reset"`` at the root or in a group) reset only
the flagged instances; stepping an instance whose episode has ended without resetting it is an error.

Instances implement the small :class:`AgentInstance` protocol: :class:`ParallelEnvInstance` adapts
any PettingZoo ``ParallelEnv``; :class:`MPEInstance` steps an mpe2 ``raw_env``'s world directly
(what its AEC ``step`` does once per cycle, minus the agent-by-agent bookkeeping: about 2x faster,
checked equal to the PettingZoo API in the tests); :class:`MaMuJoCoInstance` does the same for a
MaMuJoCo ``parallel_env``, stepping its single-agent MuJoCo env directly. An
:class:`InstanceBatch` steps all instances at once (:class:`~torchrl_delay.envs.mpe_batch.MPEBatch`,
:class:`~torchrl_delay.envs.mujoco_batch.MaMuJoCoBatch`). Agents driven by a fixed
*scripted* policy (the prey of ``simple_tag``) act inside the instance: they have no action or
reward entry, but their observation is reported under their group (``scripted_group_map``) for
analysis.

Seeding: ``set_seed(s)`` makes the next reset of instance ``i`` use the ``i``-th seed spawned from
``numpy.random.SeedSequence(s)``; later resets continue each instance's own generator, so a seeded env
replays exactly. *Why not* ``s + i``: the experiments evaluate seeds ``0, 1, 2, ...`` on batches of
instances, and with ``s + i`` seeds ``s`` and ``s + 1`` would share all but one episode.

Example:
    >>> import mpe2.simple_spread_v4 as spread
    >>> from torchrl.envs.utils import check_env_specs
    >>> from torchrl_delay.envs.batched import MPEInstance, MultiAgentBatchEnv
    >>> env = MultiAgentBatchEnv(
    ...     [MPEInstance(spread.raw_env(max_cycles=25)) for _ in range(4)],
    ...     group_map={"agent": ["agent_0", "agent_1", "agent_2"]},
    ...     seed=0,
    ... )
    >>> check_env_specs(env)
    >>> td = env.rollout(25)
    >>> td["next", "agent", "observation"].shape, bool(td["next", "truncated"][:, -1].all())
    (torch.Size([4, 25, 3, 18]), True)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from types import SimpleNamespace
from typing import Protocol

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

__all__ = [
    "AgentInstance",
    "InstanceBatch",
    "MPEInstance",
    "MaMuJoCoInstance",
    "MultiAgentBatchEnv",
    "ParallelEnvInstance",
    "flee_action",
]

ScriptedPolicy = Callable[[np.ndarray], object]


class AgentInstance(Protocol):
    """One multi-agent env instance, in the minimal form :class:`MultiAgentBatchEnv` steps.

    ``agents`` are the agents that take actions from outside (in order); ``scripted_agents`` act by
    themselves. ``reset`` returns the observation of every agent in ``agents + scripted_agents``;
    ``step`` takes one action per controlled agent and returns (observations, rewards of the
    controlled agents, terminated, truncated) with env-level flags.
    """

    agents: list[str]
    scripted_agents: list[str]

    def observation_space(self, agent: str): ...

    def action_space(self, agent: str): ...

    def reset(self, seed: int | None) -> list[np.ndarray]: ...

    def step(self, actions: Sequence) -> tuple[list[np.ndarray], list[float], bool, bool]: ...


class InstanceBatch(Protocol):
    """All instances of a :class:`MultiAgentBatchEnv` stepped at once, as arrays (e.g.
    :class:`~torchrl_delay.envs.mpe_batch.MPEBatch`): the same agents and spaces as
    :class:`AgentInstance`, and ``len()`` instances.

    ``reset(indices, seeds)`` resets those instances; ``step(actions)`` takes ``[N, U]`` actions
    (each controlled agent's action flattened, in ``agents`` order: ``U = len(agents)`` for
    discrete actions, the sum of the action sizes for boxes) and returns the controlled agents' rewards ``[N, len(agents)]`` and the terminated and
    truncated flags ``[N]``; ``observations()`` is each agent's ``[N, obs]`` observation, in
    ``agents + scripted_agents`` order, after the last reset or step.
    """

    agents: list[str]
    scripted_agents: list[str]

    def __len__(self) -> int: ...

    def observation_space(self, agent: str): ...

    def action_space(self, agent: str): ...

    def reset(self, indices: Sequence[int], seeds: Sequence[int | None]) -> None: ...

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def observations(self) -> list[np.ndarray]: ...


class ParallelEnvInstance:
    """Adapts a PettingZoo ``ParallelEnv`` to :class:`AgentInstance` (infos are dropped).

    Args:
        env: the parallel env.
        scripted: ``{agent: policy}``: agents whose action is ``policy(its observation)``.
    """

    def __init__(self, env, scripted: dict[str, ScriptedPolicy] | None = None) -> None:
        self.env = env
        self.scripted = dict(scripted or {})
        self.scripted_agents = [a for a in env.possible_agents if a in self.scripted]
        self.agents = [a for a in env.possible_agents if a not in self.scripted]
        self._all = self.agents + self.scripted_agents
        self._last: dict[str, np.ndarray] = {}

    def observation_space(self, agent: str):
        return self.env.observation_space(agent)

    def action_space(self, agent: str):
        return self.env.action_space(agent)

    def reset(self, seed: int | None) -> list[np.ndarray]:
        obs, _ = self.env.reset(seed=seed)
        self._last = obs
        return [obs[a] for a in self._all]

    def step(self, actions: Sequence) -> tuple[list[np.ndarray], list[float], bool, bool]:
        act = dict(zip(self.agents, actions))
        for a in self.scripted_agents:
            act[a] = self.scripted[a](self._last[a])
        obs, rew, term, trunc, _ = self.env.step(act)
        self._last = obs
        return (
            [obs[a] for a in self._all],
            [float(rew[a]) for a in self.agents],
            any(term.values()),
            any(trunc.values()),
        )


class MPEInstance:
    """An mpe2 ``raw_env`` stepped through its world directly (no AEC agent-by-agent loop).

    Does per step what ``SimpleEnv.step`` does when the last agent of a cycle acts: set every
    agent's action, ``_execute_world_step()`` (physics, rewards with ``local_ratio``), count the
    cycle, ``is_terminal`` then ``max_cycles``; observations are ``scenario.observation`` as float32,
    as ``observe`` returns them.

    Args:
        raw_env: an mpe2 ``raw_env(...)`` (e.g. ``mpe2.simple_spread_v4.raw_env(max_cycles=25)``),
            discrete actions.
        scripted: ``{agent: policy}`` for agents acting by a fixed policy of their observation.
    """

    def __init__(self, raw_env, scripted: dict[str, ScriptedPolicy] | None = None) -> None:
        self.env = raw_env.unwrapped
        if self.env.continuous_actions:
            raise ValueError("MPEInstance supports discrete actions (continuous_actions=False).")
        self.scripted = dict(scripted or {})
        names = list(self.env.possible_agents)
        self.scripted_agents = [a for a in names if a in self.scripted]
        self.agents = [a for a in names if a not in self.scripted]
        self._world_agents = {a.name: a for a in self.env.world.agents}
        self._order = [self._world_agents[a] for a in self.agents + self.scripted_agents]
        self._index = {name: i for i, name in enumerate(names)}
        self._obs: list[np.ndarray] = []

    def observation_space(self, agent: str):
        return self.env.observation_space(agent)

    def action_space(self, agent: str):
        return self.env.action_space(agent)

    def _observe(self) -> list[np.ndarray]:
        scenario, world = self.env.scenario, self.env.world
        self._obs = [scenario.observation(a, world).astype(np.float32) for a in self._order]
        return self._obs

    def reset(self, seed: int | None) -> list[np.ndarray]:
        self.env.reset(seed=seed)
        return self._observe()

    def step(self, actions: Sequence) -> tuple[list[np.ndarray], list[float], bool, bool]:
        env = self.env
        current = [None] * env.num_agents
        for name, action in zip(self.agents, actions):
            current[self._index[name]] = int(action)
        n = len(self.agents)
        for k, name in enumerate(self.scripted_agents):
            current[self._index[name]] = int(self.scripted[name](self._obs[n + k]))
        env.current_actions = current
        env._execute_world_step()
        env.steps += 1
        terminated = bool(env.scenario.is_terminal(env.world))
        truncated = not terminated and env.steps >= env.max_cycles
        return self._observe(), [env.rewards[a] for a in self.agents], terminated, truncated


class MaMuJoCoInstance:
    """A MaMuJoCo ``parallel_env`` stepped through its single-agent MuJoCo env directly.

    Does per step what ``MultiAgentMujocoEnv.step`` does through its wrappers: the agents' actions
    scattered into the global action (an index array computed once from MaMuJoCo's own
    ``map_local_actions_to_global_action``), the *unwrapped* single-agent ``step`` (the same MuJoCo
    calls, rewards and termination), the time limit of its ``TimeLimit`` wrapper counted here, and
    every agent's observation. When an agent's observation is a plain selection of ``qpos`` /
    ``qvel`` / ``qfrc_actuator`` entries (Walker2d, HalfCheetah, Hopper, ...), it is one gather from
    those arrays, checked against MaMuJoCo's ``build_obs`` at the first reset; otherwise (extra
    observation functions, body quantities: Reacher, Ant) each agent's observation comes from
    MaMuJoCo's own builder. Single-agent scenarios (no ``agent_obsk``) see the env's observation.

    *Decision*: the PettingZoo layer (per-step dicts, the action mapping's asserts, ``build_obs``'s
    list building) and the Gymnasium wrappers cost more than MuJoCo's own step on Walker2d; this
    replays them exactly (checked equal to :class:`ParallelEnvInstance` in the tests) at about half
    the Python cost per step. The PassiveEnvChecker and OrderEnforcing wrappers only check the first
    call and the call order, which :class:`MultiAgentBatchEnv` guarantees.

    Args:
        env: ``gymnasium_robotics.mamujoco_v1.parallel_env(scenario, agent_conf, ...)``.

    Example:
        >>> from gymnasium_robotics import mamujoco_v1
        >>> from torchrl_delay.envs.batched import MaMuJoCoInstance, MultiAgentBatchEnv
        >>> make = lambda: MaMuJoCoInstance(mamujoco_v1.parallel_env("Walker2d", "2x3"))
        >>> env = MultiAgentBatchEnv([make(), make()], {"agent": ["agent_0", "agent_1"]}, seed=0)
        >>> env.rollout(5)["next", "agent", "observation"].shape
        torch.Size([2, 5, 2, 12])
    """

    def __init__(self, env) -> None:
        self.env = env
        self.agents = list(env.possible_agents)
        self.scripted_agents = []
        self.single = env.single_agent_env.unwrapped  # the MuJoCo env MaMuJoCo wraps
        self.max_steps = _time_limit(env.single_agent_env)
        self._steps = 0
        # the global action's entries in the agents' concatenated actions (None: one agent)
        self.action_index = self._action_index()
        # per agent, indices into [qpos, qvel, qfrc_actuator] (None: MaMuJoCo's builder)
        self.gather: list[np.ndarray] | None = None
        self._checked = False

    def observation_space(self, agent: str):
        return self.env.observation_space(agent)

    def action_space(self, agent: str):
        return self.env.action_space(agent)

    def _action_index(self) -> np.ndarray | None:
        """Position in the global action of each entry of the agents' concatenated actions."""
        sizes = [int(np.prod(self.env.action_space(a).shape)) for a in self.agents]
        if self.env.agent_obsk is None:
            return None
        probe, start = {}, 0
        for agent, size in zip(self.agents, sizes):
            probe[agent] = np.arange(start, start + size, dtype=np.float64)
            start += size
        # global[g] = concatenated[index[g]]
        return self.env.map_local_actions_to_global_action(probe).astype(np.int64)

    def _plan_gather(self) -> list[np.ndarray] | None:
        """Per agent, indices into ``[qpos, qvel, qfrc_actuator]`` that give its observation, or
        ``None`` if some agent's observation is not such a selection.

        MaMuJoCo's ``build_obs`` runs once on a stand-in of the data whose arrays hold each entry's
        flat position, so its output is the indices; body quantities, or an extra observation
        function that reads anything else, fail on the stand-in or give non-indices (``None``).
        The caller checks the result against the real builder before using it.
        """
        from gymnasium_robotics.envs.multiagent_mujoco.obsk import build_obs

        env, data = self.env, self.single.data
        nq, nv = data.qpos.size, data.qvel.size
        size = nq + 2 * nv
        probe = SimpleNamespace(
            qpos=np.arange(nq, dtype=np.float64),
            qvel=nq + np.arange(nv, dtype=np.float64),
            qfrc_actuator=nq + nv + np.arange(nv, dtype=np.float64),
        )
        out = []
        for k_dict in env.k_dicts:
            try:
                idx = build_obs(
                    probe, k_dict, env.local_categories, env.mujoco_globals, env.global_categories
                )
            except (AttributeError, TypeError, ValueError, IndexError):
                return None
            idx = np.asarray(idx, dtype=np.float64).reshape(-1)
            if not (np.all(idx == np.round(idx)) and np.all((idx >= 0) & (idx < size))):
                return None
            out.append(idx.astype(np.int64))
        return out

    def observe(self, single_obs: np.ndarray | None) -> list[np.ndarray]:
        """Every agent's observation from the current MuJoCo data (``single_obs``: the single-agent
        env's own observation, what a single-agent scenario sees)."""
        if self.env.agent_obsk is None:
            return [single_obs]
        if self.gather is not None:
            data = self.single.data
            flat = np.concatenate([data.qpos, data.qvel, data.qfrc_actuator])
            return [flat[i] for i in self.gather]
        return [self.env._get_obs_agent(i) for i in range(len(self.agents))]

    def reset(self, seed: int | None) -> list[np.ndarray]:
        observations, _ = self.env.reset(seed=seed)
        self._steps = 0
        if not self._checked and self.env.agent_obsk is not None:
            # plan the gather once, and keep it only if it reproduces MaMuJoCo's own observations
            self._checked = True
            self.gather = self._plan_gather()
            if self.gather is not None:
                mine = self.observe(None)
                if any(not np.array_equal(m, observations[a]) for m, a in zip(mine, self.agents)):
                    self.gather = None
        return [observations[a] for a in self.agents]

    def step(self, actions: Sequence) -> tuple[list[np.ndarray], list[float], bool, bool]:
        flat = np.concatenate([np.asarray(a, dtype=np.float64).reshape(-1) for a in actions])
        if self.action_index is not None:
            flat = flat[self.action_index]
        obs, reward, terminated, truncated, _ = self.single.step(flat)
        self._steps += 1
        truncated = bool(truncated) or self._steps >= self.max_steps
        reward = float(reward)
        return self.observe(obs), [reward] * len(self.agents), bool(terminated), truncated


def _time_limit(env) -> float:
    """The ``max_episode_steps`` of the first ``TimeLimit`` wrapper around ``env`` (inf if none)."""
    while env is not None:
        limit = getattr(env, "_max_episode_steps", None)
        if limit is not None:
            return int(limit)
        env = getattr(env, "env", None)
    return float("inf")


def flee_action(observation: np.ndarray, num_adversaries: int = 3, num_obstacles: int = 2) -> int:
    """A scripted prey for ``simple_tag``: run from the adversaries, stay inside the arena.

    From the prey's own observation (``[vel 2, pos 2, obstacles 2*k, adversaries 2*n, ...]``): the
    desired direction is the sum of unit vectors pointing away from each adversary weighted by
    ``1 / distance`` (the nearest dominates), plus a pull back to the centre that grows beyond
    ``|x| = 0.8`` (the prey is penalised outside ``0.9``). The discrete action (1 left, 2 right,
    3 down, 4 up) best aligned with it is taken. Deterministic, so the task stays a fixed MDP for
    the predators. *Decision*: RDC used a pretrained prey; a scripted one needs no extra training
    and keeps the predators' task reproducible, but it makes Tag returns incomparable with RDC's.

    Example:
        >>> import numpy as np
        >>> obs = np.zeros(14, dtype=np.float32)
        >>> obs[8:10] = (0.3, 0.0)  # first adversary to the right, the others far away
        >>> obs[10:14] = (5.0, 5.0, 5.0, -5.0)
        >>> flee_action(obs)  # go left
        1
    """
    pos = observation[2:4]
    start = 4 + 2 * num_obstacles
    rel = observation[start : start + 2 * num_adversaries].reshape(num_adversaries, 2)
    dist = np.linalg.norm(rel, axis=1, keepdims=True) + 1e-6
    direction = -(rel / dist**2).sum(0)
    excess = np.clip(np.abs(pos) - 0.8, 0.0, None)
    direction = direction - 20.0 * np.sign(pos) * excess
    moves = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
    return int(np.argmax(moves @ direction)) + 1


def _space_spec(space, shape: tuple[int, ...], categorical: bool, device):
    """TorchRL spec of a gymnasium space, with ``shape`` (batch and agent dims) in front."""
    from gymnasium import spaces

    if isinstance(space, spaces.Discrete):
        if not categorical:
            raise NotImplementedError("one-hot actions are not supported; use categorical.")
        return Categorical(int(space.n), shape=shape, dtype=torch.int64, device=device)
    if isinstance(space, spaces.Box):
        low = torch.as_tensor(space.low, dtype=torch.float32)
        high = torch.as_tensor(space.high, dtype=torch.float32)
        full = (*shape, *space.shape)
        if torch.isfinite(low).all() and torch.isfinite(high).all():
            return Bounded(low.expand(full), high.expand(full), shape=full, device=device)
        return Unbounded(shape=full, dtype=torch.float32, device=device)
    raise NotImplementedError(f"unsupported space {space!r}")


class MultiAgentBatchEnv(EnvBase):
    """``num_envs`` multi-agent env instances as one TorchRL env of batch ``[num_envs]``.

    Args:
        instances: the instances (:class:`AgentInstance`), all of the same task, stepped one after
            the other; or an :class:`InstanceBatch` that steps them all at once.
        group_map: ``{group: [agent names]}`` covering every controlled agent exactly once; the agents
            of a group must share observation and action spaces.
        scripted_group_map: ``{group: [agent names]}`` of the scripted agents whose observation is
            reported (observation only); default: none reported.
        device: the device of the output tensors.
        seed: seeds the instances (``set_seed``).

    Raises:
        ValueError: if ``group_map`` does not cover the controlled agents exactly, or mixes spaces.
    """

    def __init__(
        self,
        instances: Sequence[AgentInstance] | InstanceBatch,
        group_map: dict[str, list[str]],
        scripted_group_map: dict[str, list[str]] | None = None,
        device="cpu",
        seed: int | None = None,
    ) -> None:
        if not len(instances):
            raise ValueError("MultiAgentBatchEnv needs at least one instance.")
        n = len(instances)
        super().__init__(device=device, batch_size=torch.Size([n]))
        batched = callable(getattr(instances, "observations", None))
        self.batch: InstanceBatch | None = instances if batched else None
        self.instances = None if batched else list(instances)
        first = instances if batched else self.instances[0]
        scripted_group_map = dict(scripted_group_map or {})
        mapped = [a for agents in group_map.values() for a in agents]
        if sorted(mapped) != sorted(first.agents):
            raise ValueError(
                f"group_map must list every controlled agent once: got {mapped}, "
                f"the instances control {first.agents}."
            )
        bad = [a for agents in scripted_group_map.values() for a in agents]
        if not set(bad) <= set(first.scripted_agents):
            raise ValueError(
                f"scripted_group_map lists {bad}, but the scripted agents are {first.scripted_agents}."
            )
        self.group_map = {g: list(a) for g, a in group_map.items()}
        self.scripted_group_map = {g: list(a) for g, a in scripted_group_map.items()}
        order = first.agents + first.scripted_agents
        # positions of each group's agents in an instance's observation list / reward list
        self._obs_index = {
            g: [order.index(a) for a in agents]
            for g, agents in {**self.group_map, **self.scripted_group_map}.items()
        }
        self._act_index = {
            g: [first.agents.index(a) for a in agents] for g, agents in group_map.items()
        }
        self._make_specs(first)
        self._obs_buf = {
            g: np.zeros((n, len(idx), *first.observation_space(order[idx[0]]).shape), np.float32)
            for g, idx in self._obs_index.items()
        }
        self._rew_buf = np.zeros((n, len(first.agents)), np.float32)
        self._term_buf = np.zeros(n, bool)
        self._trunc_buf = np.zeros(n, bool)
        self._ended = np.ones(n, bool)  # needs a reset before the first step
        self._pending_seeds: list[int | None] = [None] * n
        if seed is not None:
            self.set_seed(seed)

    # ------------------------------------------------------------------------------- specs
    def _make_specs(self, first: AgentInstance) -> None:
        n, dev = self.batch_size[0], self.device
        obs, act, rew, done = {}, {}, {}, {}
        flag = {
            k: Categorical(2, shape=(n, 1), dtype=torch.bool, device=dev)
            for k in ("done", "terminated", "truncated")
        }
        for group, agents in {**self.group_map, **self.scripted_group_map}.items():
            spaces = [first.observation_space(a) for a in agents]
            if any(s.shape != spaces[0].shape for s in spaces):
                raise ValueError(
                    f"group {group!r} mixes observation shapes {[s.shape for s in spaces]}."
                )
            shape = (n, len(agents))
            obs[group] = Composite(
                observation=Unbounded(
                    shape=(*shape, *spaces[0].shape), dtype=torch.float32, device=dev
                ),
                shape=shape,
            )
            if group not in self.group_map:
                continue
            action_spaces = [first.action_space(a) for a in agents]
            if any(s != action_spaces[0] for s in action_spaces):
                raise ValueError(f"group {group!r} mixes action spaces {action_spaces}.")
            act[group] = Composite(
                action=_space_spec(action_spaces[0], shape, True, dev), shape=shape
            )
            rew[group] = Composite(
                reward=Unbounded(shape=(*shape, 1), dtype=torch.float32, device=dev), shape=shape
            )
            done[group] = Composite(
                {k: Categorical(2, shape=(*shape, 1), dtype=torch.bool, device=dev) for k in flag},
                shape=shape,
            )
        self.observation_spec = Composite(obs, shape=(n,), device=dev)
        self.action_spec = Composite(act, shape=(n,), device=dev)
        self.reward_spec = Composite(rew, shape=(n,), device=dev)
        self.done_spec = Composite({**flag, **done}, shape=(n,), device=dev)

    # ------------------------------------------------------------------------------- helpers
    def _write_obs(self, i: int | slice, observations: list[np.ndarray]) -> None:
        """Write instance ``i``'s observations (or, ``i`` a slice, every instance's ``[N, obs]``)."""
        for g, idx in self._obs_index.items():
            buf = self._obs_buf[g]
            for k, j in enumerate(idx):
                buf[i, k] = observations[j]

    def _output(self, with_reward: bool) -> TensorDictBase:
        n, dev = self.batch_size[0], self.device
        term = torch.from_numpy(self._term_buf.copy()).view(n, 1)
        trunc = torch.from_numpy(self._trunc_buf.copy()).view(n, 1)
        done = term | trunc
        out: dict = {"done": done, "terminated": term, "truncated": trunc}
        rewards = torch.from_numpy(self._rew_buf.copy())
        for g, idx in self._obs_index.items():
            entry = {"observation": torch.from_numpy(self._obs_buf[g].copy())}
            if g in self.group_map:
                m = len(idx)
                entry.update(
                    done=done.unsqueeze(1).expand(n, m, 1).clone(),
                    terminated=term.unsqueeze(1).expand(n, m, 1).clone(),
                    truncated=trunc.unsqueeze(1).expand(n, m, 1).clone(),
                )
                if with_reward:
                    entry["reward"] = rewards[:, self._act_index[g]].unsqueeze(-1)
            out[g] = TensorDict(entry, batch_size=(n, len(idx)))
        return TensorDict(out, batch_size=self.batch_size).to(dev)

    def _reset_mask(self, tensordict: TensorDictBase | None) -> np.ndarray:
        n = self.batch_size[0]
        if tensordict is None:
            return np.ones(n, bool)
        mask = None
        for key in ("_reset", *((g, "_reset") for g in self.group_map)):
            value = tensordict.get(key, None)
            if value is not None:
                v = value.reshape(n, -1).any(-1).cpu().numpy()
                mask = v if mask is None else mask | v
        return np.ones(n, bool) if mask is None else mask

    # ------------------------------------------------------------------------------- EnvBase
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = self._reset_mask(tensordict)
        indices = np.flatnonzero(mask)
        seeds = [self._pending_seeds[i] for i in indices]
        for i in indices:
            self._pending_seeds[i] = None
        if self.batch is not None:
            self.batch.reset(indices.tolist(), seeds)
            self._write_obs(slice(None), self.batch.observations())
        else:
            for i, seed in zip(indices, seeds, strict=True):
                self._write_obs(i, self.instances[i].reset(seed))
        self._ended[indices] = False
        self._term_buf[indices] = self._trunc_buf[indices] = False
        return self._output(with_reward=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._ended.any():
            raise RuntimeError(
                f"instances {np.flatnonzero(self._ended).tolist()} ended their episode and were not "
                "reset: reset them (a '_reset' mask) before stepping, e.g. with env.step_and_maybe_reset."
            )
        actions = {g: tensordict.get((g, "action")).detach().cpu().numpy() for g in self.group_map}
        if self.batch is not None:
            columns = [None] * len(self.batch.agents)
            for g, idx in self._act_index.items():
                for k, j in enumerate(idx):
                    columns[j] = actions[g][:, k].reshape(len(self.batch), -1)
            rewards, terminated, truncated = self.batch.step(np.concatenate(columns, axis=1))
            self._write_obs(slice(None), self.batch.observations())
            self._rew_buf[:] = rewards
            self._term_buf[:], self._trunc_buf[:] = terminated, truncated
            self._ended[:] = terminated | truncated
            return self._output(with_reward=True)
        n_controlled = len(self.instances[0].agents)
        for i, instance in enumerate(self.instances):
            flat = [None] * n_controlled
            for g, idx in self._act_index.items():
                for k, j in enumerate(idx):
                    flat[j] = actions[g][i, k]
            obs, rewards, terminated, truncated = instance.step(flat)
            self._write_obs(i, obs)
            self._rew_buf[i] = rewards
            self._term_buf[i], self._trunc_buf[i] = terminated, truncated
            self._ended[i] = terminated or truncated
        return self._output(with_reward=True)

    def _set_seed(self, seed: int | None) -> None:
        n = self.batch_size[0]
        if seed is None:
            self._pending_seeds = [None] * n
            return
        self.set_segment_seeds([seed])

    def set_segment_seeds(self, seeds: Sequence[int]) -> None:
        """Seed the instances as ``len(seeds)`` equal segments: instance ``i`` of segment ``k`` starts
        as instance ``i`` of an env of ``N / len(seeds)`` instances seeded ``seeds[k]``
        (:func:`torchrl_delay.seeding.seed_segments`)."""
        n = self.batch_size[0]
        if not seeds or n % len(seeds):
            raise ValueError(f"{len(seeds)} segment seeds cannot split {n} instances equally.")
        per_segment = n // len(seeds)
        self._pending_seeds = [
            int(child.generate_state(1)[0])
            for seed in seeds
            for child in np.random.SeedSequence(int(seed)).spawn(per_segment)
        ]
