"""One entry point for the seven benchmark tasks: ``make_env("mpe/simple_spread_v3", num_envs=4)``.

:func:`make_env` returns the *delay-free* base env exactly as the policy sees it (including any
transform the task needs, e.g. :class:`~torchrl_delay.envs.transforms.ShareAgentFeatures` for
``vmas/buzz_wire``); the delay channel is added on top of it elsewhere.
:func:`~torchrl_delay.layouts.get_layout` returns the matching
:class:`~torchrl_delay.layouts.ObservationLayout` for the same task and options.

==============================  =======================================  ================  ======
task                            backend                                  groups x obs      action
==============================  =======================================  ================  ======
``vmas/balance``                ``VmasEnv("balance")``                   agents 3 x 16     cont 2
``vmas/buzz_wire``              ``VmasEnv`` + ShareAgentFeatures         agents 2 x 10     cont 2
``mpe/simple_spread_v3``        mpe2 in MultiAgentBatchEnv               agent 3 x 18      disc 5
``mpe/simple_tag_v3``           mpe2 in MultiAgentBatchEnv,              adversary 3 x 16  disc 5
                                scripted prey (``flee_action``) inside
``mamujoco/Walker2d-2x3``       gymnasium-robotics ``mamujoco_v1``       agent 2 x 12      cont 3
``mamujoco/Reacher-2x1``        gymnasium-robotics ``mamujoco_v1``       agent_0 1 x 7,    cont 1
                                                                         agent_1 1 x 10
``mujoco/InvertedPendulum-v5``  ``mamujoco_v1``, one agent (Gymnasium's  agent 1 x 4       cont 1
                                ``InvertedPendulum-v5``)
==============================  =======================================  ================  ======

Batching: every task has batch ``[num_envs]`` (also for ``num_envs=1``). VMAS is natively vectorised;
the mpe2 and MaMuJoCo tasks are :class:`~torchrl_delay.envs.batched.MultiAgentBatchEnv` over
``num_envs`` instances (mpe2's worlds stepped together as arrays by
:class:`~torchrl_delay.envs.mpe_batch.MPEBatch`, MaMuJoCo's by
:class:`~torchrl_delay.envs.mujoco_batch.MaMuJoCoBatch`: MuJoCo's step per instance, rewards and
observations as arrays; both faster than TorchRL's ``PettingZooWrapper``, whose keys they keep), seeded distinctly through ``set_seed(seed)`` (independent per-instance seeds spawned from ``seed``). To spread
instances over processes, put ``make_env`` in a :class:`~torchrl.envs.ParallelEnv` yourself.

Notes:

* mpe2 >= 1.2 ships ``simple_spread_v4``/``simple_tag_v4`` only. They differ from v3 only when
  ``terminate_on_success=True`` (v4 reports success on the last cycle as termination); with the default
  ``False`` they are the v3 tasks, so the ``*_v3`` names use the v3 module if present, else v4.
* ``simple_tag``: the predators (group ``"adversary"``) are the learners; the prey acts inside the
  env, by the scripted :func:`~torchrl_delay.envs.batched.flee_action` (``prey="flee"``, the
  default) or by EPyMARL's pretrained DDPG prey, the one RDC's Tag numbers are measured against
  (``prey="pretrained"``, :class:`~torchrl_delay.envs.prey.PretrainedPrey`); returns against the
  flee rule are not comparable with RDC's. The prey's observation is reported as ``("agent", "observation")``
  (no action, no reward entry).
* The multi-agent MaMuJoCo tasks use ``agent_obsk=1``. Reacher's agents have different observation
  sizes (7 and 10) and cannot be stacked in one group, so it has one group per agent
  (``"agent_0"``, ``"agent_1"``, one agent each). Walker2d's two legs both see 12 features and
  share the group ``"agent"``. MaMuJoCo's ``float64`` observations become ``float32``.
* MaMuJoCo actuation smoothing (the paper's, so a world model learns the dynamics and not control
  jitter): the env executes ``u_t = α u_{t-1} + (1 - α) a_t`` (:class:`~torchrl_delay.envs.ActionSmoothing`)
  with ``α = action_smoothing``, default :data:`MAMUJOCO_ACTION_SMOOTHING` (0.5; ``0`` turns it off).
  It is part of the task: policies are trained and evaluated with it.
* ``mujoco/InvertedPendulum-v5``: Gymnasium's InvertedPendulum-v5 (a cart on a rail balancing a
  hinged pole; reward 1 per step while the pole is within 0.2 rad of upright, the episode
  terminates when it falls), built by ``mamujoco_v1.parallel_env("InvertedPendulum", None)``: one
  agent ``agent_0`` in group ``"agent"`` observing the whole state (cart position, pole angle, cart
  velocity, pole angular velocity). *Decision*: the single-agent sensor-latency task, because an
  unstable system whose stabilisation fails after a few steps of delay on its own sensors is the
  canonical case of sensor latency; building it through MaMuJoCo gives the same batched env,
  trainer and world-model pipeline as the multi-agent tasks. *Decision*: no actuation smoothing
  (``action_smoothing`` defaults to 0 here), because the smoothing is part of the MaMuJoCo
  benchmark tasks, not of Gymnasium's task, and its low-pass lag would add an actuation delay of its
  own to the sensor delay this task measures. *Decision*: the shipped configs of this task use
  300-step episodes (``max_steps=300``; the task's own default stays Gymnasium's 1000), because
  the undelayed policy keeps the pole up to the 300-step limit in every evaluated episode (the
  state stays near upright, where the dynamics do not change with time), while behind one step of
  sensor delay the stale policy drops it after about 90 steps and behind two after about 9, so
  300 steps rank the methods the same at a third of the evaluation cost.
* Episode length: ``max_steps`` (or ``max_episode_steps``) sets it for every task (VMAS: a
  :class:`~torchrl.envs.StepCounter`, MPE ``max_cycles``, default 25; MaMuJoCo the Gymnasium time
  limit, default 1000 Walker2d and InvertedPendulum, 50 Reacher). Every task reports its time limit as ``"truncated"``
  and only the scenario's own ends as ``"terminated"``. *Decision* for VMAS: its native
  ``max_steps`` flags the time limit as ``"terminated"`` (there is no truncation entry), which stops
  GAE from bootstrapping at the limit; so the VMAS env is built with ``max_steps=None`` and a
  ``StepCounter(max_steps)`` on top (TorchRL's advice; same dynamics and seeds, plus a root
  ``"step_count"``).

Example:
    >>> from torchrl.envs.utils import check_env_specs
    >>> from torchrl_delay.envs import make_env
    >>> from torchrl_delay.layouts import get_layout
    >>> env = make_env("vmas/balance", num_envs=2, seed=0)
    >>> check_env_specs(env)
    >>> get_layout("vmas/balance").validate(env.observation_spec)
"""

