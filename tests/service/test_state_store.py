"""The state directory: atomic writes, corrupt files set aside, no confirmed DTC lost to kill -9."""

import json
import logging
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from dbc.states import FaultFamily
from service.diagnostics.dtc_table import FAMILY_DTC
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import DebounceConfig, DtcMemory, SampleVerdict
from service.state_store import DTC_MEMORY_FILE, StateFileError, StateStore

P0401 = FAMILY_DTC[FaultFamily.EGR]
LIVE = LiveValues(0.61, 331.2, 3.42, 30.0, True, True)
REPO = Path(__file__).resolve().parents[2]


def confirmed_memory() -> DtcMemory:
    memory = DtcMemory(DebounceConfig(pending_after_samples=2, confirmed_after_samples=4))
    for _ in range(4):
        memory.record(SampleVerdict.fault(FaultFamily.EGR, 51.0), LIVE)
    assert memory.confirmed_dtcs() == [P0401]
    return memory


def test_directory_is_created_with_parents(tmp_path):
    store = StateStore(tmp_path / "a" / "b")
    assert (tmp_path / "a" / "b").is_dir()
    assert store.load_dtc_memory().confirmed_dtcs() == []  # nothing stored: clean


def test_a_file_in_place_of_the_directory_is_named(tmp_path):
    blocker = tmp_path / "state"
    blocker.write_text("x")
    with pytest.raises(StateFileError, match=str(blocker)):
        StateStore(blocker)


def test_dtc_memory_round_trip_leaves_no_temporary_files(tmp_path):
    store = StateStore(tmp_path)
    memory = confirmed_memory()
    path = store.save_dtc_memory(memory)
    store.save_dtc_memory(memory)  # replacing works too
    assert sorted(p.name for p in tmp_path.iterdir()) == [DTC_MEMORY_FILE]
    assert json.loads(path.read_text())["version"] == 1
    loaded = StateStore(tmp_path).load_dtc_memory(memory.config)
    assert loaded.to_dict() == memory.to_dict()
    assert loaded.confirmed_dtcs() == [P0401]


def test_a_failed_write_keeps_the_old_file(tmp_path):
    store = StateStore(tmp_path)
    store.save_dtc_memory(confirmed_memory())
    before = (tmp_path / DTC_MEMORY_FILE).read_bytes()
    with pytest.raises(ValueError):  # NaN is not JSON: refused before anything is replaced
        store.write_json(DTC_MEMORY_FILE, {"x": float("nan")})
    assert (tmp_path / DTC_MEMORY_FILE).read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == [DTC_MEMORY_FILE]


