"""Keep tslearn's compiled DTW between processes.

tslearn's DTW functions are numba ``@njit`` without ``cache=True``, so every new process
compiles them again on first use: 7-30 s on this project's 2-core CPU, paid by every
``infer``, every tune trial and every worker. numba can cache a dispatcher after the fact
(``Dispatcher.enable_caching``); we do that for tslearn's dispatchers before their first
call. numba then stores the machine code in ``NUMBA_CACHE_DIR`` when it is set, else beside
tslearn's sources, else in the user's cache folder, and skips caching where none is
writable. The cache is keyed by the source file's timestamp, so a tslearn upgrade
recompiles.
"""

from __future__ import annotations

import importlib
import warnings

# the modules whose dispatchers DTW k-means and DBA reach
_MODULES = (
    "tslearn.metrics._masks",
    "tslearn.metrics.utils",
    "tslearn.metrics._dtw",
    "tslearn.metrics.dtw_variants",
    "tslearn.barycenters.dba",
)

_done = False


def enable_tslearn_cache() -> int:
    """Turn on numba's on-disk cache for tslearn's jitted functions; returns how many.

    Safe to call many times and with any tslearn layout: unknown modules are skipped and a
    function that cannot be cached (no writable location) stays as it was.
    """
    global _done
    if _done:
        return 0
    _done = True
    try:
        from numba.core.caching import NullCache
        from numba.core.registry import CPUDispatcher
    except ImportError:  # pragma: no cover - numba is a tslearn dependency
        return 0
    seen: set[int] = set()
    enabled = 0
    for name in _MODULES:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                module = importlib.import_module(name)
        except ImportError:
            continue
        for value in vars(module).values():
            if not isinstance(value, CPUDispatcher) or id(value) in seen:
                continue
            seen.add(id(value))
            if isinstance(value._cache, NullCache) and not value.overloads:
                try:
                    value.enable_caching()
                    enabled += 1
                except RuntimeError:  # numba found no writable cache location
                    pass
    return enabled
