"""MaMuJoCo instances stepped together: MuJoCo's own step per instance, the rest as arrays.

:class:`MaMuJoCoBatch` is the :class:`~torchrl_delay.envs.batched.InstanceBatch` of ``N``
:class:`~torchrl_delay.envs.batched.MaMuJoCoInstance` (MaMuJoCo ``parallel_env``) instances. Per
control step it scatters every instance's agent actions into MuJoCo's control vector with one index
array, runs ``mj_step`` (``frame_skip`` substeps) and ``mj_rnePostConstraint`` on each instance's
model, and computes the rewards, terminations and the agents' observations for all instances at
once. On Walker2d this removes most of the Python that Gymnasium runs around MuJoCo's step (the
observation it builds and MaMuJoCo discards, the health check evaluated twice, the info dict): that
Python cost about half as much as MuJoCo's step itself.

*Decision*: the reward and termination rule is written out only for Gymnasium classes whose
``step`` it replays operation for operation (:data:`STEP_RULES`: ``Walker2dEnv``, ``ReacherEnv``,
``InvertedPendulumEnv`` of Gymnasium's v5 MuJoCo envs, matched by exact class, so a subclass that
changes ``step`` is not taken for its parent), checked bit-equal to the PettingZoo API in the tests.
Any other scenario runs Gymnasium's own ``step`` instance by instance, as
:class:`~torchrl_delay.envs.batched.MaMuJoCoInstance` does, with the same batched action scatter and
observation gather around it: unknown reward code is never guessed.

Observations: where MaMuJoCo's builder is a plain selection of ``[qpos, qvel, qfrc_actuator]``
(found and checked at the first reset by :class:`~torchrl_delay.envs.batched.MaMuJoCoInstance`), one
gather over the stacked arrays of all instances; otherwise MaMuJoCo's builder per instance. A
single-agent task sees its env's observation (InvertedPendulum's ``[qpos, qvel]`` as one array;
another class's ``_get_obs`` per instance).

Example:
    >>> from gymnasium_robotics import mamujoco_v1
    >>> from torchrl_delay.envs.batched import MaMuJoCoInstance, MultiAgentBatchEnv
    >>> from torchrl_delay.envs.mujoco_batch import MaMuJoCoBatch
    >>> batch = MaMuJoCoBatch(
    ...     [MaMuJoCoInstance(mamujoco_v1.parallel_env("Walker2d", "2x3")) for _ in range(3)]
    ... )
    >>> batch.fast  # Walker2d's reward and termination are computed here
    True
    >>> env = MultiAgentBatchEnv(batch, {"agent": ["agent_0", "agent_1"]}, seed=0)
    >>> env.rollout(5)["next", "agent", "observation"].shape
    torch.Size([3, 5, 2, 12])
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from torchrl_delay.envs.batched import MaMuJoCoInstance

__all__ = ["STEP_RULES", "MaMuJoCoBatch"]

#: A step rule: ``(batch, ctrl [N, nu], qpos_before [N, nq]) -> (reward [N], terminated [N],
#: observation [N, obs] or None)``, evaluated after the simulation; the observation is the
#: single-agent env's own (``None``: the env's ``_get_obs`` per instance).
StepRule = Callable[["MaMuJoCoBatch", np.ndarray, np.ndarray], tuple]


def _walker2d(batch: MaMuJoCoBatch, ctrl: np.ndarray, qpos_before: np.ndarray) -> tuple:
    """Gymnasium ``Walker2dEnv.step`` (v5): forward velocity, health and control cost."""
    p = batch.parameters
    qpos = batch.stacked("qpos")
    x_velocity = (qpos[:, 0] - qpos_before[:, 0]) / p["dt"]
    z, angle = qpos[:, 1], qpos[:, 2]
    healthy = (
        (p["min_z"] < z) & (z < p["max_z"]) & (p["min_angle"] < angle) & (angle < p["max_angle"])
    )
    forward_reward = p["forward_reward_weight"] * x_velocity
    healthy_reward = healthy * p["healthy_reward"]
    ctrl_cost = p["ctrl_cost_weight"] * np.sum(np.square(ctrl), axis=1)
    reward = (forward_reward + healthy_reward) - ctrl_cost
    return reward, ~healthy & p["terminate_when_unhealthy"], None


def _walker2d_parameters(env) -> dict:
    (min_z, max_z), (min_angle, max_angle) = env._healthy_z_range, env._healthy_angle_range
    return {
        "dt": env.dt,
        "min_z": min_z,
        "max_z": max_z,
        "min_angle": min_angle,
        "max_angle": max_angle,
        "forward_reward_weight": env._forward_reward_weight,
        "healthy_reward": env._healthy_reward,
        "ctrl_cost_weight": env._ctrl_cost_weight,
        "terminate_when_unhealthy": bool(env._terminate_when_unhealthy),
    }


def _reacher(batch: MaMuJoCoBatch, ctrl: np.ndarray, qpos_before: np.ndarray) -> tuple:
    """Gymnasium ``ReacherEnv.step`` (v5): distance of the fingertip to the target and control cost;
    never terminates. The norm is NumPy's on each instance's vector, as Gymnasium computes it (a
    norm along an axis may round differently)."""
    p = batch.parameters
    fingertip, target = p["fingertip"], p["target"]
    distance = np.array([np.linalg.norm(d.xpos[fingertip] - d.xpos[target]) for d in batch.datas])
    reward_dist = -distance * p["reward_dist_weight"]
    reward_ctrl = -np.square(ctrl).sum(axis=1) * p["reward_control_weight"]
    return reward_dist + reward_ctrl, np.zeros(len(batch), bool), None


def _reacher_parameters(env) -> dict:
    return {
        "fingertip": env.data.body("fingertip").id,
        "target": env.data.body("target").id,
        "reward_dist_weight": env._reward_dist_weight,
        "reward_control_weight": env._reward_control_weight,
    }


def _inverted_pendulum(batch: MaMuJoCoBatch, ctrl: np.ndarray, qpos_before: np.ndarray) -> tuple:
    """Gymnasium ``InvertedPendulumEnv.step`` (v5): the observation ``[qpos, qvel]``, terminated when
    it is not finite or the pole leans more than 0.2 rad, reward 1 while it has not."""
    observation = np.concatenate([batch.stacked("qpos"), batch.stacked("qvel")], axis=1)
    terminated = ~np.isfinite(observation).all(axis=1) | (np.abs(observation[:, 1]) > 0.2)
    return (~terminated).astype(np.float64), terminated, observation


def _step_rules() -> dict[type, tuple[StepRule, Callable[[object], dict]]]:
    from gymnasium.envs.mujoco.inverted_pendulum_v5 import InvertedPendulumEnv
    from gymnasium.envs.mujoco.reacher_v5 import ReacherEnv
    from gymnasium.envs.mujoco.walker2d_v5 import Walker2dEnv

    return {
        Walker2dEnv: (_walker2d, _walker2d_parameters),
        ReacherEnv: (_reacher, _reacher_parameters),
        InvertedPendulumEnv: (_inverted_pendulum, lambda env: {}),
    }


#: Gymnasium MuJoCo classes whose step :class:`MaMuJoCoBatch` computes itself: class -> (step
#: rule, the rule's parameters read from an env).
STEP_RULES = _step_rules()


class MaMuJoCoBatch:
    """``N`` MaMuJoCo instances of one scenario stepped together (see the module docstring).

    Args:
        instances: :class:`~torchrl_delay.envs.batched.MaMuJoCoInstance` of the same scenario and
            configuration, not reset yet or reset.

    Raises:
        ValueError: no instances, or instances of different scenarios, configurations or
            parameters.
    """

    def __init__(self, instances: Sequence[MaMuJoCoInstance]) -> None:
        self.instances = list(instances)
        if not self.instances:
            raise ValueError("MaMuJoCoBatch needs at least one instance.")
        first = self.instances[0]
        self.agents, self.scripted_agents = list(first.agents), []
        singles = [inst.single for inst in self.instances]
        cls = type(singles[0])
        if any(
            type(s) is not cls or i.agents != self.agents for s, i in zip(singles, self.instances)
        ):
            raise ValueError(
                "MaMuJoCoBatch steps instances of one scenario and agent configuration; got "
                f"{sorted({type(s).__name__ for s in singles})}."
            )
        self.models = [s.model for s in singles]
        self.datas = [s.data for s in singles]
        self.frame_skip = [int(s.frame_skip) for s in singles]
        rule = STEP_RULES.get(cls)
        self._rule = None if rule is None else rule[0]
        self.parameters = {} if rule is None else rule[1](singles[0])
        if rule is not None and any(rule[1](s) != self.parameters for s in singles[1:]):
            raise ValueError(
                f"MaMuJoCoBatch: the {cls.__name__} instances were made with different parameters; "
                "batch instances of one configuration."
            )
        self._act_index = first.action_index
        self._max_steps = np.array([inst.max_steps for inst in self.instances], dtype=np.float64)
        self.steps = np.zeros(len(self.instances), dtype=np.int64)
        self._obs = [
            np.zeros((len(self.instances), *first.env.observation_space(a).shape))
            for a in self.agents
        ]

    @property
    def fast(self) -> bool:
        """Whether the reward and termination are computed here (:data:`STEP_RULES`)."""
        return self._rule is not None

    def __len__(self) -> int:
        return len(self.instances)

    def observation_space(self, agent: str):
        return self.instances[0].observation_space(agent)

    def action_space(self, agent: str):
        return self.instances[0].action_space(agent)

    def stacked(self, field: str) -> np.ndarray:
        """``data.<field>`` of every instance, ``[N, size]``."""
        return np.stack([getattr(d, field) for d in self.datas])

    def reset(self, indices: Sequence[int], seeds: Sequence[int | None]) -> None:
        for i, seed in zip(indices, seeds, strict=True):
            for k, obs in enumerate(self.instances[i].reset(seed)):
                self._obs[k][i] = obs
            self.steps[i] = 0

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(self.instances)
        ctrl = np.asarray(actions, dtype=np.float64)  # [N, nu]: the agents' actions in order
        if self._act_index is not None:
            ctrl = ctrl[:, self._act_index]
        truncated = np.zeros(n, bool)
        if self._rule is None:  # Gymnasium's own step, instance by instance
            terminated, rewards, single_obs = np.zeros(n, bool), np.zeros(n), []
            for i, inst in enumerate(self.instances):
                obs, reward, term, trunc, _ = inst.single.step(ctrl[i])
                rewards[i], terminated[i], truncated[i] = float(reward), bool(term), bool(trunc)
                single_obs.append(obs)
            observation = np.stack(single_obs)
        else:
            import mujoco

            qpos_before = self.stacked("qpos")
            for i, data in enumerate(self.datas):
                data.ctrl[:] = ctrl[i]
                mujoco.mj_step(self.models[i], data, nstep=self.frame_skip[i])
                mujoco.mj_rnePostConstraint(self.models[i], data)
            rewards, terminated, observation = self._rule(self, ctrl, qpos_before)
            rewards = rewards.astype(np.float64)
        self.steps += 1
        truncated |= self.steps >= self._max_steps
        self._observe(observation)
        return np.repeat(rewards[:, None], len(self.agents), 1), terminated, truncated

    def _observe(self, single_obs: np.ndarray | None) -> None:
        """The agents' observations after a step (``single_obs``: the single-agent env's own, when
        the step computed it)."""
        first = self.instances[0]
        if first.env.agent_obsk is None:  # one agent: the env's observation
            if single_obs is None:
                single_obs = np.stack([inst.single._get_obs() for inst in self.instances])
            self._obs[0][:] = single_obs
            return
        if all(inst.gather is not None for inst in self.instances):
            flat = np.concatenate(
                [self.stacked("qpos"), self.stacked("qvel"), self.stacked("qfrc_actuator")], axis=1
            )
            for k, index in enumerate(first.gather):
                self._obs[k][:] = flat[:, index]
            return
        for i, inst in enumerate(self.instances):
            for k, obs in enumerate(inst.observe(None)):
                self._obs[k][i] = obs

    def observations(self) -> list[np.ndarray]:
        return self._obs
