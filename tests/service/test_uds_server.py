"""The UDS server's pure parts, byte for byte: the checks and their NRCs, the session and
its S3 timeout, security access with its lockout (surviving a restart), the status byte."""

from __future__ import annotations

import hashlib
import hmac
import time

import pytest

from dbc.states import FaultFamily
from dbc.uds import DIDS, DtcStatusBit
from service.bus.pending import DeferredAnswer, run_deferred
from service.diagnostics.dtc_table import FAMILY_DTC, LOST_COMMUNICATION_DTC
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import MONITORED_DTCS, DebounceConfig, DtcMemory, SampleVerdict
from service.uds import UdsActions, UdsServer, UdsView, is_uds_request
from service.uds.dtc_status import dtc_number, status_byte
from service.uds.security import SecurityConfig, SecurityState

SECRET = b"test-only-secret"  # never a deployment secret: the tests' own
LIVE = LiveValues(0.61, 331.2, 3.42, 30.0, True, True)
CONFIG = DebounceConfig(pending_after_samples=2, confirmed_after_samples=4, passed_after_samples=3)
P0401 = FAMILY_DTC[FaultFamily.EGR]
P0106 = FAMILY_DTC[FaultFamily.PRESSURE_SENSOR]


class Clock:
    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class Ecu:
    """A UDS server over a DTC memory, with recorded actions and injected clocks."""

    def __init__(self, secret=SECRET, state=None, memory=None, trims=True):
        self.memory = memory or DtcMemory(CONFIG)
        self.clock = Clock()
        self.wall = Clock(1.7e9)
        self.calls: list[str] = []
        self.saved_security: list[dict] = []
        self.learning = True
        actions = UdsActions(
            clear_diagnostics=lambda: self.calls.append("clear") or self.memory.clear(),
            save_state=lambda: self.calls.append("save"),
            restart=lambda: self.calls.append("restart"),
            relearn_trims=(lambda: self.calls.append("relearn")) if trims else None,
            end_operation_cycle=lambda: self.calls.append("end-cycle"),
            persist_security=self.saved_security.append,
        )
        self.server = UdsServer(
            self.view,
            actions,
            security=SecurityConfig(secret=secret, max_attempts=3, delay_s=10.0),
            security_state=state,
            clock=self.clock,
            wall_clock=self.wall,
            random_bytes=lambda n: bytes(range(1, n + 1)),
        )

    def view(self) -> UdsView:
        return UdsView(
            LIVE,
            self.memory.copy(),
            software_version="0.1.0",
            model_sha256=hashlib.sha256(b"model").digest(),
            decided_state=3,
            fault_type=2,
            fault_size_percent=-12.5,
            residuals=(0.01, -0.02, 0.3, 0.0),
            trims=(0.001, 0.0, -0.08, 0.0),
            trims_learning=self.learning,
        )

    def ask(self, hex_request: str) -> str | None:
        answer = self.server.handle(bytes.fromhex(hex_request))
        if isinstance(answer, DeferredAnswer):
            answer = run_deferred(answer, lambda _p: None, pending_after_s=5.0)
            # the transport runs ``after`` once the answer is out
        return None if answer is None else answer.hex(" ").upper()

    def unlock(self) -> None:
        assert self.ask("10 03").startswith("50 03")
        seed = bytes.fromhex(self.ask("27 01")[6:])
        key = hmac.new(SECRET, seed, hashlib.sha256).digest()[:8]
        assert self.ask("27 02" + key.hex()) == "67 02"


def fail(memory: DtcMemory, family: FaultFamily, n: int) -> None:
    for _ in range(n):
        memory.record(SampleVerdict.fault(family, 20.0), LIVE)


def test_uds_and_obd_service_ids_do_not_overlap():
    assert not any(is_uds_request(bytes((sid,))) for sid in range(0x01, 0x0B))
    assert all(is_uds_request(bytes((sid, 0))) for sid in (0x10, 0x19, 0x22, 0x3E))


