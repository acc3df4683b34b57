"""Where the planner's compiled kernels are cached: a per-user directory, never the package.

Root, first that applies: ``$VOSC_CACHE_DIR``; ``$NUMBA_CACHE_DIR/vosc-mission``;
``$XDG_CACHE_HOME/vosc-mission/numba`` or ``~/.cache/vosc-mission/numba`` (macOS
``~/Library/Caches``, Windows ``%LOCALAPPDATA%``). Inside it one directory per key,
``<version>-<hash of the kernel sources>``: any edit of a ``core/*_kernel.py`` file
(or of the decorator module) starts a new, empty cache. A root that cannot be written
leaves the kernels compiling in memory at every start; nothing else changes.

`configure` hands the directory to `core.kernel_jit` (call it before the first
compile: the command line does, at start-up); the other functions are for the command
layer (`vosc compile`, `vosc fly-mission`), which prints.
"""

from __future__ import annotations

import hashlib
import os
import re
import sys
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import vosc_mission
from vosc_mission.core import kernel_jit

ENV_VAR = "VOSC_CACHE_DIR"
CORE_DIR = Path(os.path.abspath(kernel_jit.__file__)).parent  # as numba names it
_KEY = re.compile(r"^[0-9][0-9A-Za-z.+!-]*-[0-9a-f]{12}$")


@dataclass(frozen=True)
class CacheSetting:
    """The kernel cache of this process: its directory and whether numba may use it."""

    path: Path | None  # <root>/<key>; None when no root could be named
    active: bool  # False: kernels compile in memory at every start
    reason: str = ""  # why not active (one line)


def kernel_sources(core_dir: Path = CORE_DIR) -> list[Path]:
    """The files whose text decides the compiled code: every ``*_kernel.py`` module and
    the decorator module."""
    return sorted([*core_dir.glob("*_kernel.py"), core_dir / "kernel_jit.py"])


def cache_key(sources: list[Path] | None = None, version: str = vosc_mission.__version__) -> str:
    """``<version>-<12 hex digits>``: sha256 of the kernel sources' names and bytes."""
    digest = hashlib.sha256()
    for path in kernel_sources() if sources is None else sources:
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return f"{version}-{digest.hexdigest()[:12]}"


def cache_root(env: Mapping[str, str] | None = None, home: Path | None = None,
               platform: str = sys.platform) -> Path | None:
    """The per-user root of vosc-mission's kernel caches (module docstring), or None."""
    env = os.environ if env is None else env
    if env.get(ENV_VAR):
        return Path(env[ENV_VAR]).expanduser()
    if env.get("NUMBA_CACHE_DIR"):
        return Path(env["NUMBA_CACHE_DIR"]).expanduser() / "vosc-mission"
    try:
        home = Path.home() if home is None else home
    except RuntimeError:  # no HOME and no passwd entry
        home = None
    if platform == "win32" and env.get("LOCALAPPDATA"):
        base: Path | None = Path(env["LOCALAPPDATA"])
    elif platform == "darwin" and home is not None:
        base = home / "Library" / "Caches"
    elif env.get("XDG_CACHE_HOME", "").startswith("/"):
        base = Path(env["XDG_CACHE_HOME"])
    else:
        base = None if home is None else home / ".cache"
    return None if base is None else base / "vosc-mission" / "numba"


def cache_dir(env: Mapping[str, str] | None = None) -> Path | None:
    """This version's and these sources' cache directory, ``<root>/<key>``."""
    root = cache_root(env)
    return None if root is None else root / cache_key()


def _writable(path: Path) -> str:
    """'' if path is (made) a writable directory, else why not."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        return f"{path} is not writable ({exc.strerror or exc})"
    return ""


_SETTING: list[CacheSetting] = []


def configure(env: Mapping[str, str] | None = None) -> CacheSetting:
    """Choose the cache directory and hand it to the kernels (once per process; later
    calls return the first setting)."""
    if _SETTING:
        return _SETTING[0]
    path = cache_dir(env)
    if path is None:
        setting = CacheSetting(None, False, f"no home directory: set {ENV_VAR}")
    elif why := _writable(path):
        setting = CacheSetting(path, False, why)
    elif not kernel_jit.cache_to(str(path)):
        setting = CacheSetting(path, False, f"numba cannot cache in {path}")
    else:
        setting = CacheSetting(path, True)
    _SETTING.append(setting)
    return setting


def is_warm(path: Path | None, core_dir: Path = CORE_DIR) -> bool:
    """Whether path holds numba index files for every kernel module of this install
    (numba keeps one sub-directory per source directory)."""
    if path is None:
        return False
    digest = hashlib.sha1(str(core_dir).encode()).hexdigest()  # numba's own sub-path rule
    sub = path / f"{core_dir.name}_{digest}"
    modules = [p.stem for p in core_dir.glob("*_kernel.py")]
    return bool(modules) and all(any(sub.glob(f"{m}.*.nbi")) for m in modules)


def clean(env: Mapping[str, str] | None = None) -> list[Path]:
    """Delete every kernel cache under the root (all versions and keys); the removed
    directories that held anything. Only ``<version>-<hash>`` directories are touched."""
    import shutil

    root = cache_root(env)
    if root is None or not root.is_dir():
        return []
    gone = []
    for p in sorted(root.iterdir()):
        if p.is_dir() and _KEY.match(p.name):
            if any(p.iterdir()):
                gone.append(p)
            shutil.rmtree(p)
    return gone


def compile_notice(setting: CacheSetting) -> str:
    """One line for the command layer: what warming the kernels is about to do."""
    if not setting.active:
        return (f"compiling the planner's kernels in memory (~50 s, again at every start: "
                f"{setting.reason}; set {ENV_VAR} to a writable directory)...")
    if is_warm(setting.path):
        return f"loading cached kernels from {setting.path}..."
    return ("compiling the planner's kernels (first run on this machine, ~50 s; "
            f"cached in {setting.path})...")
