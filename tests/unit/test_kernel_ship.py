"""The kernels a wheel carries (built by vosc_mission.kernel_ship) reach the per-user cache
only where they were compiled for this process, and never over a warm cache
(kernel_cache.seed); the build side is tested by tests/test_packaging.py (slow)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from vosc_mission import kernel_cache


def _shipped(root: Path, key: str, target: object) -> Path:
    """A wheel's _kernels/<key>: an index and a data file per kernel module, target.json."""
    src = kernel_cache.shipped_dir(key, root) / kernel_cache.CORE_DIR.name
    src.mkdir(parents=True)
    for module in [p.stem for p in kernel_cache.CORE_DIR.glob("*_kernel.py")]:
        (src / f"{module}.f-1.py311.nbi").write_bytes(b"index " + module.encode())
        (src / f"{module}.f-1.py311.0.nbc").write_bytes(b"data " + module.encode())
    (src / f"{kernel_cache.TOP_KERNEL}-9.py311.nbi").write_bytes(b"top")
    (src.parent / kernel_cache.TARGET_FILE).write_text(json.dumps(target))
    return src


def test_a_cold_cache_is_seeded_from_the_wheel_compiled_for_this_target(tmp_path: Path) -> None:
    key = kernel_cache.cache_key()
    src = _shipped(tmp_path / "wheel", key, kernel_cache.target())
    cache = tmp_path / "user" / key
    cache.mkdir(parents=True)
    assert not kernel_cache.is_warm(cache)
    assert kernel_cache.seed(cache, tmp_path / "wheel")
    assert kernel_cache.is_warm(cache)
    copied = sorted(p.name for p in (cache / src.name).iterdir())
    assert copied == sorted(p.name for p in src.iterdir())  # no temporary file left
    for p in src.iterdir():
        assert (cache / src.name / p.name).read_bytes() == p.read_bytes()
    assert not kernel_cache.seed(cache, tmp_path / "wheel")  # warm: nothing copied again


def test_kernels_for_another_target_or_key_are_never_copied(tmp_path: Path) -> None:
    key = kernel_cache.cache_key()
    cache = tmp_path / "user" / key
    cache.mkdir(parents=True)
    for other in (dict(kernel_cache.target(), target=["aarch64-unknown-linux-gnu", "cortex-a72", ""]),
                  dict(kernel_cache.target(), numpy="1.0")):
        shutil.rmtree(tmp_path / "wheel", ignore_errors=True)
        _shipped(tmp_path / "wheel", key, other)
        assert not kernel_cache.seed(cache, tmp_path / "wheel")
        assert list(cache.iterdir()) == []
    elsewhere = tmp_path / "user" / "0.0.1-0123456789ab"  # a key the wheel has nothing for
    elsewhere.mkdir()
    assert not kernel_cache.seed(elsewhere, tmp_path / "wheel")
    (kernel_cache.shipped_dir(key, tmp_path / "wheel") / kernel_cache.TARGET_FILE).write_text("{")
    assert not kernel_cache.seed(cache, tmp_path / "wheel")  # unreadable target: ignored


def test_this_target_names_numba_numpy_python_and_the_cpu() -> None:
    import numpy as np

    t = kernel_cache.target()
    assert t["numba"] == kernel_cache.numba_version()
    assert np.__version__.startswith(t["numpy"] + ".")
    assert isinstance(t["target"], list) and len(t["target"]) == 3
    assert json.loads(json.dumps(t)) == t  # what target.json holds compares equal
