"""Typed configs: dataclasses whose fields carry a help text, mirrored field for field by YAML files.

A config is a plain :func:`dataclasses.dataclass` whose every field is declared with :func:`option`
(a default and a help text). :func:`load_config` builds one from a YAML file, a mapping or the
defaults, with ``key=value`` overrides on top, and checks it:

* an unknown key raises :class:`ConfigError` naming the key, where it came from, the valid keys and
  the closest one;
* every value is checked against the field's annotation (``int``, ``float`` (ints accepted),
  ``bool``, ``str``, ``Literal``, ``Optional``/``X | None``, ``list``/``tuple`` of those, ``dict``,
  nested config dataclasses); NaN and infinity are rejected for numbers unless the field was
  declared with ``option(..., allow_nonfinite=True)``;
* a field named ``seed`` or ``seeds`` (or ending in ``_seed`` / ``_seeds``) holds seeds: each an
  integer in ``[0, 2**32 - 1]``;
* then the dataclass's own ``__post_init__`` runs (range checks, cross-field rules).

An error names where the bad value came from: the file (or mapping), or the ``KEY=VALUE`` override
that made a valid file invalid. A file whose keys are all fields of the config of another command
(:data:`COMMAND_CONFIGS`) is reported as a config of that command, not as unknown keys.

*Decision*: seed fields are recognised by their name, because a seed is an ``int`` like any other
and every config of the package names its seeds so; the check then holds for every config read
here (files, mappings, overrides) without each ``__post_init__`` repeating it.

:func:`config_to_dict` / :func:`dump_config` write a config back (the output loads again to an equal
config), and :func:`add_config_arguments` / :func:`parse_config_args` give any script the same
command line::

    prog [--config FILE] [KEY=VALUE ...]

``--config`` loads a YAML file (defaults without it); each positional ``KEY=VALUE`` (``a.b=VALUE``
for a nested field) overrides one field, its value parsed as YAML (``seeds=[0,1]``, ``lr=3e-4``,
``name=null``); ``--help`` lists every field with its type, default and help.

*Decision*: overrides are positional ``KEY=VALUE`` words rather than one ``--flag`` per field,
because nested fields, lists and dicts then need no extra syntax and the keys are exactly those of
the YAML file.

Example:
    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class Train:
    ...     epochs: int = option(10, help="passes over the data")
    ...     lr: float = option(1e-3, help="learning rate")
    ...     tags: list[str] = option(default_factory=list, help="free-form labels")
    >>> cfg = load_config(Train, {"epochs": 3}, overrides=["lr=0.01", "tags=[a, b]"])
    >>> cfg
    Train(epochs=3, lr=0.01, tags=['a', 'b'])
    >>> load_config(Train, config_to_dict(cfg)) == cfg
    True
    >>> load_config(Train, {"epoch": 3})  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    torchrl_delay.config.ConfigError: <mapping>: unknown key 'epoch' in Train (did you mean 'epochs'?). ...
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import math
import textwrap
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from torchrl_delay._utils import check_bool, check_seed

__all__ = [
    "COMMAND_CONFIGS",
    "MISSING",
    "ConfigError",
    "add_config_arguments",
    "config_from_args",
    "config_to_dict",
    "dump_config",
    "load_config",
    "option",
    "parse_config_args",
]

MISSING = dataclasses.MISSING
C = TypeVar("C")


class ConfigError(ValueError):
    """A config file, mapping or override that does not match its config dataclass."""


def option(
    default: Any = MISSING,
    *,
    help: str,
    default_factory: Any = MISSING,
    allow_nonfinite: bool = False,
) -> Any:
    """A config field: :func:`dataclasses.field` with a help text (shown by ``--help``).

    Args:
        default: the field's default; leave it out (and ``default_factory`` too) for a required
            field.

    Keyword Args:
        help (str): one sentence saying what the field means, its unit and range.
        default_factory (callable): builds a mutable default (``list``, ``dict``, a nested config).
        allow_nonfinite (bool): accept NaN and ±inf for a number field (rejected by default).

    Example:
        >>> f = option(3, help="number of epochs")
        >>> f.default, f.metadata["help"]
        (3, 'number of epochs')
    """
    if not isinstance(help, str) or not help.strip():
        raise TypeError("option(...) needs help='<what the field means>' (a non-empty string)")
    metadata = {"help": help.strip(), "allow_nonfinite": bool(allow_nonfinite)}
    return dataclasses.field(default=default, default_factory=default_factory, metadata=metadata)


# ----------------------------------------------------------------------------------------- fields


def _fields(cls: type) -> list[dataclasses.Field]:
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise TypeError(f"{cls!r} is not a dataclass type; configs are @dataclass classes")
    fields = [f for f in dataclasses.fields(cls) if f.init]
    for f in fields:
        if not f.metadata.get("help"):
            raise TypeError(
                f"{cls.__name__}.{f.name} has no help text; declare it as "
                f"`{f.name}: ... = option(<default>, help='<what it means>')`"
            )
    return fields


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _is_config(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _has_default(f: dataclasses.Field) -> bool:
    return f.default is not MISSING or f.default_factory is not MISSING


def _default(f: dataclasses.Field) -> Any:
    return f.default_factory() if f.default_factory is not MISSING else f.default


def _type_name(tp: Any) -> str:
    if tp is type(None):
        return "null"
    if isinstance(tp, type) and not typing.get_args(tp):
        return tp.__name__
    return str(tp).replace("typing.", "")


# ------------------------------------------------------------------------------------- checking


class _Check:
    """Value checking against annotations, with error messages naming the key and the source."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, message: str) -> ConfigError:
        return ConfigError(f"{self.source}: {key}: {message}")

    def value(self, value: Any, tp: Any, key: str, allow_nonfinite: bool) -> Any:
        origin = typing.get_origin(tp)
        args = typing.get_args(tp)
        if tp is Any:
            return value
        if origin is typing.Union or origin is types.UnionType:
            if value is None and type(None) in args:
                return None
            options = [a for a in args if a is not type(None)]
            errors = []
            for a in options:
                try:
                    return self.value(value, a, key, allow_nonfinite)
                except ConfigError as e:
                    errors.append(str(e))
            if len(options) == 1:
                raise ConfigError(errors[0])
            raise self.fail(key, f"expected {_type_name(tp)}, got {value!r}")
        if origin is typing.Literal:
            if value not in args:
                allowed = ", ".join(repr(a) for a in args)
                raise self.fail(key, f"must be one of {allowed}, got {value!r}")
            return value
        if _is_config(tp):
            if isinstance(value, tp):
                return value
            if not isinstance(value, Mapping):
                raise self.fail(key, f"expected a mapping of {tp.__name__} fields, got {value!r}")
            return _build(tp, value, self, prefix=f"{key}.")
        if tp is bool:
            try:
                return check_bool(value, key, "")
            except TypeError:
                raise self.fail(key, f"must be true or false, got {value!r}") from None
        if tp is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise self.fail(key, f"must be an integer, got {value!r}")
            return value
        if tp is float:
            if isinstance(value, str):
                try:  # YAML 1.1 reads `1e-3` (no dot) as a string
                    value = float(value)
                except ValueError:
                    raise self.fail(key, f"must be a number, got {value!r}") from None
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.fail(key, f"must be a number, got {value!r}")
            value = float(value)
            if not allow_nonfinite and not math.isfinite(value):
                raise self.fail(key, f"must be a finite number, got {value!r}")
            return value
        if tp is str:
            if not isinstance(value, str):
                raise self.fail(key, f"must be a string, got {value!r} (quote it in YAML)")
            return value
        if origin in (list, tuple) or tp in (list, tuple):
            if not isinstance(value, (list, tuple)):
                raise self.fail(key, f"must be a list, got {value!r}")
            if origin is tuple and args and args[-1] is not Ellipsis:
                if len(value) != len(args):
                    raise self.fail(key, f"must have {len(args)} entries, got {len(value)}")
                items = [
                    self.value(v, a, f"{key}[{i}]", allow_nonfinite)
                    for i, (v, a) in enumerate(zip(value, args))
                ]
            else:
                item_tp = args[0] if args else Any
                items = [
                    self.value(v, item_tp, f"{key}[{i}]", allow_nonfinite)
                    for i, v in enumerate(value)
                ]
            return tuple(items) if (origin is tuple or tp is tuple) else items
        if origin is dict or tp is dict:
            if not isinstance(value, Mapping):
                raise self.fail(key, f"must be a mapping, got {value!r}")
            k_tp, v_tp = args if args else (Any, Any)
            return {
                self.value(k, k_tp, f"{key} (key)", allow_nonfinite): self.value(
                    v, v_tp, f"{key}.{k}", allow_nonfinite
                )
                for k, v in value.items()
            }
        if isinstance(tp, type):
            if not isinstance(value, tp):
                raise self.fail(key, f"must be a {tp.__name__}, got {value!r}")
            return value
        raise TypeError(f"config annotation {tp!r} of {key!r} is not supported")


