"""The one atomic file write: a reader sees the old file or the new one, never part of one.

The data go to a hidden temporary file ``.NAME.<random>.tmp`` in the target's directory,
which is flushed and fsync'ed, then ``os.replace``'d over the target; the directory is fsync'ed
last, so that the rename itself survives a power cut. A failure at any step removes the
temporary file and leaves the old target as it was; an ``OSError`` names the target.

The new file gets the permissions that ``open()`` would give it: the replaced file's, or for a
new file ``0o666`` less the umask (not ``tempfile.mkstemp``'s private ``0o600``), unless
``mode`` says otherwise.

:func:`write_bytes_atomically` and :func:`write_text_atomically` write what is in memory;
:func:`atomic_path` yields the temporary path for writers that want a path or a file object of
their own (``savefig``, ``np.savez`` on an open file: given a path, ``np.savez`` would append
``.npz`` to it). A temporary file that a kill left behind matches ``.*.tmp``.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import NoReturn

__all__ = ["atomic_path", "fsync_directory", "write_bytes_atomically", "write_text_atomically"]

_ATTEMPTS = 100  # names tried before giving up, as tempfile does (it tries more)


def fsync_directory(directory: str | os.PathLike[str]) -> None:
    """Make the renames done in ``directory`` durable; a no-op where that is not possible (a
    platform that cannot open a directory, a file system that refuses to sync one)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _create_temporary(target: Path, mode: int | None) -> Path:
    """A new empty file beside ``target``, its permissions set (see the module's docstring)."""
    for _ in range(_ATTEMPTS):
        temporary = target.with_name(f".{target.name}.{secrets.token_hex(4)}.tmp")
        try:
            fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # less umask
        except FileExistsError:
            continue
        except OSError as exc:
            _raise_naming(exc, temporary, target)
        try:
            if mode is None:
                with contextlib.suppress(FileNotFoundError):
                    mode = os.stat(target).st_mode
            if mode is not None:
                os.chmod(fd, mode & 0o7777)
        except BaseException as exc:
            os.close(fd)
            temporary.unlink(missing_ok=True)
            if isinstance(exc, OSError):
                _raise_naming(exc, temporary, target)
            raise
        os.close(fd)
        return temporary
    raise FileExistsError(f"no free temporary file name beside {target}")


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _raise_naming(error: OSError, temporary: Path, target: Path) -> NoReturn:
    """Raise ``error`` as the same kind of ``OSError`` naming ``target`` if it names the
    temporary file or no file; an error about another file (a writer's input) as it is."""
    if error.errno is None or error.filename not in (None, str(temporary), temporary):
        raise error
    raise OSError(error.errno, error.strerror, str(target)) from error  # picks the subclass


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], *, mode: int | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; once the block has written it and left without
    an exception, the temporary file is fsync'ed and replaces ``path``.

    On an exception the temporary file is removed and ``path`` left as it was.
    """
    target = Path(path)
    temporary = _create_temporary(target, mode)
    try:
        yield temporary
        _fsync_file(temporary)
        os.replace(temporary, target)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            temporary.unlink()
        if isinstance(exc, OSError):
            _raise_naming(exc, temporary, target)
        raise
    fsync_directory(target.parent)


def write_bytes_atomically(
    path: str | os.PathLike[str], data: bytes, *, mode: int | None = None
) -> Path:
    """Replace the file ``path`` with ``data`` atomically; returns ``path`` as a Path."""
    with atomic_path(path, mode=mode) as temporary, open(temporary, "wb") as handle:
        handle.write(data)
    return Path(path)


def write_text_atomically(
    path: str | os.PathLike[str], text: str, *, encoding: str = "utf-8", mode: int | None = None
) -> Path:
    """Replace the file ``path`` with ``text`` atomically (encoded, no newline translation)."""
    return write_bytes_atomically(path, text.encode(encoding), mode=mode)
