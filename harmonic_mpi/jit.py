"""``njit`` that imports numba on the first call, not at import time.

numba's own import takes about 0.3 s, as much as a whole small plan; a command that
never runs a compiled loop (``--help``, a bad argument, a start cell off the map)
should not pay it.  A lazy function compiles (or loads from the cache) when first
called.  Before it compiles, every lazy function it names as a global is compiled
and put in its place, so compiled code calls compiled code.
"""
from __future__ import annotations

import contextlib
import functools

_NO_NUMBA = [False]         # under ``without_numba()``: twins run where numba is not loaded


@contextlib.contextmanager
def without_numba(on: bool = True):
    """Run the twins of the functions called inside, not numba, unless numba is
    loaded already (then it is cheaper to use)."""
    before, _NO_NUMBA[0] = _NO_NUMBA[0], bool(on)
    try:
        yield
    finally:
        _NO_NUMBA[0] = before


class LazyJit:
    def __init__(self, fn, options):
        self.py_func, self.options = fn, options
        self._compiled = None
        self.twin = None
        functools.update_wrapper(self, fn)

    def numpy(self, fn):
        """Register ``fn`` (same arguments, same results) as this function's twin."""
        self.twin = fn
        return fn

    def plain(self):
        """This function's own Python is its twin (loops short enough for CPython)."""
        self.twin = self.py_func
        return self

    def compiled(self):
        """The numba dispatcher (compiled on first use, cached on disk with cache=True)."""
        if self._compiled is None:
            import numba
            scope = self.py_func.__globals__
            for name in self.py_func.__code__.co_names:
                if isinstance(scope.get(name), LazyJit):
                    scope[name] = scope[name].compiled()
            self._compiled = numba.njit(**self.options)(self.py_func)
        return self._compiled

    def __call__(self, *args, **kw):
        if _NO_NUMBA[0] and self.twin is not None and self._compiled is None:
            return self.twin(*args, **kw)
        return self.compiled()(*args, **kw)


def njit(fn=None, plain: bool = False, **options):
    """``numba.njit`` (``cache=True`` by default), deferred to the first call;
    ``plain``: its own Python is its twin (``LazyJit.plain``)."""
    options.setdefault("cache", True)

    def make(f):
        lazy = LazyJit(f, options)
        return lazy.plain() if plain else lazy
    return make if fn is None else make(fn)
