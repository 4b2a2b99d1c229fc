"""Seeding the package's random transforms: :class:`SeededTransformedEnv` and :func:`seed_transforms`.

torchrl 0.15's :meth:`TransformedEnv.set_seed` forwards the seed to the base env only: transforms
have no seeding hook. The delay channel and the observation noise draw from their own random streams
(:class:`SeededTransform`), so they need their seed from somewhere else:

* build the env as a :class:`SeededTransformedEnv` (a :class:`~torchrl.envs.TransformedEnv` whose
  ``set_seed`` also seeds every :class:`SeededTransform` in its transform chain), and
  ``env.set_seed(seed)`` seeds everything, in a ``SerialEnv``/``ParallelEnv`` worker too;
* or call :func:`seed_transforms` on any env (a plain ``TransformedEnv`` included);
* or pass ``seed=`` to the transform itself.

Each transform gets ``derive_seed(seed, transform.seed_salt)``, so two random transforms in one env
draw unrelated streams, and the base env is seeded exactly as torchrl does it.

*Decision*: an explicit subclass and a function, not a patch of ``TransformedEnv.set_seed`` on
import, because a library must not change how torchrl behaves for the rest of the process; the price
is one name to use instead of ``TransformedEnv`` when the env should seed its transforms.

A transform given no seed draws one from torch's global RNG at its first reset (so
``torch.manual_seed`` makes a run reproducible even when no seed is ever given). In a
``ParallelEnv`` worker that follows ``env.set_seed``: torchrl's worker calls ``torch.manual_seed``
with the worker's seed before seeding its env. Anywhere else a random transform that was never
seeded (no ``seed=``, no :meth:`SeededTransform.set_seed`) and sits in a plain ``TransformedEnv``
(whose ``set_seed`` cannot reach it) warns at its first reset, once, naming the three ways to seed
it: ``env.set_seed(s)`` there seeds the base env only, and two seeds would give the same draws. In a
``SerialEnv`` each worker's transform warns.

*Decision*: a warning, not a seed taken from the base env, because torchrl 0.15 calls no transform
at ``set_seed`` (``TransformedEnv.set_seed`` forwards to the base env, ``_set_seed`` is unused) and
the base env keeps no record of its seed, so the transform cannot see that it was seeded; swapping
the class of the user's env or patching its methods would be the kind of hidden change to torchrl's
behaviour this module avoids. The default seed is drawn at the first reset rather than at
construction because the global RNG is the one seed torchrl does hand every ``ParallelEnv`` worker
(whose warnings torchrl silences).

Example:
    >>> from torchrl.envs.libs.vmas import VmasEnv
    >>> from torchrl_delay.channel import DelayChannel, UniformDelay
    >>> from torchrl_delay.layouts import get_layout
    >>> def make():
    ...     base = VmasEnv("balance", num_envs=2, continuous_actions=True)
    ...     channel = DelayChannel(get_layout("vmas/balance"), UniformDelay(0, 6))
    ...     return SeededTransformedEnv(base, channel)
    >>> ages = []
    >>> for _ in range(2):
    ...     env = make()
    ...     _ = env.set_seed(3)
    ...     ages.append(env.rollout(8)["next", "agents", "block_age"])
    >>> bool((ages[0] == ages[1]).all())
    True
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import torch
from torchrl.envs import EnvBase
from torchrl.envs.transforms import Compose, Transform, TransformedEnv

from torchrl_delay._utils import check_int, derive_seed, iter_transforms

__all__ = [
    "SeededTransform",
    "SeededTransformedEnv",
    "seed_segments",
    "seed_transforms",
    "supports_seed_segments",
]


class SeededTransform(Transform):
    """A transform with its own random streams, seeded by :func:`seed_transforms`.

    Subclasses read :attr:`seed` when they (re)build their random state, and set a distinct class
    attribute ``seed_salt`` so that two random transforms in one env get unrelated streams.
    :meth:`set_seed` bumps :attr:`seed_version`, which tells them to rebuild.
    """

    seed_salt: int = 0

    def __init__(self, *args, seed: int | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # No seed: one is drawn from torch's global RNG at the first reset (see the module docstring)
        self._seed = None if seed is None else check_int(seed, "seed", type(self).__name__)
        self.seed_version = 0
        self._seeded = seed is not None  # given a seed (seed= or set_seed), not the default one
        self._unseeded_warned = False

    def draws_random(self) -> bool:
        """Whether the transform draws random numbers at all (subclasses with deterministic
        settings, e.g. a fixed delay, return ``False``); only then does an unseeded one warn."""
        return True

    def _reset_env_preprocess(self, tensordict):
        if not self._seeded:
            _ = self.seed  # the default seed, drawn before the base env's reset touches the RNG
            if not self._unseeded_warned:
                self._warn_unseeded()
        return super()._reset_env_preprocess(tensordict)

    def _warn_unseeded(self) -> None:
        """Warn (once) when ``env.set_seed`` cannot reach this never-seeded random transform."""
        env = _container_env(self)
        if env is None or isinstance(env, SeededTransformedEnv) or not self.draws_random():
            return
        self._unseeded_warned = True
        warnings.warn(
            f"{type(self).__name__} was never seeded and sits in a {type(env).__name__}, whose "
            "set_seed seeds the base env only (torchrl has no transform seeding hook): env.set_seed "
            "does not change its random draws (its seed comes from torch's global RNG at its "
            f"first reset). Pass seed= to {type(self).__name__}, build the env as "
            "torchrl_delay.SeededTransformedEnv(base, transforms) (its set_seed seeds them), or "
            "call torchrl_delay.seed_transforms(env, seed).",
            UserWarning,
            stacklevel=2,
        )

    @property
    def seed(self) -> int | tuple[int, ...]:
        """The transform's current seed, or its segment seeds (:func:`seed_segments`); without one
        given, drawn from torch's global RNG when first needed: at the first reset."""
        if self._seed is None:
            self._seed = int(torch.randint(0, 2**62, (), generator=None))
        return self._seed

    def set_seed(self, seed: int | Sequence[int]) -> None:
        """Restart the transform's random streams from ``seed`` (at its next reset or step); a
        sequence of seeds is segment seeds, one per equal segment of the batch (:func:`seed_segments`)."""
        self._seed = _check_seeds(seed, type(self).__name__)
        self._seeded = True
        self.seed_version += 1


