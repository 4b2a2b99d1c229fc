"""Delay settings and compensation methods of the experiments, by name.

A *setting* is a ``+``-joined spec of parts, each ``kind:arg:arg...``. It names one delay model, at
most one loss model, and options; every model of :mod:`torchrl_delay.channel.models` can be written:

=============================================  =================================================
part                                           meaning
=============================================  =================================================
``fixed:d``                                    :class:`~torchrl_delay.channel.FixedDelay`
``uniform:lo:hi``                              :class:`~torchrl_delay.channel.UniformDelay`
                                               (RDC's in-distribution range ``3:9``)
``rdc:lo:hi``                                  :class:`~torchrl_delay.channel.RDCUniformDelay`
                                               (receiver-side, the shown stamp never goes back)
``poisson:rate[:shift]``                       :class:`~torchrl_delay.channel.PoissonDelay`
``binomial:n:p[:shift]``                       :class:`~torchrl_delay.channel.BinomialDelay`
``normal:mean:std[:low[:high]]``               :class:`~torchrl_delay.channel.TruncatedNormalDelay`
``empirical:[w0,w1,...]``                      :class:`~torchrl_delay.channel.EmpiricalDelay`
                                               (``w[k]``: weight of delay ``k``)
``schedule:0=<delay>,s1=<delay>,...``          :class:`~torchrl_delay.channel.ScheduledDelay`
                                               (delay parts by episode step)
``hold:p``                                     :class:`~torchrl_delay.channel.HoldDelay` around
                                               the delay (keep the last delay with prob. ``p``)
``bernoulli:p``                                :class:`~torchrl_delay.channel.BernoulliLoss`
``ge:rate:burst``                              Gilbert–Elliott loss by rate and mean burst length
``gilbert:p_gb:p_bg[:loss_good[:loss_bad]]``   :class:`~torchrl_delay.channel.GilbertElliottLoss`
``noise:level``                                observation noise, ``level`` x each feature's
                                               delay-free std
``period:k``                                   multi-rate blocks: emit every ``k`` steps
``fifo:false``                                 packets may overtake (default ``fifo:true``)
``max:n``                                      the channel buffer ``max_delay``
``action:<delay part>``                        delayed commands: an
                                               :class:`~torchrl_delay.channel.ActionDelay` with
                                               that delay (e.g. ``action:fixed:4``); alone, the
                                               observations are not delayed
``none``                                       no delay (alone)
``trace:<file>[:key=value...]``                delays *and* losses replayed from a network trace
                                               (:class:`~torchrl_delay.channel.TraceDelay`,
                                               :class:`~torchrl_delay.channel.TraceLoss`); keys
                                               ``offset=random|<int>``, ``stride=<int>``,
                                               ``round=ceil|round|floor``, ``hz=<rate>``
=============================================  =================================================

Any numeric argument may be a per-block list ``[a,b,...]`` (one per block ``[K]``) or a nested list
per (receiver, block) ``[A, K]``, e.g. ``fixed:[2,8]``; the channel checks the shape against the
task's layout when it is built. Without ``max:n`` the buffer is the model's largest delay, or for an
unbounded model (Poisson, an open normal) 3 x its mean and at least 12 steps.

A ``trace:`` setting replays a recorded network (e.g. ``artifacts/network/n6_50hz_load.npz``, written
by ``torchrl-delay-network-trace``): each stream is mapped to the trace flow from its block's source
to its receiver, and all streams of an env read one packet index of the trace per step (see
:mod:`torchrl_delay.channel.trace`). The trace brings its own losses, so it takes no loss part and no
``hold``. ``offset=random`` (default) gives every env and episode its own window of the trace from
the channel's seeded streams; ``offset=<int>`` with ``stride=<int>`` starts env ``n`` at packet
``offset + n * stride``. ``round`` turns seconds into steps (``ceil`` by default: a packet is used at
the first control step at or after its arrival); ``hz`` checks the trace's control rate. Without
``max:n`` the buffer is the trace's largest delay in steps; with ``max:n`` a packet later than ``n``
steps is counted as lost by the buffer. The models need the task's layout:
``setting.channel_models(layout)``.

A *method* is one of :data:`METHODS`: ``undelayed`` (the ceiling: no delay, no loss, no noise),
``stale`` (delay-unaware), ``kinematic`` (the damped kinematic Kalman filter), ``gru_alone`` (the GRU
rolled out open-loop from each packet) and ``gru_kalman`` (the paper's method). A filtering method may
carry a prediction horizon, ``"gru_kalman:h=3"`` (at most 3 steps predicted past the newest packet:
:class:`~torchrl_delay.filtering.BeliefFilter`'s ``horizon``) or a look-ahead for delayed commands,
``"gru_kalman:a=4"`` (the prediction 4 steps past now, rolled with the commands in flight:
``lookahead``; ``a=cmd`` takes the setting's typical command delay, the median of its
``action:`` delay), parsed by :func:`parse_method`.

Example:
    >>> s = parse_setting("uniform:3:9+ge:0.3:4")
    >>> s.name, s.max_delay
    ('uniform:3:9+ge:0.3:4', 9)
    >>> delay, loss = s.channel_models()
    >>> type(delay).__name__, round(loss.loss_rate(), 3)
    ('UniformDelay', 0.3)
    >>> s = parse_setting("schedule:0=fixed:1,50=fixed:10+hold:0.5+fifo:false")
    >>> type(s.channel_models()[0]).__name__, s.channel_kwargs()
    ('HoldDelay', {'max_delay': 10, 'fifo': False, 'period': 1})
    >>> parse_setting("fixed:[2,8]").channel_models()[0]
    FixedDelay([2, 8])
    >>> parse_method("gru_kalman:h=3")
    MethodSpec(name='gru_kalman:h=3', base='gru_kalman', horizon=3, lookahead=0)
    >>> parse_setting("action:fixed:4").action_delay(), parse_method("gru_kalman:a=4").lookahead
    (FixedDelay(4), 4)
    >>> parse_setting("action:uniform:2:6").typical_action_delay()
    4
    >>> from torchrl_delay.layouts import get_layout
    >>> s = parse_setting("trace:artifacts/network/n6_50hz_load.npz:offset=random+max:12")
    >>> delay, loss = s.channel_models(get_layout("mpe/simple_spread_v3"))
    >>> type(delay).__name__, type(loss).__name__, s.max_delay
    ('TraceDelay', 'TraceLoss', 12)
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass

import torch

from torchrl_delay.channel.models import (
    BernoulliLoss,
    BinomialDelay,
    DelayModel,
    EmpiricalDelay,
    FixedDelay,
    GilbertElliottLoss,
    HoldDelay,
    LossModel,
    PoissonDelay,
    RDCUniformDelay,
    ScheduledDelay,
    TruncatedNormalDelay,
    UniformDelay,
    check_max_delay,
)
from torchrl_delay.channel.trace import NetworkTrace, trace_models
from torchrl_delay.layouts.base import GroupLayout, ObservationLayout

__all__ = [
    "METHODS",
    "DelaySetting",
    "MethodSpec",
    "parse_method",
    "parse_setting",
    "uses_world_model",
]

METHODS = ("undelayed", "stale", "kinematic", "gru_alone", "gru_kalman")

Value = float | int | list
# kind -> (smallest and largest number of arguments, builder)
_DELAYS: dict[str, tuple[int, int, Callable[[list], DelayModel]]] = {
    "fixed": (1, 1, lambda a: FixedDelay(a[0])),
    "uniform": (2, 2, lambda a: UniformDelay(a[0], a[1])),
    "rdc": (2, 2, lambda a: RDCUniformDelay(a[0], a[1])),
    "poisson": (1, 2, lambda a: PoissonDelay(*a)),
    "binomial": (2, 3, lambda a: BinomialDelay(*a)),
    "normal": (2, 4, lambda a: TruncatedNormalDelay(*a)),
    "empirical": (1, 1, lambda a: EmpiricalDelay(a[0])),
}
_LOSSES: dict[str, tuple[int, int, Callable[[list], LossModel]]] = {
    "bernoulli": (1, 1, lambda a: BernoulliLoss(a[0])),
    "ge": (2, 2, lambda a: GilbertElliottLoss.from_rate(a[0], a[1])),
    "gilbert": (2, 4, lambda a: GilbertElliottLoss(*a)),
}
_OPTIONS = ("hold", "noise", "period", "fifo", "max", "action")
_VOCABULARY = (
    "fixed:d, uniform:lo:hi, rdc:lo:hi, poisson:rate[:shift], binomial:n:p[:shift], "
    "normal:mean:std[:low[:high]], empirical:[w0,w1,...], schedule:0=<delay>,s=<delay>,..., "
    "hold:p, bernoulli:p, ge:rate:burst, gilbert:p_gb:p_bg[:loss_good[:loss_bad]], noise:level, "
    "period:k, fifo:true|false, max:n, action:<delay part>, "
    "trace:<file>[:offset=random|o][:stride=s][:round=ceil|round|floor][:hz=f], or 'none'"
)
_TRACE_KEYS = ("offset", "stride", "round", "hz")


def _trace_part(spec: str, part: str) -> tuple[NetworkTrace, dict]:
    """The trace file of a ``trace:`` part, read and checked, and the models' keyword arguments."""
    _, _, rest = part.partition(":")
    path, *opts = _split(rest, ":")
    if not path.strip():
        raise ValueError(
            f"setting {spec!r}: trace needs a file, e.g. 'trace:artifacts/network/n6_10hz.npz'."
        )
    kwargs: dict = {}
    for opt in opts:
        key, eq, value = (x.strip() for x in opt.partition("="))
        if not eq or key not in _TRACE_KEYS or key in kwargs:
            raise ValueError(
                f"setting {spec!r}: trace option {opt!r} is not key=value with a key of "
                f"{_TRACE_KEYS} (each at most once)."
            )
        kwargs[key] = value
    out: dict = {}
    try:
        if "offset" in kwargs:
            out["offset"] = "random" if kwargs["offset"] == "random" else int(kwargs["offset"])
        if "stride" in kwargs:
            out["stride"] = int(kwargs["stride"])
        hz = float(kwargs["hz"]) if "hz" in kwargs else None
    except ValueError:
        raise ValueError(
            f"setting {spec!r}: trace offset is 'random' or an integer, stride an integer, hz a "
            "number."
        ) from None
    if "round" in kwargs:
        if kwargs["round"] not in ("ceil", "round", "floor"):
            raise ValueError(f"setting {spec!r}: trace round is ceil, round or floor.")
        out["rounding"] = kwargs["round"]
    trace = NetworkTrace.load(path.strip())
    if hz is not None:
        if not hz > 0:
            raise ValueError(f"setting {spec!r}: trace hz must be > 0, got {hz}.")
        out["period"] = 1.0 / hz
        if abs(1.0 / hz - trace.period) > 1e-9:
            raise ValueError(
                f"setting {spec!r}: hz={hz:g} but the trace was recorded at "
                f"{1 / trace.period:g} Hz."
            )
    if out.get("offset") == "random" and out.get("stride"):
        raise ValueError(f"setting {spec!r}: stride applies to an integer offset.")
    return trace, out