def _unknown_key(cls: type, key: str, prefix: str, check: _Check) -> ConfigError:
    names = [f.name for f in _fields(cls)]
    close = difflib.get_close_matches(key, names, n=1)
    hint = f" (did you mean '{prefix}{close[0]}'?)" if close else ""
    return ConfigError(
        f"{check.source}: unknown key '{prefix}{key}' in {cls.__name__}{hint}. "
        f"Valid keys: {', '.join(prefix + n for n in names)}."
    )


#: The config class each command reads (``"module:Class"``, imported only to name the command of a
#: config file given to another one).
COMMAND_CONFIGS: tuple[tuple[str, str], ...] = (
    ("torchrl-delay-experiment", "torchrl_delay.experiments.config:ExperimentConfig"),
    ("torchrl-delay-train-policy", "torchrl_delay.policies.mappo:MAPPOConfig"),
    ("torchrl-delay-train-policy", "torchrl_delay.policies.qmix:QMIXConfig"),
    ("torchrl-delay-train-policy", "torchrl_delay.policies.heuristic:ChaseConfig"),
    ("torchrl-delay-train-world-model", "torchrl_delay.cli.train_world_model:WorldModelJobConfig"),
)


def _command_configs() -> list[tuple[str, type]]:
    import importlib

    out = []
    for command, target in COMMAND_CONFIGS:
        module, _, name = target.partition(":")
        try:
            out.append((command, getattr(importlib.import_module(module), name)))
        except Exception:  # an optional dependency missing: that command is not named
            continue
    return out


