"""``env.set_seed(s)`` also seeds the random transforms of this package.

torchrl 0.15's :meth:`TransformedEnv.set_seed` forwards the seed to the base env only: transforms have
no seeding hook. The delay channel and the observation noise draw from their own
:class:`torch.Generator`, so without a hook a ``ParallelEnv`` of identical workers would replay the same
delay sequence in every worker and ``env.set_seed`` would not make an experiment reproducible.

*Decision*: on import, this package wraps ``TransformedEnv.set_seed`` once. The wrapper calls the
original (the base env is seeded exactly as before) and then calls ``set_seed(derive_seed(seed, salt))``
on every :class:`SeededTransform` in the env's transform chain. Nothing else changes; envs without such
transforms behave exactly as in torchrl. The wrapper is idempotent (importing twice wraps once).
"""

from __future__ import annotations

import functools

import torch
from torchrl.envs.transforms import Compose, Transform, TransformedEnv

from torchrl_delay._utils import derive_seed


class SeededTransform(Transform):
    """A transform with its own random generator, seeded by ``env.set_seed``.

    Subclasses draw from :attr:`generator` (created lazily on the data's device) and set a distinct
    class attribute ``seed_salt`` so two random transforms in one env get unrelated streams.
    """

    seed_salt: int = 0

    def __init__(self, *args, seed: int | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # Default seed: drawn from torch's global RNG, so `torch.manual_seed` makes runs reproducible
        # even when `env.set_seed` is never called.
        self._seed = int(torch.randint(0, 2**62, (), generator=None)) if seed is None else int(seed)
        self._generator: torch.Generator | None = None

    def set_seed(self, seed: int) -> None:
        """Restart the transform's random stream from ``seed``."""
        self._seed = int(seed)
        self._generator = None

    def generator(self, device: torch.device) -> torch.Generator:
        g = self._generator
        if g is None or g.device != torch.device(device):
            g = torch.Generator(device=device)
            g.manual_seed(self._seed)
            self._generator = g
        return g


def _iter_transforms(transform: Transform):
    if isinstance(transform, Compose):
        for t in transform.transforms:
            yield from _iter_transforms(t)
    else:
        yield transform


def _install() -> None:
    original = TransformedEnv.set_seed
    if getattr(original, "_torchrl_delay_wrapped", False):
        return

    @functools.wraps(original)
    def set_seed(self, seed: int | None = None, static_seed: bool = False):
        out = original(self, seed, static_seed=static_seed)
        if seed is not None:
            for t in _iter_transforms(self.transform):
                if isinstance(t, SeededTransform):
                    t.set_seed(derive_seed(seed, t.seed_salt))
        return out

    set_seed._torchrl_delay_wrapped = True
    TransformedEnv.set_seed = set_seed


_install()