def _split(text: str, sep: str) -> list[str]:
    """Split on ``sep`` outside brackets."""
    out, depth, cur = [], 0, []
    for ch in text:
        depth += (ch == "[") - (ch == "]")
        if ch == sep and depth == 0:
            out.append("".join(cur))
            cur = []
        else:
            cur.append(ch)
    out.append("".join(cur))
    return out


def _value(spec: str, part: str, token: str) -> Value:
    token = token.strip()
    try:
        value = json.loads(token)
    except json.JSONDecodeError:
        value = None
    if isinstance(value, bool) or not isinstance(value, (int, float, list)):
        raise ValueError(
            f"setting {spec!r}: argument {token!r} of {part!r} is not a number or a list of numbers."
        )
    return value


def _arity(spec: str, kind: str, args: list, lo: int, hi: int) -> None:
    if not lo <= len(args) <= hi:
        want = str(lo) if lo == hi else f"{lo} to {hi}"
        raise ValueError(f"setting {spec!r}: {kind!r} takes {want} argument(s), got {len(args)}.")


def _delay_part(spec: str, part: str) -> DelayModel:
    kind, _, rest = part.partition(":")
    kind = kind.strip()
    if kind == "schedule":
        segments = []
        for seg in _split(rest, ","):
            start, eq, sub = seg.partition("=")
            if not eq:
                raise ValueError(
                    f"setting {spec!r}: schedule segments are start=<delay part>, got {seg!r}."
                )
            segments.append((_value(spec, part, start), _delay_part(spec, sub.strip())))
        return ScheduledDelay(segments)
    if kind not in _DELAYS:
        raise ValueError(f"setting {spec!r}: {part!r} is not a delay part; use {_VOCABULARY}.")
    lo, hi, build = _DELAYS[kind]
    args = [_value(spec, part, a) for a in _split(rest, ":")] if rest else []
    _arity(spec, kind, args, lo, hi)
    return build(args)


