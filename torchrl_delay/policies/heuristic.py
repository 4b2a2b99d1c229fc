"""Scripted policies as TensorDict modules: the VMAS scenarios' built-in heuristics (a baseline and a
demo policy), a pursuit rule for the MPE ``simple_tag`` predators (a fixed delay-free policy whose
input the delay hurts; see :class:`MPEChasePolicy`) and the constant-action baselines
(:class:`ZeroAction`, :class:`NoOpAction`)."""

from __future__ import annotations

import importlib
import importlib.util
import time
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_delay.envs import make_env
from torchrl_delay.layouts import get_layout
from torchrl_delay.policies.checkpoint import group_dims, register_policy_builder, save_policy
from torchrl_delay.policies.configs import ChaseConfig
from torchrl_delay.policies.evaluation import held_out_evaluation
from torchrl_delay.policies.trainer import DEFAULT_OUT, as_config

__all__ = [
    "ChaseConfig",
    "MPEChasePolicy",
    "NoOpAction",
    "VmasHeuristicPolicy",
    "ZeroAction",
    "build_chase_policy",
    "ship_chase_policy",
]


#: Packages a VMAS scenario's ``HeuristicPolicy`` imports when it acts (VMAS does not install them).
HEURISTIC_NEEDS: dict[str, tuple[str, ...]] = {"navigation": ("cvxpy", "cvxpylayers")}

#: The pip requirement that provides a module (cvxpylayers brings cvxpy with it).
_PIP_NAMES = {"cvxpy": "cvxpylayers", "cvxpylayers": "cvxpylayers"}


def _missing_package(scenario: str, module: str) -> ModuleNotFoundError:
    package = _PIP_NAMES.get(module.split(".")[0], module.split(".")[0])
    return ModuleNotFoundError(
        f"VMAS {scenario}'s HeuristicPolicy needs the package {module!r}, which is not "
        f"installed (VMAS does not install it): pip install {package}",
        name=module,
    )


class VmasHeuristicPolicy(TensorDictModuleBase):
    """Apply ``vmas.scenarios.<scenario>.HeuristicPolicy`` to every agent of a batched VMAS env.

    The heuristic reads each agent's observation and writes its action; agents are folded into the
    batch, so one call serves any number of envs and agents. Some heuristics need a package VMAS
    does not install (``navigation``'s needs ``cvxpy`` and ``cvxpylayers``: ``pip install
    cvxpylayers``); a missing one raises ``ModuleNotFoundError`` naming it and the pip command.

    Example:
        >>> from torchrl_delay.envs import make_env
        >>> env = make_env("vmas/balance", num_envs=4, seed=0)
        >>> policy = VmasHeuristicPolicy("balance")
        >>> td = env.rollout(5, policy)
        >>> td["agents", "action"].shape
        torch.Size([4, 5, 3, 2])
    """

    def __init__(
        self,
        scenario: str,
        u_range: float = 1.0,
        obs_key: NestedKey = ("agents", "observation"),
        action_key: NestedKey = ("agents", "action"),
    ) -> None:
        super().__init__()
        module = importlib.import_module(f"vmas.scenarios.{scenario}")
        if not hasattr(module, "HeuristicPolicy"):
            raise ValueError(f"VMAS scenario {scenario!r} has no HeuristicPolicy.")
        missing = [m for m in HEURISTIC_NEEDS.get(scenario, ()) if not importlib.util.find_spec(m)]
        if missing:
            raise _missing_package(scenario, missing[0])
        self.scenario = scenario
        self.heuristic = module.HeuristicPolicy(continuous_action=True)
        self.u_range = float(u_range)
        self.in_keys, self.out_keys = [obs_key], [action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.in_keys[0])
        flat = obs.reshape(-1, obs.shape[-1])
        with torch.no_grad():
            try:
                action = self.heuristic.compute_action(flat, u_range=self.u_range)
            except ModuleNotFoundError as err:  # VMAS imports a heuristic's solver when it acts
                raise _missing_package(self.scenario, err.name or str(err)) from err
        tensordict.set(self.out_keys[0], action.reshape(*obs.shape[:-1], action.shape[-1]))
        return tensordict


