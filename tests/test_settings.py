"""Tuning values have one home per stage (issue 11): `planner/<stage>/settings.py`, each value
with a comment giving its unit and reason; no bare tuning number inside a function.

A "bare tuning number" is a numeric literal in a function's body or keyword defaults other
than small integers (0-9: indices, dimensions, digits), 0.5, and the unit factors 100 (%) and
1000 (mm), or their negatives. The benches (`planner/bench`) set up cases, they tune nothing
of the product, and are not scanned.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
STAGES = ("centroidal", "wholebody", "game")


def _structural(value) -> bool:
    v = abs(value)
    return (float(v).is_integer() and v <= 9) or v in (0.5, 100, 1000)


def bare_numbers(source: str) -> list[tuple[int, str, float]]:
    """(line, function, value) of every bare tuning number in `source`."""
    out = []
    for fn in ast.walk(ast.parse(source)):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            continue
        for node in ast.walk(fn):
            if (isinstance(node, ast.Constant) and type(node.value) in (int, float)
                    and not _structural(node.value)):
                out.append((node.lineno, getattr(fn, "name", "lambda"), node.value))
    return sorted(set(out))


def undocumented_settings(source: str) -> list[str]:
    """Module-level names assigned without a comment on their line or in the block of
    comments and assignments right above them (a group may share one comment)."""
    lines = source.splitlines()
    out = []
    for node in ast.parse(source).body:
        if not (isinstance(node, (ast.Assign, ast.AnnAssign)) and node.col_offset == 0):
            continue
        target = node.targets[0] if isinstance(node, ast.Assign) else node.target
        if not isinstance(target, ast.Name) or not target.id.isupper():
            continue
        k = node.lineno - 1
        documented = "#" in lines[node.end_lineno - 1] or "#" in lines[k]
        while not documented and k > 0 and lines[k - 1].strip():
            k -= 1
            documented = lines[k].lstrip().startswith("#")
        if not documented:
            out.append(target.id)
    return out


def planner_modules():
    for path in sorted((ROOT / "planner").rglob("*.py")):
        if "bench" not in path.relative_to(ROOT).parts:
            yield path


def test_no_bare_tuning_number_inside_planner_functions():
    found = {str(p.relative_to(ROOT)): bare_numbers(p.read_text()) for p in planner_modules()}
    found = {k: v for k, v in found.items() if v}
    assert not found, "name these in the stage's settings.py: " + "; ".join(
        f"{path}:{line} {fn} {value}" for path, rows in found.items() for line, fn, value in rows)


def test_every_stage_has_one_settings_home_with_documented_values():
    for stage in STAGES:
        path = ROOT / "planner" / stage / "settings.py"
        assert path.exists(), path
        assert not undocumented_settings(path.read_text()), (path, undocumented_settings(path.read_text()))


def test_the_scan_finds_bare_numbers_and_spares_structural_ones():
    source = ("def f(x, tol=1e-6):\n    y = x[3] * 1000 + 0.5\n    return y > 0.02 or x[-1] < -12\n"
              "LIMIT = 0.3\n")
    assert bare_numbers(source) == [(1, "f", 1e-6), (3, "f", 0.02), (3, "f", 12)]


def test_an_undocumented_setting_is_found():
    source = ("# m: why\nA = 1.0\nB = 2.0\n\nC = 3.0  # s: why\n\nD = 4.0\n\n# a group\nE = 1\n"
              "F = 2\n")
    assert undocumented_settings(source) == ["D"]
