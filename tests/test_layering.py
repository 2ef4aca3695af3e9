"""The import layering of `planner/` and `server/` (issue 11), read from the source with `ast`
(nothing is imported): every `import` counts, at module level, inside functions and under
`if TYPE_CHECKING:` alike, since each is still a dependency.

- `planner/` knows nothing of the service (README: "the computation (no HTTP)"): no planner
  module imports `server`, nor names a `server.` module in a string (an `importlib` target).
- No import cycle among planner modules.
- The stages are layers (LAYERS): a module imports its own layer and the ones below only
  (game -> wholebody -> centroidal -> base: characters, errors, solvers); bench sits on top
  and may use any.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("planner", "server")

# planner's layers, lowest first: a module's layer is its first package under planner/ (or
# its own name for the base modules)
LAYERS = (("characters", "errors", "solvers"), ("centroidal",), ("wholebody",), ("game",), ("bench",))


def layer_of(module: str) -> int | None:
    """Index in LAYERS of a planner module (None: the planner package itself)."""
    parts = module.split(".")
    if parts[0] != "planner" or len(parts) < 2:
        return None
    for i, names in enumerate(LAYERS):
        if parts[1] in names:
            return i
    raise AssertionError(f"{module}: in no layer of tests/test_layering.py LAYERS")


def module_files() -> dict[str, Path]:
    """{dotted module name: file} for every module of planner/ and server/."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The longest prefix of `name` that is one of our modules (None: not ours)."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        candidate = ".".join(parts[:k])
        if candidate in modules:
            return candidate
    return None


def imports_of(module: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """Our modules that `module` imports, anywhere in its source."""
    return imports_in(module, path.read_text(), path.name == "__init__.py", modules)


def imports_in(module: str, source: str, is_package: bool, modules) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:   # relative: from the module's own package
                base = module.split(".")
                base = base[:len(base) - node.level + (1 if is_package else 0)]
                origin = ".".join(base + ([node.module] if node.module else []))
            else:
                origin = node.module or ""
            # `from planner import turn` imports the module planner.game.turn
            names = [f"{origin}.{alias.name}" for alias in node.names] + [origin]
        else:
            continue
        for name in names:
            if name.split(".")[0] not in PACKAGES:
                continue
            target = _resolve(name, modules)
            if target is not None and target != module:
                out.add(target)
    return out


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    modules = module_files()
    assert "planner.game.engine" in modules and "server.app" in modules, modules
    return {m: imports_of(m, p, modules) for m, p in modules.items()}


def server_imports(graph) -> set[tuple[str, str]]:
    return {(m, t) for m, targets in graph.items() if m.split(".")[0] == "planner"
            for t in targets if t.split(".")[0] == "server"}


def server_strings(source: str) -> list[str]:
    """String constants that name a server module (what importlib would load)."""
    return [node.value for node in ast.walk(ast.parse(source))
            if isinstance(node, ast.Constant) and isinstance(node.value, str)
            and (node.value == "server" or node.value.startswith("server."))]


def cycles(graph, package: str = "planner") -> list[set[str]]:
    """The strongly connected components of more than one module among `package`'s modules
    (Tarjan's algorithm, iterative)."""
    nodes = sorted(m for m in graph if m.split(".")[0] == package)
    edges = {m: sorted(t for t in graph[m] if t.split(".")[0] == package) for m in nodes}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out = []
    for root in nodes:
        if root in index:
            continue
        work = [(root, 0)]
        while work:
            v, i = work.pop()
            if i == 0:
                index[v] = low[v] = len(index)
                stack.append(v)
                on_stack.add(v)
            if i < len(edges[v]):
                work.append((v, i + 1))
                w = edges[v][i]
                if w not in index:
                    work.append((w, 0))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            if low[v] == index[v]:
                component = set()
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    component.add(w)
                    if w == v:
                        break
                if len(component) > 1:
                    out.append(component)
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[v])
    return out


def test_the_graph_sees_imports_inside_functions_and_relative_ones():
    modules = {m: Path() for m in ("planner.game.engine", "planner.game.turn", "server.client",
                                   "planner.centroidal.bezier")}
    source = ("from . import turn\n"
              "def f():\n    from server.client import Client\n"
              "if TYPE_CHECKING:\n    import planner.centroidal.bezier\n")
    assert imports_in("planner.game.engine", source, False, modules) == {
        "planner.game.turn", "server.client", "planner.centroidal.bezier"}
    # `from planner.game import turn` imports the module planner.game.turn
    assert "planner.game.turn" in imports_in(
        "planner.game.engine", "from planner.game import turn", False, modules)


def test_planner_does_not_import_server(graph):
    found = server_imports(graph)
    assert not found, ("planner/ must not import server/ (the planner has no HTTP): "
                       + ", ".join(f"{m} imports {t}" for m, t in sorted(found)))


def test_planner_names_no_server_module():
    for module, path in module_files().items():
        if module.split(".")[0] == "planner":
            assert not server_strings(path.read_text()), f"{path} names a server module"


def test_a_server_module_named_in_a_string_is_found():
    assert server_strings('SECTIONS = {"service": "server.bench.service"}') == ["server.bench.service"]
    assert server_strings('x = "serverless"') == []


def test_no_import_cycle_in_planner(graph):
    new = cycles(graph)
    assert not new, "import cycles among planner modules: " + "; ".join(
        " <-> ".join(sorted(c)) for c in new)


def upward_imports(graph) -> list[tuple[str, str]]:
    out = []
    for m, targets in graph.items():
        lm = layer_of(m)
        for t in targets:
            lt = layer_of(t)
            if lm is not None and lt is not None and lt > lm:
                out.append((m, t))
    return sorted(out)


def test_planner_stages_import_only_downward(graph):
    bad = upward_imports(graph)
    assert not bad, "imports that point up the layers (game -> wholebody -> centroidal -> base): " + \
        ", ".join(f"{m} imports {t}" for m, t in bad)


def test_every_planner_module_is_in_a_layer(graph):
    for m in graph:
        layer_of(m)


def test_an_upward_import_is_found():
    g = {"planner.centroidal.bezier": {"planner.wholebody.motion"}, "planner.wholebody.motion": set(),
         "planner.game.turn": {"planner.centroidal.bezier", "planner.characters"}}
    assert upward_imports(g) == [("planner.centroidal.bezier", "planner.wholebody.motion")]


def test_cycles_finds_a_cycle_and_only_cycles():
    g = {"planner.a": {"planner.b"}, "planner.b": {"planner.c"}, "planner.c": {"planner.a"},
         "planner.d": {"planner.a"}, "planner.e": set()}
    assert cycles(g) == [{"planner.a", "planner.b", "planner.c"}]
    assert cycles({"planner.a": {"planner.b"}, "planner.b": set()}) == []
