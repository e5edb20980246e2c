"""Benchmark: random, malformed and brute-force UDS requests against the running service.

``python -m bench.uds_fuzz_bench`` runs the real service (the shipped model, a temporary
state directory, a test-only security secret, 3 attempts, a 1 s delay) on a python-can
``virtual`` bus, fed in real time by the engine simulation, and sends it ``--requests``
UDS requests over ISO-TP on its physical address, one at a time, each waited for up to P2
(50 ms; after NRC 0x78, P2* = 5 s): the valid service IDs with random lengths and bytes,
out-of-order sequences, brute-forced keys in order (extended session, seed, a random key),
and now and then the real tester's unlock followed by a routine start. Every 100 requests it
asks for mode 01 PID 0C physically and functionally.

It checks and reports: every answer well formed (a positive SID + 0x40, or ``7F SID NRC``
with an NRC of docs/uds.md), no protected routine run without security access in the
extended session (the service's routine actions are wrapped to record the state at the
moment they run), the lockouts (NRC 0x36) and the delays (0x37) met, every OBD probe
answered, the samples diagnosed during the run against the real time it took, and the
answer time's p50/p99. It prints the figures and writes them to ``docs/uds-fuzz-bench.md``.
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import math
import os
import platform
import random
import statistics
import sys
import tempfile
import time
import uuid
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

import can
import isotp

from service.runtime import Service
from service.settings import load_settings
from simulator.broadcast import SensorBroadcaster
from simulator.simulation import EngineSimulation

OUT = Path(__file__).resolve().parents[1] / "docs" / "uds-fuzz-bench.md"
SECRET = "uds-fuzz-bench-secret"  # the benchmark's own, never a deployment secret
ALLOWED_NRCS = {0x10, 0x11, 0x12, 0x13, 0x22, 0x24, 0x31, 0x33, 0x35, 0x36, 0x37, 0x7E, 0x7F}
SIDS = (0x10, 0x11, 0x14, 0x19, 0x22, 0x27, 0x31, 0x3E, 0x23, 0x2E, 0x85, 0x7F, 0xFF)
P2_S, P2_STAR_S = 0.050, 5.0
ANSWER_WAIT_S = 0.25
"""How long the tester waits for a first answer (final or NRC 0x78): P2 and a margin for a
loaded host; one arriving after P2 is counted late. No answer in this time: suppressed."""
WARM_UP_S = 12.0  # simulated before the run: past the trims' learning phase


@dataclass
class Tally:
    requests: int = 0
    positive: int = 0
    unanswered: int = 0
    unexpected_silence: list[str] = field(default_factory=list)
    """Unanswered requests that did not ask for suppression (bit 7 of a sub-function)."""
    malformed: list[str] = field(default_factory=list)
    nrcs: Counter[int] = field(default_factory=Counter)
    pending: int = 0
    late: int = 0
    """Answers (or NRC 0x78) that came after P2 = 50 ms."""
    send_timeouts: int = 0
    stray_answers: int = 0
    """Answers to an earlier request that arrived after the tester had given up on them."""
    routines_with_access: int = 0
    routines_without_access: list[str] = field(default_factory=list)
    obd_probes: int = 0
    obd_failures: int = 0
    latencies_s: list[float] = field(default_factory=list)


def _answers(request: bytes, answer: bytes) -> bool:
    """``answer`` is a positive or negative answer to ``request``'s service."""
    sid = request[0]
    return answer[0] == (sid + 0x40) & 0xFF or answer[:2] == bytes((0x7F, sid))