def test_unknown_service_and_session_control_with_timing():
    ecu = Ecu()
    assert ecu.ask("23 00") == "7F 23 11"
    assert ecu.ask("85 01") == "7F 85 11"
    # P2 = 50 ms, P2* = 5000 ms in 10 ms units
    assert ecu.ask("10 03") == "50 03 00 32 01 F4"
    assert ecu.ask("10 01") == "50 01 00 32 01 F4"
    assert ecu.ask("10 02") == "7F 10 12"  # programming session: not supported
    assert ecu.ask("10") == "7F 10 13"
    assert ecu.ask("10 03 00") == "7F 10 13"
    assert ecu.ask("10 83") is None  # suppressPosRspMsgIndicationBit
    assert ecu.server.session.current == 0x03


def test_tester_present_and_the_s3_timeout():
    ecu = Ecu()
    ecu.ask("10 03")
    for _ in range(5):  # 4 s apart, each within S3 = 5 s
        ecu.clock.t += 4.0
        assert ecu.ask("3E 00") == "7E 00"
    assert ecu.ask("22 F1 86") == "62 F1 86 03"
    ecu.clock.t += 4.0
    assert ecu.ask("3E 80") is None  # suppressed, but it restarts S3 all the same
    ecu.clock.t += 4.0
    assert ecu.ask("22 F1 86") == "62 F1 86 03"
    assert ecu.ask("3E 01") == "7F 3E 12"
    assert ecu.ask("3E 00 00") == "7F 3E 13"
    ecu.clock.t += 5.1
    assert ecu.ask("22 F1 86") == "62 F1 86 01"  # back in the default session
    assert ecu.server.session.timeouts == 1


def test_session_change_and_timeout_lock_security():
    ecu = Ecu()
    ecu.unlock()
    assert ecu.server.security.unlocked
    ecu.ask("10 03")  # extended -> extended is a transition too
    assert not ecu.server.security.unlocked
    ecu.unlock()
    ecu.clock.t += 6.0
    assert ecu.ask("31 01 02 00") == "7F 31 7E"  # timed out: default session
    assert not ecu.server.security.unlocked


def test_security_access_needs_the_extended_session_and_a_seed():
    ecu = Ecu()
    assert ecu.ask("27 01") == "7F 27 7F"
    ecu.ask("10 03")
    assert ecu.ask("27 02" + "00" * 8) == "7F 27 24"  # no seed asked for
    assert ecu.ask("27 03") == "7F 27 12"
    assert ecu.ask("27 01 00") == "7F 27 13"
    assert ecu.ask("27 01") == "67 01 01 02 03 04 05 06 07 08"
    assert ecu.ask("27 02 00") == "7F 27 13"  # key of the wrong length: seed kept
    ecu.unlock()
    assert ecu.ask("27 01") == "67 01 " + " ".join(["00"] * 8)  # unlocked: zero seed


def test_disabled_security_refuses_every_protected_routine():
    ecu = Ecu(secret=None)
    ecu.ask("10 03")
    assert ecu.ask("27 01") == "7F 27 11"
    assert ecu.ask("31 01 02 00") == "7F 31 33"
    assert ecu.calls == []


def test_invalid_keys_lock_out_and_the_lockout_survives_a_restart():
    ecu = Ecu()
    ecu.ask("10 03")
    for expected in ("7F 27 35", "7F 27 35", "7F 27 36"):
        ecu.ask("27 01")
        assert ecu.ask("27 02" + "FF" * 8) == expected
    assert ecu.saved_security[-1]["failed_attempts"] == 3
    assert ecu.ask("27 01") == "7F 27 37"
    assert ecu.ask("31 01 02 00") == "7F 31 33"
    # A restart 4 s later reads the persisted state: the delay goes on.
    restarted = Ecu(state=SecurityState.from_dict(ecu.saved_security[-1]))
    restarted.wall.t = ecu.wall.t + 4.0
    restarted.ask("10 03")
    assert restarted.ask("27 01") == "7F 27 37"
    restarted.wall.t += 6.1
    assert restarted.ask("27 01").startswith("67 01")  # delay over: attempts from zero
    assert restarted.saved_security[-1]["failed_attempts"] == 0
    restarted.unlock()


