"""Per-environment random streams: counter-based draws keyed by (seed, env, episode, step).

The channel and the observation noise need, for every environment, random numbers that depend only on
the seed and on that environment's own history. A single shared :class:`torch.Generator` cannot give
that: a partial reset of env 0 (a draw of its multi-rate phase, a fresh loss-chain state) shifts the
generator, so every other environment's later delays change. Methods compared on one seed would then
stop seeing the same delays as soon as one episode ends early, and the paired comparison of methods
relies on exactly that.

*Decision*: a counter-based generator. Every value is a hash of ``(seed, env index, episode index of
that env, episode step, draw number within the step, element index)``; nothing is carried between
draws, so no draw of one environment can move another's. The hash is built from 32-bit
multiply-xorshift rounds (multipliers below ``2**31``, so every product fits in ``int64`` on every
backend) and gives 24-bit uniforms, the resolution of ``torch.rand`` in float32. The same seed, env,
episode and step give the same numbers whatever the batch size or the other environments do.

*Decision*: a step's draws of one size are hashed in one pass. A draw's values depend only on its
key and its draw number, so the draws that the previous step made in a row at one size are computed
together at the first of them and handed out one by one (the channel's delay and loss models make
the same draws every step). A step that draws differently only recomputes: the numbers never depend
on the prediction. On CPU the hash costs a dispatch per elementwise operation, so three draws of
6144 streams cost about half as much this way.

Example:
    >>> import torch
    >>> rng = StreamRandom(seed=0, n_envs=3, device=torch.device("cpu"))
    >>> rng.new_episode(torch.ones(3, dtype=torch.bool))  # episode 0 of every env
    >>> rng.begin(torch.tensor([1, 1, 1]))
    >>> u = rng.rand((3, 2))
    >>> u.shape, bool(((u >= 0) & (u < 1)).all())
    (torch.Size([3, 2]), True)
    >>> other = StreamRandom(seed=0, n_envs=5, device=torch.device("cpu"))
    >>> other.new_episode(torch.ones(5, dtype=torch.bool))
    >>> other.begin(torch.tensor([1, 1, 1, 1, 1]))
    >>> torch.equal(other.rand((5, 2))[:3], u)  # env n's numbers do not depend on the batch
    True
    >>> segments = StreamRandom(seed=(7, 0), n_envs=6, device=torch.device("cpu"))  # segment seeds
    >>> segments.new_episode(torch.ones(6, dtype=torch.bool))
    >>> segments.begin(torch.ones(6, dtype=torch.long))
    >>> torch.equal(segments.rand((6, 2))[3:], u)  # the second segment replays seed 0's 3 envs
    True
"""

from __future__ import annotations

import math

import torch

from torchrl_delay._utils import derive_seed

__all__ = ["StreamRandom", "seeded_streams", "uniform"]

_M32 = 0xFFFFFFFF
_GOLDEN = 0x9E3779B9  # the 32-bit golden-ratio increment (a Weyl sequence over elements)
_MUL_A = 0x7FEB352D
_MUL_B = 0x5BD1E995


def _mix(x: torch.Tensor) -> torch.Tensor:
    """A 32-bit avalanche hash on ``int64`` tensors holding values in ``[0, 2**32)``."""
    x = x ^ (x >> 16)
    x = (x * _MUL_A) & _M32
    x = x ^ (x >> 15)
    x = (x * _MUL_B) & _M32
    x = x ^ (x >> 16)
    x = (x * _MUL_A) & _M32
    return x ^ (x >> 15)


def _combine(key: torch.Tensor, value: torch.Tensor | int) -> torch.Tensor:
    """Hash ``value`` into ``key`` (both ``[0, 2**32)``; their xor stays in that range)."""
    return _mix(key ^ _mix((torch.as_tensor(value) + _GOLDEN) & _M32))


