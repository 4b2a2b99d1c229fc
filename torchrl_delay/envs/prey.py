"""The prey of MPE ``simple_tag``: EPyMARL's pretrained DDPG prey, or the scripted flee rule.

The prey is not a learner: it acts inside the env (a *scripted* agent of
:class:`~torchrl_delay.envs.batched.MPEInstance`) on its own, undelayed observation, and the
predators (group ``"adversary"``) are the team under test. ``make_env("mpe/simple_tag_v3",
prey=...)`` picks it:

* ``"flee"`` (the task's default): :func:`~torchrl_delay.envs.batched.flee_action`, a deterministic
  rule that runs from the predators weighted by ``1 / distance`` and stays inside the arena.
* ``"pretrained"``: :class:`PretrainedPrey`, the DDPG prey published with EPyMARL (Apache-2.0;
  ``assets/NOTICE`` names the source) and used by RDC's Tag experiments, acting greedily (argmax of
  its five action scores) as EPyMARL's ``PretrainedTag`` wrapper does. Returns against it are on
  the footing of RDC's published Tag numbers.

*Decision*: the weights ship inside the package (``torchrl_delay/envs/assets/``) rather than under
``artifacts/``, because a task's env must build from any working directory and from a non-editable
install, and the prey is part of the task, not a result of this project.

*Decision*: the forward pass runs in NumPy (float32), not torch, because the batched MPE env calls
the prey once per instance inside its Python step loop, where three small torch calls would cost
more than the physics; the actions equal those of the original torch module on a shipped fixture of
observations (``tests/test_prey.py``; the smallest gap between the best and second-best score there
is 6e-4, four orders above float32 rounding).

*Decision*: ``"flee"`` stays the default prey while the shipped Tag policies, world models and
results are the ones measured against it, so that every shipped Tag number reproduces from its
config; Tag's experiments against the pretrained prey select it explicitly.

Example:
    >>> import numpy as np
    >>> prey = PretrainedPrey()
    >>> prey.obs_dim, prey.n_actions
    (14, 5)
    >>> obs = np.zeros((3, 14), dtype=np.float32)
    >>> prey.act(obs).shape, prey(obs[0]) in range(5)
    ((3,), True)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

__all__ = ["PREYS", "PREY_WEIGHTS", "PretrainedPrey", "make_tag_env"]

#: The shipped weights of EPyMARL's pretrained ``simple_tag`` prey (policy network only).
PREY_WEIGHTS = Path(__file__).resolve().parent / "assets" / "epymarl_tag_prey.pt"

#: The prey policies ``make_env("mpe/simple_tag_v3", prey=...)`` accepts.
PREYS = ("flee", "pretrained")

_BN_EPS = 1e-5  # torch.nn.BatchNorm1d's default eps, which the published network was built with
_KEYS = (
    "in_fn.weight",
    "in_fn.bias",
    "in_fn.running_mean",
    "in_fn.running_var",
    "fc1.weight",
    "fc1.bias",
    "fc2.weight",
    "fc2.bias",
    "fc3.weight",
    "fc3.bias",
)


class PretrainedPrey:
    """EPyMARL's pretrained DDPG prey of ``simple_tag``, acting greedily on its observation.

    The network is batch-norm (evaluation statistics) of the observation, two ReLU layers of 128
    and a linear layer of 5 action scores; the action is their argmax (0 no-op, 1 left, 2 right,
    3 down, 4 up). It was trained for the default task: 3 predators, 1 prey, 2 obstacles, so a
    14-feature prey observation ``[vel 2, pos 2, obstacles 2 x 2, predators 2 x 3]``.

    Args:
        weights: a ``.pt`` state dict with the keys of EPyMARL's policy MLP (``in_fn.*``,
            ``fc1.*``..``fc3.*``); default :data:`PREY_WEIGHTS`.

    Raises:
        ValueError: the file is missing or unreadable, a key is missing or unknown, the shapes do
            not chain, or a tensor is not floating point, not finite, or (running variance) not
            positive.
    """

    def __init__(self, weights: str | Path | None = None) -> None:
        path = Path(PREY_WEIGHTS if weights is None else weights)
        state = _read_state(path)
        inv_std = 1.0 / np.sqrt(state["in_fn.running_var"] + _BN_EPS)
        self._scale = (state["in_fn.weight"] * inv_std).astype(np.float32)
        self._shift = (state["in_fn.bias"] - state["in_fn.running_mean"] * self._scale).astype(
            np.float32
        )
        self._layers = [(state[f"fc{k}.weight"].T.copy(), state[f"fc{k}.bias"]) for k in (1, 2, 3)]
        self.path = path
        self.obs_dim = int(self._scale.shape[0])
        self.n_actions = int(self._layers[-1][1].shape[0])

    def scores(self, observations: np.ndarray) -> np.ndarray:
        """Action scores ``[..., 5]`` of prey observations ``[..., 14]``."""
        x = np.asarray(observations, dtype=np.float32)
        if x.shape[-1:] != (self.obs_dim,):
            raise ValueError(
                f"PretrainedPrey reads {self.obs_dim}-feature prey observations, got shape "
                f"{tuple(x.shape)}: it plays simple_tag with 3 predators, 1 prey and 2 obstacles."
            )
        h = x * self._scale + self._shift
        for k, (w, b) in enumerate(self._layers):
            h = h @ w + b
            if k < len(self._layers) - 1:
                h = np.maximum(h, 0.0)
        return h

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Greedy actions (int64) of a batch of prey observations ``[..., 14]``."""
        return self.scores(observations).argmax(-1)

    def __call__(self, observation: np.ndarray) -> int:
        """The greedy action of one prey observation ``[14]`` (a scripted agent's policy)."""
        return int(self.act(observation))

    def __repr__(self) -> str:
        return f"PretrainedPrey({self.path.name!r})"


