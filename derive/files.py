"""Files the tool writes: atomically, with the mode a plain ``open()`` would give, errors naming the target.

Every file is written to a temporary file beside its target and moved into place with
``os.replace``, so a reader never sees half a file and a failed run leaves the old one. The
temporary file of :func:`tempfile.mkstemp` is private (0600); before the move it gets the mode a
plain ``open(path, "w")`` would have created: ``0666`` less the process's umask (0644 under the
usual umask 022, 0600 under 077). An error while writing names the target, not the temporary file.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

__all__ = ["atomic_file", "default_mode", "target_error", "write_atomic"]


def default_mode() -> int:
    """The mode of a new file under the current umask: ``0o666 & ~umask``."""
    mask = os.umask(0o022)  # the only way to read it (Linux 4.7+ also has /proc/self/status)
    os.umask(mask)
    return 0o666 & ~mask


def target_error(exc: OSError, target: Path) -> OSError:
    """``exc`` (an error on a temporary file or on the move) as the same error on ``target``."""
    return type(exc)(exc.errno, exc.strerror, str(target)) if exc.errno is not None else exc


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike, binary: bool = False) -> Iterator[IO]:
    """A file to write ``path`` through: moved into place when the block ends without an error,
    removed when it raises (an interrupt included), leaving ``path`` as it was."""
    target = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    except OSError as exc:
        raise target_error(exc, target) from None
    try:
        os.fchmod(fd, default_mode())
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as fh:
            yield fh
        try:
            os.replace(tmp, target)
        except OSError as exc:
            raise target_error(exc, target) from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_atomic(path: str | os.PathLike, data: str | bytes) -> Path:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` atomically; returns the path."""
    with atomic_file(path, binary=isinstance(data, bytes)) as fh:
        fh.write(data)
    return Path(path)
