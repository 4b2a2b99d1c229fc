"""Layouts of the MaMuJoCo tasks ``Walker2d-2x3`` and ``Reacher-2x1`` (``agent_obsk=1``).

MaMuJoCo (``gymnasium_robotics.envs.multiagent_mujoco``) builds agent ``i``'s observation in
``obsk.build_obs``: for each depth ``k = 0..agent_obsk`` the joints at graph distance ``k`` from the
agent's own joints (sorted by joint label), each contributing the categories of ``local_categories[k]``
in order, then the *global* nodes' categories (``global_categories = ("qpos", "qvel")``). Depth 0 are
the agent's own joints (actuated by it); depth 1 are the neighbouring joints, which belong to the other
agent. *Decision*: own joints are local; the neighbour's joint features are the communicated state,
one block per neighbour agent in the absolute frame (joint angles are not positions in a shared
frame), sourced ``"agent:<its name>"``. Global features are the robot's shared root, not another
agent's state: they are kept local (see each task).

**Walker2d-2x3** (group ``"agent"``, 2 agents, obs 12). ``agent_0`` = right leg (``foot_joint,
leg_joint, thigh_joint``), ``agent_1`` = left leg (``foot_left_joint, leg_left_joint,
thigh_left_joint``); the only edge between the partitions is ``thigh_joint - thigh_left_joint``.
Local categories ``[["qpos", "qvel"], ["qpos"]]``::

    [0:2]  own foot  (qpos, qvel)      local
    [2:4]  own leg   (qpos, qvel)      local
    [4:6]  own thigh (qpos, qvel)      local
    [6]    other leg's thigh qpos      block "neighbour", agent:agent_1 (for agent_0) / agent:agent_0
    [7:9]  root z, root angle (qpos)   local (global; root x is excluded by MaMuJoCo)
    [9:12] root x, z, angle (qvel)     local (global)

Verified: ``obs[agent_0][6] == obs[agent_1][4]`` and vice versa. *Decision on the root*: both legs
are mounted on the torso, so its height, angle and velocities are proprioceptive for each of them
(identical for both agents), not something a teammate transmits; delaying it would model sensor
latency, a different problem.

**Reacher-2x1** (one group per agent, ``MarlGroupMapType.ONE_GROUP_PER_AGENT``: groups ``"agent_0"``
(obs 7) and ``"agent_1"`` (obs 10), one agent each, because the sizes differ). ``agent_0`` drives
``joint0`` (shoulder), ``agent_1`` drives ``joint1`` (elbow, carries the fingertip). Local categories
``[["qpos", "qvel", "fingertip_dist"], ["qpos"]]`` with ``qpos`` of a joint encoded as (sin, cos);
``fingertip_dist`` is only defined on ``joint1``. Globals are the target's x, y (qpos; its qvel is
dropped by MaMuJoCo)::

    agent_0: [0:2] own joint0 (sin, cos)  [2] own joint0 qvel                         local
             [3:5] joint1 (sin, cos)                                block "neighbour", agent:agent_1
             [5:7] target x, y                                                          local
    agent_1: [0:2] own joint1 (sin, cos)  [2] own joint1 qvel  [3:6] fingertip - target (x, y, z)  local
             [6:8] joint0 (sin, cos)                                block "neighbour", agent:agent_0
             [8:10] target x, y                                                         local

Verified: ``obs[agent_0][3:5] == obs[agent_1][0:2]`` and ``obs[agent_1][6:8] == obs[agent_0][0:2]``.
*Decisions*: the fingertip is at the end of ``agent_1``'s own link, so ``fingertip - target`` is its
own sensing (local). The target position is the task's goal, fixed for the episode and identical for
both agents: it is given to each agent, not sent by anyone (local).
"""

from __future__ import annotations

from torchrl_delay.layouts.base import Block, GroupLayout, ObservationLayout, Segment
from torchrl_delay.layouts.registry import register_layout


@register_layout("mamujoco/Walker2d-2x3")
def walker2d_2x3_layout(group: str = "agent") -> ObservationLayout:
    g = GroupLayout(
        group=group,
        obs_dim=12,
        n_agents=2,
        blocks=(Block("neighbour", (Segment(6, 1),), source=("agent:agent_1", "agent:agent_0")),),
        local=(
            ("own_foot", 0, 2),
            ("own_leg", 2, 2),
            ("own_thigh", 4, 2),
            ("root_qpos", 7, 2),
            ("root_qvel", 9, 3),
        ),
    )
    # Feature of the *sender's* observation that the neighbour block copies (its own thigh qpos).
    return ObservationLayout(
        "mamujoco/Walker2d-2x3", (g,), meta={"neighbour_source_features": (4, 5)}
    )


@register_layout("mamujoco/Reacher-2x1")
def reacher_2x1_layout() -> ObservationLayout:
    agent_0 = GroupLayout(
        group="agent_0",
        obs_dim=7,
        n_agents=1,
        blocks=(Block("neighbour", (Segment(3, 2),), source="agent:agent_1"),),
        local=(("own_joint_sincos", 0, 2), ("own_joint_vel", 2, 1), ("target_pos", 5, 2)),
    )
    agent_1 = GroupLayout(
        group="agent_1",
        obs_dim=10,
        n_agents=1,
        blocks=(Block("neighbour", (Segment(6, 2),), source="agent:agent_0"),),
        local=(
            ("own_joint_sincos", 0, 2),
            ("own_joint_vel", 2, 1),
            ("fingertip_to_target", 3, 3),
            ("target_pos", 8, 2),
        ),
    )
    return ObservationLayout(
        "mamujoco/Reacher-2x1",
        (agent_0, agent_1),
        meta={"neighbour_source_features": {"agent_0": (0, 2), "agent_1": (0, 2)}},
    )
