"""The cell store: each finished job's result on disk, so that a re-run skips the jobs already done.

A *cell* is the result of one job (method, setting, seed) of the runner: its mean and std of the
episode return, its episode count and the seconds it took, in one small JSON file
``<cells_dir>/<key>.json``. ``key`` is the SHA-256 of the job's *fingerprint*, a JSON record of
everything its number depends on:

* the config fields that change numbers: all but the execution fields
  (:data:`~torchrl_delay.experiments.config.EXECUTION_FIELDS`) and the grid axes ``methods``,
  ``settings`` and ``seeds``, which only say *which* jobs run (a job's own method, setting and seed
  are in the fingerprint); the world model (the ``world_model`` field, its checkpoints' content, a
  world model passed as an object) only in the fingerprints of the jobs that run it, the ``gru_*``
  methods;
* the job: method, setting and seed, and with ``seed_batch`` above 1 the seeds whose episodes
  share its roll-out (its float rounding depends on them);
* the content (SHA-256) of every file the job reads: the policy checkpoint, the world-model
  checkpoint(s), a ``trace:`` setting's network trace, the source file of a ``"module:function"``
  factory (env, layout, policy), and every file of this package (its source code and its shipped
  assets), as this process imported it;
* the versions of torch, torchrl, tensordict, numpy and the simulators, the vector instructions
  torch's CPU kernels use (``torch.backends.cpu.get_cpu_capability()``: they change the order of
  float sums) and the number of torch threads the job runs with;
* for what the caller passed to :func:`~torchrl_delay.experiments.runner.run_experiment` as Python
  objects: a module's class and weights, an importable function's name and source file, a layout's
  full description.

*Decision*: a cell is keyed by a fingerprint of the job's inputs rather than by its place in one
grid (``out_dir``, method, setting, seed), because then a stored result is reused exactly when the
computation would give the same number: a changed config field, checkpoint or line of code gives a
new key and the job runs again, while a grid that only grows (more seeds, another setting, another
experiment of the paper on the same task) reuses every job it shares with the runs before. The
paper's command (``torchrl-delay-paper``) gives all its runs one store, ``<out>/cells/``, so the
undelayed baseline of a seed, which does not depend on the delay setting, is evaluated once for all
of the task's experiments, and so are the jobs two experiments share (``stale`` at fixed delays 6
and 12 in ``a_fixed_delay`` and ``c_noise``).

*Decision*: a job that does not run the world model (``undelayed``, ``stale``, ``kinematic``) has
none of it in its fingerprint, because its number does not depend on it (the context loads the
world model without drawing random numbers, after the calibration roll-out's env and policy are
built, and every job seeds its own generators): two runs of one task that differ only in the world
model (the ``*_per_block`` configs beside a task's default) share those jobs when they share a
store, and the paper's command gives all its runs one store, ``<out>/cells/``.

*Decision*: what cannot be fingerprinted (a lambda or a nested function passed as an object: its
closure is not visible) turns the store off for the run, with a warning, because a wrong reuse
would be silent; a factory's own source file is hashed, not the files it imports or reads, so after
changing those, run with ``resume=false`` or delete the cells.

Every file is written to a temporary name and renamed into place, so a run killed at any moment
leaves either the whole cell or none; an unreadable cell counts as missing and its job runs again.
Old cells (of an earlier code or config) are never read again and may be deleted at any time.

Example:
    >>> import tempfile
    >>> job = ("stale", "fixed:6", 0)
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     store = CellStore(folder, {"config": {"episodes": 4}})
    ...     before = store.load(job)
    ...     store.store(job, {"mean_return": 1.5, "std_return": 0.25, "episodes": 4}, seconds=2.0)
    ...     after = store.load(job)
    >>> before is None, after["result"], after["seconds"]
    (True, {'mean_return': 1.5, 'std_return': 0.25, 'episodes': 4}, 2.0)
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import inspect
import json
import os
import uuid
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from torchrl_delay.experiments.settings import uses_world_model

__all__ = ["CELL_FORMAT", "CellStore", "file_digest", "package_digest", "run_fingerprint"]

#: The cell file format; a change of it (or of what a fingerprint holds) makes every cell new.
CELL_FORMAT = 2

#: The result fields a cell holds (those of a results row that are numbers of the job).
RESULT_FIELDS = ("mean_return", "std_return", "episodes")

#: Distributions whose versions enter the fingerprint (the installed ones).
_DISTRIBUTIONS = ("torch", "torchrl", "tensordict", "numpy", "vmas", "pettingzoo", "mujoco")

_PACKAGE = Path(__file__).resolve().parents[1]


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def file_digest(path: str | os.PathLike) -> str | None:
    """SHA-256 of a file's content; ``None`` if there is no such file (the job reading it then
    fails with its loader's message)."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                digest.update(chunk)
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
        return None
    return digest.hexdigest()


