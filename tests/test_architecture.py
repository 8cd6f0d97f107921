"""The package's layout holds its rules: no import cycles, and modules of a readable size.

The layers themselves (which subpackage may import which) are import-linter's
contract in ``pyproject.toml``, run by CI as ``lint-imports``. What it does not
see is checked here from the source: a cycle through a package's
``__init__`` (a submodule importing the package that imports it), and the
sizes of CONTRIBUTING.md's "Architecture".
"""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "sknhgp"

MODULE_LINES = 500
CLASS_LINES = 250  # of code: docstrings are not counted
FUNCTION_LINES = 60


def module_name(path):
    parts = ("sknhgp",) + path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imported(name, path):
    """The package's modules that ``name`` imports, at any depth of its code."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            # `from a import b` imports the module a.b if there is one, else a
            targets = [
                f"{source}.{alias.name}" if f"{source}.{alias.name}" in MODULES else source
                for alias in node.names
            ]
        else:
            continue
        found.update(t for t in targets if t in MODULES and t != name)
    return found


GRAPH = {name: imported(name, path) for name, path in MODULES.items()}


def cycles(graph):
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


def test_no_modules_import_each_other_in_a_cycle_deferred_imports_included():
    assert cycles(GRAPH) == []


def test_the_cycle_check_finds_a_deferred_import_through_a_package():
    graph = {
        "p": {"p.a"},
        "p.a": {"p.b"},
        "p.b": {"p"},  # inside a function, as a deferred import would be
        "q": set(),
    }
    assert cycles(graph) == [["p", "p.a", "p.b"]]
    source = "def f():\n    from . import systems\n"
    path = PACKAGE / "_probe_.py"
    try:
        path.write_text(source)
        assert "sknhgp.systems" in imported("sknhgp._probe_", path)
    finally:
        path.unlink()


def code_lines(node):
    """Lines of a class or function, without the docstrings in it."""
    lines = node.end_lineno - node.lineno + 1
    for inner in ast.walk(node):
        if isinstance(inner, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            doc = inner.body[0]
            if isinstance(doc, ast.Expr) and isinstance(doc.value, ast.Constant):
                if isinstance(doc.value.value, str):
                    lines -= doc.end_lineno - doc.lineno + 1
    return lines


def too_long():
    for name, path in MODULES.items():
        text = path.read_text()
        if len(text.splitlines()) > MODULE_LINES:
            yield f"{name}: {len(text.splitlines())} lines"
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ClassDef) and code_lines(node) > CLASS_LINES:
                yield f"{name}.{node.name}: {code_lines(node)} lines of code"
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                if code_lines(node) > FUNCTION_LINES:
                    yield f"{name}: {node.name}(): {code_lines(node)} lines of code"


def test_modules_classes_and_functions_stay_readable():
    assert list(too_long()) == []