def _container_env(transform: Transform) -> EnvBase | None:
    """The env holding ``transform`` (through its ``Compose`` containers), ``None`` outside one."""
    node = transform
    while node is not None and not isinstance(node, EnvBase):
        ref = node.__dict__.get("_container")
        node = ref() if ref is not None else None
    return node


def _check_seeds(seed: int | Sequence[int], owner: str) -> int | tuple[int, ...]:
    """A seed, or segment seeds as a non-empty tuple, each checked by ``check_int``."""
    if isinstance(seed, Sequence) and not isinstance(seed, str):
        if not seed:
            raise ValueError(f"{owner}: segment seeds must list at least one seed.")
        return tuple(check_int(s, "seed", owner) for s in seed)
    return check_int(seed, "seed", owner)


def seed_transforms(env: EnvBase, seed: int | Sequence[int]) -> int:
    """Seed every :class:`SeededTransform` of ``env`` (nested ``TransformedEnv`` layers included);
    a sequence of seeds is segment seeds (:func:`seed_segments`).

    The base env is not touched (``env.set_seed`` does that). Returns the number of transforms seeded.
    """
    seed = _check_seeds(seed, "seed_transforms")
    count = 0
    for t in iter_transforms(env):
        if isinstance(t, SeededTransform):
            t.set_seed(derive_seed(seed, t.seed_salt))
            count += 1
    return count


def _base_of(env: EnvBase) -> EnvBase:
    """The env under every ``TransformedEnv`` layer of ``env``."""
    while isinstance(env, TransformedEnv):
        env = env.base_env
    return env