@dataclass(frozen=True)
class DelaySetting:
    """One channel condition: a delay model, an optional loss model, noise and channel options.

    Build it with :func:`parse_setting`; :meth:`channel_models` and :meth:`channel_kwargs` give the
    :class:`~torchrl_delay.channel.DelayChannel` arguments.
    """

    name: str
    delay: str | None  # the delay part (``None``: no delay)
    loss: str | None = None  # the loss part
    noise: float = 0.0
    hold: float | None = None
    period: Value = 1
    fifo: bool = True
    max_delay_override: int | None = None
    action: str | None = None  # the delay part of delayed commands (ActionDelay)

    @property
    def is_trace(self) -> bool:
        """Whether the delay part replays a network trace (``trace:<file>``)."""
        return self.delay is not None and self.delay.partition(":")[0].strip() == "trace"

    @property
    def trace_file(self) -> str | None:
        """The network trace file a ``trace:`` setting reads, else ``None``."""
        if not self.is_trace:
            return None
        return _split(self.delay.partition(":")[2], ":")[0].strip()

    def channel_models(
        self, layout: ObservationLayout | GroupLayout | None = None
    ) -> tuple[DelayModel | dict, LossModel | dict | None]:
        """The channel's delay and loss models. ``layout`` (the task's) is needed by a ``trace:``
        setting, which maps streams to network flows; the other models ignore it."""
        if self.is_trace:
            if layout is None:
                raise ValueError(
                    f"setting {self.name!r}: a trace setting maps each stream to a network flow "
                    "by the task's layout; call channel_models(layout)."
                )
            trace, kwargs = _trace_part(self.name, self.delay)
            return trace_models(trace, layout, max_delay=self.max_delay_override, **kwargs)
        delay = FixedDelay(0) if self.delay is None else _delay_part(self.name, self.delay)
        if self.hold is not None:
            delay = HoldDelay(delay, self.hold)
        loss = None
        if self.loss is not None:
            kind, _, rest = self.loss.partition(":")
            lo, hi, build = _LOSSES[kind]
            args = [_value(self.name, self.loss, a) for a in _split(rest, ":")] if rest else []
            _arity(self.name, kind, args, lo, hi)
            loss = build(args)
        return delay, loss

    @property
    def max_delay(self) -> int:
        """The channel buffer: ``max:n``, else the model's largest delay (unbounded models: 3 x
        their mean, at least 12)."""
        if self.max_delay_override is not None:
            return self.max_delay_override
        if self.is_trace:
            trace, kwargs = _trace_part(self.name, self.delay)
            hi = int(trace.delay_steps(kwargs.get("rounding", "ceil")).max())
            if hi > 254:
                raise ValueError(
                    f"setting {self.name!r}: the trace's longest delay is {hi} steps, beyond the "
                    "channel's largest buffer (254); add max:n (later packets count as lost)."
                )
            return hi
        delay, _ = self.channel_models()
        hi = delay.support_bounds()[1]
        if hi is None:
            mean = float((delay.pmf(60)[..., :-1] * torch.arange(61)).sum(-1).max())
            hi = max(12, int(3 * mean))
        return int(hi)

    def action_delay(self) -> DelayModel | None:
        """The delay model of the commands (``action:<delay part>``), or ``None``."""
        return None if self.action is None else _delay_part(self.name, self.action)

    def typical_action_delay(self) -> int:
        """The median command delay (0 without ``action:``): the look-ahead of ``a=cmd``."""
        model = self.action_delay()
        if model is None:
            return 0
        hi = model.support_bounds()[1]
        cdf = model.pmf(hi)[..., :-1].reshape(-1, hi + 1).mean(0).cumsum(0)
        return int(torch.searchsorted(cdf, torch.tensor(0.5, dtype=cdf.dtype)))

    def channel_kwargs(self) -> dict:
        """Keyword arguments of :class:`~torchrl_delay.channel.DelayChannel` besides the models."""
        return {"max_delay": self.max_delay, "fifo": self.fifo, "period": self.period}

    @property
    def fixed_delay(self) -> int | None:
        """The delay of a plain fixed setting (for plots against delay), else ``None``."""
        plain = (
            self.loss is None
            and self.noise == 0
            and self.hold is None
            and self.period == 1
            and self.fifo
            and self.max_delay_override is None
            and self.action is None
        )
        if not plain:
            return None
        if self.delay is None:
            return 0
        kind, _, rest = self.delay.partition(":")
        if kind != "fixed" or rest.strip().startswith("["):
            return None
        return int(float(rest))


