"""The import direction holds: the core is pure (stdlib, numpy, scipy only)."""

from __future__ import annotations

import pkgutil
import subprocess
import sys

import vosc_mission.core as core

FORBIDDEN = ("mavsdk", "pymavlink", "yaml", "typer", "matplotlib", "asyncio")
# What core modules may import themselves: pure computation only (no clocks, sockets, files).
# filterpy (pure numpy Kalman filtering, no I/O) and numba (the compiler of the VOSC search
# kernel, core/vosc_kernel.py) are the additions to numpy/scipy.
CORE_ALLOWED = {
    "__future__", "dataclasses", "typing", "math", "statistics", "collections", "functools",
    "itertools", "enum", "abc", "bisect", "heapq", "operator", "warnings",
    "numpy", "scipy", "filterpy", "numba", "vosc_mission",
}


def test_core_imports_no_io_or_higher_layer() -> None:
    modules = [f"vosc_mission.core.{m.name}" for m in pkgutil.iter_modules(core.__path__)]
    assert modules, "no core modules found"
    code = (
        "import sys, importlib\n"
        # numba's own start-up reads its optional YAML config: what numba loads by itself
        # is not ours; everything the core adds on top of it is checked
        "import numba\n"
        "own = set(sys.modules)\n"
        f"for m in {modules!r}: importlib.import_module(m)\n"
        f"bad = [n for n in {FORBIDDEN!r} if n in sys.modules and n not in own]\n"
        "higher = [n for n in sys.modules if n.startswith('vosc_mission.') and not n.startswith('vosc_mission.core') ]\n"
        "print(bad, higher)\n"
        "sys.exit(1 if bad or higher else 0)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_core_sources_import_only_pure_modules() -> None:
    import ast
    import pathlib

    for path in pathlib.Path(core.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                top = name.split(".")[0]
                assert top in CORE_ALLOWED, f"{path.name} imports {name}"
                if top == "vosc_mission":
                    assert name.startswith("vosc_mission.core"), f"{path.name} imports {name}"


def test_mavsdk_only_in_adapter_and_pymavlink_only_in_mock() -> None:
    import pathlib

    root = pathlib.Path(core.__file__).resolve().parents[1]
    for path in root.rglob("*.py"):
        rel = path.relative_to(root).as_posix()
        text = path.read_text()
        if "import mavsdk" in text or "from mavsdk" in text:
            assert rel == "vehicle/mavsdk_link.py", rel
        if "pymavlink" in text and ("import pymavlink" in text or "from pymavlink" in text):
            assert rel.startswith("vehicle/mock/"), rel


def _package_root():
    import pathlib

    return pathlib.Path(core.__file__).resolve().parents[1]


def _is_command_layer(rel: str) -> bool:
    return rel == "cli.py" or rel.startswith("commands/") or rel.endswith("__main__.py")


def _terminal_writes(tree) -> list[str]:
    """print(...), typer/click.echo(...), sys.stdout / sys.stderr in one module's AST."""
    import ast

    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print":
            found.append(f"line {node.lineno}: print")
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
            if node.value.id == "sys" and node.attr in ("stdout", "stderr", "__stdout__", "__stderr__"):
                found.append(f"line {node.lineno}: sys.{node.attr}")
            elif node.value.id in ("typer", "click") and node.attr in ("echo", "secho"):
                found.append(f"line {node.lineno}: {node.value.id}.{node.attr}")
    return found


def test_only_the_command_layer_writes_to_the_terminal() -> None:
    import ast

    root = _package_root()
    offenders = {}
    for path in root.rglob("*.py"):
        rel = path.relative_to(root).as_posix()
        if not _is_command_layer(rel):
            found = _terminal_writes(ast.parse(path.read_text()))
            if found:
                offenders[rel] = found
    assert not offenders, offenders


def test_the_terminal_check_sees_each_kind_of_write() -> None:
    import ast

    code = "import sys, typer\nprint(1)\nsys.stderr.write('x')\ntyper.echo('y')\nlog.info('z')\n"
    assert len(_terminal_writes(ast.parse(code))) == 3


def _import_graph() -> dict[str, set[str]]:
    """module -> the vosc_mission modules it imports (anywhere in it, functions included,
    TYPE_CHECKING blocks excluded)."""
    import ast

    root = _package_root()
    names = {}
    for path in root.rglob("*.py"):
        rel = path.relative_to(root.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts.pop()
        names[".".join(parts)] = path
    graph: dict[str, set[str]] = {}
    for mod, path in names.items():
        tree = ast.parse(path.read_text())
        skip = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
                and "TYPE_CHECKING" in ast.unparse(node.test) for n in ast.walk(node)}
        deps = set()
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            for t in targets:
                if t in names and t != mod:
                    deps.add(t)
        graph[mod] = deps
    return graph


def test_no_module_imports_itself_back() -> None:
    """No import cycle between vosc_mission modules, not even through a function-level
    import (a package's __init__ and its own modules excepted)."""
    graph = _import_graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    cycles = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    assert [c for c in cycles if c not in KNOWN_CYCLES] == [], cycles


KNOWN_CYCLES: list[list[str]] = []  # none