def supports_seed_segments(env: EnvBase) -> bool:
    """Whether ``env``'s base env can be seeded by segments (it has ``set_segment_seeds``, as
    :class:`~torchrl_delay.envs.batched.MultiAgentBatchEnv` does)."""
    return callable(getattr(_base_of(env), "set_segment_seeds", None))


def seed_segments(env: EnvBase, seeds: Sequence[int]) -> None:
    """Seed ``env`` as ``len(seeds)`` equal segments of its batch: segment ``k`` (envs ``k * N / B`` to
    ``(k + 1) * N / B - 1``) replays, env by env, an env of batch ``[N / B]`` given
    ``set_seed(seeds[k])``, base env and random transforms alike.

    This is what lets one batched roll-out stand for several seeds' runs (the experiment runner's
    ``seed_batch``): each segment's numbers are the ones its seed's own run gives, as long as the
    base env's instances are independent of each other (``set_segment_seeds``) and the transforms
    draw from per-env streams (:class:`~torchrl_delay.channel.random.StreamRandom`).

    Raises:
        ValueError: if the base env cannot be seeded by segments (a VMAS env draws its resets from
            torch's global RNG for the whole batch), or the batch does not split into equal segments.

    Example:
        >>> from torchrl_delay.envs import make_env
        >>> from torchrl_delay.channel import DelayChannel, UniformDelay
        >>> from torchrl_delay.layouts import get_layout
        >>> def make(n):
        ...     channel = DelayChannel(get_layout("mpe/simple_spread_v3"), UniformDelay(0, 6))
        ...     return SeededTransformedEnv(make_env("mpe/simple_spread_v3", num_envs=n), channel)
        >>> def policy(td):  # deterministic: move right when the first landmark is to the right
        ...     right = td["agent", "observation"][..., 4] > 0
        ...     return td.set(("agent", "action"), 1 + right.long())
        >>> alone = make(2)
        >>> _ = alone.set_seed(5)
        >>> both = make(4)
        >>> seed_segments(both, [3, 5])
        >>> a, b = alone.rollout(6, policy), both.rollout(6, policy)
        >>> bool((b[2:] == a).all())  # the second segment is seed 5's own run
        True
    """
    seeds = _check_seeds(list(seeds), "seed_segments")
    base = _base_of(env)
    if not supports_seed_segments(env):
        raise ValueError(
            f"{type(base).__name__} cannot be seeded by segments (it has no set_segment_seeds): run "
            "each seed in its own env with env.set_seed(seed)."
        )
    n = env.batch_size.numel() if env.batch_size else 1
    if n % len(seeds):
        raise ValueError(
            f"{len(seeds)} segment seeds cannot split a batch of {n} envs into equal segments."
        )
    base.set_segment_seeds(seeds)
    seed_transforms(env, seeds)


class SeededTransformedEnv(TransformedEnv):
    """A :class:`~torchrl.envs.TransformedEnv` whose ``set_seed`` also seeds its random transforms.

    ``set_seed(seed)`` seeds the base env as torchrl does, then calls :func:`seed_transforms`. Use it
    where an env of this package's transforms is built (it is what
    :func:`~torchrl_delay.envs.make_env`-based pipelines and the experiment runner use).

    The transform may also be a list or tuple of transforms: they become one ``Compose``.
    """

    def __init__(self, *args, **kwargs) -> None:
        if len(args) > 1 and isinstance(args[1], (list, tuple)):
            args = (args[0], Compose(*args[1]), *args[2:])
        if isinstance(kwargs.get("transform"), (list, tuple)):
            kwargs["transform"] = Compose(*kwargs["transform"])
        super().__init__(*args, **kwargs)

    def set_seed(self, seed: int | None = None, static_seed: bool = False) -> int | None:
        if seed is not None:  # named here, not in the base env's seeding (numpy, VMAS, ...)
            seed = check_int(seed, "seed", "SeededTransformedEnv.set_seed")
        out = super().set_seed(seed, static_seed=static_seed)
        if seed is not None:
            seed_transforms(self, seed)
        return out
