"""Layouts of the MPE tasks ``simple_spread_v3`` and ``simple_tag_v3`` (PettingZoo ``mpe2``).

Both follow RDC (Rainbow Delay Compensation): each agent's own velocity and position are local (never
delayed); every other entity it observes (landmark, obstacle, other agent, prey) is one delayed block.
MPE stores relative positions as ``entity - self`` (``mpe2._mpe_utils.partial_observability.
padded_relative_positions``: ``entity.state.p_pos - agent.state.p_pos``), so every relative segment is
anchored on the own position ``[2:4]`` with ``sign=+1``. "Other agents" are listed in world order with
the receiver skipped (``others = [a for a in world.agents if a is not agent]``), so the ``m``-th other
slot of agent ``i`` is agent ``[j for j in range(n) if j != i][m]``. The layouts assume full
observability (the default): the ``num_*_neighbors``/``radius`` options reorder slots nearest-first,
which a fixed layout cannot describe.

**simple_spread_v3** (group ``"agent"``, ``N`` agents and ``N`` landmarks, obs ``4 + 2N + 4(N-1)``;
``N=3``: 18)::

    [0:2]  own vel                                   local
    [2:4]  own pos                                   local (anchor of every relative block)
    [4:10] landmark_k - own pos, k = 0..N-1          block "landmark_k", relative +1, entity:landmark_k
    [10:14] other agent m - own pos, m = 0..N-2      block "other_m", relative +1,
                                                     source agent:agent_j (j = m-th other of i)
    [14:18] other agents' comm (2 per other agent)   local

*Decision on comm*: spread agents are ``silent=True`` and ``World.update_agent_state`` sets a silent
agent's ``state.c`` to zeros every step (``reset_world`` also zeroes it), so the comm slots are always
zero. Nothing is transmitted there; they stay local (delaying a constant zero is a no-op).

**simple_tag_v3**: only the ``"adversary"`` group (the predators) has a layout. The prey (group
``"agent"``) is a fixed, pretrained policy in RDC's setup and is not delayed: it has no layout and
passes through the channel and filter untouched. Adversary obs with ``A`` adversaries, ``G`` prey and
``O`` obstacles is ``4 + 2O + 2(A - 1 + G) + 2G`` (defaults ``A=3, G=1, O=2``: 16)::

    [0:2]   own vel                                  local
    [2:4]   own pos                                  local (anchor)
    [4:8]   obstacle_k - own pos, k = 0..O-1         block "obstacle_k", relative +1, entity:obstacle_k
    [8:12]  other adversary m - own pos, m = 0..A-2  block "adversary_m", relative +1,
                                                     source agent:adversary_j (m-th other of i)
    [12:14] prey - own pos                           block "prey_pos", relative +1, agent:agent_0
    [14:16] prey velocity                            block "prey_vel", absolute, agent:agent_0

``other_pos`` lists all other agents in world order, adversaries first (``adversary_0..A-1`` then
``agent_0..G-1``), so after the ``A-1`` other adversaries come the ``G`` prey positions; the velocities
(``padded_velocities`` with ``predicate=not adversary``) hold only the prey's. Prey velocity is its own
block, as in RDC, because it is a separate measurement from the prey position. With ``G > 1`` the
blocks are named ``prey_g_pos``/``prey_g_vel``. Obstacles are static, but RDC delays them as entity
blocks too; a filter learns that they do not move.
"""

from __future__ import annotations

from torchrl_delay.layouts.base import Block, GroupLayout, ObservationLayout, Segment
from torchrl_delay.layouts.registry import register_layout

#: Index of the first own-position feature in every MPE observation (after own velocity).
OWN_POS = 2


def _others(n: int, i: int) -> list[int]:
    return [j for j in range(n) if j != i]


def _rel(start: int) -> tuple[Segment, ...]:
    return (Segment(start, 2, anchor=OWN_POS, sign=1),)


@register_layout("mpe/simple_spread_v3")
def simple_spread_layout(N: int = 3, group: str = "agent") -> ObservationLayout:
    n = N
    landmarks_at = 4
    others_at = landmarks_at + 2 * n
    comm_at = others_at + 2 * (n - 1)
    blocks = [
        Block(f"landmark_{k}", _rel(landmarks_at + 2 * k), source=f"entity:landmark_{k}")
        for k in range(n)
    ]
    for m in range(n - 1):
        sources = tuple(f"agent:agent_{_others(n, i)[m]}" for i in range(n))
        blocks.append(Block(f"other_{m}", _rel(others_at + 2 * m), source=sources))
    g = GroupLayout(
        group=group,
        obs_dim=comm_at + 2 * (n - 1),
        n_agents=n,
        blocks=tuple(blocks),
        local=(("own_vel", 0, 2), ("own_pos", OWN_POS, 2), ("comm", comm_at, 2 * (n - 1))),
    )
    return ObservationLayout("mpe/simple_spread_v3", (g,), meta={"anchor": "entity - self"})


@register_layout("mpe/simple_tag_v3")
def simple_tag_layout(
    num_adversaries: int = 3,
    num_good: int = 1,
    num_obstacles: int = 2,
    group: str = "adversary",
) -> ObservationLayout:
    a, g_, o = num_adversaries, num_good, num_obstacles
    obstacles_at = 4
    adversaries_at = obstacles_at + 2 * o
    prey_pos_at = adversaries_at + 2 * (a - 1)
    prey_vel_at = prey_pos_at + 2 * g_
    blocks = [
        Block(f"obstacle_{k}", _rel(obstacles_at + 2 * k), source=f"entity:obstacle_{k}")
        for k in range(o)
    ]
    for m in range(a - 1):
        sources = tuple(f"agent:adversary_{_others(a, i)[m]}" for i in range(a))
        blocks.append(Block(f"adversary_{m}", _rel(adversaries_at + 2 * m), source=sources))
    for p in range(g_):
        name = "prey" if g_ == 1 else f"prey_{p}"
        blocks.append(Block(f"{name}_pos", _rel(prey_pos_at + 2 * p), source=f"agent:agent_{p}"))
    for p in range(g_):
        name = "prey" if g_ == 1 else f"prey_{p}"
        blocks.append(
            Block(f"{name}_vel", (Segment(prey_vel_at + 2 * p, 2),), source=f"agent:agent_{p}")
        )
    layout = GroupLayout(
        group=group,
        obs_dim=prey_vel_at + 2 * g_,
        n_agents=a,
        blocks=tuple(blocks),
        local=(("own_vel", 0, 2), ("own_pos", OWN_POS, 2)),
    )
    return ObservationLayout(
        "mpe/simple_tag_v3",
        (layout,),
        meta={"anchor": "entity - self", "undelayed_groups": ("agent",)},
    )