def _other_command(cls: type, data: Mapping, check: _Check) -> ConfigError | None:
    """The error for a config of another command's kind: every key of ``data`` is a field of
    another command's config class (``None`` when none fits)."""
    keys = {str(k) for k in data}
    commands = _command_configs()
    own = [c for c, k in commands if k is cls]
    for command, other in commands:
        if other is cls or command in own:
            continue
        if keys <= {f.name for f in _fields(other)}:
            reads = f" (what {own[0]} reads)" if own else ""
            a = "an" if cls.__name__[:1] in "AEIOU" else "a"
            return ConfigError(
                f"{check.source}: this looks like a config of {command} (every key is a field of "
                f"{other.__name__}), not {a} {cls.__name__}{reads}. Run "
                f"`{command} --config {check.source}`, or pass {a} {cls.__name__} file."
            )
    return None


def _build(cls: type[C], data: Mapping, check: _Check, prefix: str = "") -> C:
    fields = {f.name: f for f in _fields(cls)}
    hints = _hints(cls)
    for key in data:
        if key not in fields:
            other = _other_command(cls, data, check) if not prefix else None
            raise other or _unknown_key(cls, str(key), prefix, check)
    kwargs = {}
    for name, f in fields.items():
        key = prefix + name
        if name not in data:
            if not _has_default(f):
                raise ConfigError(
                    f"{check.source}: missing required key '{key}' of {cls.__name__} "
                    f"({f.metadata['help']}); add `{name}: <value>` or pass {key}=<value>"
                )
            continue
        value = data[name]
        tp = hints[name]
        if _is_config(tp) and isinstance(value, Mapping) and _has_default(f):
            value = _merge(config_to_dict(_default(f)), value)  # a partial mapping sets some fields
        kwargs[name] = check.value(value, tp, key, f.metadata.get("allow_nonfinite", False))
        if _is_seed_field(name):
            _check_seeds(kwargs[name], key, check)
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except ValueError as e:
        where = f" ({prefix.rstrip('.')})" if prefix else ""
        raise ConfigError(f"{check.source}{where}: {e}") from None


