"""Where the planner's compiled kernels are cached: a per-user directory, never the package.

Root, first that applies: ``$VOSC_CACHE_DIR``; ``$NUMBA_CACHE_DIR/vosc-mission``;
``$XDG_CACHE_HOME/vosc-mission/numba`` or ``~/.cache/vosc-mission/numba`` (macOS
``~/Library/Caches``, Windows ``%LOCALAPPDATA%``). Inside it one directory per key,
``<version>-<hash of the kernel sources and the numba version>``: any edit of a
``core/*_kernel.py`` file (or of the decorator module) starts a new, empty cache. A root
that cannot be written leaves the kernels compiling in memory at every start; nothing
else changes.

`configure` hands the directory to `core.kernel_jit` (call it before the first
compile: the command line does, at start-up) and, when it is cold, fills it from the
kernels the wheel carries, where they were compiled for this machine (`seed`; the build
side is `kernel_ship`). The other functions are for the command layer (`vosc compile`,
`vosc fly-mission`), which prints. `KernelBuild` compiles into the cache in a child
process (`vosc compile`): the first flight on a machine connects meanwhile, and arms once
the kernels are loaded.
"""

from __future__ import annotations

import asyncio
import hashlib
import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import vosc_mission
from vosc_mission.core import kernel_jit

ENV_VAR = "VOSC_CACHE_DIR"
CORE_DIR = Path(os.path.abspath(kernel_jit.__file__)).parent  # as numba names it
TOP_KERNEL = "vosc_kernel.decide_kernel"  # numba's index file name of the planner step
_KEY = re.compile(r"^[0-9][0-9A-Za-z.+!-]*-[0-9a-f]{12}$")


@dataclass(frozen=True)
class CacheSetting:
    """The kernel cache of this process: its directory and whether numba may use it."""

    path: Path | None  # <root>/<key>; None when no root could be named
    active: bool  # False: kernels compile in memory at every start
    reason: str = ""  # why not active (one line)
    shipped: bool = False  # filled from the kernels compiled when the wheel was built


def kernel_sources(core_dir: Path = CORE_DIR) -> list[Path]:
    """The files whose text decides the compiled code: every ``*_kernel.py`` module and
    the decorator module."""
    return sorted([*core_dir.glob("*_kernel.py"), core_dir / "kernel_jit.py"])


def numba_version() -> str:
    """The installed numba's version, read without importing numba ('' if absent)."""
    from importlib import metadata

    try:
        return metadata.version("numba")
    except metadata.PackageNotFoundError:
        return ""


def cache_key(sources: list[Path] | None = None, version: str = vosc_mission.__version__,
              numba: str | None = None) -> str:
    """``<version>-<12 hex digits>``: sha256 of the kernel sources' names and bytes and of
    the numba version (two environments with different numba never share a directory)."""
    digest = hashlib.sha256(f"numba {numba_version() if numba is None else numba}\0".encode())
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
    elif not kernel_jit.cache_to(str(path), _locator()):
        setting = CacheSetting(path, False, f"numba cannot cache in {path}")
    else:
        setting = CacheSetting(path, True, shipped=seed(path))
    _SETTING.append(setting)
    return setting


def _locator() -> type:
    """The numba cache locator of the kernels (kernel_locator: independent of where the
    package is installed)."""
    from vosc_mission.kernel_locator import PortableLocator

    return PortableLocator


# ---- the kernels a wheel carries (built by kernel_ship) ---------------------------------

SHIPPED = Path(os.path.abspath(vosc_mission.__file__)).parent / "_kernels"
TARGET_FILE = "target.json"


def target() -> dict[str, object]:
    """What compiled code depends on here: numba's version, numpy's (major.minor: numba's
    cache does not check it), Python's, numba's target (triple, CPU name, CPU features)."""
    import numba
    import numpy
    from numba.core.registry import cpu_target

    magic = cpu_target.target_context.codegen().magic_tuple()
    return {"numba": numba.__version__, "numpy": ".".join(numpy.__version__.split(".")[:2]),
            "python": f"{sys.version_info[0]}.{sys.version_info[1]}"
            f"{getattr(sys, 'abiflags', '')}", "target": [str(x) for x in magic]}


def shipped_dir(key: str, root: Path = SHIPPED) -> Path:
    """Where a wheel keeps the kernels of cache key `key`."""
    return root / key


