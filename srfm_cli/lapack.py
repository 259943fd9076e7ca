"""scipy's LAPACK, loaded without the rest of scipy.linalg.

The compiled code calls LAPACK through ``scipy.linalg.cython_lapack``: srfm's own Riccati solve
by the routines' addresses, numba by importing ``scipy.linalg.cython_blas`` and ``cython_lapack``
by name (its ``np.linalg`` module when it is imported, as the environment of loaded code that
uses np.linalg; its C helpers at their first call). Importing them the usual way runs
``scipy/linalg/__init__.py`` first, which imports all of scipy.linalg and scipy's array-API
layer: 0.17-0.34 s of every process that computes a run, for two extension modules whose own
import takes 10 ms. :func:`load` imports the two extension modules alone, from their files,
and enters them in ``sys.modules`` under their own names, where numba's imports by name and
every later ``import scipy.linalg.cython_lapack`` find them; if scipy.linalg is imported later,
they become its attributes, as an import of them would have made them. Loading them also loads
scipy's OpenBLAS, so a thread limit set afterwards (threadpoolctl) covers that library.

If a file is not where scipy has always put it, or anything else fails, the module is imported
the usual way: the cost comes back, nothing else changes.
"""

from __future__ import annotations

import ctypes
import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import threading
from pathlib import Path

NAME = "scipy.linalg.cython_lapack"
MODULES = ("scipy.linalg.cython_blas", NAME)  # (numba's np.linalg imports the first when it loads)
_lock = threading.Lock()


def load():
    """The module ``scipy.linalg.cython_lapack`` (and ``cython_blas``: imported once per process)."""
    module = sys.modules.get(NAME)
    if module is not None:
        return module
    with _lock:
        for name in MODULES:
            if name not in sys.modules:
                if "scipy.linalg" in sys.modules or _load_alone(name) is None:
                    importlib.import_module(name)
        if "scipy.linalg" in sys.modules:  # (imported meanwhile by a fallback above)
            _attach(sys.modules["scipy.linalg"])
        elif not any(isinstance(f, _Attach) for f in sys.meta_path):
            sys.meta_path.insert(0, _Attach())
        return sys.modules[NAME]


_controller = None  # threadpoolctl's controller of this process's BLAS libraries (see blas_controller)


def blas_controller(fresh: bool = False):
    """threadpoolctl's controller of the BLAS libraries this process has loaded (scipy's OpenBLAS
    loaded first, by :func:`load`), built once and shared: building one scans every loaded
    library (~25 ms). ``fresh``: scan again (`srfm run` does, when it sets the process's limit,
    so that the controller that the designs check later sees every library then loaded)."""
    global _controller
    if _controller is None or fresh:
        from threadpoolctl import ThreadpoolController

        load()
        _controller = ThreadpoolController()
    return _controller


def _attach(package) -> None:
    for full in MODULES:
        if full in sys.modules:
            setattr(package, full.rpartition(".")[2], sys.modules[full])


class _Attach(importlib.abc.MetaPathFinder):
    """At the import of scipy.linalg after :func:`load`: the modules loaded alone become its
    attributes once its ``__init__`` has run. The spec is the one the finders after this one give
    (this one only wraps its loader's ``exec_module``); a spec looked up without an import, or an
    import that fails, leaves it in place for the next import; after one that succeeds it answers
    nothing (it stays in ``sys.meta_path``: removing it while another thread imports could make
    that import skip a finder)."""

    done = False

    def find_spec(self, name, path=None, target=None):
        if name != "scipy.linalg" or self.done:
            return None
        finders = sys.meta_path
        later = finders[finders.index(self) + 1 :] if self in finders else []
        for finder in later:
            find = getattr(finder, "find_spec", None)
            spec = find(name, path, target) if find is not None else None
            if spec is not None:
                break
        else:
            return None
        loader = spec.loader
        run = getattr(loader, "exec_module", None)
        if run is None:
            return spec

        def exec_module(module):
            run(module)
            _attach(module)
            self.done = True

        loader.exec_module = exec_module  # (this spec's own loader object: its class and resources stay)
        return spec


def _load_alone(name: str):
    try:
        scipy = importlib.util.find_spec("scipy")
        folder = Path(scipy.origin).parent / "linalg"
        stem = name.rpartition(".")[2]
        path = next((folder / f"{stem}{suffix}" for suffix in importlib.machinery.EXTENSION_SUFFIXES
                     if (folder / f"{stem}{suffix}").is_file()), None)
        if path is None:
            return None
        loader = importlib.machinery.ExtensionFileLoader(name, str(path))
        spec = importlib.util.spec_from_file_location(name, str(path), loader=loader)
        module = importlib.util.module_from_spec(spec)
        loader.exec_module(module)
        if not getattr(module, "__pyx_capi__", None):
            return None
    except Exception:  # noqa: BLE001 - the usual import decides (and reports) instead
        return None
    sys.modules[name] = module
    return module


_get_name = ctypes.pythonapi.PyCapsule_GetName
_get_name.restype, _get_name.argtypes = ctypes.c_char_p, [ctypes.py_object]
_get_pointer = ctypes.pythonapi.PyCapsule_GetPointer
_get_pointer.restype, _get_pointer.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]


def address(routine: str) -> int:
    """The address of the LAPACK routine ``routine`` (e.g. ``"dgees"``), as numba's
    ``get_cython_function_address`` gives it."""
    capsule = load().__pyx_capi__[routine]
    return _get_pointer(capsule, _get_name(capsule))
