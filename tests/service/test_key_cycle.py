"""The key cycle, as production ECUs keep it: no lost-communication DTC (U0100) before the
sensor frames have been seen alive once in the operation cycle, and key on with the engine
off is no fault of the air path (no monitor runs, no DTC, the trims learn nothing).

The real Service on a python-can virtual bus (tests/service/test_service_runtime.py's rig),
scanned with the project's scan tool; and the DTC memory's rule on its own.
"""

from __future__ import annotations

import math
import time

import can

from dbc.states import FaultFamily
from service.diagnostics.fault_frame import FaultType
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import DtcMemory, SampleVerdict
from service.engine_monitor import ENGINE_RUNNING_KRPM
from tests.service.test_service_runtime import CODEC, ask, make_rig, rigs, scan_client

__all__ = ["rigs"]  # the fixture, used by name

ENGINE_SPEED_THROTTLE, INTAKE_MANIFOLD = 0x120, 0x121


def _wait_until(condition, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.02)
    return condition()


def test_no_u0100_before_the_sensor_frames_are_seen_then_a_loss_is_a_fault(rigs, tmp_path):
    # Started well before the engine ECU sends (a hub, a bench, an ECU still booting): the
    # watchdog expires every period, 20 periods of no sample, more than confirm a DTC.
    rig = make_rig(
        rigs, tmp_path, watchdog_timeout_s=0.2, sample_period_s=0.1, stale_timeout_s=0.05
    )
    confirm_after = rig.service.settings.confirmed_after_samples
    assert _wait_until(
        lambda: rig.service.status().stale_periods >= 2 * confirm_after, timeout_s=10.0
    )
    memory = rig.service.memory
    assert memory.pending_dtcs() == [] and memory.confirmed_dtcs() == []
    with scan_client(rig) as client:
        assert ask(client, b"\x03") == b"\x43\x00"  # mode 03: no confirmed DTC
        assert ask(client, b"\x07") == b"\x47\x00"  # mode 07: no pending DTC
        assert ask(client, b"\x01\x01")[2] & 0x7F == 0
    # The frames come, then stop: that loss is a fault, as before.
    rig.run_until(1.0)
    assert memory.sensors_seen_this_cycle
    assert _wait_until(lambda: bool(memory.confirmed_dtcs()), timeout_s=10.0)
    assert [str(d) for d in memory.confirmed_dtcs()] == ["U0100"]


def _send_engine_off(bus: can.BusABC, start_s: float, end_s: float) -> None:
    """Key on, engine off: the ECU's frames with speed 0, the throttle closed, the manifold
    at barometric pressure and ambient temperature."""
    steps = round((end_s - start_s) * 100)
    for tick in range(steps):
        t = start_s + tick / 100.0
        frames = [
            (ENGINE_SPEED_THROTTLE, {"EngineSpeed": 0.0, "ThrottleAngle": 4.0}),
            (INTAKE_MANIFOLD, {"ManifoldPressure": 1.013, "ManifoldTemperature": 298.0}),
        ]
        for frame_id, values in frames:
            if frame_id == INTAKE_MANIFOLD and tick % 2:
                continue  # 20 ms cycle
            bus.send(
                can.Message(
                    arbitration_id=frame_id,
                    data=CODEC.encode(frame_id, values, tick),
                    is_extended_id=False,
                    timestamp=t,
                )
            )


def test_key_on_engine_off_is_no_fault_and_the_monitors_do_not_run(rigs, tmp_path):
    rig = make_rig(rigs, tmp_path)
    service = rig.service
    # 30 s with the key on before the engine starts at t = 0 (simulated time).
    _send_engine_off(rig.engine_bus, -30.0, 0.0)
    assert service.wait_for_sample(-0.5, timeout_s=30.0)
    off = [r for r in rig.reports if r.end_s <= -0.5]
    assert len(off) >= 55
    assert all(r.sample is not None and r.diagnosis is None for r in off)
    assert all(r.sample.engine_speed_krpm < ENGINE_RUNNING_KRPM for r in off if r.sample)
    assert not any(r.events for r in off)
    assert service.memory.pending_dtcs() == [] and service.memory.confirmed_dtcs() == []
    with service._lock:
        status = service.recorder.fault_status()
    assert status.fault_type is FaultType.NOT_READY and not status.sensor_comm_lost
    # Nothing learnt from a stopped engine: the trims' learning phase is still all ahead.
    trims = service.diagnosis.trims
    assert trims is not None and int(trims.learnt_samples) == 0
    assert service.status().diagnoses == 0
    with scan_client(rig) as client:
        # PID 01: no DTC, MIL off, the air-path monitors not complete (B bit 6, D bit 7).
        assert ask(client, b"\x01\x01") == bytes.fromhex("41 01 00 44 80 80")
        assert ask(client, b"\x01\x0c") == bytes.fromhex("41 0c 00 00")  # 0 rpm, answered
    # The engine starts: a healthy drive, diagnosed as ever; readiness completes.
    rig.run_until(40.0)
    assert service.memory.pending_dtcs() == [] and service.memory.confirmed_dtcs() == []
    assert not bool(trims.learning)
    with scan_client(rig) as client:
        assert ask(client, b"\x01\x01") == bytes.fromhex("41 01 00 04 80 00")
    running = [r for r in rig.reports if r.end_s > 12.0 and r.diagnosis is not None]
    assert len(running) > 40


def test_the_memory_enables_u0100_once_a_sample_was_seen_in_the_cycle():
    memory = DtcMemory()
    live = LiveValues()
    lost = SampleVerdict.lost_communication()
    for _ in range(30):
        assert memory.record(lost, live) == []
    assert not memory.sensors_seen_this_cycle and memory.confirmed_dtcs() == []
    memory.record(SampleVerdict.unknown(), live)  # a sample: the frames are alive
    assert memory.sensors_seen_this_cycle
    for _ in range(memory.config.confirmed_after_samples):
        memory.record(lost, live)
    assert [str(d) for d in memory.confirmed_dtcs()] == ["U0100"]
    memory.end_operation_cycle()  # key off: the next cycle waits for the frames again
    assert not memory.sensors_seen_this_cycle
    memory.clear()
    for _ in range(30):
        memory.record(lost, live)
    assert memory.pending_dtcs() == []
    # An engine that is not running is a sample: U0100 passes, the air-path monitors do not
    # run (readiness stays incomplete).
    for _ in range(30):
        memory.record(SampleVerdict.unknown(), live)
    assert not any(memory.monitor_complete(f) for f in FaultFamily if f is not FaultFamily.NONE)
    assert math.isclose(memory.since_clear_s, 30.0)