def package_digest(root: str | os.PathLike | None = None) -> str:
    """SHA-256 over every file of a package (source and assets; not ``__pycache__``), by relative
    path and content: any change of the code that computes a number changes it.

    ``root``: the package's folder; ``None``, this package, hashed once per process (on the first
    call, when its modules have been imported: the code this process runs, even if the files are
    edited while it runs).
    """
    if root is None:
        return _own_digest()
    root = Path(root)
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = path.relative_to(root)
        if "__pycache__" in rel.parts or path.suffix in (".pyc", ".pyo"):
            continue
        digest.update(rel.as_posix().encode() + b"\0")
        digest.update((file_digest(path) or "").encode() + b"\0")
    return digest.hexdigest()


@functools.lru_cache(maxsize=1)
def _own_digest() -> str:
    return package_digest(_PACKAGE)


def _versions() -> dict[str, str]:
    out = {}
    for name in _DISTRIBUTIONS:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return out


class Unfingerprintable(ValueError):
    """An input whose content cannot be captured (its job's result would be reused blindly)."""


def _callable_digest(obj: Any) -> dict:
    """An importable function or class: its name and the content of its source file."""
    from torchrl_delay.envs.resolve import callable_label

    label = callable_label(obj)
    if label is None:
        raise Unfingerprintable(
            f"{obj!r} has no importable name (a lambda or a nested function: its closure is not "
            "visible)"
        )
    try:
        source = inspect.getsourcefile(inspect.unwrap(obj))
    except TypeError:  # a builtin: fixed by the versions
        source = None
    return {"callable": label, "file": file_digest(source) if source else None}


def _module_digest(module: torch.nn.Module) -> dict:
    """A module: its class, its structure (``repr``) and the bytes of its parameters and buffers."""
    digest = hashlib.sha256()
    for name, tensor in module.state_dict().items():
        t = tensor.detach().cpu().contiguous()
        digest.update(f"{name}:{t.dtype}:{tuple(t.shape)}\0".encode())
        digest.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    cls = type(module)
    return {
        "class": f"{cls.__module__}:{cls.__qualname__}",
        "repr": repr(module),
        "weights": digest.hexdigest(),
    }


def _object_digest(obj: Any) -> Any:
    """The fingerprint of an object passed to the runner (a module, a function, a layout, a
    ``{group: module}`` mapping); raises :class:`Unfingerprintable` when it has none."""
    from torchrl_delay.layouts import GroupLayout, ObservationLayout

    if isinstance(obj, torch.nn.Module):
        return _module_digest(obj)
    if isinstance(obj, (ObservationLayout, GroupLayout)):
        return {"layout": repr(obj)}  # a frozen dataclass: its repr is its full content
    if isinstance(obj, Mapping):
        return {str(k): _object_digest(v) for k, v in obj.items()}
    if callable(obj):
        return _callable_digest(obj)
    raise Unfingerprintable(f"{type(obj).__name__} object {obj!r}")


def _spec_digest(spec: Any) -> dict | None:
    """A ``"module:function"`` / ``"file.py:function"`` config field: its source file's content."""
    from torchrl_delay.envs.resolve import is_callable_spec, resolve_callable

    if not is_callable_spec(spec):
        return None
    return _callable_digest(resolve_callable(spec))


