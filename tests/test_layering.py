"""The package's layers import one way: a module imports only its own layer and the layers below.

layouts < envs < channel < network < filtering < world_model < policies < experiments < cli, with
the small helpers (``_utils``, ``seeding``, ``config``) below everything and the package root
(``torchrl_delay/__init__.py``, the public re-exports) above everything. Every ``import`` statement is
checked, at module level and inside functions alike.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "torchrl_delay"

HELPERS = ("_utils", "seeding", "config")
LAYERS = (
    "layouts",
    "envs",
    "channel",
    "network",
    "filtering",
    "world_model",
    "policies",
    "experiments",
    "cli",
)
ROOT = len(LAYERS)  # the package root re-exports from every layer


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer_of(module: str) -> int | None:
    """Rank of a ``torchrl_delay...`` module: -1 for a helper, ``ROOT`` for the package root.

    ``None`` for a module in no layer (a new subpackage, or a module that does not exist).
    """
    parts = module.split(".")
    if len(parts) == 1:
        return ROOT
    if parts[1] in HELPERS:
        return -1
    return LAYERS.index(parts[1]) if parts[1] in LAYERS else None


def layer_name(rank: int) -> str:
    return "helpers" if rank < 0 else "the package root" if rank == ROOT else LAYERS[rank]


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """``(line, module)`` of every import of a ``torchrl_delay`` module in ``path``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_package = path.name == "__init__.py"
    here = module_name(path).split(".")
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here if is_package else here[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join([*base, node.module] if node.module else base)
            else:
                target = node.module or ""
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                is_module = (PACKAGE.parent / Path(*sub.split("."))).with_suffix(
                    ".py"
                ).is_file() or (PACKAGE.parent / Path(*sub.split(".")) / "__init__.py").is_file()
                found.append((node.lineno, sub if is_module else target))
    return [
        (line, m) for line, m in found if m == "torchrl_delay" or m.startswith("torchrl_delay.")
    ]


def violations() -> list[str]:
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        where = path.relative_to(PACKAGE.parent)
        me = layer_of(module_name(path))
        if me is None:
            out.append(
                f"{where} is in no layer: add it to LAYERS or HELPERS in {Path(__file__).name}"
            )
            continue
        for line, target in imported_modules(path):
            them = layer_of(target)
            if them is None:
                out.append(f"{where}:{line} imports {target}, which is in no layer (or missing)")
            elif them > me:
                out.append(
                    f"{where}:{line} imports {target} "
                    f"({layer_name(them)} is above {layer_name(me)})"
                )
    return out


def test_layers_import_downwards_only():
    bad = violations()
    assert not bad, "imports of a higher layer (move the code down or pass it in):\n" + "\n".join(
        bad
    )


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("from torchrl_delay.policies import load_policy\n", "torchrl_delay.policies"),
        (
            "def f():\n    import torchrl_delay.experiments.runner\n",
            "torchrl_delay.experiments.runner",
        ),
        ("from torchrl_delay import config\n", "torchrl_delay.config"),
        ("from ..policies import heuristic\n", "torchrl_delay.policies.heuristic"),
        ("import torch\n", None),
    ],
)
def test_imports_are_found_at_every_level(tmp_path, monkeypatch, source, expected):
    """The parser sees function-level and relative imports (so the main test can fail)."""
    fake = PACKAGE / "world_model" / "data.py"
    monkeypatch.setattr(Path, "read_text", lambda self, *a, **k: source)
    found = [m for _, m in imported_modules(fake)]
    assert found == ([expected] if expected else [])
    if expected == "torchrl_delay.policies":
        assert layer_of(expected) > layer_of(module_name(fake))
