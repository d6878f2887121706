"""The code's shape, enforced: no import cycle between modules of ``fscuc/`` and
``plugins/``, no private name (``_x``) used outside the module that defines it, no function
longer than 100 lines.  Imports inside functions count: a lazy import that closes a circle is
still a circle for the reader."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 100


def _files() -> list[Path]:
    out = []
    for top in ("fscuc", "plugins"):
        for p in sorted((ROOT / top).rglob("*.py")):
            if "tests" not in p.relative_to(ROOT).parts:
                out.append(p)
    return out


def _module(p: Path) -> str:
    parts = list(p.relative_to(ROOT).with_suffix("").parts)
    if parts[0] == "plugins":
        parts = parts[1:]  # plugins/<pkg>/… import as <pkg>.…
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _scan():
    mods = {_module(p): p for p in _files()}
    graph: dict[str, set[str]] = {m: set() for m in mods}
    private: list[str] = []
    long: list[str] = []
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(), str(path))
        pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        alias: dict[str, str] = {}
        where = f"{path.relative_to(ROOT)}"
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name in mods:
                        graph[mod].add(a.name)
                        if a.asname:
                            alias[a.asname] = a.name
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    head = pkg.split(".")
                    if node.level > 1:
                        head = head[: -(node.level - 1)]
                    base = ".".join(head + ([node.module] if node.module else []))
                for a in node.names:
                    full = f"{base}.{a.name}"
                    if full in mods:
                        graph[mod].add(full)
                        alias[a.asname or a.name] = full
                    elif base in mods:
                        graph[mod].add(base)
                        if a.name.startswith("_") and not a.name.startswith("__"):
                            private.append(f"{where}:{node.lineno} imports {base}.{a.name}")
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_LINES:
                    long.append(f"{where}:{node.lineno} {node.name} has {n} lines")
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in alias and node.attr.startswith("_")
                    and not node.attr.startswith("__")):
                private.append(f"{where}:{node.lineno} uses {alias[node.value.id]}.{node.attr}")
        graph[mod].discard(mod)
    return graph, private, long


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_scan_sees_the_code():
    graph, _, _ = _scan()
    assert "fscuc.runner" in graph and "fscuc_mip.plugin" in graph
    assert "fscuc.store.records" in graph["fscuc.runner"] or any(
        d.startswith("fscuc.store") for d in graph["fscuc.runner"])


def test_no_import_cycles():
    graph, _, _ = _scan()
    assert _cycles(graph) == []


def test_cycle_detection_works():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_private_names_across_modules():
    _, private, _ = _scan()
    assert private == []


def test_no_function_over_100_lines():
    _, _, long = _scan()
    assert long == []
