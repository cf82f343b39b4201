"""The package's import graph: no cycles, no upward imports, small files (README, "Design")."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parent.parent / "reuse_torch"

#: layers, lowest first: a module may import only from its own layer or below
LAYERS = [
    {"errors", "params", "registry", "progress", "rng", "provenance", "plugins", "resources", "color", "numba_math",
     "native", "work_queue", "kernel_cache"},
    {"camera", "sampling", "shading", "film", "metrics", "stats", "io", "yamlio"},
    {"scene"},
    {"tracer", "rtcore"},
    {"reuse"},
    {"samplers"},
    {"integrators"},
    {"external", "harness", "report_page"},
    {"cli", "__main__"},
]
#: library files allowed over MAX_LINES, with the reason in their docstring
MAX_LINES = 520


def module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports(path: Path) -> set[str]:
    """Every reuse_torch module ``path`` imports (module level and inside functions)."""
    me = module_name(path).split(".")
    package = me if path.name == "__init__.py" else me[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("reuse_torch")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("reuse_torch"):
                # "from .x import y" imports x, or only the submodule x.y when y is one
                subs = {f"{mod}.{a.name}" for a in node.names}
                known = {m for m in subs if (PKG.parent / m.replace(".", "/")).with_suffix(".py").exists()
                         or (PKG.parent / m.replace(".", "/") / "__init__.py").exists()}
                out |= known if known == subs else subs | {mod}
    return out


def graph() -> dict[str, set[str]]:
    files = {module_name(p): p for p in PKG.rglob("*.py")}
    g = {}
    for name, path in files.items():
        g[name] = {m for m in imports(path) if m in files and m != name}
    return g


def top(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def layer(module: str) -> int:
    t = top(module)
    for i, names in enumerate(LAYERS):
        if t in names:
            return i
    raise AssertionError(f"module {module} is in no layer of tests/test_architecture.py::LAYERS")


def test_no_upward_imports():
    bad = []
    for m, deps in graph().items():
        if m == "reuse_torch":
            continue
        for d in deps:
            if d != "reuse_torch" and layer(d) > layer(m):
                bad.append(f"{m} imports {d}")
    assert not bad, bad


def test_no_import_cycles():
    g = graph()
    # a package's __init__ re-exports its modules: an edge from a module to its own package's __init__ is the cycle
    state: dict[str, int] = {}
    cycles = []

    def visit(m, stack):
        state[m] = 1
        for d in sorted(g[m]):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d, stack + [d])
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m, [m])
    assert not cycles, cycles


def test_library_files_are_short_or_say_why():
    long = []
    for p in PKG.rglob("*.py"):
        n = len(p.read_text().splitlines())
        doc = ast.get_docstring(ast.parse(p.read_text())) or ""
        if n > MAX_LINES and "longer than" not in doc:
            long.append(f"{p.relative_to(PKG)}: {n} lines")
    assert not long, long