def seed(path: Path, root: Path = SHIPPED) -> bool:
    """Copy the kernels the wheel carries for path's key into path (a per-user cache
    directory, `cache_dir`) if path is cold and they were compiled for this process's
    target; True if copied. Data files first, index files last, each written under a
    temporary name and renamed: a process starting beside this one sees an index only
    with its data."""
    import json
    import shutil

    src = shipped_dir(path.name, root)
    if not (src / TARGET_FILE).is_file() or is_warm(path):
        return False
    try:
        if json.loads((src / TARGET_FILE).read_text()) != target():
            return False
    except (OSError, ValueError):
        return False
    files = sorted((p for p in src.rglob("*") if p.is_file() and p.name != TARGET_FILE),
                   key=lambda p: (p.suffix == ".nbi", str(p)))
    try:
        for f in files:
            dest = path / f.relative_to(src)
            dest.parent.mkdir(parents=True, exist_ok=True)
            tmp = dest.with_name(f".{dest.name}.{os.getpid()}.tmp")
            shutil.copyfile(f, tmp)
            os.replace(tmp, dest)
    except OSError:
        return False  # what was copied stays valid; the rest compiles
    return is_warm(path)


def is_warm(path: Path | None, core_dir: Path = CORE_DIR) -> bool:
    """Whether path holds numba index files for every kernel module of this install
    (one sub-directory per source directory, named after it) and for the planner step, which
    compiles last (a compile stopped after the step kernels leaves it out)."""
    if path is None:
        return False
    sub = path / core_dir.name  # core.kernel_locator's sub-path rule
    modules = [p.stem for p in core_dir.glob("*_kernel.py")]
    return (bool(modules) and all(any(sub.glob(f"{m}.*.nbi")) for m in modules)
            and any(sub.glob(f"{TOP_KERNEL}-*.nbi")))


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
    if setting.shipped:
        return f"loading the kernels compiled at install time (copied to {setting.path})..."
    if is_warm(setting.path):
        return f"loading cached kernels from {setting.path}..."
    return ("compiling the planner's kernels (first run on this machine, ~50 s; "
            f"cached in {setting.path})...")


# The kernels called only from other kernels, in two groups compiled at the same time on
# two cores (`compile_all`): the steps of the search (collision tests, candidates) in a
# child process, the cone steps here; the decision kernels that call them come after,
# from the cache. Argument types as the calling kernels pass them (C-contiguous float64 and
# int64 arrays, int64, float64, bool); a kernel whose types change only loses the head start.
STEP_GROUPS = ("search", "cones")


def _step_signatures(group: str) -> list[tuple[Any, tuple]]:
    """(kernel, argument types) of one group of STEP_GROUPS."""
    import numpy as np
    from numba import typeof, types

    from vosc_mission.core import candidates_kernel as ck
    from vosc_mission.core import collision_kernel as xk
    from vosc_mission.core import cones_kernel as nk
    from vosc_mission.core import vosc_kernel as vk
    from vosc_mission.core.vosc_params_kernel import Motion, search_params

    f, i, b = types.float64, types.int64, types.boolean
    vec, mat, ind, flag = f[::1], f[:, ::1], i[::1], b[::1]
    prm = typeof(search_params(max_speed=1.0, horizon=1.0, pad=0.0, buffer=0.0, push_gain=0.0,
                               spare=0.0, commit=0.0, latency=0.0, max_accel=1.0))
    mo = typeof(Motion(True, np.zeros(3), 0.0))
    rows, vals = np.zeros(1, np.int64), np.zeros(1)
    order = typeof(xk.ConeOrder(rows, rows, rows, vals, vals, vals))
    if group == "search":
        return [(xk.cone_order, (mat, prm, mo)), (xk.scan, (mat, prm, mo, vec)),
                (xk.hit_matrix, (mat, prm, mo, mat)), (xk.free_of, (mat, prm, mo, mat, ind)),
                (xk.exact_ttc, (mat, prm, mo, mat, i, order)),
                (xk.least_bad, (mat, prm, mo, mat, vec, order, i)),
                (ck.sample_grid, (mat, ind, i, f)), (ck.dodges, (mat, i, f)),
                (ck.cheapest_free, (mat, flag, vec, f, prm, mo)), (ck.nearest_rows, (mat, vec, i)),
                (ck.refine, (mat, prm, mo, order, mat, i, i, f, i, vec, f, f, vec))]
    return [(nk.tangent_basis_k, (mat, mat)),
            (nk.relative_cones_k, (vec, vec, mat, mat, vec, f[:, :, ::1], b, f, f, f, f, b)),
            (nk.pack_cones, (ind, mat, vec, mat, vec, mat, vec, prm, mo)),
            (nk.set_desired, (mat, vec)), (vk.escape_velocity, (mat, vec, vec, flag, f)),
            (vk.push_out, (vec, mat, mat, vec, vec, flag, f, f, f)),
            (vk.clearly_free, (vec, mat, vec, vec, mat, vec, b, f, f)), (vk.clip_norm, (vec, f)),
            (ck.cap_candidates, (mat, ind, f))]


