"""The planner's kernels compiled when the wheel is built, so that a first flight does not
wait for numba (the build side; `kernel_cache.seed` is the start-up side).

Building the wheel (``pip install .``, ``pip wheel .``) runs `ship` on the built package
(setup.py's build_py): every kernel compiles (``vosc compile``'s work, ~1 min on two x86
cores) into a temporary cache, whose files go to ``PACKAGE_DIR/_kernels/<cache key>/``
with ``target.json`` (`kernel_cache.target`: the numba, numpy and Python versions and
numba's code-generation target they were compiled for). The wheel is then tagged for this
platform. ``VOSC_BUILD_KERNELS=0`` builds the pure wheel without them (docker/install.sh
does: the image compiles on its target instead); editable installs never carry them.

At start-up `kernel_cache.configure` copies them into the per-user cache when it is
cold, and only if this process would have compiled the same code: same cache key
(package version, kernel sources, numba version), same numpy and Python, same target.
Anywhere else nothing is copied and the first run compiles, as without them.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

from vosc_mission import kernel_cache

# compile_all's child: one step group compiled into $VOSC_CACHE_DIR without the CLI (the
# build environment has numpy and numba only)
STEP_CHILD = ("-c", "import sys; from vosc_mission import kernel_cache as k; k.configure(); "
              "k.compile_steps(sys.argv[-1])")


def ship(package_dir: Path) -> Path:
    """Compile every kernel and store the cache files in package_dir/_kernels/<key>/ with
    target.json; the directory written. Run with package_dir's parent first on sys.path
    (the package as built), so the key and the sources are the wheel's own."""
    with tempfile.TemporaryDirectory(prefix="vosc-kernels-") as tmp:
        setting = kernel_cache.configure({kernel_cache.ENV_VAR: tmp})  # compile_all hands
        # the same directory to its child
        if not setting.active or setting.path is None:
            raise RuntimeError(f"cannot cache the kernels: {setting.reason}")
        kernel_cache.compile_all(setting, child=STEP_CHILD)
        if not kernel_cache.is_warm(setting.path):
            raise RuntimeError(f"the kernels did not all reach the cache in {setting.path}")
        out = kernel_cache.shipped_dir(setting.path.name, package_dir / "_kernels")
        shutil.rmtree(out, ignore_errors=True)
        shutil.copytree(setting.path, out)
    (out / kernel_cache.TARGET_FILE).write_text(json.dumps(kernel_cache.target(), indent=1)
                                                + "\n")
    return out


def size_mib(directory: Path) -> float:
    """MiB of the files under directory."""
    return sum(p.stat().st_size for p in directory.rglob("*") if p.is_file()) / 2**20
