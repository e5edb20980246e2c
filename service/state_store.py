"""The service's state directory: JSON state files written atomically, corrupt ones set aside.

Every write goes to a temporary file in the same directory, is flushed and fsync'ed, then
``os.replace``'d over the old file and the directory is fsync'ed, so that a kill -9 or a power
cut at any moment leaves either the old or the new file, never a mixture. The service writes
the DTC memory (:data:`DTC_MEMORY_FILE`) whenever ``DtcMemory.record`` returns events, so no
confirmed DTC is lost.

A file that cannot be read back (truncated, not JSON, wrong version, bad content) is reported by
name in the log and in :attr:`StateStore.set_aside`, renamed to ``NAME.corrupt-<UTC time>`` so
that it can be inspected, and the caller starts clean.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from infra.atomic_file import fsync_directory, write_bytes_atomically
from service.diagnostics.memory import DebounceConfig, DtcMemory

__all__ = ["StateStore", "StateFileError", "DTC_MEMORY_FILE"]

log = logging.getLogger(__name__)

DTC_MEMORY_FILE = "dtc-memory.json"

T = TypeVar("T")


class StateFileError(ValueError):
    """A state file that exists but cannot be used; the message names the file."""


class StateStore:
    """A directory of state files; created (with parents) if missing."""

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.directory = Path(directory)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StateFileError(f"cannot create state directory {self.directory}: {exc}") from exc
        if not self.directory.is_dir():
            raise StateFileError(f"state directory {self.directory} is not a directory")
        self.set_aside: list[Path] = []
        """Corrupt files renamed by this store, in order."""
        self._remove_stale_temporaries()

    def _remove_stale_temporaries(self) -> None:
        # A kill between creating the temporary file and renaming it leaves it behind; it
        # never held the only copy of anything, the target file is intact.
        for stale in self.directory.glob(".*.tmp"):
            with contextlib.suppress(OSError):
                stale.unlink()
                log.info("removed unfinished state write %s", stale)

    def path(self, name: str) -> Path:
        if not name or "/" in name or name.startswith("."):
            raise ValueError(f"bad state file name {name!r}")
        return self.directory / name

    # --- raw files -----------------------------------------------------------------------

    def write_bytes(self, name: str, data: bytes) -> Path:
        """Atomically replace ``name`` with ``data`` (infra/atomic_file.py)."""
        return write_bytes_atomically(self.path(name), data)

    def read_bytes(self, name: str) -> bytes | None:
        """The file's content, None if it does not exist."""
        try:
            return self.path(name).read_bytes()
        except FileNotFoundError:
            return None

    # --- JSON ----------------------------------------------------------------------------

    def write_json(self, name: str, data: Any) -> Path:
        text = json.dumps(data, indent=1, sort_keys=True, allow_nan=False) + "\n"
        return self.write_bytes(name, text.encode("utf-8"))

    def load(self, name: str, parse: Callable[[Any], T]) -> T | None:
        """Read ``name`` as JSON and ``parse`` it; None if absent.

        If the file is unreadable or ``parse`` raises ``ValueError`` the file is set aside and
        None returned: the caller starts clean.
        """
        raw = self.read_bytes(name)
        if raw is None:
            return None
        try:
            return parse(json.loads(raw.decode("utf-8")))
        except (UnicodeDecodeError, ValueError) as exc:  # JSONDecodeError is a ValueError
            self.quarantine(name, exc)
            return None

    def quarantine(self, name: str, reason: Exception | str) -> Path:
        """Set a corrupt state file aside: renamed, logged by name, listed in ``set_aside``.

        For files this store does not parse itself (the adapted model) as for its own.
        """
        source = self.path(name)
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        target = source.with_name(f"{name}.corrupt-{stamp}")
        serial = 1
        while target.exists():
            serial += 1
            target = source.with_name(f"{name}.corrupt-{stamp}-{serial}")
        os.replace(source, target)
        fsync_directory(self.directory)
        self.set_aside.append(target)
        log.error(
            "state file %s is corrupt (%s); moved to %s, starting without it",
            source,
            reason,
            target.name,
        )
        return target

    # --- the DTC memory ------------------------------------------------------------------

    def save_dtc_memory(self, memory: DtcMemory) -> Path:
        return self.write_json(DTC_MEMORY_FILE, memory.to_dict())

    def load_dtc_memory(self, config: DebounceConfig | None = None) -> DtcMemory:
        """The stored DTC memory, or a clean one if none is stored or the file is corrupt."""
        memory = self.load(DTC_MEMORY_FILE, lambda data: DtcMemory.from_dict(data, config))
        return memory if memory is not None else DtcMemory(config)
