"""The decorator of the planner's compiled kernels, and where numba caches them on disk.

`kernel` is numba's ``njit(error_model="numpy")`` (`stage`: the same, inlined into its
callers, for the named steps of a larger kernel: compiled as part of their caller, they
cost less compile time than kernels of their own) with no disk cache until `cache_to`
names a directory; from then on every kernel, decorated before or after that call, keeps
its compiled code there. numba binds a function's cache directory when caching is enabled
on it, so enabling it here at run time, from a directory handed in by the caller
(`vosc_mission.kernel_cache` chooses it), is what keeps the cache out of the installed
package: nothing is ever written next to the sources, and without a directory the kernels
still compile, in memory. Every kernel lives in a module named ``*_kernel.py`` (the cache
key hashes those files).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

_KERNELS: list[Any] = []  # every dispatcher made by `kernel`, in decoration order
_DIR: list[str] = []  # [directory] once cache_to named one
_LOCATOR: list[Any] = []  # [numba cache locator class or None], with _DIR


def kernel(fn: Callable[..., Any]) -> Any:
    """``njit(error_model="numpy")`` of fn; cached on disk once `cache_to` named a directory."""
    from numba import njit

    return _register(njit(error_model="numpy")(fn))


def stage(fn: Callable[..., Any]) -> Any:
    """A kernel inlined into its callers (numba IR inlining): a step of a larger kernel,
    named and documented on its own, that costs no compile of its own."""
    from numba import njit

    return _register(njit(error_model="numpy", inline="always")(fn))


def _register(disp: Any) -> Any:
    """Keep disp in the list (cached once a directory is named) and type its calls from
    other kernels with plain types: numba types a constant argument (``0``, ``-1``,
    ``False``) as a literal and compiled one more specialisation of the callee for each
    (six kernels twice, ~10 % of the cold compile), the same code as the plain one."""
    from numba.core import types

    template = disp.get_call_template

    def plain_call_template(args: tuple, kws: dict) -> Any:
        return template(tuple(types.unliteral(a) for a in args),
                        {k: types.unliteral(a) for k, a in kws.items()})

    disp.get_call_template = plain_call_template
    _KERNELS.append(disp)
    if _DIR:
        _enable(disp, _DIR[0])
    return disp


def cache_to(path: str, locator: type | None = None) -> bool:
    """Cache every kernel, decorated already or later, in the directory path (which must
    exist and be writable), placed by the numba cache locator class `locator` (None:
    numba's own for a user directory). False if numba could not use it for some kernel:
    those keep compiling in memory at every start."""
    _DIR[:] = [path]
    _LOCATOR[:] = [locator]
    return all([_enable(d, path) for d in _KERNELS])


def cache_dir() -> str | None:
    """The directory given to `cache_to`, or None (no disk cache)."""
    return _DIR[0] if _DIR else None


def kernels() -> tuple[Any, ...]:
    """Every kernel dispatcher decorated so far."""
    return tuple(_KERNELS)


def _enable(disp: Any, path: str) -> bool:
    """Turn on disk caching of one dispatcher in path only, through the locator handed to
    `cache_to` (numba's other places, the package directory among them, are never
    tried)."""
    from numba.core import caching, config

    locator = (_LOCATOR[0] if _LOCATOR and _LOCATOR[0] is not None
               else getattr(caching, "UserProvidedCacheLocator", None)  # newer numba
               or caching._UserProvidedCacheLocator)
    if str(getattr(disp._cache, "cache_path", "")).startswith(path):
        return True  # already there
    saved = (config.CACHE_DIR, getattr(config, "CACHE_LOCATOR_CLASSES", None),
             caching.CacheImpl._locator_classes)
    config.CACHE_DIR = path
    if hasattr(config, "CACHE_LOCATOR_CLASSES"):  # newer numba reads its setting first
        config.CACHE_LOCATOR_CLASSES = f"{locator.__module__}.{locator.__qualname__}"
    caching.CacheImpl._locator_classes = [locator]  # older numba: its list
    try:
        disp.enable_caching()
    except RuntimeError:  # no locator could write there
        disp._cache = caching.NullCache()
        return False
    finally:
        config.CACHE_DIR = saved[0]
        if hasattr(config, "CACHE_LOCATOR_CLASSES"):
            config.CACHE_LOCATOR_CLASSES = saved[1]
        caching.CacheImpl._locator_classes = saved[2]
    if not str(disp._cache.cache_path).startswith(path):  # fell back elsewhere
        disp._cache = caching.NullCache()
        return False
    return True
