"""numba's cache locator for the planner's kernels: the cache files do not depend on where
the package is installed, so kernels compiled when the wheel is built (`kernel_ship`)
are the same files a later start finds in its per-user cache.

numba's own user-directory locator names the sub-directory after a hash of the sources'
absolute directory (a wheel built in ``build/lib`` and installed in ``site-packages``
would never meet), and older numba versions stamp a source by its modification time
(pip writes every file anew). Here the sub-directory is the sources' directory name
(``core``) and the stamp is a hash of the source file's bytes. The directory around it
(`kernel_cache.cache_dir`) is already keyed by the package version, the kernel sources'
hash and the numba version, so nothing else can share it. `kernel_cache.configure` hands
it to `core.kernel_jit.cache_to`; imported only then (it imports numba).
"""

from __future__ import annotations

import functools
import hashlib
import os

from numba.core.caching import _CacheLocator, _SourceFileBackedLocatorMixin


@functools.lru_cache(maxsize=64)
def _source_hash(path: str, mtime: float, size: int) -> bytes:
    """sha256 of a source file's bytes (memoised per path, modification time and size)."""
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).digest()


class PortableLocator(_SourceFileBackedLocatorMixin, _CacheLocator):
    """Caches a kernel in ``<numba.config.CACHE_DIR>/<name of its source directory>``,
    stamped by its source's bytes."""

    def __init__(self, py_func, py_file: str) -> None:
        from numba.core import config

        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = os.path.join(config.CACHE_DIR, self.get_suitable_cache_subpath(py_file))

    def get_cache_path(self) -> str:
        return self._cache_path

    def get_source_stamp(self) -> bytes:
        st = os.stat(self._py_file)
        return _source_hash(self._py_file, st.st_mtime, st.st_size)

    @classmethod
    def get_suitable_cache_subpath(cls, py_file: str) -> str:
        return os.path.basename(os.path.dirname(os.path.abspath(py_file)))

    @classmethod
    def from_function(cls, py_func, py_file: str):
        from numba.core import config

        if not config.CACHE_DIR:
            return None
        return super().from_function(py_func, py_file)
