"""Lint, format and type check as tests, so that `pytest` (and `.ci/run`, which runs it)
enforces them: `ruff check .`, `ruff format --check planner server` and `mypy` (its files,
planner and server, are set in pyproject.toml), all with the configuration in pyproject.toml;
and no function of planner/ or server/ longer than 80 lines. Skipped, with the reason, where the tools are not
installed (they come with `pip install -e '.[test]'`)."""
from __future__ import annotations

import ast
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _run(tool: str, *args: str) -> subprocess.CompletedProcess:
    if importlib.util.find_spec(tool) is None:
        pytest.skip(f"{tool} is not installed in this environment (pip install -e '.[test]')")
    return subprocess.run([sys.executable, "-m", tool, *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)


def test_ruff_check_is_clean():
    r = _run("ruff", "check", ".")
    assert r.returncode == 0, r.stdout + r.stderr


def test_planner_and_server_are_formatted():
    r = _run("ruff", "format", "--check", "planner", "server")
    assert r.returncode == 0, r.stdout + r.stderr


def long_functions(source: str, limit: int = 80) -> list[tuple[str, int]]:
    """(name, lines) of the functions in `source` longer than `limit` lines."""
    return [(n.name, n.end_lineno - n.lineno + 1) for n in ast.walk(ast.parse(source))
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
            and n.end_lineno - n.lineno + 1 > limit]


def test_no_function_of_planner_or_server_is_longer_than_80_lines():
    found = {str(p.relative_to(ROOT)): long_functions(p.read_text())
             for pkg in ("planner", "server") for p in sorted((ROOT / pkg).rglob("*.py"))}
    assert not {k: v for k, v in found.items() if v}, {k: v for k, v in found.items() if v}


def test_a_long_function_is_found():
    source = "def f():\n" + "    x = 1\n" * 80 + "\ndef g():\n    return 1\n"
    assert long_functions(source) == [("f", 81)]


def test_mypy_is_clean():
    r = _run("mypy")
    assert r.returncode == 0, r.stdout + r.stderr
