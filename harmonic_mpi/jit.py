"""``njit`` that imports numba on the first call, not at import time.

numba's own import takes about 0.3 s, as much as a whole small plan; a command that
never runs a compiled loop (``--help``, a bad argument, a start cell off the map)
should not pay it.  A lazy function compiles (or loads from the cache) when first
called.  Before it compiles, every lazy function it names as a global is compiled
and put in its place, so compiled code calls compiled code.
"""
from __future__ import annotations

import functools


class LazyJit:
    def __init__(self, fn, options):
        self.py_func, self.options = fn, options
        self._compiled = None
        functools.update_wrapper(self, fn)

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
        return self.compiled()(*args, **kw)


def njit(fn=None, **options):
    """``numba.njit`` (``cache=True`` by default), deferred to the first call."""
    options.setdefault("cache", True)
    if fn is None:
        return lambda f: LazyJit(f, options)
    return LazyJit(fn, options)
