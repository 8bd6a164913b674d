"""Keep tslearn's compiled DTW between processes.

tslearn's DTW functions are numba ``@njit`` without ``cache=True``, so every new process
compiles them again on first use: 7-30 s on this project's 2-core CPU, paid by every
``infer``, every tune trial and every worker. numba can cache a dispatcher after the fact
(``Dispatcher.enable_caching``); we do that for tslearn's dispatchers before their first
call. numba then stores the machine code in ``NUMBA_CACHE_DIR`` when it is set, else beside
tslearn's sources, else in the user's cache folder, and skips caching where none is
writable. The cache is keyed by the source file's timestamp, so a tslearn upgrade
recompiles.

Most of tslearn's DTW functions are closures made by factories (``__make_dtw``) that
capture other dispatchers. numba keys such a function's cache entry by the pickled closure,
and a dispatcher pickles with a fresh uuid in every process, so the key never matched: each
process compiled them again and added one more entry to the cache. ``_stable_index_key``
keys the closure by what its captured dispatchers compile from instead.
"""

from __future__ import annotations

import hashlib
import importlib
import types
import warnings
from typing import Any

from numba.core.caching import NullCache
from numba.core.registry import CPUDispatcher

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
                    if value.py_func.__closure__ is not None:
                        value._cache._index_key = types.MethodType(_stable_index_key, value._cache)
                    enabled += 1
                except RuntimeError:  # numba found no writable cache location
                    pass
    return enabled


def _cell_fingerprint(value: Any, seen: set[int]) -> bytes:
    """Bytes that name what a closure cell holds, equal in every process: a dispatcher by
    its code (and, in turn, its own closure), a module by its name."""

    if isinstance(value, CPUDispatcher):
        return b"dispatcher:" + _function_fingerprint(value.py_func, seen)
    if isinstance(value, types.ModuleType):
        return b"module:" + value.__name__.encode()
    if isinstance(value, types.FunctionType):
        return b"function:" + _function_fingerprint(value, seen)
    return b"value:" + repr(value).encode()


def _function_fingerprint(func: types.FunctionType, seen: set[int]) -> bytes:
    if id(func) in seen:  # a closure that reaches itself
        return func.__qualname__.encode()
    seen = seen | {id(func)}
    parts = [func.__module__.encode(), func.__qualname__.encode(), func.__code__.co_code]
    consts = [c for c in func.__code__.co_consts if not isinstance(c, types.CodeType)]
    parts += [repr(c).encode() for c in consts]
    for cell in func.__closure__ or ():
        parts.append(_cell_fingerprint(cell.cell_contents, seen))
    return hashlib.sha256(b"\0".join(parts)).hexdigest().encode()


def _stable_index_key(self: Any, sig: Any, codegen: Any) -> tuple:
    """numba's ``Cache._index_key`` with the closure hashed by ``_cell_fingerprint``
    rather than by pickle (see the module's docstring)."""
    code = hashlib.sha256(self._py_func.__code__.co_code).hexdigest()
    closure = _function_fingerprint(self._py_func, set()).decode()
    return (sig, codegen.magic_tuple(), (code, closure))
