"""srfm: batch studies of post-impact control of a flexible-arm space robot."""

from __future__ import annotations

import functools
import hashlib
import os
import sys
from pathlib import Path

__version__ = "0.6.0"


def _source_digest() -> str:
    """Hash of every source file that holds compiled code (or the layouts it reads), with the
    versions of srfm, numba and Python: the compiled-code cache key.

    numba invalidates a cached function only when its own file changes, not when a function
    it calls (in another module) does; keying the whole cache on these sources prevents stale
    compiled code after an edit or an upgrade.
    """
    from importlib.metadata import version  # (numba's and Python's: a cache written by another cannot be read)

    h = hashlib.sha256(f"{__version__} {version('numba')} {sys.version_info[:2]}".encode())
    root = Path(__file__).parent
    for path in sorted(root.rglob("*.py")):
        text = path.read_bytes()
        if b"njit" in text or b"@law" in text or path.name == "layout.py":
            h.update(str(path.relative_to(root)).encode())
            h.update(text)
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def compiled_cache_root() -> Path:
    """Where this version's compiled code is cached: ``$SRFM_NUMBA_CACHE`` (default
    ``~/.cache/srfm/numba``) / the digest of the compiled sources. srfm's own kernels lie there
    by their place in the package (any checkout of the same sources finds them); numba's cache of
    other code (a plug-in's law) goes there too, by numba's own rules (``NUMBA_CACHE_DIR``, unless
    set already)."""
    if "SRFM_NUMBA_CACHE" in os.environ:
        base = Path(os.environ["SRFM_NUMBA_CACHE"])
    else:
        base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "srfm" / "numba"
    return base / _source_digest()


def _configure_numba_cache() -> None:
    cache = compiled_cache_root()
    os.environ.setdefault("NUMBA_CACHE_DIR", str(cache))
    if "numba" in sys.modules:  # numba already configured: point it at the same folder
        sys.modules["numba"].config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]


_configure_numba_cache()