from __future__ import annotations

import functools
import importlib
from typing import TYPE_CHECKING

from torchrl_delay._utils import check_int, check_seed

if TYPE_CHECKING:
    from torchrl.envs import EnvBase

__all__ = ["TASKS", "make_env"]

TASKS: tuple[str, ...] = (
    "vmas/balance",
    "vmas/buzz_wire",
    "mpe/simple_spread_v3",
    "mpe/simple_tag_v3",
    "mamujoco/Walker2d-2x3",
    "mamujoco/Reacher-2x1",
    "mujoco/InvertedPendulum-v5",
)


def _check_task(task: str) -> None:
    if task not in TASKS:
        raise ValueError(f"Unknown task {task!r}. Known tasks: {', '.join(TASKS)}.")


def _episode_length(task_kwargs: dict, name: str) -> dict:
    """Map the ``max_steps``/``max_episode_steps`` aliases onto the backend's own kwarg ``name``."""
    kwargs = dict(task_kwargs)
    aliases = [k for k in ("max_steps", "max_episode_steps") if k in kwargs and k != name]
    if len(aliases) + (name in kwargs) > 1:
        raise ValueError(f"Give the episode length once; got {[*aliases, name]}.")
    for k in aliases:
        kwargs[name] = kwargs.pop(k)
    if kwargs.get(name) is not None:  # a whole number of steps, never truncated by the backend
        given = next(k for k in ("max_steps", "max_episode_steps", name) if k in task_kwargs)
        kwargs[name] = check_int(kwargs[name], given, "make_env", minimum=1)
    return kwargs


