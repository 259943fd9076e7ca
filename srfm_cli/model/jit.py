"""The decorator of the compiled hot path.

Import ``njit`` from here (not from numba) in srfm's modules: importing this module first puts
srfm's cache locator in front of numba's, so that every cached function of the package is found
by the package's content, not by where it lies, and installs srfm's faster load of that cached
code (both in :mod:`srfm_cli.model.loading`).
"""

from __future__ import annotations

from numba import njit

from .loading import PackageCacheLocator

__all__ = ["PackageCacheLocator", "njit", "njit_noref"]


def njit_noref(fn=None, **options):
    """``numba.njit(cache=True)`` without numba's reference-counting runtime, for compiled
    functions that allocate nothing and return no array (they work on work arrays allocated
    once per integration segment).

    With the runtime on, a compiled function increments and decrements the reference count
    of every array it receives, atomically, on every call: with the ~60 work arrays the laws
    and the dynamics pass down, that was ~0.5 us per call level, more than the arithmetic.
    Such functions may still be called from ordinary compiled code and from Python.

    Compiled code releases the GIL (``nogil``): a study's runs integrate on threads of one
    process in parallel.

    Floating-point semantics stay strict (no fastmath): reassociation made results depend on
    how the compiler inlined a function, so a run differed in its last bits (and its step
    count) between a process that compiled the code and one that loaded it from the cache;
    it bought at most 5% here.
    """
    options = {"cache": True, "nogil": True, "_nrt": False, **options}
    if fn is None:
        return lambda f: njit(**options)(f)
    return njit(**options)(fn)