class StreamRandom:
    """Counter-based uniform and normal draws, one independent stream per environment.

    Args:
        seed: the stream's seed (any Python int; 64 bits are used), or *segment seeds*: a tuple of
            ``B`` seeds, one per segment of ``N / B`` consecutive environments, where env ``i``
            of segment ``k`` draws what env ``i`` of a batch of ``N / B`` seeded ``seed[k]`` draws (so
            several seeds' jobs run in one batch with the numbers of each seed's own run).
        n_envs: number of environments ``N`` (the leading dim of every draw).
        device: where the draws are made.

    Call :meth:`new_episode` when environments reset (their episode index grows by one; the first
    call starts episode 0), :meth:`begin` once per control step with each env's episode step, then
    :meth:`rand` / :meth:`randn` as often as needed: the ``i``-th draw of a step is a function of
    ``(seed, env, episode, step, i)`` only.
    """

    def __init__(self, seed: int | tuple[int, ...], n_envs: int, device: torch.device) -> None:
        seeds = [
            int(s) & 0xFFFFFFFFFFFFFFFF for s in (seed if isinstance(seed, tuple) else (seed,))
        ]
        self.n_envs = int(n_envs)
        self.device = torch.device(device)
        if not seeds or self.n_envs % len(seeds):
            raise ValueError(
                f"{len(seeds)} segment seeds cannot split {self.n_envs} envs into equal segments: give "
                "one seed per segment of the same size (or a single seed)."
            )
        per_segment = self.n_envs // len(seeds)
        base = _combine(
            torch.tensor([s & _M32 for s in seeds], dtype=torch.long),
            torch.tensor([s >> 32 for s in seeds], dtype=torch.long),
        ).to(self.device)
        env = torch.arange(per_segment, dtype=torch.long, device=self.device).repeat(len(seeds))
        self._env_key = _combine(base.repeat_interleave(per_segment), env)  # [N]
        self.episode = torch.full((self.n_envs,), -1, dtype=torch.long, device=self.device)
        self._episode_key = _combine(self._env_key, self.episode & _M32)  # [N], per episode
        self._key = self._env_key.clone()
        self._draw = 0
        # element counters of runs of draws: (first draw, draws, inner size) -> [draws, 1, inner]
        self._counters: dict[tuple[int, int, int], torch.Tensor] = {}
        self._sizes: list[int] = []  # the inner size of each draw of this step
        self._previous_sizes: list[int] = []  # ... and of the previous step
        self._run: tuple[int, int, torch.Tensor] | None = None  # (first draw, inner, uniforms)
        self.seed_version = 0  # the owner's seed version these streams belong to

    def new_episode(self, mask: torch.Tensor) -> None:
        """Start a new episode in the environments where ``mask`` ``[N]`` is True."""
        self.episode = self.episode + mask.to(device=self.device, dtype=torch.long)
        self._episode_key = _combine(self._env_key, self.episode & _M32)

    def episode_key(self, salt: int) -> torch.Tensor:
        """A 32-bit key per env ``[N]`` of ``(seed, env, episode, salt)``, constant over an episode.

        For a draw made once per episode (e.g. where a replayed trace starts), unrelated to the
        step draws and to keys of other ``salt`` values.
        """
        return _combine(_combine(self._env_key, self.episode & _M32), int(salt) & _M32)

    def begin(self, step: torch.Tensor) -> None:
        """Key this step's draws by each env's episode and episode ``step`` ``[N]``."""
        self._key = _combine(
            self._episode_key, step.to(device=self.device, dtype=torch.long) & _M32
        )
        self._draw = 0
        self._previous_sizes, self._sizes = self._sizes, []
        self._run = None

    def _uniform24(self, shape: tuple[int, ...]) -> torch.Tensor:
        """The next draw as float32 multiples of ``2**-24`` in ``[0, 1)``, of ``shape``."""
        shape = tuple(int(s) for s in shape)
        if not shape or shape[0] != self.n_envs:
            raise ValueError(
                f"a per-env draw needs the env dim first: shape {shape} for {self.n_envs} envs."
            )
        inner = math.prod(shape[1:])
        if inner >= 1 << 24:
            raise ValueError(f"a per-env draw holds at most 2**24 values per env, got {inner}.")
        draw = self._draw
        self._draw += 1
        if draw < 4096:  # the pattern the next step predicts from (a bounded record)
            self._sizes.append(inner)
        run = self._run
        if run is None or run[1] != inner or not run[0] <= draw < run[0] + run[2].shape[0]:
            # a new run: this draw and the ones the previous step made next at the same size
            ahead = self._previous_sizes[draw:]
            count = 1
            if ahead and ahead[0] == inner:
                while count < len(ahead) and ahead[count] == inner:
                    count += 1
            counter = self._counter(draw, count, inner)  # [count, 1, inner]
            bits = _mix((self._key.view(1, -1, 1) + counter) & _M32)  # [count, N, inner]
            # the top 24 of the 32 bits, exact in float32
            self._run = run = (draw, inner, (bits >> 8).to(torch.float32) * (2.0**-24))
        return run[2][draw - run[0]].view(shape)

    def _counter(self, first: int, count: int, inner: int) -> torch.Tensor:
        """Element counters of draws ``first .. first + count - 1``: (draw number, element index) ->
        one distinct 32-bit Weyl offset each, ``[count, 1, inner]`` (only the low 32 bits count: a
        draw's offset is reduced first, so any number of draws per step fits ``int64``)."""
        c = self._counters.get((first, count, inner))
        if c is None:
            element = torch.arange(inner, dtype=torch.long, device=self.device).mul_(_GOLDEN)
            draw = torch.tensor(
                [(((d << 24) + 1) * _GOLDEN) & _M32 for d in range(first, first + count)],
                dtype=torch.long,
                device=self.device,
            )
            if len(self._counters) >= 256:  # a bounded cache (draw patterns are few)
                self._counters.clear()
            c = draw.view(-1, 1, 1) + element.view(1, 1, -1)
            self._counters[(first, count, inner)] = c
        return c

    def rand(self, shape: tuple[int, ...] | torch.Size) -> torch.Tensor:
        """Uniform float32 in ``[0, 1)`` of ``shape`` (env dim first), 24-bit resolution."""
        return self._uniform24(tuple(shape))

    def randn(self, shape: tuple[int, ...] | torch.Size) -> torch.Tensor:
        """Standard normal float32 of ``shape`` (env dim first), by Box–Muller on two uniforms."""
        u1 = self._uniform24(tuple(shape)) + 2.0**-24  # (0, 1], exact in float32
        u2 = self.rand(shape)
        return torch.sqrt(-2.0 * torch.log(u1)) * torch.cos((2.0 * math.pi) * u2)


