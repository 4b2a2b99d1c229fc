"""The command channel: each agent's action reaches its actuator after a stochastic delay, as a Transform.

:class:`DelayChannel` delays what agents *observe*; :class:`ActionDelay` delays what they *command*
(actuation latency, a remote controller, a command link with loss). It is the observation channel's
pair: the same delay and loss models, the same packet ring
(:class:`~torchrl_delay.channel.ring.PacketRing`), the same per-env random streams and seeding.

Model
-----
A *command stream* is one (environment, agent) pair. At control step ``t`` (the episode step, 0 at
reset) the policy's action for that agent is a packet stamped ``t``; it draws a delay ``τ`` and arrives
at ``t + τ`` (``fifo=True``: never before an older command of the stream). The env executes, at every
step, the newest-stamped command that has arrived; a lost command never arrives, and until a newer one
does the last executed command holds. Before the first command of an episode arrives, the env executes
``initial_action`` (zeros by default). With ``FixedDelay(0)`` the transform is the identity.

Outputs (next to each action key, in the ``next`` data of every step and at reset; in the specs):

* ``executed_action``: what the env executed at this step (the action key keeps the policy's command);
* ``action_age`` ``[..., 1]``: ``t`` minus the stamp of the executed command (``t + 1`` while the
  initial action is executed; 0 at reset).

Inside the env (the data the base env and the later transforms' ``_step`` see), the action key holds
the executed action and ``command`` beside it the policy's command; the rollout keeps the command
under the action key, as the policy wrote it.

Partial resets (``"_reset"``) re-initialise only the environments asked; commands in flight there are
dropped. The transform works in ``SerialEnv``/``ParallelEnv`` workers and under collectors, and is
seeded like the channel (:class:`~torchrl_delay.seeding.SeededTransformedEnv` or
:func:`~torchrl_delay.seeding.seed_transforms`).

Example:
    >>> import torch
    >>> from torchrl.envs.libs.vmas import VmasEnv
    >>> from torchrl_delay.channel import ActionDelay, FixedDelay
    >>> from torchrl_delay.seeding import SeededTransformedEnv
    >>> base = VmasEnv("balance", num_envs=2, continuous_actions=True, seed=0)
    >>> env = SeededTransformedEnv(base, ActionDelay(("agents", "action"), FixedDelay(2)))
    >>> td = env.rollout(4)
    >>> td["next", "agents", "action_age"][0, :, 0, 0].tolist()  # env 0, agent 0
    [1, 2, 2, 2]
    >>> torch.equal(td["next", "agents", "executed_action"][:, 2], td["agents", "action"][:, 0])
    True
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.transforms import Compose

from torchrl_delay._utils import check_bool, env_reset_mask, iter_transforms, key_tuple, parent_env
from torchrl_delay.channel.models import (
    DelayModel,
    FixedDelay,
    LossModel,
    NoLoss,
    check_stream_shape,
)
from torchrl_delay.channel.random import StreamRandom, seeded_streams
from torchrl_delay.channel.ring import PacketRing
from torchrl_delay.seeding import SeededTransform

__all__ = ["ActionDelay", "ActionKeyError"]


class _CommandState:
    """Buffers of one action key: ring ``[L, N, A, F]``, executed command ``[N, A, F]``."""

    def __init__(
        self, lead: torch.Size, agents: torch.Size, per_env: torch.Size, length: int, device, dtype
    ) -> None:
        # the action's env dims, agent dims and per-env shape (agent and content dims)
        self.lead, self.agents, self.per_env = lead, agents, per_env
        n, a = math.prod(lead), math.prod(agents)
        f = max(math.prod(per_env[len(agents) :]), 1)
        self.queue = PacketRing(length, (n, a, 1), device)
        self.ring = torch.zeros(length, n, a, f, device=device, dtype=dtype)
        self.executed = torch.zeros(n, a, f, device=device, dtype=dtype)
        self.executed_stamp = torch.full((n, a), -1, dtype=torch.long, device=device)
        self.step = torch.zeros(n, dtype=torch.long, device=device)  # commands issued this episode
        self.delay_state: torch.Tensor | None = None
        self.loss_state: torch.Tensor | None = None
        self.rng: StreamRandom | None = None
        self.shape = (n, a, f)
        self.emitted = 0
        self.lost = 0


class ActionKeyError(KeyError):
    """An action key the env does not have (a ``KeyError`` whose message reads as written)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class _Holder:
    """A stand-in env holding one transform, so :func:`iter_transforms` walks a ``Compose``."""

    def __init__(self, transform) -> None:
        self.transform = transform


