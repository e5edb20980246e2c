"""infra/atomic_file.py on a real file system: what is written, what a failure leaves, what is
synced (seen in the system calls where strace can watch them)."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from infra.atomic_file import (
    atomic_path,
    fsync_directory,
    write_bytes_atomically,
    write_text_atomically,
)

REPO = Path(__file__).resolve().parents[2]


def _names(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


def test_bytes_and_text_are_written_as_given(tmp_path: Path) -> None:
    data = bytes(range(256)) * 3
    assert write_bytes_atomically(tmp_path / "blob", data) == tmp_path / "blob"
    assert (tmp_path / "blob").read_bytes() == data
    write_text_atomically(str(tmp_path / "text"), "a\r\nb\n\u00e9")  # no newline translation
    assert (tmp_path / "text").read_bytes() == "a\r\nb\n\u00e9".encode()
    write_text_atomically(tmp_path / "latin", "\u00e9", encoding="latin-1")
    assert (tmp_path / "latin").read_bytes() == b"\xe9"
    assert _names(tmp_path) == ["blob", "latin", "text"]


def test_a_file_is_replaced_whole(tmp_path: Path) -> None:
    target = tmp_path / "state.json"
    write_bytes_atomically(target, b"old, and longer than the new content")
    write_bytes_atomically(target, b"new")
    assert target.read_bytes() == b"new"
    assert _names(tmp_path) == ["state.json"]


def test_atomic_path_yields_a_hidden_temporary_beside_the_target(tmp_path: Path) -> None:
    target = tmp_path / "model.npz"
    with atomic_path(target) as temporary:
        assert temporary.parent == tmp_path
        # the pattern a reader's clean-up globs for (service/state_store.py)
        assert temporary.name.startswith(".model.npz.") and temporary.name.endswith(".tmp")
        assert temporary.exists() and not target.exists()
        with open(temporary, "wb") as handle:  # a writer with its own file object
            handle.write(b"PK")
    assert target.read_bytes() == b"PK"
    assert _names(tmp_path) == ["model.npz"]


def test_an_error_in_the_writer_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "dtc-memory.json"
    target.write_bytes(b"old")
    with pytest.raises(ValueError, match="half way"), atomic_path(target) as temporary:
        temporary.write_bytes(b"half")
        raise ValueError("half way")
    assert target.read_bytes() == b"old"
    assert _names(tmp_path) == ["dtc-memory.json"]


def test_a_missing_directory_is_an_error_naming_the_file(tmp_path: Path) -> None:
    target = tmp_path / "nowhere" / "out.md"
    with pytest.raises(FileNotFoundError) as caught:
        write_text_atomically(target, "x")
    assert caught.value.filename == str(target)
    assert str(target) in str(caught.value)


def test_the_writers_error_about_another_file_is_left_as_it_is(tmp_path: Path) -> None:
    other = tmp_path / "input.csv"
    with pytest.raises(FileNotFoundError) as caught, atomic_path(tmp_path / "out") as temporary:
        temporary.write_bytes(other.read_bytes())
    assert caught.value.filename == str(other)
    assert _names(tmp_path) == []


def test_replacing_onto_a_directory_fails_naming_it_and_cleans_up(tmp_path: Path) -> None:
    target = tmp_path / "taken"
    (target / "inside").mkdir(parents=True)
    with pytest.raises(OSError) as caught:
        write_bytes_atomically(target, b"x")
    assert str(target) in str(caught.value)
    assert _names(tmp_path) == ["taken"] and _names(target) == ["inside"]


# The child sets a file size limit (root or not, a write past it fails with EFBIG) and writes
# more than it allows over an existing file.
_TOO_LARGE = textwrap.dedent(
    """
    import os, resource, signal, sys
    from infra.atomic_file import write_bytes_atomically
    target = sys.argv[1]
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
    try:
        write_bytes_atomically(target, b"n" * 100_000)
    except OSError as exc:
        print(type(exc).__name__, exc.errno, exc.filename)
    """
)


def test_a_write_that_fails_part_way_leaves_the_old_file_intact(tmp_path: Path) -> None:
    target = tmp_path / "data.npz"
    target.write_bytes(b"old content")
    result = subprocess.run(
        [sys.executable, "-c", _TOO_LARGE, str(target)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    kind, code, filename = result.stdout.split()
    assert (kind, int(code), filename) == ("OSError", 27, str(target))  # EFBIG, by name
    assert target.read_bytes() == b"old content"
    assert _names(tmp_path) == ["data.npz"]


def test_permissions_are_those_open_would_give(tmp_path: Path) -> None:
    umask = os.umask(0o022)
    try:
        fresh = write_bytes_atomically(tmp_path / "fresh", b"x")
        assert stat.S_IMODE(fresh.stat().st_mode) == 0o644  # not mkstemp's 0o600
        kept = tmp_path / "kept"
        kept.write_bytes(b"old")
        kept.chmod(0o640)
        write_bytes_atomically(kept, b"new")
        assert stat.S_IMODE(kept.stat().st_mode) == 0o640
        given = write_bytes_atomically(tmp_path / "given", b"x", mode=0o600)
        assert stat.S_IMODE(given.stat().st_mode) == 0o600
    finally:
        os.umask(umask)


def test_the_file_is_synced_before_the_rename_and_the_directory_after(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without strace: the real fsync and replace, watched (which inode, in which order)."""
    calls: list[tuple[str, object]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        real_fsync(fd)
        calls.append(("fsync", os.fstat(fd).st_ino))

    def replace(source: str | os.PathLike[str], target: str | os.PathLike[str]) -> None:
        inode = os.stat(source).st_ino
        real_replace(source, target)
        calls.append(("replace", inode))

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    target = write_bytes_atomically(tmp_path / "f", b"x")
    file_inode, directory_inode = target.stat().st_ino, tmp_path.stat().st_ino
    assert calls == [("fsync", file_inode), ("replace", file_inode), ("fsync", directory_inode)]


_STRACED = (
    "from infra.atomic_file import write_bytes_atomically as w; import sys; w(sys.argv[1], b'x')"
)


def test_the_system_calls_sync_the_file_then_rename_then_sync_the_directory(
    tmp_path: Path,
) -> None:
    strace = shutil.which("strace")
    if strace is None:
        pytest.skip("strace is not installed")
    directory = tmp_path.resolve()  # as strace -y names it
    target = directory / "seen.json"
    result = subprocess.run(
        [
            strace,
            "-f",
            "-y",
            "-qq",
            "-e",
            "trace=fsync,rename,renameat,renameat2",
            sys.executable,
            "-c",
            _STRACED,
            str(target),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    if result.returncode != 0 and "ptrace" in result.stderr:
        pytest.skip(f"strace cannot trace here: {result.stderr.strip()[:200]}")
    assert result.returncode == 0, result.stderr
    calls = [
        line
        for line in result.stderr.splitlines()
        if "seen.json" in line or f"<{directory}>" in line
    ]
    assert len(calls) == 3, result.stderr
    assert calls[0].startswith("fsync(") and "/.seen.json." in calls[0]
    assert "rename" in calls[1] and calls[1].count("seen.json") == 2
    assert calls[2].startswith("fsync(") and calls[2].rstrip().endswith("= 0")
    assert f"<{directory}>" in calls[2]


def test_fsync_directory_is_quiet_where_a_directory_cannot_be_opened(tmp_path: Path) -> None:
    fsync_directory(tmp_path)
    fsync_directory(tmp_path / "missing")  # nothing to sync, nothing raised
