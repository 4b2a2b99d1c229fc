"""Small helpers shared by the stateful transforms (delay channel, belief filter, smoothing)."""

from __future__ import annotations

import math
import numbers
import operator
from collections.abc import Iterator, Mapping
from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:  # annotations only: the config reader imports this module, keep it light
    from tensordict import TensorDictBase
    from tensordict.utils import NestedKey


def env_reset_mask(
    tensordict: TensorDictBase | None, reset_keys: list[NestedKey], n: int, device
) -> torch.Tensor:
    """Flat ``[N]`` mask of the environments being reset (``N`` envs, batch dims flattened).

    Any ``"_reset"`` entry found (root or per group, of any trailing shape) marks its environment; no
    entry at all means a full reset, as in torchrl.
    """
    mask = None
    if tensordict is not None:
        for key in reset_keys:
            r = tensordict.get(key, None)
            if r is None:
                continue
            r = r.reshape(n, -1).any(-1).to(device)
            mask = r if mask is None else mask | r
    if mask is None:
        mask = torch.ones(n, dtype=torch.bool, device=device)
    return mask


def iter_transforms(env) -> Iterator:
    """Every transform of ``env``, outermost ``TransformedEnv`` layer first, ``Compose`` flattened.

    Walks ``env.transform`` and then ``env.base_env`` while they exist, so nested ``TransformedEnv``
    layers (and a transform's ``parent``) are covered.
    """

    def flat(transform):
        inner = getattr(transform, "transforms", None)
        if inner is None:
            yield transform
        else:
            for t in inner:
                yield from flat(t)

    while env is not None:
        transform = getattr(env, "transform", None)
        if transform is not None:
            yield from flat(transform)
        env = getattr(env, "base_env", None)


def parent_env(transform):
    """The env a transform sits in, up to itself (``transform.parent``), or ``None`` while it is not
    in one yet (a ``Compose`` not attached to an env)."""
    try:
        return transform.parent
    except AttributeError:
        return None


def key_tuple(key: NestedKey) -> tuple[str, ...]:
    """A nested key as a tuple of strings (``"a"`` -> ``("a",)``), to prefix or extend it.

    Example:
        >>> key_tuple("observation"), key_tuple(("agents", "observation"))
        (('observation',), ('agents', 'observation'))
    """
    return (key,) if isinstance(key, str) else tuple(key)


def derive_seed(seed: int | tuple[int, ...], salt: int) -> int | tuple[int, ...]:
    """A 63-bit seed derived from ``seed`` and a per-transform ``salt`` (SplitMix64 finaliser);
    segment seeds (a tuple, one seed per segment of a batch: :func:`torchrl_delay.seeding.seed_segments`)
    give the tuple of their derived seeds."""
    if isinstance(seed, tuple):
        return tuple(derive_seed(s, salt) for s in seed)
    z = (int(seed) * 0x9E3779B97F4A7C15 + salt) & 0xFFFFFFFFFFFFFFFF
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
    return (z ^ (z >> 31)) & 0x7FFFFFFFFFFFFFFF


def check_number(
    value, name: str, lower: float, strict: bool, owner: str = "BeliefFilter"
) -> float:
    """``value`` as a finite float ``> lower`` (``strict``) or ``>= lower``, else a ``ValueError``
    naming ``owner`` (bools, strings and NaN/inf are refused)."""
    ok = (
        not isinstance(value, bool)
        and isinstance(value, numbers.Real)
        and math.isfinite(value)
        and (value > lower if strict else value >= lower)
    )
    if not ok:
        bound = f"> {lower:g}" if strict else f">= {lower:g}"
        raise ValueError(f"{owner}: {name} must be a finite number {bound}, got {value!r}.")
    return float(value)


def check_bool(value, name: str, owner: str) -> bool:
    """``value`` as a ``bool``; a ``TypeError`` naming ``owner`` and ``name`` for anything else.

    The one check of every boolean option of the package's constructors (and of the config reader).
    Only ``True`` / ``False`` (and numpy's ``bool_``) pass.

    *Decision*: truthy objects are refused, not converted with ``bool(value)``, because the usual
    mistake is a string such as ``"False"`` (from a command line or a hand-written dict), which
    ``bool`` turns into ``True``: the opposite of what was meant, silently.

    Example:
        >>> check_bool(False, "joint", "GRUWorldModel")
        False
        >>> check_bool("False", "joint", "GRUWorldModel")
        Traceback (most recent call last):
        ...
        TypeError: GRUWorldModel: joint must be True or False, got 'False' (a str); pass the bool itself.
    """
    if isinstance(value, bool):
        return value
    if type(value).__name__ == "bool_" and type(value).__module__ == "numpy":
        return bool(value)
    raise TypeError(
        f"{owner}: {name} must be True or False, got {value!r} (a {type(value).__name__}); "
        "pass the bool itself."
    )


