"""The import layering of `planner/` and `server/` (issue 11), read from the source with `ast`
(nothing is imported): every `import` counts, at module level, inside functions and under
`if TYPE_CHECKING:` alike, since each is still a dependency.

- `planner/` knows nothing of the service (README: "the computation (no HTTP)"): no planner
  module imports `server`, except the few listed in ALLOWED_SERVER_IMPORTS.
- No import cycle among planner modules, except those in ALLOWED_CYCLES.
- The stages are layers (LAYERS): a module imports its own layer and the ones below only
  (game -> wholebody -> centroidal -> base: characters, solvers); bench and the command
  line sit on top and may use any.

Both lists are the state before the planner redesign (issue 11), which removes them: a new
entry fails, and an entry that no longer happens fails too, so that the list only shrinks.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("planner", "server")

# (planner module, server module) pairs that exist today
ALLOWED_SERVER_IMPORTS = {
    # `twister play --url`: the scripted game played against a running service
    ("planner.game.scripted", "server.client"),
    # the service benchmarks start a server (and a cluster) and drive it
    ("planner.bench.service", "server.client"),
    ("planner.bench.service", "server.process"),
    ("planner.bench.hardening", "server.process"),
    ("planner.bench.hardening", "server.limits"),
    ("planner.bench.service_cluster", "server.backing"),
    ("planner.bench.service_cluster", "server.process"),
    ("planner.bench.service_cluster", "server.pubsub"),
}

# Known cycles the redesign has still to remove. None left: game <-> turn went when
# occupied_dots moved to planner.game.mat, bench.service <-> service_cluster when run_sessions
# moved to planner.bench.sessions. Any cycle fails.
ALLOWED_CYCLES: list[set[str]] = []

# planner's layers, lowest first: a module's layer is its first package under planner/ (or
# its own name for the base modules)
LAYERS = (("characters", "errors", "solvers"), ("centroidal",), ("wholebody",), ("game",), ("bench", "cli"))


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
    is_package = path.name == "__init__.py"
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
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


def test_the_graph_sees_imports_inside_functions(graph):
    # planner.game.scripted imports server.client inside a function only
    assert "server.client" in graph["planner.game.scripted"]
    # and `from planner import x` (inside play_turn) is the module planner.x
    assert "planner.game.turn" in graph["planner.game.engine"]


def test_planner_does_not_import_server(graph):
    new = server_imports(graph) - ALLOWED_SERVER_IMPORTS
    assert not new, ("planner/ must not import server/ (the planner has no HTTP): "
                     + ", ".join(f"{m} imports {t}" for m, t in sorted(new)))


def test_no_import_cycle_in_planner(graph):
    new = [c for c in cycles(graph) if c not in ALLOWED_CYCLES]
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


def test_the_allowed_exceptions_still_exist(graph):
    """When the redesign removes one, delete its entry above: the lists only shrink."""
    gone = ALLOWED_SERVER_IMPORTS - server_imports(graph)
    assert not gone, f"no longer imported, remove from ALLOWED_SERVER_IMPORTS: {sorted(gone)}"
    found = cycles(graph)
    stale = [c for c in ALLOWED_CYCLES if c not in found]
    assert not stale, f"no longer a cycle, remove from ALLOWED_CYCLES: {stale}"


def test_cycles_finds_a_cycle_and_only_cycles():
    g = {"planner.a": {"planner.b"}, "planner.b": {"planner.c"}, "planner.c": {"planner.a"},
         "planner.d": {"planner.a"}, "planner.e": set()}
    assert cycles(g) == [{"planner.a", "planner.b", "planner.c"}]
    assert cycles({"planner.a": {"planner.b"}, "planner.b": set()}) == []
