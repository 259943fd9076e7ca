"""scipy's LAPACK, loaded without the rest of scipy.linalg.

The compiled code calls LAPACK through ``scipy.linalg.cython_lapack``: srfm's own Riccati solve
by the routines' addresses, numba's ``np.linalg`` by importing that module by name at its first
call. Importing it the usual way runs ``scipy/linalg/__init__.py`` first, which imports all of
scipy.linalg and scipy's array-API layer: 0.17-0.34 s of every process that computes a run,
for one extension module whose own import takes 10 ms. :func:`load` imports the extension module
alone, from its file, and enters it in ``sys.modules`` under its own name, where numba's import
by name and every later ``import scipy.linalg.cython_lapack`` find it; ``cython_blas`` too, which
numba's ``np.linalg`` module imports when compiled code that uses it is loaded. Loading it also loads
scipy's OpenBLAS, so a thread limit set afterwards (threadpoolctl) covers that library.

If the file is not where scipy has always put it, or anything else fails, the module is imported
the usual way: the cost comes back, nothing else changes.
"""

from __future__ import annotations

import ctypes
import importlib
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
        return sys.modules[NAME]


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
