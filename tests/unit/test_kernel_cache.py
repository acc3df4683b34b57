"""The kernel cache lives outside the package, per user, keyed by the kernel sources."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import vosc_mission
import vosc_mission.core.guidance_kernel  # noqa: F401  (every kernel module decorated)
import vosc_mission.core.route_kernel  # noqa: F401
import vosc_mission.core.vosc_kernel  # noqa: F401
from vosc_mission import kernel_cache
from vosc_mission.core import kernel_jit

PACKAGE = Path(os.path.abspath(vosc_mission.__file__)).parent


def test_root_follows_the_environment_then_xdg_then_home(tmp_path: Path) -> None:
    home = tmp_path / "home"
    root = kernel_cache.cache_root
    assert root({}, home, "linux") == home / ".cache" / "vosc-mission" / "numba"
    assert root({"XDG_CACHE_HOME": "/xdg"}, home, "linux") == Path("/xdg/vosc-mission/numba")
    assert root({"XDG_CACHE_HOME": "rel"}, home, "linux") == home / ".cache/vosc-mission/numba"
    assert root({"NUMBA_CACHE_DIR": "/nb", "XDG_CACHE_HOME": "/xdg"}, home) == Path("/nb/vosc-mission")
    assert root({"VOSC_CACHE_DIR": "/v", "NUMBA_CACHE_DIR": "/nb"}, home) == Path("/v")
    assert root({}, home, "darwin") == home / "Library/Caches/vosc-mission/numba"
    assert root({"LOCALAPPDATA": "C:/L"}, home, "win32") == Path("C:/L/vosc-mission/numba")


def test_default_directory_is_outside_the_package_and_named_by_version_and_sources() -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("VOSC_CACHE_DIR", "NUMBA_CACHE_DIR")}
    path = kernel_cache.cache_dir(env)
    assert path is not None and not path.is_relative_to(PACKAGE)
    assert path.name == kernel_cache.cache_key()
    assert path.name.startswith(vosc_mission.__version__ + "-")


def test_key_covers_every_kernel_module_and_changes_with_any_of_them(tmp_path: Path) -> None:
    sources = kernel_cache.kernel_sources()
    names = {p.name for p in sources}
    assert {"vosc_kernel.py", "guidance_kernel.py", "route_kernel.py", "kernel_jit.py"} <= names
    # every compiled kernel is defined in one of the hashed files
    for disp in kernel_jit.kernels():
        assert Path(disp.py_func.__code__.co_filename).name in names, disp.py_func.__qualname__
    copies = []
    for p in sources:
        shutil.copy(p, tmp_path / p.name)
        copies.append(tmp_path / p.name)
    assert kernel_cache.cache_key(copies) == kernel_cache.cache_key()
    for copy in copies:
        text = copy.read_text()
        copy.write_text(text + "\n# edited\n")
        assert kernel_cache.cache_key(copies) != kernel_cache.cache_key(), copy.name
        copy.write_text(text)
    assert kernel_cache.cache_key(copies, version="9.9") != kernel_cache.cache_key(copies)
    assert kernel_cache.cache_key(copies, numba="0.1") != kernel_cache.cache_key(copies)


TINY = """
import numpy as np
from vosc_mission.core.kernel_jit import kernel

@kernel
def double_k(x):
    return 2.0 * x
