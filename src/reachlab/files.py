"""Whole-file writes: a result file holds its old content or the complete new one, never half.

Every result reachlab writes (CSVs, figures, summaries, headers, videos) goes through
here: the new content is written to a temporary file in the target's directory (so
the rename is atomic and never crosses file systems), flushed to disk, and renamed
over the target; if anything fails, the temporary file is removed.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any


def _temporary_beside(target: Path, suffix: str = ".tmp") -> Path:
    return target.with_name(f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}{suffix}")


@contextlib.contextmanager
def replacing(path: str | os.PathLike[str], *, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary path beside ``path`` for a writer that wants a file name (imageio,
    which picks the format by ``suffix``); renamed over ``path`` if the block ends
    without an error, else removed."""
    target = Path(path)
    temporary = _temporary_beside(target, suffix)
    try:
        yield temporary
        os.replace(temporary, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise


def write_atomically(
    path: str | os.PathLike[str], write: Callable[[IO[Any]], None], *, binary: bool
) -> Path:
    """Write a whole file through ``write(file)`` (text: UTF-8, no newline translation)."""
    target = Path(path)
    with replacing(target) as temporary:
        # os.open with 0o666 lets the umask decide the mode, as for an ordinary file.
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
        fd = os.open(temporary, flags, 0o666)
        file = os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", encoding="utf-8", newline="")
        with file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
    return target


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` as the whole file ``path``."""
    return write_atomically(path, lambda file: file.write(text), binary=False)


def write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` as the whole file ``path``."""
    return write_atomically(path, lambda file: file.write(data), binary=True)


__all__ = ["replacing", "write_atomically", "write_bytes", "write_text"]
