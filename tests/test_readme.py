"""The README and ``docs/`` say what the code does: their examples run and their commands exist.

* Every ```` ```python ```` block of ``README.md`` and of ``docs/*.md`` runs as written, in order, one
  namespace per file, from the repository root with the root on ``sys.path`` (as in ``python``
  started there; a failure names the file and the block's line; the traceback's line numbers are
  the markdown file's).
* Every command of a ```` ```bash ```` block names files that exist, pip extras that
  ``pyproject.toml`` declares, console scripts it installs, and options that the named script
  accepts (checked against its ``--help``).
* The README's API table lists exactly the ``__all__`` of each subpackage it names.
"""

from __future__ import annotations

import importlib
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    tomllib = pytest.importorskip("tomli")

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

_FENCE = re.compile(r"^```(\w*)\s*$")


def code_blocks(page: Path, language: str) -> list[tuple[int, str]]:
    """``(line of the block's first code line, code)`` for every fenced block of ``language``."""
    blocks, current, start, lang = [], None, 0, None
    for number, line in enumerate(page.read_text(encoding="utf-8").splitlines(), start=1):
        fence = _FENCE.match(line)
        if current is None and fence:
            current, start, lang = [], number + 1, fence.group(1)
        elif current is not None and line.startswith("```"):
            if lang == language:
                blocks.append((start, "\n".join(current) + "\n"))
            current = None
        elif current is not None:
            current.append(line)
    return blocks


def test_code_blocks_are_found():
    blocks = code_blocks(ROOT / "README.md", "python")
    assert len(blocks) >= 2, "the README should show the library in python blocks"
    assert code_blocks(ROOT / "README.md", "bash"), "the README should show its commands"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_python_blocks_run(page, monkeypatch, capsys):
    blocks = code_blocks(page, "python")
    if not blocks:
        pytest.skip(f"{page.name} has no python block")
    monkeypatch.chdir(ROOT)
    # as in `python` started in the root (the pages say so): the root is on sys.path, so the blocks
    # import the example scripts as the package `examples`
    monkeypatch.syspath_prepend(str(ROOT))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    namespace: dict = {"__name__": f"markdown_{page.stem}"}
    name = str(page.relative_to(ROOT))
    for line, code in blocks:
        # Pad with blank lines so that traceback line numbers are the markdown file's.
        compiled = compile("\n" * (line - 1) + code, name, "exec")
        try:
            exec(compiled, namespace)
        except Exception as error:
            raise AssertionError(
                f"{name}: the python block starting at line {line} failed: "
                f"{type(error).__name__}: {error}"
            ) from error


# ----------------------------------------------------------------------------- bash blocks
def _pyproject() -> dict:
    with open(ROOT / "pyproject.toml", "rb") as f:
        return tomllib.load(f)


def _commands(page: Path) -> list[tuple[int, list[str]]]:
    """Each command of the page's bash blocks as ``(line, argv)``; continuations joined."""
    commands = []
    for start, code in code_blocks(page, "bash"):
        joined, first = "", None
        for offset, raw in enumerate(code.splitlines()):
            if first is None:
                first = start + offset
            joined += raw[:-1] + " " if raw.endswith("\\") else raw
            if raw.endswith("\\"):
                continue
            argv: list[str] = []
            for word in [*shlex.split(joined, comments=True), "&&"]:
                if word in ("&&", "||", ";"):
                    if argv:
                        commands.append((first, argv))
                    argv = []
                else:
                    argv.append(word)
            joined, first = "", None
    return commands


def _strip_env(argv: list[str]) -> list[str]:
    while argv and re.match(r"^[A-Z_][A-Z0-9_]*=", argv[0]):
        argv = argv[1:]
    return argv


_PATH_PREFIXES = (
    "artifacts/",
    "benchmarks/",
    "configs/",
    "results/",
    "scripts/",
    "docs/",
    "examples/",
)


def _problems(argv: list[str], scripts: dict, extras: dict) -> list[str]:
    argv = _strip_env(argv)
    if not argv:
        return []
    problems = []
    program = argv[0]
    if program in ("python", "python3"):
        if not argv[1:] or not (ROOT / argv[1]).is_file():
            problems.append(f"no script {argv[1:2]}")
    elif program == "bash":
        if not (ROOT / argv[1]).is_file():
            problems.append(f"no script {argv[1]}")
    elif program == "pip":
        for word in argv[2:]:
            match = re.fullmatch(r"\.(?:\[([\w,-]+)\])?", word)
            if match and match.group(1):
                problems += [
                    f"no extra {e!r}" for e in match.group(1).split(",") if e not in extras
                ]
    elif program.startswith("torchrl-delay"):
        if program not in scripts:
            problems.append(f"no console script {program!r} in pyproject.toml")
    elif program not in ("mkdir", "ray", "cd", "export"):
        problems.append(f"unknown program {program!r}")
    for word in argv[1:]:
        if "$" in word or "=" in word or word.startswith("outputs/"):
            continue
        concrete = not any(c in word for c in "*{<")
        if word.startswith(_PATH_PREFIXES) and concrete and not (ROOT / word).exists():
            problems.append(f"no file {word}")
    return problems