# ---------------------------------------------------------------------------------------- VMAS
def _make_vmas(scenario: str, num_envs: int, device, seed: int | None, **kwargs) -> EnvBase:
    from torchrl.envs import Compose, StepCounter, TransformedEnv
    from torchrl.envs.libs.vmas import VmasEnv

    from torchrl_delay.envs.transforms import ShareAgentFeatures
    from torchrl_delay.layouts.vmas import BUZZ_WIRE_SHARED_FEATURES

    kwargs = _episode_length(kwargs, "max_steps")
    kwargs.setdefault("continuous_actions", True)
    max_steps = kwargs.pop("max_steps", None)
    # VMAS reports its own time limit as "terminated"; TorchRL's advice is max_steps=None plus a
    # StepCounter, which reports it as "truncated" (value bootstrapping in GAE sees the difference).
    env = VmasEnv(
        scenario=scenario, num_envs=num_envs, device=device, seed=seed, max_steps=None, **kwargs
    )
    transforms = [] if max_steps is None else [StepCounter(max_steps=int(max_steps))]
    if scenario == "buzz_wire":
        transforms.append(ShareAgentFeatures(group="agents", features=BUZZ_WIRE_SHARED_FEATURES))
    return TransformedEnv(env, Compose(*transforms)) if transforms else env


# ---------------------------------------------------------------------------------- PettingZoo
def _mpe_module(name: str):
    """``mpe2.<name>_v3`` if this mpe2 has it, else ``mpe2.<name>_v4`` (same task by default)."""
    try:
        return importlib.import_module(f"mpe2.{name}_v3")
    except ModuleNotFoundError as err:
        if err.name == "mpe2":
            raise ImportError(
                "MPE tasks need the `mpe2` package: pip install 'torchrl_delay[mpe]'."
            ) from err
        return importlib.import_module(f"mpe2.{name}_v4")


def _tag_prey(prey: str, kwargs: dict):
    """The scripted prey policy of ``simple_tag`` (see :mod:`torchrl_delay.envs.prey`)."""
    from torchrl_delay.envs.batched import flee_action
    from torchrl_delay.envs.prey import PREYS, PretrainedPrey

    if prey not in PREYS:
        raise ValueError(f"simple_tag's prey must be one of {list(PREYS)}, got {prey!r}.")
    num_adversaries = kwargs.get("num_adversaries", 3)
    num_obstacles = kwargs.get("num_obstacles", 2)
    if prey == "flee":
        return functools.partial(
            flee_action, num_adversaries=num_adversaries, num_obstacles=num_obstacles
        )
    shape = (num_adversaries, kwargs.get("num_good", 1), num_obstacles)
    if shape != (3, 1, 2):
        raise ValueError(
            "the pretrained prey plays simple_tag with 3 predators, 1 prey and 2 obstacles, got "
            f"num_adversaries, num_good, num_obstacles = {shape}: use prey='flee' for other sizes."
        )
    return PretrainedPrey()


def _make_mpe(name: str, num_envs: int, device, seed: int | None, **kwargs) -> EnvBase:
    from torchrl_delay.envs.batched import MPEInstance, MultiAgentBatchEnv
    from torchrl_delay.envs.mpe_batch import MPEBatch, supports

    kwargs = _episode_length(kwargs, "max_cycles")
    kwargs.setdefault("max_cycles", 25)
    if kwargs.pop("continuous_actions", False):
        raise ValueError("The MPE tasks use discrete actions (continuous_actions=False).")
    module = _mpe_module(name)
    scripted, scripted_groups = {}, {}
    if name == "simple_tag":
        prey = _tag_prey(kwargs.pop("prey", "flee"), kwargs)
        num_good = kwargs.get("num_good", 1)
        scripted = {f"agent_{k}": prey for k in range(num_good)}
        scripted_groups = {"agent": list(scripted)}
    # every world stepped as arrays where MPEBatch reproduces mpe2 (equal in the tests), else
    # one world at a time
    template = module.raw_env(**kwargs)
    if supports(template):
        instances = MPEBatch(template, num_envs, scripted=scripted)
        agents = instances.agents
    else:
        others = [module.raw_env(**kwargs) for _ in range(num_envs - 1)]
        instances = [MPEInstance(e, scripted=scripted) for e in [template, *others]]
        agents = instances[0].agents
    groups: dict[str, list[str]] = {}
    for agent in agents:  # PettingZoo's default: group by name prefix
        groups.setdefault(agent.rsplit("_", 1)[0], []).append(agent)
    return MultiAgentBatchEnv(
        instances, groups, scripted_group_map=scripted_groups, device=device, seed=seed
    )