def _read_state(path: Path) -> dict[str, np.ndarray]:
    """The checked float32 arrays of a prey state dict (see :class:`PretrainedPrey`)."""
    if not path.is_file():
        raise ValueError(f"no prey weights at {path}: pass the path of a prey policy state dict.")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise ValueError(f"cannot read the prey weights {path} ({err}).") from err
    if not isinstance(raw, dict):
        raise ValueError(f"{path} holds a {type(raw).__name__}, not a state dict of tensors.")
    raw = {k: v for k, v in raw.items() if k != "in_fn.num_batches_tracked"}
    missing, unknown = set(_KEYS) - set(raw), set(raw) - set(_KEYS)
    if missing or unknown:
        raise ValueError(
            f"{path} is not a prey policy state dict: missing {sorted(missing)}, unknown "
            f"{sorted(unknown)} (expected {list(_KEYS)})."
        )
    state = {}
    for key in _KEYS:
        value = raw[key]
        if not isinstance(value, torch.Tensor) or not value.is_floating_point():
            raise ValueError(f"{path}: {key} must be a floating-point tensor, got {value!r:.60}.")
        if not bool(torch.isfinite(value).all()):
            raise ValueError(f"{path}: {key} holds NaN or infinite values.")
        state[key] = value.detach().to(torch.float32).numpy()
    if (state["in_fn.running_var"] <= 0).any():
        raise ValueError(f"{path}: in_fn.running_var must be positive.")
    dims = [state["in_fn.weight"].shape[0]]
    for k in (1, 2, 3):
        w, b = state[f"fc{k}.weight"], state[f"fc{k}.bias"]
        if w.ndim != 2 or w.shape[1] != dims[-1] or b.shape != (w.shape[0],):
            raise ValueError(
                f"{path}: fc{k} has weight {w.shape} and bias {b.shape}, which do not follow "
                f"a layer of {dims[-1]} features."
            )
        dims.append(w.shape[0])
    for key in ("in_fn.bias", "in_fn.running_mean", "in_fn.running_var"):
        if state[key].shape != (dims[0],):
            raise ValueError(f"{path}: {key} has shape {state[key].shape}, expected ({dims[0]},).")
    return state


def make_tag_env(num_envs: int = 1, seed: int | None = None, max_steps: int = 25, **kwargs):
    """``make_env("mpe/simple_tag_v3", prey="pretrained", ...)``: Tag against EPyMARL's prey.

    The env factory that configs name as ``env: torchrl_delay.envs.prey:make_tag_env`` (with
    ``task: mpe/simple_tag_v3`` for the layout and the labels), so the experiment runner, the
    world-model data collection and the evaluations play Tag against the pretrained prey.

    Example:
        >>> env = make_tag_env(num_envs=2, seed=0, max_steps=5)
        >>> env.rollout(5)["next", "adversary", "reward"].shape
        torch.Size([2, 5, 3, 1])
    """
    from torchrl_delay.envs.factory import make_env

    kwargs.setdefault("prey", "pretrained")
    return make_env(
        "mpe/simple_tag_v3", num_envs=num_envs, seed=seed, max_steps=max_steps, **kwargs
    )