def test_a_clock_set_back_does_not_stretch_the_delay():
    state = SecurityState(failed_attempts=3, delay_until_s=1.7e9 + 1e6)
    ecu = Ecu(state=state)
    ecu.ask("10 03")
    assert ecu.ask("27 01") == "7F 27 37"
    ecu.wall.t += 10.1  # capped at delay_s from now
    assert ecu.ask("27 01").startswith("67 01")


def test_routine_control_relearn():
    ecu = Ecu()
    assert ecu.ask("31 03 02 00") == "7F 31 24"  # results before a start
    assert ecu.ask("31 01 02 00") == "7F 31 7E"  # default session
    ecu.ask("10 03")
    assert ecu.ask("31 01 02 00") == "7F 31 33"  # no security access
    ecu.unlock()
    assert ecu.ask("31 04 02 00") == "7F 31 12"
    assert ecu.ask("31 01 02") == "7F 31 13"
    assert ecu.ask("31 01 12 34") == "7F 31 31"
    assert ecu.ask("31 02 02 00") == "7F 31 12"  # relearning cannot be stopped
    assert ecu.ask("31 01 02 00") == "71 01 02 00"
    assert ecu.calls == ["relearn"]
    assert ecu.ask("31 03 02 00") == "71 03 02 00 01"  # learning
    ecu.learning = False
    assert ecu.ask("31 03 02 00") == "71 03 02 00 02"  # learnt
    assert ecu.ask("31 81 02 01") is None  # suppressed positive answer
    assert ecu.calls == ["relearn", "end-cycle"]


def test_relearn_without_trims_is_conditions_not_correct():
    ecu = Ecu(trims=False)
    ecu.unlock()
    assert ecu.ask("31 01 02 00") == "7F 31 22"


def test_ecu_reset_saves_before_answering_and_restarts_after():
    ecu = Ecu()
    ecu.unlock()
    answer = ecu.server.handle(bytes.fromhex("11 03"))
    assert isinstance(answer, DeferredAnswer)
    sent: list[bytes] = []
    final = run_deferred(answer, sent.append, pending_after_s=5.0)
    assert final == b"\x51\x03" and ecu.calls == ["save"]
    answer.after()
    assert ecu.calls == ["save", "restart"]
    assert ecu.server.session.current == 0x01 and not ecu.server.security.unlocked
    assert ecu.ask("11 01") == "7F 11 12"  # hard reset: not supported
    assert ecu.ask("11 03 00") == "7F 11 13"


def test_a_slow_answer_sends_response_pending_first():
    def slow() -> bytes:
        time.sleep(0.1)
        return b"\x51\x03"

    sent: list[bytes] = []
    final = run_deferred(DeferredAnswer(0x11, slow), sent.append, pending_after_s=0.01)
    assert sent == [b"\x7f\x11\x78"] and final == b"\x51\x03"
    # suppressed positive answer: sent anyway once 0x78 has been (ISO 14229-1)
    final = run_deferred(
        DeferredAnswer(0x11, slow, suppress_positive=True), sent.append, pending_after_s=0.01
    )
    assert final == b"\x51\x03"
    fast = DeferredAnswer(0x11, lambda: b"\x51\x03", suppress_positive=True)
    assert run_deferred(fast, sent.append) is None


def test_read_data_by_identifier_several_dids():
    ecu = Ecu()
    answer = bytes.fromhex(ecu.ask("22 F1 90 01 02 01 32 F1 86"))
    assert answer[:3] == b"\x62\xf1\x90" and answer[3:20] == b"WFD0APFD000000001"
    rest = answer[20:]
    assert rest[:4] == bytes.fromhex("0102") + (3420 * 4).to_bytes(2, "big")
    assert rest[4:8] == bytes.fromhex("0132") + (-1250).to_bytes(2, "big", signed=True)
    assert rest[8:] == bytes.fromhex("F186 01")
    assert ecu.ask("22 12 34 F1 86") == "62 F1 86 01"  # unknown DIDs left out
    assert ecu.ask("22 12 34") == "7F 22 31"
    assert ecu.ask("22 F1") == "7F 22 13"
    assert ecu.ask("22") == "7F 22 13"
    assert ecu.ask("22" + "F186" * 17) == "7F 22 13"
    sha = bytes.fromhex(ecu.ask("22 F1 F0"))[3:]
    assert sha == hashlib.sha256(b"model").digest()
    for did, spec in DIDS.items():
        data = bytes.fromhex(ecu.ask(f"22 {did:04X}"))[3:]
        assert len(data) == spec.length, hex(did)