def run_fingerprint(config: Mapping, objects: Mapping | None = None) -> dict | None:
    """The part of every job's fingerprint that a run shares (see the module docstring).

    ``config`` is the runner's full config (a dict, after the task's defaults are filled in),
    ``objects`` what the caller passed as Python objects. ``None`` (with a warning) when an object
    cannot be fingerprinted: the run then neither reuses nor stores cells.
    """
    from torchrl_delay.experiments.config import EXECUTION_FIELDS

    objects = dict(objects or {})
    fields = {
        k: v
        for k, v in config.items()
        if k not in EXECUTION_FIELDS and k not in ("methods", "settings", "seeds", "world_model")
    }
    # what the world model adds to the fingerprint of a job that runs it
    world_model: dict[str, Any] = {}
    if any(uses_world_model(m) for m in config["methods"]):
        model = config.get("world_model")
        world_model["field"] = model
        if "world_model" not in objects:
            paths = model.values() if isinstance(model, Mapping) else [model]
            world_model["files"] = {
                os.fspath(p): file_digest(p) for p in paths if isinstance(p, (str, os.PathLike))
            }
    wm_object = objects.pop("world_model", None)
    files: dict[str, str | None] = {}
    specs: dict[str, Any] = {}
    try:
        if wm_object is not None and world_model:
            world_model["object"] = _object_digest(wm_object)
        policy = config.get("policy")
        if "policy" not in objects and isinstance(policy, str):
            specs["policy"] = _spec_digest(policy)
            if specs["policy"] is None:  # a checkpoint
                files[policy] = file_digest(policy)
        # the factories the context calls (a task names the env only when no env is given)
        for name in ("task", "env", "layout") if config.get("env") is None else ("env", "layout"):
            if name not in objects and config.get(name) is not None:
                specs[name] = _spec_digest(config[name])
        digests = {name: _object_digest(obj) for name, obj in sorted(objects.items())}
    except Unfingerprintable as err:
        warnings.warn(
            f"the results of this run are not stored for a re-run to reuse, and none are reused: "
            f"{err} cannot be fingerprinted; pass it by name ('module:function') or as a module",
            stacklevel=3,
        )
        return None
    # the process and Ray workers run with one thread; a sequential job with this process's threads
    threads = torch.get_num_threads() if config.get("backend") == "sequential" else 1
    return {
        "format": CELL_FORMAT,
        "config": fields,
        "world_model": world_model,
        "files": files,
        "factories": {k: v for k, v in specs.items() if v is not None},
        "objects": digests,
        "package": package_digest(),
        "versions": _versions(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "threads": threads,
    }


class CellStore:
    """The finished jobs of runs, one JSON file per job in ``directory``, keyed by fingerprint.

    Args:
        directory: where the cells are (created on the first store).
        base: the run's share of every fingerprint (:func:`run_fingerprint`).

    A job is ``(method, setting, seed)`` (``setting`` a name, or anything with a ``name``); a
    setting that replays a network trace adds the trace file's content to its fingerprint.
    ``seed_groups`` lists the seeds that share one roll-out (the runner's ``seed_batch``); a seed
    of a group of several has the group in its fingerprint.
    """

    def __init__(
        self,
        directory: str | os.PathLike,
        base: Mapping,
        seed_groups: Sequence[Sequence[int]] = (),
    ) -> None:
        self.directory = Path(directory)
        self.base = dict(base)
        self._files: dict[str, str | None] = {}
        # seed -> the seeds sharing its roll-out, when some roll-out holds several
        self._group = {
            int(s): [int(t) for t in group]
            for group in seed_groups
            if len(group) > 1
            for s in group
        }

    def fingerprint(self, job: tuple) -> dict:
        """The job's full fingerprint: the run's, the job, and the files its setting reads."""
        method, setting, seed = job
        name = getattr(setting, "name", setting)
        files = {}
        trace = getattr(setting, "trace_file", None)
        if trace is not None:
            if trace not in self._files:
                self._files[trace] = file_digest(trace)
            files[trace] = self._files[trace]
        job_record = {"method": method, "setting": name, "seed": int(seed)}
        if int(seed) in self._group:
            job_record["rollout_seeds"] = self._group[int(seed)]
        base = dict(self.base)
        if not uses_world_model(method):  # its number does not depend on the world model
            base["world_model"] = {}
        return {**base, "job": job_record, "setting_files": files}

    def key(self, job: tuple) -> str:
        """The job's cell name: the SHA-256 of its fingerprint."""
        text = json.dumps(self.fingerprint(job), sort_keys=True, default=str)
        return _sha256(text.encode())

    def path(self, job: tuple) -> Path:
        """The job's cell file."""
        return self.directory / f"{self.key(job)}.json"

    def load(self, job: tuple) -> dict | None:
        """The stored cell of ``job`` (``{"result": {...}, "seconds": s, ...}``), or ``None``."""
        key = self.key(job)
        try:
            with open(self.directory / f"{key}.json") as f:
                cell = json.load(f)
            result = {k: cell["result"][k] for k in RESULT_FIELDS}
            if cell["key"] != key or cell["format"] != CELL_FORMAT:
                return None
            return {**cell, "result": result, "seconds": float(cell.get("seconds", 0.0))}
        except (OSError, ValueError, KeyError, TypeError):
            return None  # missing, partly written by another tool, or of another format

    def store(self, job: tuple, result: Mapping, seconds: float = 0.0) -> None:
        """Store the result of ``job`` (its :data:`RESULT_FIELDS`) atomically."""
        key = self.key(job)
        cell = {
            "format": CELL_FORMAT,
            "key": key,
            "result": {k: result[k] for k in RESULT_FIELDS},
            "seconds": float(seconds),
            "fingerprint": self.fingerprint(job),
        }
        self.directory.mkdir(parents=True, exist_ok=True)
        tmp = self.directory / f".{key}.{os.getpid()}.{uuid.uuid4().hex}.tmp"
        try:
            with open(tmp, "w") as f:
                json.dump(cell, f, indent=1, sort_keys=True, default=str)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.directory / f"{key}.json")
        finally:
            if tmp.exists():
                tmp.unlink()