class Tester:
    """One can-isotp stack on 0x7E0/0x7E8 (and one on 0x7DF for the functional probe)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.notifier = can.Notifier(bus, [], timeout=0.05)
        params = {"tx_data_min_length": 8, "tx_padding": 0xAA, "blocking_send": True}
        self.physical = isotp.NotifierBasedCanStack(
            bus,
            self.notifier,
            address=isotp.Address(isotp.AddressingMode.Normal_11bits, txid=0x7E0, rxid=0x7E8),
            params=params,
            error_handler=lambda _e: None,
        )
        self.functional = isotp.NotifierBasedCanStack(
            bus,
            self.notifier,
            address=isotp.Address(isotp.AddressingMode.Normal_11bits, txid=0x7DF, rxid=0x7E9),
            params=params,
            error_handler=lambda _e: None,
        )
        self.physical.start()
        self.functional.start()

    def ask(self, request: bytes, tally: Tally | None = None) -> bytes | None:
        """The final answer (after any NRC 0x78), None when none came within P2."""
        while self.physical.available():
            self.physical.recv()
        start = time.perf_counter()
        try:
            self.physical.send(request, send_timeout=1.0)
        except isotp.BlockingSendFailure:  # no flow control for a multi-frame request
            if tally is not None:
                tally.send_timeouts += 1
            return None
        wait = ANSWER_WAIT_S
        first = True
        while True:
            received = self.physical.recv(block=True, timeout=wait)
            if received is None:
                return None
            answer = bytes(received)
            if not _answers(request, answer):
                if tally is not None:  # the late answer to an earlier request
                    tally.stray_answers += 1
                continue
            if first and tally is not None and time.perf_counter() - start > P2_S:
                tally.late += 1
            first = False
            if answer[:1] == b"\x7f" and answer[2:3] == b"\x78":
                if tally is not None:
                    tally.pending += 1
                wait = P2_STAR_S
                continue
            if tally is not None:
                tally.latencies_s.append(time.perf_counter() - start)
            return answer

    def stop(self) -> None:
        self.physical.stop()
        self.functional.stop()
        self.notifier.stop()


def _requests(rng: random.Random) -> list[bytes]:
    """One step of the fuzz: a request, or a short sequence in order."""
    roll = rng.random()
    if roll < 0.01:  # the real tester: unlocks, then starts a routine
        return [b"\x10\x03", b"\x27\x01", b"KEY", bytes((0x31, 0x01, 0x02, rng.choice((0, 1))))]
    if roll < 0.11:  # a brute-force attempt in order
        return [b"\x10\x03", b"\x27\x01", b"\x27\x02" + rng.randbytes(8)]
    sid = rng.choice(SIDS)
    if roll < 0.4:
        body = bytes((rng.choice((0x01, 0x02, 0x03, 0x81, 0x00)),))
        body += rng.choice((b"", b"\x02\x00", b"\x02\x01", bytes(8), b"\xff\xff\xff"))
        return [bytes((sid,)) + body]
    return [bytes((sid,)) + rng.randbytes(rng.randrange(0, 14))]


def _guard_routines(service: Service, tally: Tally) -> None:
    """Record the security state whenever a protected routine's action runs."""
    server = service.uds

    def guarded(name: str, action):  # noqa: ANN001, ANN202
        def run() -> object:
            if server.security.unlocked and server.session.current == 0x03:
                tally.routines_with_access += 1
            else:
                tally.routines_without_access.append(name)
            return action()

        return run

    actions = server.actions
    assert actions.relearn_trims is not None and actions.end_operation_cycle is not None
    server.actions = replace(
        actions,
        relearn_trims=guarded("relearn", actions.relearn_trims),
        end_operation_cycle=guarded("end-operation-cycle", actions.end_operation_cycle),
    )


def _check(request: bytes, answer: bytes | None, tally: Tally) -> None:
    tally.requests += 1
    if answer is None:
        tally.unanswered += 1
        suppressible = request[0] in (0x10, 0x11, 0x27, 0x31, 0x3E)
        if not (suppressible and len(request) > 1 and request[1] & 0x80):
            tally.unexpected_silence.append(request.hex())
        return
    sid = request[0]
    if answer[0] == 0x7F:
        if len(answer) != 3 or answer[1] != sid or answer[2] not in ALLOWED_NRCS:
            tally.malformed.append(f"{request.hex()} -> {answer.hex()}")
        tally.nrcs[answer[2]] += 1
    elif answer[0] == sid + 0x40:
        tally.positive += 1
    else:
        tally.malformed.append(f"{request.hex()} -> {answer.hex()}")


def _probe_obd(tester: Tester, tally: Tally) -> None:
    tally.obd_probes += 2
    answer = tester.ask(b"\x01\x0c")
    if answer is None or answer[:2] != b"\x41\x0c":
        tally.obd_failures += 1
    while tester.physical.available():
        tester.physical.recv()
    tester.functional.send(b"\x01\x0c", send_timeout=1.0)
    functional = tester.physical.recv(block=True, timeout=0.2)  # answers come on 0x7E8
    if functional is None or bytes(functional)[:2] != b"\x41\x0c":
        tally.obd_failures += 1