@pytest.mark.parametrize(
    "damage",
    [
        pytest.param(lambda raw: raw[: len(raw) // 2], id="truncated-mid-write"),
        pytest.param(lambda raw: b"", id="empty"),
        pytest.param(lambda raw: b"\xff\xfe\x00garbage", id="not-utf8"),
        pytest.param(lambda raw: raw.replace(b'"version": 1', b'"version": 7'), id="version"),
        pytest.param(lambda raw: raw.replace(b'"P0401"', b'"P04O1"'), id="bad-dtc"),
        pytest.param(lambda raw: b"[1, 2, 3]", id="not-an-object"),
    ],
)
def test_corrupt_file_is_reported_set_aside_and_the_service_starts_clean(tmp_path, caplog, damage):
    store = StateStore(tmp_path)
    path = store.save_dtc_memory(confirmed_memory())
    path.write_bytes(damage(path.read_bytes()))
    with caplog.at_level(logging.ERROR, logger="service.state_store"):
        memory = store.load_dtc_memory()
    assert memory.confirmed_dtcs() == [] and memory.permanent_dtcs() == []
    assert not path.exists()
    assert len(store.set_aside) == 1
    aside = store.set_aside[0]
    assert aside.parent == tmp_path and aside.name.startswith(f"{DTC_MEMORY_FILE}.corrupt-")
    assert aside.read_bytes() == damage(confirmed_memory_bytes(tmp_path))
    assert str(path) in caplog.text and aside.name in caplog.text
    # The next save starts a good file again, and a second corruption is set aside by name.
    store.save_dtc_memory(memory)
    path.write_bytes(b"{")
    store.load_dtc_memory()
    assert len(store.set_aside) == 2 and store.set_aside[0] != store.set_aside[1]


def confirmed_memory_bytes(tmp_path: Path) -> bytes:
    other = StateStore(tmp_path / "reference")
    return other.save_dtc_memory(confirmed_memory()).read_bytes()


def test_files_parsed_elsewhere_can_be_set_aside_by_name(tmp_path, caplog):
    store = StateStore(tmp_path)
    store.write_bytes("adapted-model.npz", b"not a model")
    with caplog.at_level(logging.ERROR, logger="service.state_store"):
        aside = store.quarantine("adapted-model.npz", "bad zip file")
    assert not (tmp_path / "adapted-model.npz").exists()
    assert aside.read_bytes() == b"not a model" and store.set_aside == [aside]
    assert "adapted-model.npz" in caplog.text and "bad zip file" in caplog.text


def test_bad_state_file_names_are_refused(tmp_path):
    store = StateStore(tmp_path)
    for name in ("", "../x", ".hidden"):
        with pytest.raises(ValueError, match="bad state file name"):
            store.path(name)


# A writer that keeps recording samples and saving on every change, as the service does; after
# its first confirmed DTC it says "ready". Every few samples it flips the classification so that
# the file keeps changing (pending/passing events), and adds a second DTC half-way.
WRITER = textwrap.dedent(
    """
    import sys
    from service.diagnostics.memory import DebounceConfig, DtcMemory, SampleVerdict
    from service.diagnostics.live_values import LiveValues
    from service.state_store import StateStore
    from dbc.states import FaultFamily

    store = StateStore(sys.argv[1])
    memory = store.load_dtc_memory(DebounceConfig(pending_after_samples=2,
                                                  confirmed_after_samples=4,
                                                  passed_after_samples=3))
    live = LiveValues(0.61, 331.2, 3.42, 30.0, True, True)
    families = [FaultFamily.EGR] * 4 + [FaultFamily.NONE] * 3 + [FaultFamily.PRESSURE_SENSOR] * 4
    said_ready = False
    i = 0
    while True:
        family = families[i % len(families)]
        verdict = SampleVerdict.fault(family, 12.0 + i % 7)
        if memory.record(verdict, live) or i % 5 == 0:
            store.save_dtc_memory(memory)
        if not said_ready and memory.confirmed_dtcs():
            print("ready", flush=True)
            said_ready = True
        i += 1
    """
)


def test_kill_9_at_any_moment_loses_no_confirmed_dtc(tmp_path):
    rng = random.Random(20261214)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    for round_ in range(6):
        proc = subprocess.Popen(
            [sys.executable, "-c", WRITER, str(tmp_path)],
            stdout=subprocess.PIPE,
            env=env,
            text=True,
        )
        try:
            assert proc.stdout.readline().strip() == "ready"
            time.sleep(rng.uniform(0.0, 0.25))  # somewhere inside the write loop
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
        store = StateStore(tmp_path)
        memory = store.load_dtc_memory()
        assert store.set_aside == [], f"round {round_}: file corrupt after kill -9"
        assert P0401 in memory.confirmed_dtcs(), f"round {round_}: confirmed DTC lost"
        assert memory.permanent_dtcs()  # permanent DTCs survive too
        # A kill between creating the temporary file and os.replace may leave it behind: the next
        # start removes it.
        assert [p.name for p in tmp_path.iterdir()] == [DTC_MEMORY_FILE]


def test_unfinished_temporary_files_are_removed_at_start(tmp_path):
    StateStore(tmp_path).save_dtc_memory(confirmed_memory())
    stale = tmp_path / f".{DTC_MEMORY_FILE}.abc123.tmp"
    stale.write_bytes(b'{"version": 1, "rec')
    store = StateStore(tmp_path)
    assert not stale.exists()
    assert store.load_dtc_memory().confirmed_dtcs() == [P0401]
