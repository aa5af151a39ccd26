"""Output files that a kill, a crash or a full disk never leaves half-written.

Every file heliturn writes goes through :func:`atomic_write`: the content is
written to a temporary file in the target's folder, flushed and fsynced, and
renamed over the target with ``os.replace`` (atomic on POSIX within one file
system). Until the rename the previous file is untouched; after it the new
one is complete. A failure removes the temporary file and leaves the
previous file byte for byte as it was.

:func:`check_output_path` is for the start of a command: it names a bad
output path (a folder, an unwritable folder) before any work is done.
Parent folders are created, for every output alike.

This module is in ``planner`` because it is the bottom layer that every
package may import; it knows nothing of turns.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator


class OutputPathError(OSError):
    """An output path that cannot be written; the message names the path and why."""


def check_output_path(path: str | os.PathLike[str], what: str = "output") -> Path:
    """``path`` as a Path when a file can be written there; else :class:`OutputPathError`.

    Checked: the path is not a folder, its parent is (or can be made) a folder,
    and that folder is writable. Creates the parent folders.
    """
    p = Path(path)
    if p.is_dir():
        raise OutputPathError(f"{p}: {what} path is a folder, not a file")
    parent = p.parent if str(p.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputPathError(f"{p}: cannot create the folder for the {what} ({exc.strerror or exc})") from None
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputPathError(f"{p}: the folder {parent} is not writable")
    return p


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "w", *, encoding: str | None = "utf-8",
                 newline: str | None = None) -> Iterator[IO]:
    """Open a temporary file beside ``path`` for writing; on success it replaces ``path``.

    ``mode`` is ``"w"`` (text) or ``"wb"`` (bytes). The temporary file is named
    ``.NAME.*.tmp`` in the same folder, so the rename never crosses a file system.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write: mode must be 'w' or 'wb', got {mode!r}")
    target = check_output_path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        kwargs = {} if mode == "wb" else {"encoding": encoding, "newline": newline}
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        with contextlib.suppress(OSError):  # keep the previous file's permissions where there was one
            os.chmod(tmp, target.stat().st_mode & 0o777 if target.exists() else 0o644)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    with atomic_write(path) as fh:
        fh.write(text)
    return Path(path)


def write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_write(path, "wb") as fh:
        fh.write(data)
    return Path(path)


__all__ = ["OutputPathError", "atomic_write", "check_output_path", "write_bytes", "write_text"]
