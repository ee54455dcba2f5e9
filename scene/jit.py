"""The project's one numba decorator: `njit` with an on-disk cache, typed for mypy.

It lives in scene/, the lowest package, so that scene's own kernels (the contact solve) and
haptics' (`haptics.jit`, which re-exports it) share it. See haptics/jit.py for why kernels
and how they are warmed.

numba keys a kernel's cache on its own file and bytecode only, so a kernel that calls a kernel
of another file kept the callee's old machine code after an edit there (the renderer's chain
runs haptics.feedback's and haptics.passivity's kernels). `kernel` adds the contents of the
files of the kernels it calls (by global name, recursively) to the cache's key.
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Callable
from pathlib import Path
from types import FunctionType
from typing import Any, TypeVar, cast

import numba
from numba.core.caching import FunctionCache
from numba.core.registry import CPUDispatcher

F = TypeVar("F", bound=Callable[..., object])


def kernel(fn: F) -> F:
    """`numba.njit(cache=True, nogil=True)`, keeping the Python signature for the type check."""
    dispatcher = numba.njit(cache=True, nogil=True)(fn)
    dispatcher._cache = _CalleeAwareCache(dispatcher.py_func)  # type: ignore[attr-defined]
    return cast("F", dispatcher)


class _CalleeAwareCache(FunctionCache):
    """numba's cache, its key extended by the files of the kernels the function calls."""

    def _index_key(self, sig: Any, codegen: Any) -> tuple[Any, ...]:
        key = cast("tuple[Any, ...]", super()._index_key(sig, codegen))
        own = self._py_func.__code__.co_filename  # numba watches this one itself
        files = sorted(callee_files(self._py_func) - {own})
        if not files:
            return key  # a kernel calling none elsewhere keeps numba's key (and its caches)
        return (*key, hashlib.sha256("".join(map(_digest, files)).encode()).hexdigest())


def callee_files(fn: FunctionType, seen: set[FunctionType] | None = None) -> set[str]:
    """The source files of every kernel `fn` names as a global, and of theirs."""
    seen = set() if seen is None else seen
    files = set()
    for name in fn.__code__.co_names:
        callee = fn.__globals__.get(name)
        if not isinstance(callee, CPUDispatcher):
            continue
        py_func = cast("FunctionType", callee.py_func)
        if py_func not in seen:
            seen.add(py_func)
            files.add(py_func.__code__.co_filename)
            files |= callee_files(py_func, seen)
    return files


@functools.cache
def _digest(path: str) -> str:
    """A file's contents by sha256 (once a process: a source does not change under it)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