def test_stale_values_are_not_available():
    ecu = Ecu()
    ecu.view = lambda: UdsView(LiveValues(), DtcMemory(CONFIG))  # type: ignore[method-assign]
    ecu.server.view = ecu.view
    assert ecu.ask("22 01 00 01 10 01 30") == "62 01 00 FF FF 01 10 80 00 01 30 FF"
    assert DIDS[0x0100].decode(b"\xff\xff") is None


def test_status_byte_through_the_dtc_life_cycle():
    memory = DtcMemory(CONFIG)
    record = memory.record_of(P0401)
    assert status_byte(record) == 0x50  # nothing completed yet
    fail(memory, FaultFamily.EGR, 2)  # pending
    assert status_byte(record) == 0x01 | 0x02 | 0x04 | 0x20  # 0x27
    fail(memory, FaultFamily.EGR, 2)  # confirmed, MIL
    assert status_byte(record) == 0xAF
    for _ in range(3):  # a passing run: test passed, pending cleared, MIL stays
        memory.record(SampleVerdict.fault_free(), LIVE)
    assert status_byte(record) == 0x02 | 0x08 | 0x20 | 0x80
    memory.end_operation_cycle()
    assert status_byte(record) == 0x08 | 0x20 | 0x40 | 0x80
    memory.clear()
    assert status_byte(memory.record_of(P0401)) == 0x50
    assert DtcStatusBit(0x50) == (
        DtcStatusBit.TEST_NOT_COMPLETED_SINCE_LAST_CLEAR
        | DtcStatusBit.TEST_NOT_COMPLETED_THIS_OPERATION_CYCLE
    )


def test_read_dtc_information():
    ecu = Ecu()
    fail(ecu.memory, FaultFamily.EGR, 4)  # P0401 confirmed, stores the freeze frame
    p0401 = f"{dtc_number(P0401):06X}"
    assert p0401 == "040192"
    assert ecu.ask("19 01 08") == "59 01 FF 04 00 01"
    assert ecu.ask("19 02 08") == "59 02 FF 04 01 92 AF"
    assert ecu.ask("19 02 00") == "59 02 FF"
    supported = bytes.fromhex(ecu.ask("19 0A"))
    assert len(supported) == 3 + 4 * len(MONITORED_DTCS)  # the 6 air-path ones, 10 ambient
    u0100 = dtc_number(LOST_COMMUNICATION_DTC)
    assert u0100 == 0xC10087
    assert ecu.ask("19 03") == "59 03 04 01 92 01"
    snapshot = bytes.fromhex(ecu.ask(f"19 04 {p0401} FF"))
    assert snapshot[:8] == bytes.fromhex("59 04 04 01 92 AF 01 05")
    assert snapshot[8:12] == bytes.fromhex("0100") + (6100).to_bytes(2, "big")  # 61.00 kPa
    assert snapshot[-4:] == bytes.fromhex("0132") + (2000).to_bytes(2, "big")  # 20 %
    p0106 = f"{dtc_number(P0106):06X}"
    # the MAP monitor ran and passed (it passes while the EGR one fails): status 00, no frame
    assert ecu.ask(f"19 04 {p0106} 01") == f"59 04 {p0106[:2]} {p0106[2:4]} {p0106[4:]} 00"
    assert ecu.ask(f"19 04 {p0401} 02") == "7F 19 31"
    assert ecu.ask("19 04 12 34 56 01") == "7F 19 31"
    extended = ecu.ask(f"19 06 {p0401} FF")
    assert extended == "59 06 04 01 92 AF 01 00 01 02 00 00 03 07 D0"
    assert ecu.ask(f"19 06 {p0401} 02") == "59 06 04 01 92 AF 02 00 00"
    assert ecu.ask(f"19 06 {p0401} 04") == "7F 19 31"
    assert ecu.ask("19 07 FF 08") == "7F 19 12"
    assert ecu.ask("19 82 08") == "7F 19 12"  # no suppress bit on 0x19
    assert ecu.ask("19 02") == "7F 19 13"
    assert ecu.ask("19") == "7F 19 13"