def _is_seed_field(name: str) -> bool:
    return name in ("seed", "seeds") or name.endswith(("_seed", "_seeds"))


def _check_seeds(value: Any, key: str, check: _Check) -> None:
    """Every integer of a seed field in ``[0, 2**32 - 1]`` (``None`` and other types pass)."""
    values = value if isinstance(value, (list, tuple)) else [value]
    for i, v in enumerate(values):
        if isinstance(v, int) and not isinstance(v, bool):
            name = f"{key}[{i}]" if isinstance(value, (list, tuple)) else key
            try:
                check_seed(v, name)
            except ValueError:
                raise check.fail(
                    name, f"must be an integer seed in [0, 2**32 - 1] (numpy's range), got {v!r}"
                ) from None


def _merge(base: Mapping, top: Mapping) -> dict:
    out = dict(base)
    for k, v in top.items():
        out[k] = (
            _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
        )
    return out


# ------------------------------------------------------------------------------------ overrides


def _unwrap_optional(tp: Any) -> Any:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        non_none = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(non_none) == 1:
            return non_none[0]
    return tp


def _override_target(cls: type, path: list[str], check: _Check, text: str) -> tuple[Any, bool]:
    """The annotation at ``path`` and its ``allow_nonfinite`` flag (raises on an unknown key)."""
    tp: Any = cls
    allow_nonfinite = False
    for depth, part in enumerate(path):
        tp = _unwrap_optional(tp)
        if _is_config(tp):
            fields = {f.name: f for f in _fields(tp)}
            if part not in fields:
                raise _unknown_key(tp, part, "".join(p + "." for p in path[:depth]), check)
            allow_nonfinite = fields[part].metadata.get("allow_nonfinite", False)
            tp = _hints(tp)[part]
        elif typing.get_origin(tp) is dict or tp is dict:
            args = typing.get_args(tp)
            tp = args[1] if args else Any
        else:
            raise ConfigError(f"{check.source}: '{'.'.join(path[:depth])}' has no sub-keys")
    return tp, allow_nonfinite


def _accepts_str(tp: Any) -> bool:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return any(_accepts_str(a) for a in typing.get_args(tp))
    return tp is str


def _apply_overrides(cls: type, data: dict, overrides: Iterable[str]) -> dict:
    data = _merge({}, data)
    for text in overrides:
        check = _Check(f"override '{text}'")
        key, sep, raw = str(text).partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(
                f"{check.source}: an override is KEY=VALUE (a.b=VALUE for a nested key), "
                f"e.g. seeds=[0,1]"
            )
        path = key.split(".")
        tp, allow_nonfinite = _override_target(cls, path, check, text)
        try:
            value = yaml.safe_load(raw) if raw.strip() else None
        except yaml.YAMLError as e:
            raise ConfigError(f"{check.source}: the value is not valid YAML ({e})") from None
        if _accepts_str(tp) and value is not None and not isinstance(value, str):
            # `name=123` for a string field means the string "123"; a value the field takes as
            # parsed (a mapping for `str | dict`) stays parsed
            try:
                check.value(value, tp, key, allow_nonfinite)
            except ConfigError:
                value = raw.strip()
        if not _is_config(_unwrap_optional(tp)):
            check.value(value, tp, key, allow_nonfinite)  # an ill-typed value names the override
        node = data
        for part in path[:-1]:
            child = node.get(part)
            node[part] = child = _merge({}, child) if isinstance(child, Mapping) else {}
            node = child
        node[path[-1]] = value
    return data


# ------------------------------------------------------------------------------------ public API


