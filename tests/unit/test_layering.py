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
            assert rel.startswith("vehicle/mavsdk_"), rel
        if "pymavlink" in text and ("import pymavlink" in text or "from pymavlink" in text):
            assert rel.startswith("vehicle/mock/"), rel