def _help_call(argv: list[str]) -> tuple[str, ...] | None:
    """The ``--help`` call of the command's script (a python file or a console script), if any."""
    argv = _strip_env(argv)
    if len(argv) > 1 and argv[0] in ("python", "python3") and argv[1].endswith(".py"):
        return (sys.executable, argv[1], "--help")
    if argv and argv[0].startswith("torchrl-delay"):
        return (str(Path(sys.executable).with_name(argv[0])), "--help")
    return None


def _help_texts(calls: set[tuple[str, ...]]) -> dict[tuple[str, ...], str]:
    """Run the ``--help`` calls side by side (each imports torch: seconds apiece)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    running = {
        call: subprocess.Popen(
            call, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for call in calls
        if Path(call[-2]).is_file() or (ROOT / call[-2]).is_file()
    }
    texts = {}
    for call, process in running.items():
        out, err = process.communicate(timeout=300)
        assert process.returncode == 0, f"{' '.join(call)} failed:\n{err[-2000:]}"
        texts[call] = out
    return texts


def test_bash_commands_are_real():
    pyproject = _pyproject()
    scripts = pyproject["project"].get("scripts", {})
    extras = pyproject["project"].get("optional-dependencies", {})
    commands = [
        (f"{page.relative_to(ROOT)}:{line}: {' '.join(argv)}", argv)
        for page in PAGES
        for line, argv in _commands(page)
    ]
    problems = [
        f"{where}: {p}" for where, argv in commands for p in _problems(argv, scripts, extras)
    ]
    helps = _help_texts({c for _, argv in commands if (c := _help_call(argv))})
    for where, argv in commands:
        text = helps.get(_help_call(argv))
        if text is not None:
            options = [w.split("=")[0] for w in argv if w.startswith("--")]
            problems += [f"{where}: {o} is not an option" for o in options if o not in text]
    assert not problems, "commands in the docs that do not exist:\n" + "\n".join(problems)


# ----------------------------------------------------------------------------- API table
def _api_table() -> dict[str, list[str]]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## API overview", 1)[1].split("\n## ", 1)[0]
    table = {}
    for row in section.splitlines():
        match = re.match(r"\|\s*`(torchrl_delay[\w.]*)`\s*\|(.*)\|\s*$", row)
        if match:
            table[match.group(1)] = re.findall(r"`(\w+)`", match.group(2))
    return table


def test_api_table_matches_all():
    table = _api_table()
    assert table, "the README has no API overview table"
    problems = []
    for module_name, names in table.items():
        exported = set(importlib.import_module(module_name).__all__)
        missing, extra = exported - set(names), set(names) - exported
        if missing:
            problems.append(f"{module_name}: not in the table: {sorted(missing)}")
        if extra:
            problems.append(f"{module_name}: in the table but not in __all__: {sorted(extra)}")
    assert not problems, "README API table vs __all__:\n" + "\n".join(problems)


@pytest.mark.parametrize(
    "command,problem",
    [
        ("python benchmarks/no_such_script.py --config configs/quickstart.yaml", "no script"),
        ("bash scripts/no_such.sh", "no script"),
        ('pip install -e ".[mpe,no_such_extra]"', "no extra 'no_such_extra'"),
        ("torchrl-delay-no-such-command --config x.yaml", "no console script"),
        ("python benchmarks/run_experiment.py --config configs/no_such.yaml", "no file"),
        ("frobnicate --now", "unknown program"),
    ],
)
def test_command_check_finds_problems(command, problem):
    pyproject = _pyproject()
    scripts = pyproject["project"].get("scripts", {})
    extras = pyproject["project"].get("optional-dependencies", {})
    found = _problems(shlex.split(command), scripts, extras)
    assert any(problem in p for p in found), found


def test_command_check_accepts_real_commands():
    pyproject = _pyproject()
    scripts = pyproject["project"].get("scripts", {})
    extras = pyproject["project"].get("optional-dependencies", {})
    for command in (
        "bash scripts/test.sh",
        'pip install -e ".[all]"',
        "TORCH_SPEC=torch bash scripts/test.sh",
        "python benchmarks/run_experiment.py --config configs/quickstart.yaml seeds=[0]",
    ):
        assert not _problems(shlex.split(command), scripts, extras), command
