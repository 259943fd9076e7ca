"""Files written whole or not at all: each is written to a temporary file beside it and renamed
over it, so that a reader (or the next command) sees the old file or the new one, never a part;
a failure (a full disk, a read-only folder) leaves neither a torn file nor the temporary one and
is one error that names the path and the cause."""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable
from pathlib import Path

from .errors import OutputError, SrfmError


def beside(path: Path) -> Path:
    """A temporary name beside ``path``, unique per process and thread, that ends in ``path``'s
    own suffix (matplotlib, Pillow and ffmpeg read the format off the name)."""
    return path.with_name(f"{path.stem}.{os.getpid()}-{threading.get_ident()}.tmp{path.suffix}")


def cause(exc: OSError) -> str:
    """An OSError's cause in words ("No space left on device"); pyarrow's IO errors have no
    ``strerror``, their text is the cause."""
    return getattr(exc, "strerror", None) or str(exc)


def write_whole(path: Path, write: Callable[[Path], object], tmp: Path | None = None,
                error: type[SrfmError] = OutputError) -> None:
    """``write(tmp)`` (default :func:`beside`), then rename ``tmp`` to ``path``. An OSError
    raises ``error`` naming ``path`` and the cause; any failure, Ctrl-C included, removes the
    temporary file."""
    tmp = beside(path) if tmp is None else tmp
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise error(f"{path}: cannot write ({cause(exc)})") from None
        raise


def make_folder(folder: Path, error: type[SrfmError] = OutputError) -> Path:
    """``folder`` and its parents, made where missing; an OSError raises ``error`` naming the
    folder and the cause."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise error(f"{folder}: cannot make the folder ({cause(exc)})") from None
    return folder