#: EMA factor of the actuation smoothing of the MaMuJoCo tasks (see ``make_env``).
MAMUJOCO_ACTION_SMOOTHING = 0.5


def _make_mamujoco(
    scenario: str,
    agent_conf: str | None,
    num_envs: int,
    device,
    seed: int | None,
    action_smoothing: float = MAMUJOCO_ACTION_SMOOTHING,
    **kwargs,
) -> EnvBase:
    try:
        from gymnasium_robotics import mamujoco_v1
    except ImportError as err:
        raise ImportError(
            "MaMuJoCo and Gymnasium MuJoCo tasks need `gymnasium-robotics` and `mujoco`: "
            "pip install 'torchrl_delay[mamujoco]'."
        ) from err
    from torchrl.envs import TransformedEnv

    from torchrl_delay.envs.batched import MaMuJoCoInstance, MultiAgentBatchEnv
    from torchrl_delay.envs.mujoco_batch import MaMuJoCoBatch
    from torchrl_delay.envs.transforms import ActionSmoothing

    kwargs = _episode_length(kwargs, "max_episode_steps")
    if agent_conf is not None:  # MaMuJoCo ignores agent_obsk for a single-agent task
        kwargs.setdefault("agent_obsk", 1)
    # the instances stepped together (MuJoCo's step per instance, rewards and observations as
    # arrays; equal to MaMuJoCo's PettingZoo API in the tests)
    members = [
        MaMuJoCoInstance(mamujoco_v1.parallel_env(scenario, agent_conf, **kwargs))
        for _ in range(num_envs)
    ]
    agents = members[0].agents
    instances = MaMuJoCoBatch(members)
    # Reacher's agents see 7 and 10 features: they cannot share a (stacked) group.
    groups = {a: [a] for a in agents} if scenario == "Reacher" else {"agent": list(agents)}
    env = MultiAgentBatchEnv(instances, groups, device=device, seed=seed)
    if action_smoothing:
        env = TransformedEnv(
            env, ActionSmoothing([(g, "action") for g in groups], alpha=action_smoothing)
        )
    return env


# --------------------------------------------------------------------------------- public API
def make_env(
    task: str,
    num_envs: int = 1,
    device="cpu",
    seed: int | None = None,
    **task_kwargs,
) -> EnvBase:
    """Build the delay-free base env of ``task`` (one of :data:`TASKS`).

    Args:
        task: ``"vmas/balance"``, ``"vmas/buzz_wire"``, ``"mpe/simple_spread_v3"``,
            ``"mpe/simple_tag_v3"``, ``"mamujoco/Walker2d-2x3"``, ``"mamujoco/Reacher-2x1"`` or
            ``"mujoco/InvertedPendulum-v5"``.
        num_envs: number of environments (the batch size).
        device: the env's device.
        seed: the seed (``set_seed``); mpe2/MaMuJoCo instances get independent seeds spawned from it.
        **task_kwargs: passed to the scenario (``n_agents`` for balance, ``N`` for spread,
            ``num_adversaries``/``num_good``/``num_obstacles`` and ``prey`` (``"flee"`` or
            ``"pretrained"``, :mod:`torchrl_delay.envs.prey`) for tag, ``action_smoothing`` for
            MaMuJoCo, default 0 for ``mujoco/InvertedPendulum-v5``, ...); ``max_steps`` (alias
            ``max_episode_steps``) sets the episode length for every task.

    Raises:
        ValueError: for an unknown task (the message lists the known ones).
    """
    _check_task(task)
    family, name = task.split("/", 1)
    num_envs = check_int(num_envs, "num_envs", "make_env")
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}.")
    if seed is not None:
        seed = check_seed(check_int(seed, "seed", "make_env"), "make_env: seed")
    if family == "vmas":
        return _make_vmas(name, num_envs, device, seed, **task_kwargs)
    if family == "mpe":
        return _make_mpe(name.rsplit("_v", 1)[0], num_envs, device, seed, **task_kwargs)
    if family == "mujoco":  # a Gymnasium MuJoCo task as MaMuJoCo's single agent
        task_kwargs.setdefault("action_smoothing", 0.0)
        return _make_mamujoco(name.split("-v", 1)[0], None, num_envs, device, seed, **task_kwargs)
    scenario, agent_conf = name.split("-", 1)
    return _make_mamujoco(scenario, agent_conf, num_envs, device, seed, **task_kwargs)