def load_config(
    cls: type[C], source: str | Path | Mapping | None = None, overrides: Iterable[str] = ()
) -> C:
    """Build and check a ``cls`` config from a YAML file, a mapping or the defaults, plus overrides.

    Args:
        cls: the config dataclass.
        source: a YAML file path, a mapping of field values, or ``None`` for the defaults.
        overrides: ``"key=value"`` / ``"a.b=value"`` strings applied on top (values parsed as YAML).

    Raises:
        ConfigError: unknown key, wrong type, non-finite number, missing required field, or a
            ``__post_init__`` check failed; the message names the key and where it came from.

    Example:
        >>> from dataclasses import dataclass
        >>> @dataclass
        ... class Run:
        ...     seeds: tuple[int, ...] = option((0,), help="seeds to run")
        >>> load_config(Run, overrides=["seeds=[1, 2]"]).seeds
        (1, 2)
        >>> load_config(Run, {"seeds": [1.5]})
        Traceback (most recent call last):
        ...
        torchrl_delay.config.ConfigError: <mapping>: seeds[0]: must be an integer, got 1.5
    """
    overrides = list(overrides)
    if source is None:
        data, label = {}, "<defaults>"
    elif isinstance(source, Mapping):
        data, label = dict(source), "<mapping>"
    else:
        path = Path(source)
        label = str(path)
        if not path.is_file():
            raise ConfigError(f"config file '{path}' does not exist (pass an existing YAML file)")
        try:
            data = yaml.safe_load(path.read_text())
        except yaml.YAMLError as e:
            raise ConfigError(f"{label}: not valid YAML ({e})") from None
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise ConfigError(
                f"{label}: a config file holds a mapping of `key: value` lines, "
                f"got {type(data).__name__}"
            )
    _fields(cls)  # every field has help
    try:
        return _build(cls, _apply_overrides(cls, dict(data), overrides), _Check(label))
    except ConfigError:
        if overrides:
            _blame_override(cls, dict(data), overrides, label)
        raise


def _blame_override(cls: type, data: dict, overrides: list[str], label: str) -> None:
    """Raise the error of the first override that makes a valid ``data`` invalid (named as the
    override, not as the file); return if ``data`` alone is already invalid."""
    try:
        _build(cls, data, _Check(label))
    except ConfigError:
        return  # the file (or mapping) itself is invalid: its error stands
    for i, text in enumerate(overrides):
        try:
            _build(cls, _apply_overrides(cls, data, overrides[: i + 1]), _Check(label))
        except ConfigError:
            source = f"override '{text}'" + (
                f" (on top of {label})" if label != "<defaults>" else ""
            )
            _build(cls, _apply_overrides(cls, data, overrides[: i + 1]), _Check(source))


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A config as a plain dict of YAML-friendly values (tuples as lists, nested configs as dicts).

    Example:
        >>> from dataclasses import dataclass
        >>> @dataclass
        ... class Run:
        ...     seeds: tuple[int, ...] = option((0, 1), help="seeds to run")
        >>> config_to_dict(Run())
        {'seeds': [0, 1]}
    """
    if not dataclasses.is_dataclass(cfg) or isinstance(cfg, type):
        raise TypeError(f"config_to_dict needs a config instance, got {cfg!r}")
    return {f.name: _plain(getattr(cfg, f.name)) for f in dataclasses.fields(cfg) if f.init}


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return config_to_dict(value)
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value


def dump_config(cfg: Any, path: str | Path) -> Path:
    """Write ``cfg`` as a YAML file (each field preceded by its help as a comment); returns the path.

    The file loads back with :func:`load_config` to an equal config.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(_yaml_lines(cfg, indent=""))
    return path


def _inline(value: Any) -> str:
    """``value`` as one line of YAML flow style (``[0, 1]``, ``{a: 1}``, ``null``)."""
    text = yaml.safe_dump(_plain(value), default_flow_style=True, width=10_000).strip()
    return text.removesuffix("...").strip()


def _yaml_lines(cfg: Any, indent: str) -> str:
    out = []
    for f in dataclasses.fields(cfg):
        if not f.init:
            continue
        for line in textwrap.wrap(f.metadata.get("help", ""), 98 - len(indent)):
            out.append(f"{indent}# {line}\n")
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out.append(f"{indent}{f.name}:\n")
            out.append(_yaml_lines(value, indent + "  "))
        else:
            out.append(f"{indent}{f.name}: {_inline(value)}\n")
    return "".join(out)