def check_int(
    value, name: str, owner: str, minimum: int | None = None, error: type | None = None
) -> int:
    """``value`` as an ``int``: an integer (numpy's and 0-dim integer tensors included) or an
    integral float (``3.0``, e.g. from YAML); anything else raises naming ``owner`` and ``name``.

    A non-number raises ``TypeError``, a non-integral number or one below ``minimum``
    ``ValueError``; ``error`` (e.g. :class:`~torchrl_delay.layouts.LayoutError`) replaces both.

    *Decision*: a non-integral float is refused, never truncated with ``int()``, because the usual
    mistake is a unit or a computed size (``hidden_size=8.7``, ``num_envs=2.5``) that ``int`` would
    silently turn into another value; booleans are refused because ``True`` is almost always an
    option put in the wrong place.

    Example:
        >>> check_int(3.0, "hidden_size", "GRUWorldModel", minimum=1)
        3
        >>> check_int(8.7, "hidden_size", "GRUWorldModel")
        Traceback (most recent call last):
        ...
        ValueError: GRUWorldModel: hidden_size must be a whole number, got 8.7.
    """
    bound = "" if minimum is None else f" >= {minimum}"
    out = None
    is_bool = isinstance(value, bool) or (
        type(value).__name__ == "bool_" and type(value).__module__ == "numpy"
    )
    if not is_bool:
        try:
            out = operator.index(value)
        except TypeError:
            if isinstance(value, numbers.Real):
                if not (math.isfinite(value) and float(value).is_integer()):
                    raise (error or ValueError)(
                        f"{owner}: {name} must be a whole number{bound}, got {value!r}."
                    ) from None
                out = int(value)
    if out is None:
        raise (error or TypeError)(
            f"{owner}: {name} must be a whole number{bound}, got {value!r} (a "
            f"{type(value).__name__})."
        )
    if minimum is not None and out < minimum:
        raise (error or ValueError)(f"{owner}: {name} must be{bound}, got {out}.")
    return int(out)


def check_group_keys(mapping: Mapping, groups: list, what: str, owner: str) -> None:
    """Refuse the keys of a per-group ``mapping`` that name no group of the layout (``groups``).

    *Decision*: an unknown key is an error, not ignored, because a per-group mapping whose key is
    not a layout group (a typo, or a group the layout leaves out, which passes through untouched)
    would silently apply nothing to the group the user meant.

    Example:
        >>> check_group_keys({"agents": 1}, ["agents"], "delay", "DelayChannel")
        >>> check_group_keys({"agent": 1}, ["agents"], "delay", "DelayChannel")
        Traceback (most recent call last):
        ...
        ValueError: DelayChannel: the delay mapping names ['agent'], which is not a group of the layout (its groups: ['agents']); key the mapping by the layout's groups (a group the layout leaves out passes through untouched: add its GroupLayout to delay it).
    """
    extra = [k for k in mapping if k not in groups]
    if extra:
        raise ValueError(
            f"{owner}: the {what} mapping names {extra}, which is not a group of the layout (its "
            f"groups: {list(groups)}); key the mapping by the layout's groups (a group the layout "
            "leaves out passes through untouched: add its GroupLayout to delay it)."
        )


#: Seeds are integers in ``[0, SEED_MAX]``: the range numpy's generators accept.
SEED_MAX = 2**32 - 1


def check_seed(value, name: str) -> int:
    """``value`` as a seed: an integer in ``[0, 2**32 - 1]``; a ``ValueError`` naming ``name`` else.

    *Decision*: the range is numpy's (``np.random.seed`` / ``default_rng`` refuse anything else),
    because every seed of the package reaches numpy, an env seeded through it or a torch generator;
    checking it where the seed is given names the field instead of failing deep in numpy.

    Example:
        >>> check_seed(7, "seed")
        7
        >>> check_seed(-1, "seeds[0]")
        Traceback (most recent call last):
        ...
        ValueError: seeds[0] must be an integer seed in [0, 2**32 - 1], got -1.
    """
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= SEED_MAX:
        raise ValueError(f"{name} must be an integer seed in [0, 2**32 - 1], got {value!r}.")
    return int(value)


def check_state_values(state: dict, reference: dict | None = None) -> list[str]:
    """What is wrong with the tensors of a loaded state dict, as one sentence per entry.

    * an entry that is not a tensor;
    * a floating entry holding NaN or infinity;
    * with ``reference`` (the state dict of the module it will be loaded into): an entry whose
      module counterpart is floating but which is not (integer or boolean weights would be cast,
      almost all of them to 0 or 1), or whose values change when cast to the module's dtype
      (e.g. float64 weights that float32 cannot hold exactly).

    *Decision*: floating weights of another precision are accepted when the cast to the module's
    dtype is exact (a float32 model saved after ``.double()``, float16 weights), because then the
    loaded module computes exactly what was saved; an inexact cast is refused, because it would
    silently be another model than the one evaluated before saving.

    Example:
        >>> import torch
        >>> ref = {"w": torch.zeros(3)}
        >>> check_state_values({"w": torch.tensor([1.0, float("nan"), 0.0])}, ref)
        ["'w' holds 1 NaN or infinite value(s) of 3"]
        >>> check_state_values({"w": torch.tensor([1, 2, 3])}, ref)
        ["'w' is stored as torch.int64, the module expects floating weights (torch.float32)"]
        >>> check_state_values({"w": torch.tensor([0.5, 1.0, 2.0], dtype=torch.float64)}, ref)
        []
    """
    problems = []
    for name, value in state.items():
        if not isinstance(value, torch.Tensor):
            problems.append(f"{name!r} is a {type(value).__name__}, not a tensor")
            continue
        if value.is_floating_point():
            bad = int((~torch.isfinite(value)).sum())
            if bad:
                problems.append(f"{name!r} holds {bad} NaN or infinite value(s) of {value.numel()}")
                continue
        want = None if reference is None else reference.get(name)
        if not isinstance(want, torch.Tensor) or not want.is_floating_point():
            continue
        if not value.is_floating_point():
            problems.append(
                f"{name!r} is stored as {value.dtype}, the module expects floating weights "
                f"({want.dtype})"
            )
        elif value.dtype != want.dtype:
            cast = value.to(want.dtype)
            if not torch.equal(cast.to(value.dtype), value) or not torch.isfinite(cast).all():
                problems.append(
                    f"{name!r} is stored as {value.dtype} and {want.dtype} cannot hold its values "
                    "exactly"
                )
    return problems