class MPEChasePolicy(TensorDictModuleBase):
    """Pursuit with lead for MPE ``simple_tag`` predators: each moves towards where the prey will be.

    The desired direction of every predator is ``prey_pos + lead * prey_vel`` (its observation's relative
    prey position and the prey's velocity, found by block name in the task layout), and the discrete
    move (1 left, 2 right, 3 down, 4 up) best aligned with it is taken. *Decision*: a fixed,
    delay-free Tag policy whose every action depends on the delayed prey blocks, because a learned
    policy that rarely catches the scripted prey shows no delay cost in its return, so the delay
    experiments would measure nothing on Tag. It is shipped as a checkpoint without weights
    (``algorithm: "chase"``) and loads through :func:`~torchrl_delay.policies.load_policy` like the
    learned ones.

    Example:
        >>> from torchrl_delay.envs import make_env
        >>> env = make_env("mpe/simple_tag_v3", num_envs=2, seed=0, max_steps=5)
        >>> td = env.rollout(5, MPEChasePolicy())
        >>> td["adversary", "action"].shape, bool((td["adversary", "action"] > 0).all())
        (torch.Size([2, 5, 3]), True)
    """

    def __init__(
        self, task: str = "mpe/simple_tag_v3", group: str = "adversary", lead: float = 0.5
    ):
        super().__init__()
        layout = get_layout(task)[group]
        blocks = {b.name: b.features for b in layout.blocks}
        for name in ("prey_pos", "prey_vel"):
            if name not in blocks:
                raise ValueError(
                    f"{task!r} group {group!r} has no {name!r} block: {sorted(blocks)}."
                )
        # non-persistent: the shipped checkpoint has no weights, only its config
        self.register_buffer("pos_index", torch.tensor(blocks["prey_pos"]), persistent=False)
        self.register_buffer("vel_index", torch.tensor(blocks["prey_vel"]), persistent=False)
        moves = torch.tensor([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
        self.register_buffer("moves", moves, persistent=False)
        self.lead = float(lead)
        self.in_keys, self.out_keys = [(group, "observation")], [(group, "action")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.in_keys[0])
        direction = obs.index_select(-1, self.pos_index) + self.lead * obs.index_select(
            -1, self.vel_index
        )
        action = (direction @ self.moves.T).argmax(-1) + 1
        tensordict.set(self.out_keys[0], action)
        return tensordict


class ZeroAction(TensorDictModuleBase):
    """The "stand still" baseline: a zero continuous action for every agent of ``group``.

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"agents": {"observation": torch.ones(2, 3, 16)}}, [2])
        >>> ZeroAction(2)(td)["agents", "action"].shape
        torch.Size([2, 3, 2])
    """

    def __init__(self, action_dim: int, group: str = "agents") -> None:
        super().__init__()
        self.action_dim = action_dim
        self.in_keys, self.out_keys = [(group, "observation")], [(group, "action")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.in_keys[0])
        return tensordict.set(self.out_keys[0], obs.new_zeros(*obs.shape[:-1], self.action_dim))


class NoOpAction(TensorDictModuleBase):
    """The MPE "stay" baseline: discrete action 0 (no movement) for every agent of every group.

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"agent": {"observation": torch.zeros(2, 3, 18)}}, [2])
        >>> NoOpAction(["agent"])(td)["agent", "action"]
        tensor([[0, 0, 0],
                [0, 0, 0]])
    """

    def __init__(self, groups) -> None:
        super().__init__()
        self.groups = list(groups)
        self.in_keys = [(g, "observation") for g in self.groups]
        self.out_keys = [(g, "action") for g in self.groups]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        for obs_key, act_key in zip(self.in_keys, self.out_keys):
            obs = tensordict.get(obs_key)
            action = torch.zeros(obs.shape[:-1], dtype=torch.long, device=obs.device)
            tensordict.set(act_key, action)
        return tensordict


def build_chase_policy(config: ChaseConfig | dict, env=None) -> MPEChasePolicy:
    """The ``"chase"`` builder of :func:`~torchrl_delay.policies.load_policy` (``env`` is unused)."""
    config = as_config(ChaseConfig, config)
    return MPEChasePolicy(config.task, config.group, config.lead)


def ship_chase_policy(config: ChaseConfig | dict, out_dir=DEFAULT_OUT) -> dict:
    """Evaluate the chase rule of ``config`` on held-out seeds and ship it as a weightless checkpoint.

    The numbers are those of every trained policy
    (:func:`~torchrl_delay.policies.evaluation.held_out_evaluation` on ``final_eval_episodes``
    episodes of seed ``eval_seed + 1``, beside the random policy). Returns a summary dict like the
    trainers'.
    """
    config = as_config(ChaseConfig, config)
    policy = build_chase_policy(config)
    start = time.perf_counter()
    final = held_out_evaluation(
        policy, config.task, config.final_eval_episodes, config.eval_seed + 1, config.env
    )
    env = make_env(config.task, num_envs=1, seed=0, **config.env)
    path = Path(out_dir) / f"{config.name}.pt"
    save_policy(
        policy,
        path,
        {
            "task": config.task,
            "algorithm": config.algorithm,
            "config": config,
            "group": config.group,
            "dims": {config.group: group_dims(env, config.group)},
            "frames": 0,
            "wall_time_s": round(time.perf_counter() - start, 1),
            **final,
        },
    )
    return {"policy": str(path), "final_eval": final}


register_policy_builder("chase", build_chase_policy, ChaseConfig)