"""

RUN_TINY = (
    "import json, sys, numpy as np\n"
    "from vosc_mission.core import kernel_jit\n"
    "from vosc_mission.kernel_locator import PortableLocator\n"
    "kernel_jit.cache_to(sys.argv[1], PortableLocator)\n"
    "sys.path.insert(0, sys.argv[2])\n"
    "import tiny_kernel\n"
    "tiny_kernel.double_k(np.ones(3))\n"
    "st = tiny_kernel.double_k.stats\n"
    "print(json.dumps([sum(st.cache_hits.values()), sum(st.cache_misses.values())]))\n"
)


def _run_tiny(cache: Path, src: Path) -> list[int]:
    proc = subprocess.run([sys.executable, "-c", RUN_TINY, str(cache), str(src)],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_cached_kernels_do_not_depend_on_where_the_sources_are_installed(tmp_path: Path) -> None:
    """What a wheel's compiled kernels need (kernel_ship): the same source bytes at another
    path, written later (another modification time), load from the same cache files."""
    built, installed = tmp_path / "build" / "core", tmp_path / "site" / "core"
    cache = tmp_path / "cache"
    for d in (built, installed, cache):
        d.mkdir(parents=True)
    (built / "tiny_kernel.py").write_text(TINY)
    assert _run_tiny(cache, built) == [0, 1]  # compiled and saved
    assert sorted(p.name for p in cache.iterdir()) == ["core"]
    (installed / "tiny_kernel.py").write_text(TINY)
    os.utime(installed / "tiny_kernel.py", (1e9, 1e9))
    assert _run_tiny(cache, installed) == [1, 0]  # loaded: nothing compiled
    (installed / "tiny_kernel.py").write_text(TINY + "# edited\n")
    assert _run_tiny(cache, installed) == [0, 1]  # other bytes: compiled again


def test_no_module_compiles_outside_the_kernel_decorator() -> None:
    for path in PACKAGE.rglob("*.py"):
        text = path.read_text()
        if path.name != "kernel_jit.py":
            assert "njit" not in text and "cache=True" not in text, path


def test_this_process_caches_every_kernel_in_the_configured_directory() -> None:
    setting = kernel_cache.configure()  # conftest configured it first: same setting
    assert setting.active, setting.reason
    assert kernel_jit.cache_dir() == str(setting.path)
    for disp in kernel_jit.kernels():
        assert Path(disp._cache.cache_path).is_relative_to(setting.path)
    assert kernel_cache.is_warm(setting.path)  # conftest's warm_up compiled or loaded them
    assert not list(PACKAGE.rglob("*.nbi")) and not list(PACKAGE.rglob("*.nbc"))


def test_unwritable_directory_compiles_in_memory_and_writes_nothing(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    code = (
        "import json, numpy as np\n"
        "from vosc_mission import kernel_cache\n"
        "s = kernel_cache.configure()\n"
        "from vosc_mission.core.route_kernel import past_blockage_k\n"
        "k = past_blockage_k(np.zeros((3, 3)), 0, 3, 1, np.ones((1, 3)) * 9, np.ones(1), 0.1, 1)\n"
        "print(json.dumps([s.active, s.reason, int(k), kernel_cache.compile_notice(s)]))\n"
    )
    env = {**os.environ, "VOSC_CACHE_DIR": str(blocker / "cache")}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    active, reason, k, notice = json.loads(proc.stdout)
    assert (active, k) == (False, -1)
    assert str(blocker / "cache") in reason and "in memory" in notice
    assert not list(PACKAGE.rglob("*.nbi"))


def test_clean_removes_only_cache_directories(tmp_path: Path) -> None:
    env = {"VOSC_CACHE_DIR": str(tmp_path)}
    (tmp_path / "0.1.0-0123456789ab" / "core_x").mkdir(parents=True)
    (tmp_path / "0.0.9-ba9876543210").mkdir()
    (tmp_path / "0.0.9-ba9876543210" / "x.nbi").write_text("")
    (tmp_path / "0.0.8-000000000000").mkdir()  # empty: removed, not counted
    (tmp_path / "notes").mkdir()
    (tmp_path / "file.txt").write_text("kept")
    gone = kernel_cache.clean(env)
    assert sorted(p.name for p in gone) == ["0.0.9-ba9876543210", "0.1.0-0123456789ab"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt", "notes"]
    assert kernel_cache.clean({"VOSC_CACHE_DIR": str(tmp_path / "none")}) == []


def test_is_warm_needs_an_index_for_every_kernel_module(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    assert not kernel_cache.is_warm(None) and not kernel_cache.is_warm(cache)
    core = tmp_path / "site" / "core"
    core.mkdir(parents=True)
    for name in ("a_kernel.py", "vosc_kernel.py"):
        (core / name).write_text("")
    sub = cache / "core"  # core.kernel_locator: named after the source directory only
    sub.mkdir(parents=True)
    (sub / "a_kernel.f-1.py311.nbi").write_text("")
    (sub / "vosc_kernel.escape_velocity-96.py311.nbi").write_text("")
    assert not kernel_cache.is_warm(cache, core)  # the steps only: stopped before the top
    (sub / "vosc_kernel.decide_kernel-519.py311.nbi").write_text("")
    assert kernel_cache.is_warm(cache, core)
    (sub / "a_kernel.f-1.py311.nbi").unlink()
    assert not kernel_cache.is_warm(cache, core)
    notice = kernel_cache.compile_notice(kernel_cache.CacheSetting(tmp_path, True))
    assert "first run on this machine" in notice


def test_compile_says_it_loads_the_cache_then_how_long_it_took() -> None:
    from typer.testing import CliRunner

    from vosc_mission.cli import app

    res = CliRunner().invoke(app, ["compile"])
    assert res.exit_code == 0, res.output
    setting = kernel_cache.configure()
    assert f"vosc: loading cached kernels from {setting.path}..." in res.stderr
    assert res.stdout.startswith("planner kernel ready in ") and str(setting.path) in res.stdout


def test_compile_clean_deletes_the_cache(tmp_path: Path) -> None:
    (tmp_path / "0.1.0-0123456789ab" / "core_x").mkdir(parents=True)
    env = {**os.environ, "VOSC_CACHE_DIR": str(tmp_path)}
    proc = subprocess.run([sys.executable, "-m", "vosc_mission.cli", "compile", "--clean"],
                          env=env, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"removed 1 kernel cache directory under {tmp_path}"
    assert list(tmp_path.iterdir()) == []
