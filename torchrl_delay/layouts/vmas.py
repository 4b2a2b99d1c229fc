"""Layouts of the VMAS tasks ``balance`` and ``buzz_wire``.

**balance** (obs 16 per agent, ``vmas.scenarios.balance``)::

    [0:2] own pos | [2:4] own vel | [4:6] own - package pos | [6:8] own - line pos |
    [8:10] package - goal | [10:12] package vel | [12:14] line vel | [14] line ang vel | [15] line rot

Own position and velocity are local. The package and the line are remote objects whose state reaches
each agent as one packet stream per object (RDC's per-entity blocks): ``package`` = (relative position,
position to goal, velocity), ``line`` = (relative position, velocity, angular velocity, rotation).
Relative positions are ``own - entity`` (``sign=-1``), anchored on the own position. The line's
rotation is observed modulo π, so it is declared circular (``period=math.pi``): a filter wraps its
innovations instead of extrapolating across the jump from π to 0.

**buzz_wire** (obs 6 per agent: own pos, own vel, own - goal). The native observation holds nothing
another agent sends. *Decision*: the task is wrapped by
:class:`~torchrl_delay.envs.transforms.ShareAgentFeatures`, which appends each teammate's own position
and velocity (its features ``[0:4]``) to every agent's observation, and those appended features are the
communicated blocks (one per teammate, absolute frame). Reason: the project studies communication
delay between agents; a sensor-latency layout (delaying the agent's own observation) would model a
different problem, and the two agents must coordinate the rod they carry, so the teammate's state is
the information a deployed team would actually exchange. Policies for buzz_wire are trained on this
augmented observation (10 features with 2 agents).
"""

from __future__ import annotations

import math

from torchrl_delay.layouts.base import Block, GroupLayout, ObservationLayout, Segment
from torchrl_delay.layouts.registry import register_layout

#: Features of an agent's own state that teammates receive in buzz_wire (own pos, own vel).
BUZZ_WIRE_SHARED_FEATURES = (0, 4)


@register_layout("vmas/balance")
def balance_layout(n_agents: int = 3, group: str = "agents") -> ObservationLayout:
    package = Block(
        "package",
        (Segment(4, 2, anchor=0, sign=-1), Segment(8, 2), Segment(10, 2)),
        source="entity:package",
    )
    line = Block(
        "line",
        (
            Segment(6, 2, anchor=0, sign=-1),
            Segment(12, 2),
            Segment(14, 1),
            Segment(15, 1, period=math.pi),  # rot % pi: circular
        ),
        source="entity:line",
    )
    g = GroupLayout(
        group=group,
        obs_dim=16,
        n_agents=n_agents,
        blocks=(package, line),
        local=(("own_pos", 0, 2), ("own_vel", 2, 2)),
    )
    return ObservationLayout("vmas/balance", (g,))


@register_layout("vmas/buzz_wire")
def buzz_wire_layout(n_agents: int = 2, group: str = "agents") -> ObservationLayout:
    size = BUZZ_WIRE_SHARED_FEATURES[1] - BUZZ_WIRE_SHARED_FEATURES[0]
    native = 6
    blocks = []
    for m in range(n_agents - 1):
        # The m-th appended teammate of agent i is agent j, the m-th of the others in index order.
        sources = tuple(
            f"agent:agent_{[j for j in range(n_agents) if j != i][m]}" for i in range(n_agents)
        )
        blocks.append(Block(f"teammate_{m}", (Segment(native + m * size, size),), source=sources))
    g = GroupLayout(
        group=group,
        obs_dim=native + (n_agents - 1) * size,
        n_agents=n_agents,
        blocks=tuple(blocks),
        local=(("own_pos", 0, 2), ("own_vel", 2, 2), ("own_to_goal", 4, 2)),
    )
    return ObservationLayout(
        "vmas/buzz_wire", (g,), meta={"shared_features": BUZZ_WIRE_SHARED_FEATURES}
    )
