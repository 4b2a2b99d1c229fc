"""Resolve ``"module:function"`` strings (in configs and on the command line) to callables.

A user's env factory, layout or policy can be named in a config by the import path of a function
that builds it, ``"package.module:function"`` (``"examples.own_vmas:make_env"``), or by the Python
file that defines it, ``"path/to/script.py:function"`` (a relative path is taken from the working
directory; the file is loaded as a module of its own, so a script's ``if __name__ == "__main__":``
block does not run). This module holds
the one resolver used by the runner, the world-model tools and the command-line entry points, and
the two lookups built on it: :func:`resolve_env_factory` (a registered task or a user's factory) and
:func:`resolve_layout` (a registered layout, a factory or a layout object).

**The env-factory contract**: a factory is called with three keyword arguments,
``factory(num_envs=N, seed=s, max_steps=T)``, and returns a delay-free TorchRL env of batch size
``[N]`` seeded with ``s`` whose episodes end after at most ``T`` steps (``T`` may be ``None``: the
env's own limit). :func:`torchrl_delay.envs.make_env` of a registered task is such a factory.

*Decision*: a module that cannot be imported from ``sys.path`` is looked up once more with the
working directory on ``sys.path`` (as ``python -m`` would have it), because the console entry points
do not put it there and a config names modules of the project it runs in (``examples.own_vmas``).

*Decision*: ``"file.py:function"`` is accepted beside import paths, because a function defined in a
script run as ``python script.py`` lives in ``__main__``, which no other process can import: the
experiment runner records such a function by its file (:func:`callable_label`), and the record is
then a name that a config can use again.

Example:
    >>> from torchrl_delay.envs.resolve import resolve_callable
    >>> resolve_callable("math:sqrt")(16.0)
    4.0
    >>> resolve_callable(len) is len
    True
    >>> is_callable_spec("examples.own_vmas:make_env"), is_callable_spec("vmas/balance")
    (True, False)
    >>> is_callable_spec("scripts/my_env.py:make_env")
    True
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import os
import sys
import zlib
from collections.abc import Callable
from typing import Any

from torchrl_delay.envs.factory import TASKS, make_env
from torchrl_delay.layouts import GroupLayout, ObservationLayout, get_layout

__all__ = [
    "callable_label",
    "is_callable_spec",
    "resolve_callable",
    "resolve_env_factory",
    "resolve_layout",
]


def is_callable_spec(spec: Any) -> bool:
    """Whether ``spec`` is a ``"module:function"`` or ``"file.py:function"`` string (one ``:``).

    Task names (``"vmas/balance"``) and file paths (``"artifacts/policies/x.pt"``) are not, so a
    config field can take either a registered name/path or a callable's name.
    """
    if not isinstance(spec, str) or spec.count(":") != 1:
        return False
    module, attr = spec.split(":")
    if module.endswith(".py") and len(module) > 3:  # a Python file
        return all(p.isidentifier() for p in attr.split("."))
    parts = module.split(".") + attr.split(".")
    return all(p.isidentifier() for p in parts)


def resolve_callable(spec: str | Callable[..., Any]) -> Callable[..., Any]:
    """The callable named by ``spec``, or ``spec`` itself when it is already callable.

    Args:
        spec (str or callable): ``"package.module:function"`` (the attribute may be dotted,
            ``"module:Class.method"``), ``"path/to/file.py:function"``, or any callable (returned
            as is).

    Raises:
        ValueError: ``spec`` is a string that is not of the form ``"module:function"``.
        ImportError: the module cannot be imported, or the file does not exist (the message names
            it and the reason).
        AttributeError: the module has no such attribute (the message lists what it has).
        TypeError: the attribute exists but is not callable, or ``spec`` is neither a string nor
            a callable.
    """
    if callable(spec):
        return spec
    if not isinstance(spec, str):
        raise TypeError(
            f"expected a callable or a 'module:function' string, got {type(spec).__name__} {spec!r}"
        )
    if not is_callable_spec(spec):
        raise ValueError(
            f"{spec!r} is not of the form 'package.module:function' (one ':' between an "
            "importable module path and the name of a function in it), e.g. "
            "'examples.own_vmas:make_env', or 'path/to/file.py:function'"
        )
    module_name, attr_path = spec.split(":")
    try:
        obj: Any = _load_file(module_name) if module_name.endswith(".py") else _import(module_name)
    except ImportError as exc:
        raise ImportError(
            f"cannot import module {module_name!r} named in {spec!r}: {exc}. Check the spelling, "
            "install the package, or run from the directory that holds it (it must be on "
            "sys.path)"
        ) from exc
    for i, name in enumerate(attr_path.split(".")):
        if not hasattr(obj, name):
            where = ".".join([module_name, *attr_path.split(".")[:i]])
            public = sorted(n for n in dir(obj) if not n.startswith("_"))
            raise AttributeError(
                f"{where!r} has no attribute {name!r} (named in {spec!r}); its public names: "
                f"{', '.join(public[:30]) or 'none'}"
            )
        obj = getattr(obj, name)
    if not callable(obj):
        raise TypeError(
            f"{spec!r} resolves to a {type(obj).__name__}, not a callable; name a function "
            "(or class) that builds the object"
        )
    return obj


def _import(module_name: str):
    """``importlib.import_module``, retried with the working directory on ``sys.path``."""
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        cwd = os.getcwd()
        top = module_name.split(".")[0]
        if exc.name != top or cwd in sys.path or "" in sys.path:
            raise
        sys.path.append(cwd)
        return importlib.import_module(module_name)


def _load_file(path: str):
    """The module defined by the Python file ``path`` (relative to the working directory), loaded
    once per process under a name of its own (registered in ``sys.modules``)."""
    file = os.path.abspath(path)
    if not os.path.isfile(file):
        raise ImportError(f"no such file {file!r}")
    stem = "".join(c if c.isalnum() else "_" for c in os.path.splitext(os.path.basename(file))[0])
    name = f"_torchrl_delay_file_{stem}_{zlib.crc32(file.encode()):08x}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, file)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {file!r} as a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


def callable_label(obj: Any) -> str | None:
    """The name a config can use for the function or class ``obj``, or ``None`` if it has none.

    ``"module:qualname"`` for a function of an importable module; ``"path/to/script.py:qualname"``
    for one defined in the script run as ``__main__`` (the path relative to the working directory
    when the script lies under it); ``None`` for a function with no importable name (defined in an
    interactive interpreter or inside another function, a lambda) or an object without a qualname.

    Example:
        >>> import math
        >>> callable_label(math.sqrt)
        'math:sqrt'
        >>> callable_label(lambda: 0) is None
        True
    """
    qualname = getattr(obj, "__qualname__", None)
    module = getattr(obj, "__module__", None)
    if not isinstance(qualname, str) or not isinstance(module, str) or "<" in qualname:
        return None
    if module != "__main__":
        return f"{module}:{qualname}"
    file = getattr(sys.modules.get("__main__"), "__file__", None)
    if not file or not file.endswith(".py"):
        return None
    file = os.path.abspath(file)
    relative = os.path.relpath(file)
    return f"{file if relative.startswith('..') else relative}:{qualname}"


def resolve_env_factory(spec: str | Callable[..., Any]) -> Callable[..., Any]:
    """The env factory of ``spec``: a registered task name, a ``"module:function"`` or a callable.

    A task name gives ``functools.partial(make_env, task)``; every factory follows the contract of
    the module docstring (keyword arguments ``num_envs``, ``seed``, ``max_steps``).

    Example:
        >>> env = resolve_env_factory("vmas/balance")(num_envs=2, seed=0, max_steps=5)
        >>> env.batch_size
        torch.Size([2])
    """
    if isinstance(spec, str) and spec in TASKS:
        return functools.partial(make_env, spec)
    if isinstance(spec, str) and not is_callable_spec(spec):
        raise ValueError(
            f"env {spec!r} is neither a registered task ({', '.join(TASKS)}) nor a "
            "'module:function' env factory"
        )
    return resolve_callable(spec)


def resolve_layout(
    spec: str | Callable[[], Any] | ObservationLayout | GroupLayout,
) -> ObservationLayout:
    """The :class:`ObservationLayout` of ``spec``.

    Args:
        spec: a layout object (a :class:`GroupLayout` becomes a one-group layout labelled by its
            group, ``"observation"`` for a single-agent one), a registered layout name
            (:func:`~torchrl_delay.layouts.get_layout`), or a ``"module:function"``/callable taking
            no argument that returns a layout.

    Example:
        >>> resolve_layout("vmas/balance")["agents"].n_agents
        3
    """
    if isinstance(spec, str) and not is_callable_spec(spec):
        return get_layout(spec)
    layout = (
        spec if isinstance(spec, (ObservationLayout, GroupLayout)) else resolve_callable(spec)()
    )
    if isinstance(layout, GroupLayout):
        layout = ObservationLayout(task=layout.group or "observation", groups=(layout,))
    if not isinstance(layout, ObservationLayout):
        raise TypeError(
            f"layout {spec!r} gives a {type(layout).__name__}; a layout factory must return an "
            "ObservationLayout or a GroupLayout"
        )
    return layout
