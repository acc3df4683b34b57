"""The planner's kernels compiled when the wheel is built, and copied into the per-user
cache on the first start, so that a first flight does not wait for numba.

    python -m vosc_mission.kernel_ship PACKAGE_DIR   # the build hook (setup.py) runs this

Building the wheel (``pip install .``, ``pip wheel .``) runs `ship` on the built package:
every kernel compiles (``vosc compile``'s work, ~50 s on two x86 cores) into a temporary
cache, whose files go to ``PACKAGE_DIR/_kernels/<cache key>/`` with ``target.json``: the
numba, numpy and Python versions and numba's code-generation target (triple, CPU name,
CPU features) they were compiled for. The wheel is then tagged for this platform.
``VOSC_BUILD_KERNELS=0`` builds the pure wheel without them (docker/install.sh does: the
image compiles on its target instead); editable installs never carry them.

At start-up (`kernel_cache.configure`) `seed` copies those files into the per-user cache
when it is cold, and only if this process would have compiled the same code: same cache
key (package version, kernel sources, numba version), same numpy and Python, same target. Anywhere
else nothing is copied and the first run compiles, as without them.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

from vosc_mission import kernel_cache

SHIPPED = Path(os.path.abspath(__file__)).parent / "_kernels"
TARGET_FILE = "target.json"
BUILD_ENV_VAR = "VOSC_BUILD_KERNELS"  # "0": build the wheel without compiled kernels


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
    """Where the wheel keeps the kernels of cache key `key`."""
    return root / key


def seed(path: Path, root: Path = SHIPPED) -> bool:
    """Copy the kernels the wheel carries for path's key into path (a per-user cache
    directory, `kernel_cache.cache_dir`) if path is cold and they were compiled for this
    process's target; True if copied. Data files first, index files last, each written
    under a temporary name and renamed: a process starting beside this one sees an index
    only with its data."""
    src = shipped_dir(path.name, root)
    if not (src / TARGET_FILE).is_file() or kernel_cache.is_warm(path):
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
    return kernel_cache.is_warm(path)


def ship(package_dir: Path) -> Path:
    """Compile every kernel and store the cache files in package_dir/_kernels/<key>/ with
    target.json; the directory written. Runs with package_dir's parent first on sys.path
    (the package as built), so the key and the sources are the wheel's own."""
    with tempfile.TemporaryDirectory(prefix="vosc-kernels-") as tmp:
        os.environ[kernel_cache.ENV_VAR] = tmp  # configure() and the child read it
        setting = kernel_cache.configure()
        if not setting.active or setting.path is None:
            raise RuntimeError(f"cannot cache the kernels: {setting.reason}")
        kernel_cache.compile_all(setting, child=("-m", "vosc_mission.kernel_ship"))
        if not kernel_cache.is_warm(setting.path):
            raise RuntimeError(f"the kernels did not all reach the cache in {setting.path}")
        out = shipped_dir(setting.path.name, package_dir / "_kernels")
        shutil.rmtree(out, ignore_errors=True)
        shutil.copytree(setting.path, out)
    (out / TARGET_FILE).write_text(json.dumps(target(), indent=1) + "\n")
    return out


def main(argv: list[str] | None = None) -> int:
    """``PACKAGE_DIR``: ship into it; ``--steps GROUP``: compile one step group into
    $VOSC_CACHE_DIR (compile_all's child)."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) == 2 and args[0] == "--steps" and args[1] in kernel_cache.STEP_GROUPS:
        kernel_cache.configure()
        kernel_cache.compile_steps(args[1])
        return 0
    if len(args) != 1 or args[0].startswith("-"):
        print("usage: python -m vosc_mission.kernel_ship PACKAGE_DIR | --steps "
              f"{'|'.join(kernel_cache.STEP_GROUPS)}", file=sys.stderr)
        return 2
    out = ship(Path(args[0]))
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(f"vosc-mission: planner kernels compiled into {out} ({size / 2**20:.1f} MiB)",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
