"""mpe2 ``simple_tag`` and ``simple_spread`` stepped for a whole batch of instances at once.

:class:`~torchrl_delay.envs.batched.MPEInstance` steps one mpe2 world at a time, and in a Tag job
of the experiment runner that Python (a collision force per pair of entities, two-element NumPy
arrays, per-agent observation lists) is most of the cost. :class:`MPEBatch` keeps the positions
and velocities of ``N`` worlds in ``[N, entities, 2]`` arrays and does what ``World.step``,
``_execute_world_step`` and the scenario's ``reward`` / ``observation`` do, each operation on all
worlds at once.

*Decision*: the same floating-point operations in the same order as mpe2, element by element (the
collision forces accumulate pair by pair in mpe2's order, the speed limit is mpe2's expression,
the rewards are summed as mpe2 sums them), so that every number equals mpe2's exactly: the tests
step both side by side and compare observations, rewards and flags bit for bit. Faster kernels
(a pairwise distance matrix, a vectorised reduction) would sum in another order, and a policy's
argmax may then flip on a near tie.

*Decision*: one mpe2 env serves every world's reset: world ``i`` keeps its own random generator
(``seeding.np_random(seed)`` at a seeded reset, continued at the next ones, as each mpe2 env
does), the scenario's ``reset_world`` draws the start from it, and the state is copied into the
arrays, so episodes start exactly where ``N`` separate envs would start them; building ``N`` mpe2
envs (spaces, renderer state) took half of a 25-step Tag evaluation.

Supported: the default full observability (no ``num_*_neighbors``, no ``radius``), no curriculum,
no termination on success, discrete actions, no action noise; :func:`supports` says whether a
``raw_env`` qualifies (else use :class:`~torchrl_delay.envs.batched.MPEInstance`).

Example:
    >>> import mpe2.simple_spread_v4 as spread
    >>> from torchrl_delay.envs.batched import MultiAgentBatchEnv
    >>> from torchrl_delay.envs.mpe_batch import MPEBatch
    >>> batch = MPEBatch(spread.raw_env(max_cycles=25), num_worlds=4)
    >>> env = MultiAgentBatchEnv(batch, {"agent": ["agent_0", "agent_1", "agent_2"]}, seed=0)
    >>> env.rollout(25)["next", "agent", "observation"].shape
    torch.Size([4, 25, 3, 18])
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from gymnasium.utils import seeding

from torchrl_delay.envs.batched import ScriptedPolicy

__all__ = ["MPEBatch", "supports"]

_SCENARIOS = ("simple_tag", "simple_spread")


def _scenario_name(env) -> str | None:
    module = type(env.scenario).__module__
    return next((name for name in _SCENARIOS if module.endswith(f".{name}")), None)


def supports(raw_env) -> bool:
    """Whether :class:`MPEBatch` steps this mpe2 ``raw_env`` exactly as mpe2 does."""
    env = raw_env.unwrapped
    scenario = env.scenario
    world = env.world
    return (
        _scenario_name(env) is not None
        and not env.continuous_actions
        and getattr(scenario, "num_agent_neighbors", None) is None
        and getattr(scenario, "num_landmark_neighbors", None) is None
        and getattr(scenario, "radius", None) is None
        and not getattr(scenario, "curriculum", False)
        and not getattr(scenario, "terminate_on_success", False)
        and not any(a.u_noise or a.c_noise or a.action_callback for a in world.agents)
        and all(a.silent for a in world.agents)
        and not any(getattr(lm, "boundary", False) for lm in world.landmarks)
    )


class MPEBatch:
    """``N`` mpe2 ``simple_tag`` / ``simple_spread`` worlds stepped as arrays (an instance batch
    of :class:`~torchrl_delay.envs.batched.MultiAgentBatchEnv`).

    Args:
        raw_env: an mpe2 ``raw_env(...)`` of the scenario and configuration (:func:`supports`
            must hold); it draws every world's start.
        num_worlds: ``N``.
        scripted: ``{agent: policy}``: agents acting by a fixed policy of their own observation
            (called once per world and step, as :class:`~torchrl_delay.envs.batched.MPEInstance`
            does).

    Raises:
        ValueError: ``num_worlds`` below 1, or a configuration :class:`MPEBatch` does not step.
    """

    def __init__(
        self, raw_env, num_worlds: int, scripted: dict[str, ScriptedPolicy] | None = None
    ) -> None:
        if int(num_worlds) < 1:
            raise ValueError(f"MPEBatch needs at least one world, got num_worlds={num_worlds}.")
        if not supports(raw_env):
            raise ValueError(
                "MPEBatch steps simple_tag and simple_spread with full observability, discrete "
                "actions and no curriculum, noise or termination on success: use MPEInstance "
                "for this raw_env."
            )
        self.env = first = raw_env.unwrapped
        n = int(num_worlds)
        self._generators = [seeding.np_random(None)[0] for _ in range(n)]  # unseeded: fresh
        self.scenario = _scenario_name(first)
        self.scripted = dict(scripted or {})
        names = list(first.possible_agents)
        self.scripted_agents = [a for a in names if a in self.scripted]
        self.agents = [a for a in names if a not in self.scripted]
        world = first.world
        self._index = {a.name: i for i, a in enumerate(world.agents)}
        self._controlled = [self._index[a] for a in self.agents]
        self._n_agents = len(world.agents)
        entities = world.entities
        self._movable = [bool(e.movable) for e in entities]
        self._collide = [bool(e.collide) for e in entities]
        self._size = [e.size for e in entities]
        self._mass = [e.mass for e in entities]
        self._max_speed = [e.max_speed for e in entities]
        self._sensitivity = [5.0 if a.accel is None else a.accel for a in world.agents]
        self._adversary = [bool(getattr(a, "adversary", False)) for a in world.agents]
        self._dt, self._damping = world.dt, world.damping
        self._contact_force, self._contact_margin = world.contact_force, world.contact_margin
        self._dim_c = world.dim_c
        self._local_ratio = first.local_ratio
        self._max_cycles = first.max_cycles
        e = len(entities)
        self.pos = np.zeros((n, e, world.dim_p))
        self.vel = np.zeros((n, e, world.dim_p))
        self.steps = np.zeros(n, dtype=np.int64)
        self.rewards = np.zeros((n, self._n_agents))
        self._obs: list[np.ndarray] = []  # per world agent (world order): [N, obs], float32

    def __len__(self) -> int:
        return self.pos.shape[0]

    def observation_space(self, agent: str):
        return self.env.observation_space(agent)

    def action_space(self, agent: str):
        return self.env.action_space(agent)

    # ------------------------------------------------------------------------------- reset
    def reset(self, indices: Sequence[int], seeds: Sequence[int | None]) -> None:
        """Start a new episode in the worlds ``indices``, each from its own generator, seeded by
        its entry of ``seeds`` (``None``: continued), as mpe2's ``reset(seed)`` does."""
        env, world = self.env, self.env.world
        for i, seed in zip(indices, seeds, strict=True):
            if seed is not None:
                self._generators[i] = seeding.np_random(seed)[0]
            env.scenario.reset_world(world, self._generators[i])
            for k, entity in enumerate(world.entities):
                self.pos[i, k] = entity.state.p_pos
                self.vel[i, k] = entity.state.p_vel
            self.steps[i] = 0
        self._observe()

    # ------------------------------------------------------------------------------- step
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One step of every world: ``actions`` ``[N, len(agents)]`` (discrete, in
        :attr:`agents` order); returns the controlled agents' rewards ``[N, len(agents)]`` and the
        terminated and truncated flags ``[N]``. Observations: :meth:`observations`."""
        n = len(self)
        world_actions = np.zeros((n, self._n_agents), dtype=np.int64)
        world_actions[:, self._controlled] = actions
        for name in self.scripted_agents:
            obs = self._obs[self._index[name]]
            policy = self.scripted[name]
            world_actions[:, self._index[name]] = [int(policy(obs[i])) for i in range(n)]
        self._physics(world_actions)
        self.steps += 1
        self.rewards = self._rewards()
        self._observe()
        terminated = np.zeros(n, dtype=bool)
        truncated = self.steps >= self._max_cycles
        return self.rewards[:, self._controlled], terminated, truncated

    def observations(self) -> list[np.ndarray]:
        """Each agent's observation ``[N, obs]`` (float32), in ``agents + scripted_agents`` order."""
        return [self._obs[self._index[a]] for a in self.agents + self.scripted_agents]

    def _physics(self, world_actions: np.ndarray) -> None:
        """``World.step`` with ``_set_action``'s forces, as mpe2 orders its operations."""
        n, dim = self.pos.shape[0], self.pos.shape[2]
        forces: list[np.ndarray | None] = [None] * len(self._movable)
        for i in range(self._n_agents):
            if not self._movable[i]:
                continue
            u = np.zeros((n, dim))
            a = world_actions[:, i]
            u[a == 1, 0] = -1.0
            u[a == 2, 0] = +1.0
            u[a == 3, 1] = -1.0
            u[a == 4, 1] = +1.0
            u *= self._sensitivity[i]
            forces[i] = u + 0.0  # mpe2: action.u + noise, noise 0.0
        k = self._contact_margin
        entities = len(self._movable)
        for a in range(entities):
            for b in range(a + 1, entities):
                if not (self._collide[a] and self._collide[b]):
                    continue
                delta = self.pos[:, a] - self.pos[:, b]
                dist = np.sqrt(np.sum(np.square(delta), axis=-1))
                dist_min = self._size[a] + self._size[b]
                penetration = np.logaddexp(0, -(dist - dist_min) / k) * k
                force = self._contact_force * delta / dist[:, None] * penetration[:, None]
                if self._movable[a]:
                    forces[a] = +force + (0.0 if forces[a] is None else forces[a])
                if self._movable[b]:
                    forces[b] = -force + (0.0 if forces[b] is None else forces[b])
        for i in range(entities):
            if not self._movable[i]:
                continue
            self.pos[:, i] += self.vel[:, i] * self._dt
            vel = self.vel[:, i] * (1 - self._damping)
            if forces[i] is not None:
                vel += (forces[i] / self._mass[i]) * self._dt
            limit = self._max_speed[i]
            if limit is not None:
                speed = np.sqrt(np.square(vel[:, 0]) + np.square(vel[:, 1]))
                with np.errstate(divide="ignore", invalid="ignore"):  # at rest: not selected
                    capped = vel / speed[:, None] * limit
                vel = np.where((speed > limit)[:, None], capped, vel)
            self.vel[:, i] = vel

    def _collides(self, i: int, j: int) -> np.ndarray:
        """The scenarios' ``is_collision`` of entities ``i`` and ``j`` in every world ``[N]``."""
        delta = self.pos[:, i] - self.pos[:, j]
        dist = np.sqrt(np.sum(np.square(delta), axis=-1))
        return dist < self._size[i] + self._size[j]

    def _rewards(self) -> np.ndarray:
        n = self.pos.shape[0]
        out = np.zeros((n, self._n_agents))
        agents = range(self._n_agents)
        if self.scenario == "simple_tag":
            good = [i for i in agents if not self._adversary[i]]
            adversaries = [i for i in agents if self._adversary[i]]
            caught = np.zeros(n)
            for g in good:
                for a in adversaries:
                    caught = caught + self._collides(g, a) * 10.0
            for a in adversaries:  # every adversary collides (collide=True): the team's catches
                out[:, a] = caught
            for g in good:  # caught by an adversary, and out of the arena
                rew = np.zeros(n)
                for a in adversaries:
                    rew = rew - self._collides(a, g) * 10.0
                for p in range(self.pos.shape[2]):
                    rew = rew - _bound(np.abs(self.pos[:, g, p]))
                out[:, g] = rew
            return out
        landmarks = range(self._n_agents, len(self._movable))
        global_reward = np.zeros(n)
        for lm in landmarks:
            dists = [
                np.sqrt(np.sum(np.square(self.pos[:, a] - self.pos[:, lm]), axis=-1))
                for a in agents
            ]
            global_reward = global_reward - np.minimum.reduce(dists)
        for i in agents:
            rew = np.zeros(n)
            for a in agents:
                if a != i:
                    rew = rew - 1.0 * self._collides(a, i)
            if self._local_ratio is None:
                out[:, i] = rew
            else:
                out[:, i] = global_reward * (1 - self._local_ratio) + rew * self._local_ratio
        return out

    def _observe(self) -> None:
        agents = range(self._n_agents)
        landmarks = range(self._n_agents, len(self._movable))
        out = []
        for i in agents:
            parts = [self.vel[:, i], self.pos[:, i]]
            parts += [self.pos[:, lm] - self.pos[:, i] for lm in landmarks]
            others = [j for j in agents if j != i]
            parts += [self.pos[:, j] - self.pos[:, i] for j in others]
            if self.scenario == "simple_tag":
                parts += [self.vel[:, j] for j in others if not self._adversary[j]]
            else:
                parts += [np.zeros((self.pos.shape[0], self._dim_c)) for _ in others]
            out.append(np.concatenate(parts, axis=-1).astype(np.float32))
        self._obs = out


def _bound(x: np.ndarray) -> np.ndarray:
    """simple_tag's penalty for leaving the arena, of ``|position|`` per world."""
    return np.where(
        x < 0.9, 0.0, np.where(x < 1.0, (x - 0.9) * 10, np.minimum(np.exp(2 * x - 2), 10))
    )