def test_fault_detection_counter_of_prefailed_dtcs():
    ecu = Ecu()
    assert ecu.ask("19 14") == "59 14"
    fail(ecu.memory, FaultFamily.EGR, 1)  # one of the two failing samples of the threshold
    assert ecu.ask("19 14") == "59 14 04 01 92 40"  # +64: pre-failed
    fail(ecu.memory, FaultFamily.EGR, 1)  # detected: +127, no longer pre-failed
    assert ecu.ask("19 14") == "59 14"
    assert ecu.ask("19 14 00") == "7F 19 13"


def test_clear_diagnostic_information_is_mode_04():
    ecu = Ecu()
    fail(ecu.memory, FaultFamily.EGR, 4)
    assert ecu.ask("14 FF FF 33") == "7F 14 31"
    assert ecu.ask("14 FF FF") == "7F 14 13"
    assert ecu.ask("14 FF FF FF") == "54"
    assert ecu.calls == ["clear"]
    # every DTC of the table (P2279 P0401 P0106 P0111 U0100 P1110 P1111, then the ambient
    # sensors' P2226-P2230 P0070-P0074, then the vehicle mode's P0068) back to 0x50
    assert ecu.ask("19 02 FF") == (
        "59 02 FF 22 79 7A 50 04 01 92 50 01 06 64 50 01 11 64 50 C1 00 87 50 11 10 00 50"
        " 11 11 00 50 22 26 29 50 22 27 64 50 22 28 16 50 22 29 17 50 22 30 2F 50"
        " 00 70 29 50 00 71 64 50 00 72 16 50 00 73 17 50 00 74 2F 50"
        " 00 68 64 50"
    )
    assert ecu.memory.permanent_dtcs() == [P0401]  # stays, as after mode 04


def test_security_config_is_validated():
    with pytest.raises(ValueError, match="at least 8 bytes"):
        SecurityConfig(secret=b"short")
    with pytest.raises(ValueError, match="unknown"):
        SecurityConfig(algorithm="rot13")
    with pytest.raises(ValueError):
        SecurityState.from_dict({"version": 1, "failed_attempts": -1, "delay_until_s": 0})


def test_the_lockout_survives_a_restart_through_the_state_directory(tmp_path):
    from types import SimpleNamespace

    from pydantic import SecretStr

    from service.state_store import StateStore
    from service.uds.endpoint import SECURITY_STATE_FILE, build_server

    settings = SimpleNamespace(
        uds_security_secret=SecretStr(SECRET.decode()),
        uds_security_algorithm="hmac-sha256",
        uds_security_max_attempts=2,
        uds_security_delay_s=60.0,
    )
    ecu = Ecu()
    actions = ecu.server.actions

    def server():
        return build_server(settings, StateStore(tmp_path), ecu.view, actions)

    first = server()
    first.handle(bytes.fromhex("1003"))
    for expected in (0x35, 0x36):
        first.handle(bytes.fromhex("2701"))
        answer = run_deferred(first.handle(bytes.fromhex("2702") + bytes(8)), lambda _p: None)
        assert answer == bytes((0x7F, 0x27, expected))
    assert (tmp_path / SECURITY_STATE_FILE).is_file()
    second = server()  # a restart: a new server on the same state directory
    second.handle(bytes.fromhex("1003"))
    assert second.handle(bytes.fromhex("2701")) == bytes.fromhex("7F2737")
    # a corrupt state file is set aside, and the server starts clean (logged by name)
    (tmp_path / SECURITY_STATE_FILE).write_text("{not json")
    third = server()
    third.handle(bytes.fromhex("1003"))
    assert third.handle(bytes.fromhex("2701"))[:2] == b"\x67\x01"


ALLOWED_NRCS = {0x10, 0x11, 0x12, 0x13, 0x22, 0x24, 0x31, 0x33, 0x35, 0x36, 0x37, 0x7E, 0x7F}