def uniform(
    source: torch.Generator | StreamRandom, shape: tuple[int, ...] | torch.Size, device
) -> torch.Tensor:
    """Uniforms in ``[0, 1)`` from a :class:`StreamRandom` or a plain :class:`torch.Generator`.

    The delay and loss models draw through this, so they run inside the channel (per-env streams)
    and on their own with a ``torch.Generator`` alike.
    """
    if isinstance(source, StreamRandom):
        return source.rand(shape)
    return torch.rand(tuple(shape), generator=source, device=device)


def seeded_streams(
    current: StreamRandom | None, owner, index: int, n_envs: int, device
) -> StreamRandom:
    """``current`` while it still fits ``owner``'s seed, the batch and the device, else new streams.

    ``owner`` is a :class:`~torchrl_delay.seeding.SeededTransform` (its ``seed`` and
    ``seed_version``); ``index`` tells apart the streams one transform keeps (its groups or keys).
    New streams start before any episode (the caller's next ``new_episode`` starts episode 0).
    """
    device = torch.device(device)
    if (
        current is None
        or current.seed_version != owner.seed_version
        or current.n_envs != n_envs
        or current.device != device
    ):
        current = StreamRandom(derive_seed(owner.seed, index), n_envs, device)
        current.seed_version = owner.seed_version
    return current