def _action_keys(action_keys) -> list[NestedKey]:
    """The action keys as a list of torchrl nested keys (a str or a tuple of str each)."""
    keys = [action_keys] if isinstance(action_keys, (str, tuple)) else action_keys
    try:
        keys = list(keys)
    except TypeError:
        keys = [keys]
    if not keys:
        raise ValueError("ActionDelay needs at least one action key.")
    for k in keys:
        ok = isinstance(k, str) or (
            isinstance(k, tuple) and k and all(isinstance(part, str) for part in k)
        )
        if not ok:
            fix = f" (a nested key is a tuple: {tuple(k)!r})" if isinstance(k, list) else ""
            raise TypeError(
                f"ActionDelay: an action key is a str or a tuple of str (torchrl's NestedKey), got "
                f"{k!r}{fix}; several keys go in a list: ActionDelay([key, ...])."
            )
    if len({key_tuple(k) for k in keys}) != len(keys):
        raise ValueError(f"ActionDelay: the action keys {keys} name one action twice.")
    return keys


class ActionDelay(SeededTransform):
    """Delay (and lose) each agent's commanded action before the env executes it.

    Args:
        action_keys: the action entries to delay (``"action"``, ``("agents", "action")``, or a list
            of such keys). A nested key is a tuple: a list is always a list of keys.
        delay: a :class:`~torchrl_delay.channel.models.DelayModel` (default ``FixedDelay(0)``);
            per-stream parameters broadcast to ``[A, 1]`` (one per agent).
        loss: a :class:`~torchrl_delay.channel.models.LossModel` (default none).

    Keyword Args:
        max_delay: the ring size minus one (defaults to the model's largest delay; required for
            unbounded models, whose tail above it is lost).
        fifo: keep command order per stream (default).
        initial_action: what the env executes before the first command of an episode arrives (a
            number or a tensor broadcasting to one agent's action; default zeros).
        seed: seed of the delay/loss streams.

    The action keys, the parameter shapes (against the env's agents) and the other
    ``ActionDelay`` s of the env are checked when the transform is put in an env.

    *Decision*: two ``ActionDelay`` s on one action are refused (when the second is attached),
    not composed, because the executed command would then be late by the sum of both delays while
    ``executed_action``, ``action_age`` and the ``command`` a look-ahead filter rolls with are each
    written by one of them; one transform with the total delay as its model is exact and says what
    the env does.

    See the module docstring for the semantics and outputs.
    """

    seed_salt = 0xAC7D1A

    def __init__(
        self,
        action_keys: NestedKey | Sequence[NestedKey] = "action",
        delay: DelayModel | None = None,
        loss: LossModel | None = None,
        *,
        max_delay: int | None = None,
        fifo: bool = True,
        initial_action: float | torch.Tensor | None = None,
        seed: int | None = None,
    ) -> None:
        keys = _action_keys(action_keys)
        super().__init__(in_keys_inv=keys, out_keys_inv=keys, seed=seed)
        self.action_keys = [key_tuple(k) for k in keys]
        # a list of plain strings may be a nested key written as a list: named if the env lacks them
        self._given_as_list = isinstance(action_keys, list) and all(
            isinstance(k, str) for k in action_keys
        )
        self.delay = FixedDelay(0) if delay is None else delay
        self.loss = NoLoss() if loss is None else loss
        if not isinstance(self.delay, DelayModel):
            raise TypeError(f"ActionDelay: delay must be a DelayModel, got {self.delay!r}.")
        if not isinstance(self.loss, LossModel):
            raise TypeError(f"ActionDelay: loss must be a LossModel, got {self.loss!r}.")
        self.fifo = check_bool(fifo, "fifo", "ActionDelay")
        for model in (self.delay, self.loss):  # the agent count is checked when attached
            self._check_streams(model, None)
        lo, hi = self.delay.support_bounds()
        if max_delay is None:
            if hi is None:
                raise ValueError(
                    f"ActionDelay: {self.delay!r} is unbounded: pass max_delay=... (its tail above "
                    "max_delay is counted as lost)."
                )
            max_delay = hi
        if (
            isinstance(max_delay, bool)
            or not isinstance(max_delay, (int, float))
            or not float(max_delay).is_integer()
            or not 0 <= max_delay <= 254
        ):
            raise ValueError(
                f"ActionDelay: max_delay must be an integer in [0, 254], got {max_delay!r}."
            )
        if hi is not None and hi > max_delay:
            raise ValueError(
                f"ActionDelay: {self.delay!r} reaches {hi} steps, beyond max_delay={max_delay}."
            )
        if lo > max_delay:
            raise ValueError(f"ActionDelay: {self.delay!r} never goes below {lo} > max_delay.")
        self.max_delay = int(max_delay)
        if initial_action is not None:
            initial_action = torch.as_tensor(initial_action)
            if initial_action.is_floating_point() and not torch.isfinite(initial_action).all():
                raise ValueError("ActionDelay: initial_action must be finite.")
        self.initial_action = initial_action
        self._state: dict[tuple[str, ...], _CommandState] = {}

    # ------------------------------------------------------------------ checks
    @staticmethod
    def _check_streams(model, n_agents: int | None) -> None:
        """Per-stream parameters must fit the command streams ``[A, 1]`` (one per agent); with
        ``n_agents`` unknown (before the transform is attached) only their rank is checked."""
        if n_agents is not None:
            check_stream_shape(
                model,
                (n_agents, 1),
                "ActionDelay",
                "the command streams [A, 1]",
                f"one value, or one per agent as a column [A, 1] = [{n_agents}, 1] (e.g. "
                f"FixedDelay([[1], [2], ...]))",
                f"{n_agents} agents, one command each",
            )
            return
        shape = tuple(model.param_shape())
        if shape not in ((), (1,)) and not (len(shape) == 2 and shape[1] == 1):
            per_block = (
                " (a 1-D [K] is per block; a command is one block)" if len(shape) == 1 else ""
            )
            raise ValueError(
                f"ActionDelay: {model!r} has per-stream parameters of shape {list(shape)}; command "
                f"streams are [A, 1] (one per agent, one command each){per_block}: give one value "
                "or a column [A, 1], e.g. FixedDelay([[1], [5]]) for two agents."
            )

    def draws_random(self) -> bool:
        """Whether commands draw random numbers (a delay other than a fixed one, or a loss)."""
        return not isinstance(self.delay, FixedDelay) or not isinstance(self.loss, NoLoss)

    def set_container(self, container) -> None:
        super().set_container(container)
        # Fail when the transform is put in an env, not at the first reset.
        if parent_env(self) is not None:
            self._check_env(self.parent.full_action_spec)

    def _check_env(self, action_spec: Composite | None) -> None:
        """Every action key is a leaf action of the env, with per-agent parameters that fit and
        no other ActionDelay on it."""
        actions = [] if action_spec is None else list(action_spec.keys(True, True))
        leaves = {key_tuple(k) for k in actions}
        for key in self.action_keys:
            if key in leaves:
                continue
            hint = ""
            joined = tuple(k[0] for k in self.action_keys)
            if self._given_as_list and len(joined) > 1 and joined in leaves:
                hint = (
                    f" The keys were given as the list {list(joined)}, which is read as "
                    f"{len(joined)} separate root keys; a nested key is a tuple: pass "
                    f"ActionDelay({joined!r}, ...)."
                )
            elif action_spec is not None and key in action_spec.keys(True):
                hint = f" {key!r} is a group of entries, not an action: name a leaf under it."
            raise ActionKeyError(
                f"ActionDelay: the env has no action {key!r}; its actions are {actions}.{hint}"
            )
        for key in self.action_keys:
            _, agents, _ = self._shapes(action_spec, key)
            for model in (self.delay, self.loss):
                self._check_streams(model, math.prod(agents) if agents else 1)
        for other in self._others():
            shared = [k for k in self.action_keys if k in other.action_keys]
            if shared:
                raise ValueError(
                    f"ActionDelay: the action {shared[0]!r} is already delayed by {other!r} in "
                    "this env. Two command channels on one action would execute each command "
                    "after both delays while executed_action and action_age report one of them: "
                    "use one ActionDelay per action, with the total delay as its model "
                    "(FixedDelay(5) for 2 + 3 steps; for random delays the distribution of the "
                    "sum, e.g. an EmpiricalDelay of the convolved histograms)."
                )

    def _others(self) -> list[ActionDelay]:
        """The other ActionDelays of the env this one is in (its Compose siblings, the env's
        transforms and those of the env's base envs)."""
        found, node = [], self
        while node is not None and not isinstance(node, EnvBase):
            ref = node.__dict__.get("_container")
            node = ref() if ref is not None else None
            if isinstance(node, Compose):
                found.extend(iter_transforms(_Holder(node)))
        if node is not None:
            found.extend(iter_transforms(node))
        out, seen = [], {id(self)}
        for t in found:
            if isinstance(t, ActionDelay) and id(t) not in seen:
                seen.add(id(t))
                out.append(t)
        return out

    # ------------------------------------------------------------------ helpers
    def _names(self, key: tuple[str, ...]) -> tuple[tuple[str, ...], tuple[str, ...]]:
        return (*key[:-1], "executed_action"), (*key[:-1], "action_age")

    def _shapes(self, action_spec: Composite, key) -> tuple[torch.Size, torch.Size, torch.Size]:
        """The env dims, agent dims and per-env shape of action ``key`` (from the env's specs)."""
        nb = len(self.parent.batch_size)
        shape = action_spec[key].shape
        agents = torch.Size(action_spec[key[:-1]].shape[nb:]) if len(key) > 1 else torch.Size()
        return shape[:nb], agents, shape[nb:]

    def _streams(self, st: _CommandState, key, device) -> StreamRandom:
        st.rng = seeded_streams(st.rng, self, self.action_keys.index(key), st.shape[0], device)
        return st.rng

    def _initial(self, st: _CommandState, per_env: torch.Size) -> torch.Tensor:
        n, a, f = st.shape
        if self.initial_action is None:
            return torch.zeros(n, a, f, device=st.ring.device, dtype=st.ring.dtype)
        try:
            one = self.initial_action.to(st.ring.device, st.ring.dtype).expand(per_env)
        except RuntimeError:
            raise ValueError(
                f"ActionDelay: initial_action of shape {tuple(self.initial_action.shape)} does not "
                f"broadcast to the action's per-env shape {tuple(per_env)}."
            ) from None
        return one.reshape(1, a, f).expand(n, a, f).clone()

    # ------------------------------------------------------------------ specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        action_spec = self.parent.full_action_spec if self.parent is not None else None
        self._check_env(action_spec)
        for key in self.action_keys:
            spec = action_spec[key]
            executed, age = self._names(key)
            observation_spec[executed] = spec.clone()
            lead, agents, _ = self._shapes(action_spec, key)
            shape = (*lead, *agents, 1)
            observation_spec[age] = Unbounded(shape=shape, dtype=torch.long, device=spec.device)
        return observation_spec

    # ------------------------------------------------------------------ reset / step
    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        spec = self.parent.full_action_spec
        for key in self.action_keys:
            lead, agents, per_env = self._shapes(spec, key)
            device, dtype = spec[key].device or torch.device("cpu"), spec[key].dtype
            st = self._state.get(key)
            if st is None or (st.lead, st.per_env) != (lead, per_env) or st.ring.device != device:
                st = _CommandState(lead, agents, per_env, self.max_delay + 1, device, dtype)
                st.delay_state = self.delay.init_state((*st.shape[:2], 1), device)
                st.loss_state = self.loss.init_state((*st.shape[:2], 1), device)
                self._state[key] = st
                mask = torch.ones(st.shape[0], dtype=torch.bool, device=device)
            else:
                mask = env_reset_mask(tensordict, list(self.parent.reset_keys), st.shape[0], device)
            n, a, _ = st.shape
            st.queue.drop(mask)
            st.step = st.step.masked_fill(mask, 0)
            st.executed = torch.where(mask.view(-1, 1, 1), self._initial(st, per_env), st.executed)
            st.executed_stamp = st.executed_stamp.masked_fill(mask.view(-1, 1), -1)
            m3 = mask.view(-1, 1, 1)
            st.delay_state = torch.where(
                m3, self.delay.init_state((n, a, 1), device), st.delay_state
            )
            st.loss_state = torch.where(m3, self.loss.init_state((n, a, 1), device), st.loss_state)
            self._streams(st, key, device).new_episode(mask)
            self._write(key, st, tensordict_reset, age=torch.zeros_like(st.step).view(-1, 1))
        return tensordict_reset

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        for key in self.action_keys:
            st = self._state.get(key)
            if st is None:
                raise RuntimeError("ActionDelay: step called before reset; call env.reset() first.")
            action = tensordict.get(key)
            if action.shape != (*st.lead, *st.per_env):
                raise RuntimeError(
                    f"ActionDelay: the action {key!r} has shape {tuple(action.shape)}, the transform "
                    f"was reset with {(*st.lead, *st.per_env)}; reset the env."
                )
            flat = action.reshape(st.shape)
            t = st.step  # [N], the stamp of this command
            gen = self._streams(st, key, flat.device)
            gen.begin(t)
            tau, st.delay_state = self.delay.sample(
                st.delay_state, t, gen, max_delay=self.max_delay
            )
            lost, st.loss_state = self.loss.sample(st.loss_state, t, gen)
            sent = ~lost & (tau <= self.max_delay)
            slot = st.queue.next_slot()
            st.ring[slot] = flat.to(st.ring.dtype)
            due = st.queue.push(
                tau.clamp_max(self.max_delay),
                sent,
                receiver_side=self.delay.receiver_side,
                fifo=self.fifo,
            )[..., 0]  # [L, N, A]
            st.emitted += sent.numel()
            st.lost += int((~sent).sum())
            # the newest command that arrived: smallest ring age among the due slots
            L = st.queue.length
            age = (slot - torch.arange(L, device=flat.device)) % L  # ring age of each slot
            age_due = torch.where(due, age.view(L, 1, 1), L)
            newest_age, newest_slot = age_due.min(0)  # [N, A]
            stamp = t.view(-1, 1) - newest_age
            update = (newest_age < L) & (stamp > st.executed_stamp)
            fresh = st.ring.gather(
                0, newest_slot.view(1, *newest_slot.shape, 1).expand(1, *st.shape)
            )[0]
            st.executed = torch.where(update.unsqueeze(-1), fresh, st.executed)
            st.executed_stamp = torch.where(update, stamp, st.executed_stamp)
            executed = st.executed.reshape(*st.lead, *st.per_env).to(action.dtype)
            tensordict.set(key, executed)
            # the transforms after this one see the executed action under the action key; the
            # policy's command stays readable beside it (a look-ahead filter rolls with it)
            tensordict.set((*key[:-1], "command"), action)
            st.step = t + 1
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        for key in self.action_keys:
            st = self._state[key]
            t = st.step - 1  # the step whose command was just executed
            self._write(key, st, next_tensordict, age=t.view(-1, 1) - st.executed_stamp)
        return next_tensordict

    def _write(self, key, st: _CommandState, td, age: torch.Tensor) -> None:
        executed, age_key = self._names(key)
        td.set(executed, st.executed.reshape(*st.lead, *st.per_env))
        n, a = st.executed_stamp.shape
        td.set(age_key, age.expand(n, a).reshape(*st.lead, *st.agents, 1))

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError(
            "ActionDelay is stateful and only runs inside an env (TransformedEnv): it delays a "
            "stream of commands, not a single tensordict."
        )

    def statistics(self) -> dict[str, dict[str, int]]:
        """Per action key: commands ``emitted``, ``lost`` (loss model or delay above max_delay) and
        ``in_flight``."""
        return {
            "/".join(key): {"emitted": st.emitted, "lost": st.lost, "in_flight": st.queue.in_flight}
            for key, st in self._state.items()
        }

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(keys={self.action_keys}, delay={self.delay!r}, "
            f"loss={self.loss!r}, max_delay={self.max_delay}, fifo={self.fifo})"
        )