def test_random_and_malformed_requests_never_run_a_routine_without_access():
    """20,000 requests: valid SIDs with random lengths and bytes, out-of-order sequences,
    brute-forced keys, now and then the real tester's unlock. Every answer is well formed,
    no protected routine runs without access, and the invalid keys lock access out."""
    import random

    rng = random.Random(22)
    ecu = Ecu()
    server = ecu.server
    ran_without_access: list[str] = []

    def guarded(name):
        def action():
            if not server.security.unlocked or server.session.current != 0x03:
                ran_without_access.append(name)
            ecu.calls.append(name)

        return action

    server.actions = UdsActions(
        clear_diagnostics=ecu.memory.clear,
        save_state=lambda: None,
        restart=lambda: None,
        relearn_trims=guarded("relearn"),
        end_operation_cycle=guarded("end-cycle"),
        persist_security=ecu.saved_security.append,
    )
    sids = [0x10, 0x11, 0x14, 0x19, 0x22, 0x27, 0x31, 0x3E, 0x23, 0x2E, 0x85, 0x7F, 0xFF]
    lockouts = 0
    for _ in range(20_000):
        ecu.clock.t += rng.choice((0.0, 0.01, 1.0, 6.0))
        ecu.wall.t += rng.choice((0.0, 0.1, 5.0))
        sid = rng.choice(sids)
        if rng.random() < 0.02:  # the real tester: unlocks, then starts a routine
            server.handle(b"\x10\x03")
            seed = server.handle(b"\x27\x01")
            if isinstance(seed, bytes) and seed[:2] == b"\x67\x01":
                key = hmac.new(SECRET, seed[2:], hashlib.sha256).digest()[:8]
                server.handle(b"\x27\x02" + key)
            sid, request = 0x31, bytes((0x31, 0x01, 0x02, rng.choice((0x00, 0x01))))
        elif rng.random() < 0.1:  # a brute-force attempt in order: session, seed, key
            server.handle(b"\x10\x03")
            server.handle(b"\x27\x01")
            sid, request = 0x27, b"\x27\x02" + rng.randbytes(8)
        elif rng.random() < 0.3:
            request = bytes((sid, rng.choice((0x01, 0x02, 0x03, 0x81, 0x00))))
            request += rng.choice((b"", b"\x02\x00", b"\x02\x01", bytes(8), b"\xff\xff\xff"))
        else:
            request = bytes((sid,)) + rng.randbytes(rng.randrange(0, 12))
        answer = server.handle(request)
        if isinstance(answer, DeferredAnswer):
            answer = run_deferred(answer, lambda _p: None, pending_after_s=5.0)
        if answer is None:
            continue
        if answer[0] == 0x7F:
            assert len(answer) == 3 and answer[1] == sid and answer[2] in ALLOWED_NRCS, answer
            lockouts += answer[2] == 0x36
        else:
            assert answer[0] == sid + 0x40, (request, answer)
    assert ran_without_access == []
    assert lockouts > 0  # brute-forced keys met the attempt limit
    assert {"relearn", "end-cycle"} <= set(ecu.calls)  # run, by the tester with the key


def test_two_faults_at_once_each_have_their_own_snapshot():
    ecu = Ecu()
    two = SampleVerdict(FaultFamily.LEAK, 12.0, also=((FaultFamily.TEMP_SENSOR, -15.0),))
    for _ in range(4):
        ecu.memory.record(two, LIVE)
    p2279 = f"{dtc_number(FAMILY_DTC[FaultFamily.LEAK]):06X}"
    p0111 = f"{dtc_number(FAMILY_DTC[FaultFamily.TEMP_SENSOR]):06X}"
    listed = ecu.ask("19 03").replace(" ", "")
    assert listed[:4] == "5903" and {listed[4:12], listed[12:20]} == {p2279 + "01", p0111 + "01"}
    for number, size in ((p2279, 1200), (p0111, -1500)):
        snapshot = bytes.fromhex(ecu.ask(f"19 04 {number} FF"))
        assert snapshot[6:8] == bytes.fromhex("01 05")  # the record, five DIDs
        assert snapshot[-4:] == bytes.fromhex("0132") + size.to_bytes(2, "big", signed=True)