# ------------------------------------------------------------------------------------------- CLI


def _field_help(cls: type, prefix: str = "") -> list[str]:
    lines = []
    hints = _hints(cls)
    for f in _fields(cls):
        tp = hints[f.name]
        key = prefix + f.name
        if _is_config(tp):
            lines.append(f"  {key}.*: {f.metadata['help']}")
            lines.extend(_field_help(tp, prefix=key + "."))
            continue
        default_text = f"default: {_inline(_default(f))}" if _has_default(f) else "required"
        lines.append(f"  {key} ({_type_name(tp)}, {default_text})")
        lines.extend(
            textwrap.wrap(
                f.metadata["help"], 96, initial_indent="      ", subsequent_indent="      "
            )
        )
    return lines


def add_config_arguments(
    parser: argparse.ArgumentParser, cls: type, *, flag: str = "--config", many: bool = False
) -> argparse.ArgumentParser:
    """Add ``--config FILE`` and positional ``KEY=VALUE`` overrides for ``cls`` to ``parser``.

    The parser's help then ends with every field of ``cls``: its key, type, default and help text.
    Read the parsed arguments back with :func:`config_from_args`.

    Keyword Args:
        flag (str): the option naming the YAML file (``--config``; e.g. ``--task-config`` where
            the file is one part of a larger run).
        many (bool): the option may be given several times, one file each (``args.config`` is
            then a list, ``None`` without the option); the overrides apply to every file.

    Example:
        >>> import argparse
        >>> from dataclasses import dataclass
        >>> @dataclass
        ... class Run:
        ...     episodes: int = option(8, help="episodes per seed")
        >>> parser = add_config_arguments(argparse.ArgumentParser(prog="run"), Run)
        >>> config_from_args(Run, parser.parse_intermixed_args(["episodes=2"]))
        Run(episodes=2)
    """
    _fields(cls)
    parser.add_argument(
        flag,
        dest="config",
        metavar="FILE",
        default=None,
        action="append" if many else "store",
        help=f"YAML file of {cls.__name__} fields (the defaults without it)"
        + (f"; give {flag} again for each further file" if many else ""),
    )
    parser.add_argument(
        "overrides",
        nargs="*",
        metavar="KEY=VALUE",
        help="override one field (a.b=VALUE for a nested one); VALUE is YAML, e.g. seeds=[0,1]",
    )
    listing = "\n".join(
        [f"{cls.__name__} fields (set in {flag} FILE or as KEY=VALUE):", *_field_help(cls)]
    )
    parser.epilog = f"{parser.epilog}\n\n{listing}" if parser.epilog else listing
    if parser.formatter_class is argparse.HelpFormatter:
        parser.formatter_class = argparse.RawDescriptionHelpFormatter
    return parser


def config_from_args(
    cls: type[C], args: argparse.Namespace, parser: argparse.ArgumentParser | None = None
) -> C:
    """The ``cls`` config named by arguments parsed with :func:`add_config_arguments`.

    With ``parser``, a :class:`ConfigError` becomes that parser's usage error (exit status 2, the
    message on stderr); without it, it is raised.
    """
    try:
        return load_config(cls, args.config, args.overrides)
    except ConfigError as e:
        if parser is None:
            raise
        parser.error(str(e))


def parse_config_args(
    cls: type[C],
    argv: list[str] | None = None,
    *,
    prog: str | None = None,
    description: str | None = None,
) -> C:
    """Parse ``[--config FILE] [KEY=VALUE ...]`` from ``argv`` into a ``cls`` config.

    A :class:`ConfigError` becomes a usage error (exit status 2, the message on stderr).

    Example:
        >>> from dataclasses import dataclass
        >>> @dataclass
        ... class Run:
        ...     episodes: int = option(8, help="episodes per seed")
        >>> parse_config_args(Run, ["episodes=3"])
        Run(episodes=3)
    """
    parser = argparse.ArgumentParser(prog=prog, description=description)
    add_config_arguments(parser, cls)
    return config_from_args(cls, parser.parse_intermixed_args(argv), parser)