def run(requests: int, seed: int) -> tuple[Tally, float, int]:
    """The fuzz run; returns the tally, its wall time and the samples diagnosed meanwhile."""
    rng = random.Random(seed)
    tally = Tally()
    with tempfile.TemporaryDirectory(prefix="uds-fuzz-") as state:
        channel = f"uds-fuzz-{uuid.uuid4().hex[:8]}"
        engine_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        service_bus = can.Bus(interface="virtual", channel=channel)
        tester_bus = can.Bus(interface="virtual", channel=channel)
        settings = load_settings(
            state_dir=Path(state),
            uds_security_secret=SECRET,
            uds_security_max_attempts=3,
            uds_security_delay_s=1.0,
        )
        service = Service(service_bus, settings)
        _guard_routines(service, tally)
        broadcaster = SensorBroadcaster(engine_bus, EngineSimulation(seed=seed), speed=1.0)
        service.start()
        broadcaster.run_until(WARM_UP_S)
        assert service.wait_for_sample(WARM_UP_S - 0.5, timeout_s=30.0)
        broadcaster.start()  # real time from here: the watchdog stays fed
        tester = Tester(tester_bus)
        samples_before = service.status().samples
        start = time.monotonic()
        try:
            steps = 0
            while tally.requests < requests:
                seed_answer = b""
                for request in _requests(rng):
                    if request == b"KEY":
                        if seed_answer[:2] != b"\x67\x01":
                            break
                        key = hmac.new(SECRET.encode(), seed_answer[2:], hashlib.sha256)
                        request = b"\x27\x02" + key.digest()[:8]
                    answer = tester.ask(request, tally)
                    _check(request, answer, tally)
                    seed_answer = answer or b""
                steps += 1
                if steps % 100 == 0:
                    _probe_obd(tester, tally)
            elapsed = time.monotonic() - start
            samples = service.status().samples - samples_before
        finally:
            tester.stop()
            broadcaster.stop()
            service.stop()
            for bus in (engine_bus, service_bus, tester_bus):
                bus.shutdown()
    return tally, elapsed, samples


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, math.floor(q * len(ordered)))]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--requests", type=int, default=100_000, help="(default 100000)")
    parser.add_argument("--seed", type=int, default=22)
    parser.add_argument("--no-write", action="store_true", help=f"do not write {OUT.name}")
    args = parser.parse_args(argv)
    if args.requests < 1:
        parser.error("--requests must be >= 1")
    tally, elapsed, samples = run(args.requests, args.seed)
    expected = elapsed / 0.5
    lat = tally.latencies_s
    checks = {
        "answers well formed": not tally.malformed,
        "no silence but for suppressed positive answers": not tally.unexpected_silence,
        "no protected routine without access": not tally.routines_without_access,
        "lockouts reached (NRC 0x36) and delays kept (0x37)": tally.nrcs[0x36] > 0
        and tally.nrcs[0x37] > 0,
        "every OBD probe answered": tally.obd_failures == 0,
        "diagnosing throughout (samples >= 90 % of the run's periods)": samples
        >= 0.9 * expected - 2,
    }
    nrcs = ", ".join(f"0x{nrc:02X} {count}" for nrc, count in sorted(tally.nrcs.items()))
    lines = [
        f"{tally.requests} UDS requests in {elapsed:.1f} s: {tally.positive} positive, "
        f"{sum(tally.nrcs.values())} negative ({nrcs}), {tally.unanswered} unanswered "
        f"({len(tally.unexpected_silence)} without the suppress bit), {tally.pending} NRC 0x78",
        f"first answers after P2 = 50 ms: {tally.late}; answers after the tester's "
        f"{1000 * ANSWER_WAIT_S:.0f} ms: {tally.stray_answers}; requests without flow "
        f"control in 1 s: {tally.send_timeouts}",
        f"routines run with access: {tally.routines_with_access}; without: "
        f"{len(tally.routines_without_access)}",
        f"OBD probes: {tally.obd_probes}, unanswered or wrong: {tally.obd_failures}",
        f"samples diagnosed meanwhile: {samples} of {expected:.0f} periods",
        f"answer time: p50 {1000 * statistics.median(lat):.2f} ms, "
        f"p99 {1000 * _percentile(lat, 0.99):.2f} ms, max {1000 * max(lat):.2f} ms",
    ]
    lines += [f"{'ok  ' if ok else 'FAIL'} {name}" for name, ok in checks.items()]
    print("\n".join(lines))
    for bad in tally.malformed[:10]:
        print("malformed:", bad, file=sys.stderr)
    for silent in tally.unexpected_silence[:10]:
        print("unanswered:", silent, file=sys.stderr)
    if not args.no_write:
        OUT.write_text(
            "# UDS fuzz: random, malformed and brute-force requests against the service\n\n"
            "Written by `python -m bench.uds_fuzz_bench` (its docstring gives the method) on "
            f"{platform.machine()} with {os.cpu_count()} CPUs, Python "
            f"{platform.python_version()}, seed {args.seed}: the service in one process with "
            "the simulator at real time on a python-can `virtual` bus, one tester over "
            "can-isotp, 3 key attempts and a 1 s delay.\n\n"
            + "\n".join(f"- {line}" for line in lines)
            + "\n",
            encoding="utf-8",
        )
        print(f"written to {OUT}")
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
