"""What the belief filter checks before it runs: its model, its channel, its env's actions.

Each check raises a :class:`~torchrl_delay.layouts.base.LayoutError` (or ``TypeError`` /
``ValueError``) that names what differs and how to fix it, at construction or when the filter is put
in an env, never mid-rollout.

Example:
    >>> from torchrl_delay.filtering.checks import check_steps
    >>> check_steps(3.0, "horizon")
    3
"""

from __future__ import annotations

from torchrl_delay._utils import check_group_keys, iter_transforms, key_tuple
from torchrl_delay.channel.transform import ChannelKeys, DelayChannel
from torchrl_delay.filtering.models import TransitionModel, action_classes, known_inputs_of
from torchrl_delay.layouts.base import GroupLayout, LayoutError, identity_differences

__all__ = [
    "check_action_spec",
    "check_channel_layout",
    "check_model",
    "check_outputs",
    "check_packet_shapes",
    "check_steps",
    "model_inputs",
    "per_group",
    "require_packets",
]


def per_group(value, groups: list, name: str, what: str) -> dict:
    """``value`` per group: a mapping must name every group of the layout, and only those; any
    other value is used for every group."""
    if not isinstance(value, dict):
        return {g: value for g in groups}
    missing = [g for g in groups if g not in value]
    if missing:
        raise KeyError(
            f"No {what} for groups {missing}; the mapping has {list(value)}: give one per group "
            "of the layout."
        )
    check_group_keys(value, groups, name, "BeliefFilter")
    return value


def check_steps(value, name: str, none_ok: bool = False, upper: int | None = None) -> int | None:
    """A step count: an integer ``>= 0`` (``<= upper``), or ``None`` where allowed."""
    if value is None and none_ok:
        return None
    ok = (
        not isinstance(value, bool)
        and isinstance(value, (int, float))
        and float(value).is_integer()
        and value >= 0
        and (upper is None or value <= upper)
    )
    if not ok:
        what = f"an integer in [0, {upper}]" if upper is not None else "an integer >= 0"
        raise ValueError(f"{name} must be {'None or ' if none_ok else ''}{what}, got {value!r}.")
    return int(value)


def check_outputs(outputs, known: tuple[str, ...]) -> tuple[str, ...]:
    """The filter's optional outputs: a sequence of known names (a bare string is refused)."""
    if isinstance(outputs, str):
        raise TypeError(
            f"BeliefFilter: outputs is a sequence of names, got the string {outputs!r}; pass "
            f"outputs=({outputs!r},)."
        )
    bad = set(outputs) - set(known)
    if bad:
        raise ValueError(
            f"Unknown outputs {sorted(bad)}; choose from {', '.join(repr(k) for k in known)}."
        )
    return tuple(outputs)


def check_model(g: GroupLayout, model) -> None:
    """The model must be a transition model made for this group's layout."""
    if not isinstance(model, TransitionModel):
        raise TypeError(
            f"the model of group {g.group!r} must be a TransitionModel (a world model, "
            f"DampedKinematic, ZeroOrderHold, ...), got {type(model).__name__}."
        )
    sizes = getattr(model, "block_sizes", None)
    if sizes is not None and list(sizes) != list(g.block_sizes):
        raise LayoutError(
            f"the transition model of group {g.group!r} was built for blocks of sizes "
            f"{list(sizes)}, but the layout's group has {g.n_blocks} blocks of sizes "
            f"{list(g.block_sizes)} ({[b.name for b in g.blocks]}); use the model trained for "
            "this layout (for several groups, map each group to its own model)."
        )
    if model.layout_identity is not None:
        problems = identity_differences(model.layout_identity, g)
        if problems:
            raise LayoutError(
                f"the transition model of group {g.group!r} was trained for another layout "
                f"(model vs filter): " + "; ".join(problems) + ". Use the model trained for "
                "this layout (for several groups, map each group to its own model)."
            )


def model_inputs(g: GroupLayout, model: TransitionModel) -> tuple[tuple[str, ...], int]:
    """What the model reads beside the state (its known inputs) and the action width it expects
    (0: none), checked against the group's local features."""
    want = int(getattr(model, "context_dim", 0))
    parts = known_inputs_of(model)
    local = 2 * g.local_index.numel() if "local" in parts else 0
    action = want - local
    if ("action" in parts and action < 1) or ("action" not in parts and want != local):
        raise LayoutError(
            f"the transition model of group {g.group!r} reads a context of {want} features "
            f"({' + '.join(parts) or 'nothing'}), but the layout's group has L = "
            f"{g.local_index.numel()} local features (2 L = {2 * g.local_index.numel()} "
            "for 'local'); use the model trained for this layout."
        )
    return parts, action if "action" in parts else 0


def require_packets(g: GroupLayout, keys, channel_keys: ChannelKeys) -> None:
    """The data must hold the packets of a :class:`DelayChannel` placed before the filter."""
    packets = g.key(channel_keys.packets)
    if (*key_tuple(packets), "value") not in keys:
        raise LayoutError(
            f"BeliefFilter needs the packets {packets!r} of a DelayChannel placed before it "
            "(with emit_packets=True), e.g. TransformedEnv(env, Compose(DelayChannel(layout, "
            "delay), BeliefFilter(layout, model))); the data has no such entry. For delay-free "
            "data, use DelayChannel(layout, FixedDelay(0))."
        )


def check_packet_shapes(g: GroupLayout, blocks: int, features: int) -> None:
    """The channel's packets must carry the filter layout's blocks and features."""
    if blocks != g.n_blocks or features != g.comm_dim:
        raise LayoutError(
            f"BeliefFilter: the channel's packets of group {g.group!r} carry {blocks} blocks and "
            f"{features} features, the filter's layout {g.n_blocks} blocks and {g.comm_dim} "
            "features; build the filter with the channel's layout."
        )


def check_channel_layout(g: GroupLayout, env) -> None:
    """The channel placed before the filter must use the same layout for ``g``."""
    for t in iter_transforms(env):
        if not isinstance(t, DelayChannel):
            continue
        groups = {h.group: h for h in t.layout.groups}
        if g.group not in groups:
            raise LayoutError(
                f"BeliefFilter: group {g.group!r} is not delayed by the channel before it "
                f"(its layout has groups {list(groups)})."
            )
        if groups[g.group] != g:
            raise LayoutError(
                f"BeliefFilter: the layout of group {g.group!r} differs from the channel's: "
                f"filter {_blocks(g)} vs channel {_blocks(groups[g.group])}. Build both "
                "from the same layout object."
            )
        return


def check_action_spec(g: GroupLayout, env, width: int) -> int | None:
    """A model reading the receiver's actions needs them, ``width`` features once encoded; returns
    the number of classes of a categorical action (``None``: continuous)."""
    key = g.key("action")
    spec = None if env is None else env.full_action_spec
    if spec is None or key not in spec.keys(True):
        raise LayoutError(
            f"the transition model of group {g.group!r} reads the receiver's actions, but the "
            f"env has no action {key!r}."
        )
    classes = action_classes(spec[key])
    encoded = int(spec[key].shape[-1]) if classes is None else classes
    if encoded != width:
        raise LayoutError(
            f"the transition model of group {g.group!r} reads {width} action features, the "
            f"env's action {key!r} encodes to {encoded}; use the model trained with this env's "
            "actions."
        )
    return classes


def _blocks(g: GroupLayout) -> list[str]:
    return [f"{b.name}{list(b.features)}" for b in g.blocks]