def parse_setting(spec: str) -> DelaySetting:
    """Parse a setting spec (see the module docstring); errors name the part that is wrong."""
    if not isinstance(spec, str):
        raise TypeError(f"a setting is a string such as 'fixed:6', got {spec!r}.")
    spec = spec.strip()
    fields: dict = {"delay": None, "loss": None}
    if spec != "none":
        if not spec:
            raise ValueError(f"empty setting; use {_VOCABULARY}.")
        for raw in _split(spec, "+"):
            part = raw.strip()
            kind, _, rest = part.partition(":")
            if kind == "trace":
                if fields["delay"] is not None:
                    raise ValueError(f"setting {spec!r}: two delay models.")
                _trace_part(spec, part)  # read and check the file now
                fields["delay"] = part
            elif kind in _DELAYS or kind == "schedule":
                if fields["delay"] is not None:
                    raise ValueError(f"setting {spec!r}: two delay models.")
                fields["delay"] = part
            elif kind in _LOSSES:
                if fields["loss"] is not None:
                    raise ValueError(f"setting {spec!r}: two loss models.")
                fields["loss"] = part
            elif kind in _OPTIONS:
                if kind in fields:
                    raise ValueError(f"setting {spec!r}: {kind!r} given twice.")
                if kind == "fifo":
                    if rest not in ("true", "false"):
                        raise ValueError(f"setting {spec!r}: fifo is 'fifo:true' or 'fifo:false'.")
                    fields["fifo"] = rest == "true"
                    continue
                if kind == "action":
                    _delay_part(spec, rest)  # validate now
                    if _delay_part(spec, rest).receiver_side:
                        raise ValueError(
                            f"setting {spec!r}: a command delay is a per-packet delay."
                        )
                    fields["action"] = rest
                    continue
                args = [_value(spec, part, a) for a in _split(rest, ":")] if rest else []
                _arity(spec, kind, args, 1, 1)
                value = args[0]
                if kind == "max":
                    if not isinstance(value, int) or value < 0:
                        raise ValueError(f"setting {spec!r}: max:n needs a whole number n >= 0.")
                    fields["max"] = value
                elif kind == "noise":
                    if isinstance(value, list) or not 0 <= value < float("inf"):
                        raise ValueError(f"setting {spec!r}: noise:level needs a number >= 0.")
                    fields["noise"] = float(value)
                elif kind == "hold":
                    fields["hold"] = value
                else:
                    flat = torch.as_tensor(value, dtype=torch.float64).flatten()
                    if ((flat < 1) | (flat != flat.round())).any():
                        raise ValueError(
                            f"setting {spec!r}: period:k needs whole numbers k >= 1, got {value}."
                        )
                    fields["period"] = value
            else:
                raise ValueError(f"setting {spec!r}: unknown part {part!r}; use {_VOCABULARY}.")
    fields = {("max_delay_override" if k == "max" else k): v for k, v in fields.items()}
    setting = DelaySetting(spec, **fields)
    if setting.is_trace:
        if setting.loss is not None or setting.hold is not None:
            raise ValueError(
                f"setting {spec!r}: a trace brings its own losses and delays; it takes no loss "
                "part and no hold."
            )
        _ = setting.max_delay  # the trace's delays fit a channel buffer (or max:n is given)
    else:
        delay, _ = setting.channel_models()  # validate the numbers now
        if setting.max_delay_override is not None:  # the buffer the channel will be given
            try:
                check_max_delay(delay, setting.max_delay_override)
            except ValueError as err:
                raise ValueError(
                    f"setting {spec!r}: {err}".replace("Raise max_delay", "Raise max:n")
                ) from None
    if setting.action is not None and setting.action_delay().support_bounds()[1] is None:
        raise ValueError(
            f"setting {spec!r}: the command delay must be bounded (e.g. uniform:lo:hi)."
        )
    return setting


