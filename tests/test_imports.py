"""The package's layering: no module of failmem imports, directly or through others, a module that imports it
back (module-level and function-level imports alike: a lazy import hides a cycle, it does not remove it)."""

import ast
from pathlib import Path

import failmem

ROOT = Path(failmem.__file__).parent


def import_graph(root: Path) -> dict[str, set[str]]:
    """failmem module -> the failmem modules it imports anywhere in its source."""
    modules = {}
    for path in root.rglob("*.py"):
        parts = path.relative_to(root.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        modules[name] = path
    graph = {m: set() for m in modules}
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            # A package's own __init__ is imported with any of its modules: not an edge of the module's choosing.
            graph[name] |= {t for t in targets if t in modules and t != name and not name.startswith(t + ".")}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_failmem_has_no_import_cycle():
    assert cycles(import_graph(ROOT)) == []


def test_the_cycle_check_finds_a_cycle(tmp_path):
    pkg = tmp_path / "failmem"
    (pkg / "a").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a" / "__init__.py").write_text("")
    (pkg / "a" / "x.py").write_text("def f():\n    from failmem.b import g\n")
    (pkg / "b.py").write_text("from failmem.a.x import f\n")
    (pkg / "c.py").write_text("import failmem.b\n")
    assert cycles(import_graph(pkg)) == [["failmem.a.x", "failmem.b"]]


#: The layers of failmem, bottom first: a module imports only from its own unit (a package or a top-level
#: module) and the units before it. ``eval`` is what the training loop uses (the protocol, its metrics and
#: plots), ``report`` what reports on a trained run; the training loop (``failmem.train``) sits above the
#: config and the run directories it writes, below what reads a run back.
LAYERS = (
    ("failmem", "failmem.errors", "failmem.console"),
    ("failmem.envs", "failmem.memory"),
    ("failmem.agent",),
    ("failmem.trials",),
    ("failmem.models",),
    ("failmem.algos",),
    ("failmem.eval",),
    ("failmem.recovery",),
    ("failmem.config",),
    ("failmem.runs",),
    ("failmem.train",),
    ("failmem.report",),
    ("failmem.bench", "failmem.experiments"),
    ("failmem.cli",),
)


def unit_of(module: str) -> str:
    """The unit of a module: its package below failmem (failmem.eval.plots -> failmem.eval), or itself."""
    parts = module.split(".")
    return ".".join(parts[:2])


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    """'A -> B' for every import of a module B from a unit above A's (or from a unit no layer names)."""
    rank = {unit: i for i, layer in enumerate(LAYERS) for unit in layer}
    bad = []
    for module, targets in sorted(graph.items()):
        for target in sorted(targets):
            here, there = rank.get(unit_of(module)), rank.get(unit_of(target))
            if here is None or there is None or there > here or (there == here and unit_of(module) != unit_of(target)):
                bad.append(f"{module} -> {target}")
    return bad


def test_imports_point_down_the_layers():
    assert upward_imports(import_graph(ROOT)) == []


def test_the_layer_check_finds_an_import_that_runs_back_up(tmp_path):
    pkg = tmp_path / "failmem"
    for sub in ("eval", "algos"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "algos" / "ppo.py").write_text("def f():\n    from failmem.eval.plots import g\n")  # algos below eval
    (pkg / "eval" / "plots.py").write_text("from failmem.algos.ppo import f\n")
    assert upward_imports(import_graph(pkg)) == ["failmem.algos.ppo -> failmem.eval.plots"]
