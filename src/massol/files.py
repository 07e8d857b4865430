"""Atomic output: every file massol writes goes through here.

A file is written to a temporary file in the same folder (so the rename
cannot cross file systems) and moved over the target with :func:`os.replace`
only once it is complete: a full disk, an interrupt or a failing encoder
leaves the previous file (or none) and no temporary file behind.

Errors a user can fix (a missing or unwritable folder, a folder where a file
is meant, a full disk) are raised as :class:`OutputError`, naming the path.
"""

from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

from massol.errors import MassolError


class OutputError(MassolError):
    """An output file cannot be written where the user asked."""


def check_output_path(path: str | Path, suffixes: tuple[str, ...] | None = None, what: str = "output") -> Path:
    """``path`` as a :class:`Path`, refused (:class:`OutputError`) when it is a
    folder, or, with ``suffixes`` (e.g. ``(".png",)``), when its extension is
    not one of them.  Nothing is created."""
    path = Path(path)
    if str(path) in ("", "."):
        raise OutputError(f"{what} path is empty")
    if path.is_dir():
        raise OutputError(f"{path}: is a folder; give a file name for the {what}"
                          + (f" ({' or '.join(suffixes)})" if suffixes else ""))
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise OutputError(f"{path}: the {what} must end in {' or '.join(suffixes)}, got "
                          f"{path.suffix or 'no extension'!r}")
    return path


@contextmanager
def atomic_path(path: str | Path, what: str = "output") -> Iterator[Path]:
    """Yield a temporary path in ``path``'s folder with ``path``'s extension;
    on a clean exit it replaces ``path``, on any exception it is removed.
    The folder is created when missing."""
    path = check_output_path(path, what=what)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
        os.close(fd)
        os.chmod(tmp, 0o666 & ~_umask())  # the mode a plain open() would give, not mkstemp's 0600
    except OSError as e:
        raise OutputError(f"{path}: cannot write the {what} ({e.strerror or e})") from None
    tmp = Path(tmp)
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as e:
        _remove(tmp)
        raise OutputError(f"{path}: cannot write the {what} ({e.strerror or e})") from None
    except BaseException:
        _remove(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _remove(tmp: Path) -> None:
    try:
        tmp.unlink()
    except OSError:
        pass


def write_with(path: str | Path, writer: Callable[[Path], Any], what: str = "output") -> Path:
    """Call ``writer(tmp)`` to write the file, then move it to ``path`` atomically."""
    with atomic_path(path, what) as tmp:
        writer(tmp)
    return Path(path)


def write_bytes(path: str | Path, data: bytes, what: str = "output") -> Path:
    """Write ``data`` to ``path`` atomically (flushed to disk before the rename)."""
    def _w(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return write_with(path, _w, what)


def write_text(path: str | Path, text: str, what: str = "output") -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"), what)


def write_json(path: str | Path, payload: Any, what: str = "JSON output") -> Path:
    """``json.dumps(payload, indent=1)`` written atomically; a payload that is
    not JSON (NaN is written as JSON's ``NaN`` extension, as before) fails
    before anything is touched."""
    return write_text(path, json.dumps(payload, indent=1), what)


def save_npz(path: str | Path, what: str = "map", **arrays: Any) -> Path:
    """``numpy.savez_compressed`` to ``path`` atomically (``path`` should end in .npz)."""
    import numpy as np

    def _w(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
    return write_with(path, _w, what)