def compile_steps(group: str) -> None:
    """Compile (or load) one group of STEP_GROUPS."""
    for disp, args in _step_signatures(group):
        disp.compile(args)


def compile_all(setting: CacheSetting, cores: int | None = None,
                child: tuple[str, ...] = ("-m", "vosc_mission.cli", "compile")) -> None:
    """Ready every kernel (core.vosc.warm_up). A cold cache on two cores or more: the search
    steps compile in a child process (`python CHILD --steps search`: `vosc compile` by
    default) while this process compiles the tracking kernels and the cone steps; then the
    decision kernels."""
    from vosc_mission.core.vosc import warm_up

    if cores is None:
        cores = os.cpu_count() or 1
    if cores < 2 or not setting.active or setting.path is None or is_warm(setting.path):
        warm_up()
        return
    env = {**os.environ, ENV_VAR: str(setting.path.parent)}
    proc = subprocess.Popen([sys.executable, *child, "--steps", "search"],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=env)
    try:
        warm_up("tracking")
        compile_steps("cones")
    finally:
        proc.wait()  # what it did not cache compiles below
    warm_up()


def build_notice(setting: CacheSetting) -> str:
    """One line for the command layer: the kernels compile while the flight gets ready."""
    return ("compiling the planner's kernels in the background (first run on this machine, "
            f"~50 s of one x86 core; cached in {setting.path}) while it connects; the "
            "vehicle arms once they are loaded")


class KernelBuild:
    """The planner's kernels compiling into the on-disk cache in a child process (`vosc
    compile`, the cache directory handed down in ``$VOSC_CACHE_DIR``), while this process
    goes on; once it exited, `load` loads them here."""

    def __init__(self, proc: subprocess.Popen, output: Any) -> None:
        self.proc = proc
        self.output = output  # the child's stdout and stderr (a temporary file)
        self.started = time.monotonic()
        self.finished: float | None = None  # monotonic s when the child was seen to exit

    @classmethod
    def start(cls, setting: CacheSetting) -> KernelBuild:
        """Start compiling into setting's directory (an active setting: `configure()`)."""
        assert setting.active and setting.path is not None
        output = tempfile.TemporaryFile("w+")
        env = {**os.environ, ENV_VAR: str(setting.path.parent)}
        proc = subprocess.Popen([sys.executable, "-m", "vosc_mission.cli", "compile"],
                                stdin=subprocess.DEVNULL, stdout=output,
                                stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)  # its own group: `stop` ends both

        return cls(proc, output)

    def done(self) -> bool:
        """Whether the child has exited."""
        if self.finished is None and self.proc.poll() is not None:
            self.finished = time.monotonic()
        return self.finished is not None

    def seconds(self) -> float:
        """s the child has run (until it exited)."""
        return (self.finished if self.done() else time.monotonic()) - self.started

    def failure(self) -> str:
        """'' if the child compiled every kernel, else its exit status and last output line."""
        if not self.done() or self.proc.returncode == 0:
            return ""
        self.output.seek(0)
        lines = [ln.strip() for ln in self.output.read().splitlines() if ln.strip()]
        return f"exit {self.proc.returncode}" + (f": {lines[-1]}" if lines else "")

    async def load(self) -> None:
        """Load the kernels in this process once the child exited, in a worker thread
        (the event loop goes on). A kernel the child did not cache compiles here."""
        from vosc_mission.core.vosc import warm_up

        await asyncio.to_thread(warm_up)

    def stop(self) -> None:
        """End the child if it still runs (the flight ended first) and free its output."""
        if not self.done():
            import signal

            try:  # the child and the one it started for the search steps (compile_all)
                os.killpg(self.proc.pid, signal.SIGTERM)
            except (AttributeError, ProcessLookupError):
                self.proc.terminate()
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.output.close()