@dataclass(frozen=True)
class MethodSpec:
    """A method by name: one of :data:`METHODS`, optionally with a prediction ``horizon`` or a
    ``lookahead`` (both options of :class:`~torchrl_delay.filtering.BeliefFilter`)."""

    name: str
    base: str
    horizon: int | None = None
    lookahead: int | str = 0  # steps, or "cmd": the setting's typical command delay

    @property
    def uses_world_model(self) -> bool:
        """Whether the method runs the world model (GRU alone, GRU–Kalman)."""
        return self.base in _WORLD_MODEL


def uses_world_model(method: str) -> bool:
    """Whether the method ``method`` (a :func:`parse_method` spec) runs the world model.

    Example:
        >>> uses_world_model("gru_kalman:h=3"), uses_world_model("kinematic:a=cmd")
        (True, False)
    """
    return parse_method(method).uses_world_model


_FILTERING = ("kinematic", "gru_alone", "gru_kalman")
_WORLD_MODEL = ("gru_alone", "gru_kalman")
_METHOD_OPTIONS = {"h": "horizon", "a": "lookahead"}


def parse_method(spec: str) -> MethodSpec:
    """Parse ``"<method>"``, ``"<filtering method>:h=<horizon>"`` or ``"...:a=<lookahead>"``;
    errors say what is accepted."""
    if not isinstance(spec, str):
        raise TypeError(
            f"a method is a string such as 'gru_kalman' or 'gru_kalman:h=3', got {spec!r}."
        )
    base, *opts = spec.strip().split(":")
    if base not in METHODS:
        raise ValueError(f"unknown method {spec!r}; choose from {METHODS}.")
    values: dict[str, int] = {}
    for opt in opts:
        key, _, value = opt.partition("=")
        digits = value.isdigit() or (key == "a" and value == "cmd")
        if key not in _METHOD_OPTIONS or not digits or key in values:
            raise ValueError(
                f"method {spec!r}: unknown or repeated option {opt!r}; the options are h=<horizon> "
                "and a=<lookahead>, integers >= 0 (e.g. 'gru_kalman:h=3', 'gru_kalman:a=4'); a=cmd "
                "looks ahead by the setting's command delay."
            )
        if base not in _FILTERING:
            raise ValueError(
                f"method {spec!r}: {base!r} has no filter, so no {_METHOD_OPTIONS[key]}."
            )
        values[key] = value if value == "cmd" else int(value)
        if key == "a" and value != "cmd" and values[key] > 255:  # BeliefFilter's bound
            raise ValueError(f"method {spec!r}: the look-ahead is at most 255 steps.")
    if len(values) > 1:
        raise ValueError(f"method {spec!r}: a horizon and a look-ahead exclude each other.")
    return MethodSpec(spec.strip(), base, values.get("h"), values.get("a", 0))
