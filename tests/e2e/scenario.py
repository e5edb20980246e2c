"""The end-to-end scenario shared by the hub test and the real-SocketCAN test.

Each step starts or stops the real console scripts as OS processes and checks what a user
would see: the service's log, the fault frame on the bus (decoded with cantools from
dbc/engine.dbc), and what ``obd-scan ... --json`` reports. ``time_scale`` stretches every
wait: inside the emulated VM a Python process takes tens of seconds to start.
"""

from __future__ import annotations

import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools
import pytest

from tests.support import (
    REPO,
    BusConfig,
    Process,
    ProcessGroup,
    console_script,
    run_command,
    wait_for,
)

FAULT = "pressure-sensor:1.2@3s"  # manifold pressure sensor 20 % over reading from t = 3 s
CODE = "P0106"
# The service's own DTC for stale sensor frames. It may be set besides CODE whenever the
# sensor frames stopped for longer than its debounce, e.g. while the service is restarted
# without the simulator; nothing else may be.
LOST_COMMUNICATION = "U0100"
SIZE_PERCENT = 20.0
SIZE_TOLERANCE = 5.0  # half the step between the Table 1 sizes of the family
FAULT_FRAME_ID = 0x3D0
SENSOR_FRAME_ID = 0x120
HEALTHCHECK = REPO / "docker" / "healthcheck.py"
_STARTING = re.compile(r"starting: model=(?P<origin>\S+) state_dir=\S+ dtcs=(?P<dtcs>\S+)")


def load_dbc() -> cantools.database.can.Database:
    db = cantools.database.load_file(str(REPO / "dbc" / "engine.dbc"))
    assert isinstance(db, cantools.database.can.Database)
    return db


def only_lost_communication_besides(code: str, dtcs: list[dict[str, Any]]) -> bool:
    """``code`` is among ``dtcs`` and any other one is the lost-communication DTC."""
    codes = {d["code"] for d in dtcs}
    return code in codes and codes <= {code, LOST_COMMUNICATION}


class FaultFrameWatch:
    """The test's own view of the bus: the service's FdiFaultStatus frames, decoded."""

    def __init__(self, bus: BusConfig) -> None:
        self.db = load_dbc()
        self.bus = can.Bus(
            interface=bus.interface,
            channel=bus.channel,
            can_filters=[{"can_id": FAULT_FRAME_ID, "can_mask": 0x7FF, "extended": False}],
        )

    def close(self) -> None:
        self.bus.shutdown()

    def frames_for(self, duration_s: float) -> list[dict[str, Any]]:
        """Every fault frame that arrives within ``duration_s``, decoded."""
        frames: list[dict[str, Any]] = []
        deadline = time.monotonic() + duration_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.bus.recv(timeout=left)
            if msg is not None and msg.arbitration_id == FAULT_FRAME_ID:
                frames.append(self._decode(msg))
        return frames

    def _decode(self, msg: can.Message) -> dict[str, Any]:
        decoded = self.db.decode_message(FAULT_FRAME_ID, bytes(msg.data))
        assert isinstance(decoded, dict)
        return dict(decoded)

    def wait(self, what: str, accept: Callable[[dict[str, Any]], bool], timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        last: dict[str, Any] | None = None
        while (left := deadline - time.monotonic()) > 0:
            msg = self.bus.recv(timeout=min(left, 1.0))
            if msg is None or msg.arbitration_id != FAULT_FRAME_ID:
                continue
            last = self._decode(msg)
            if accept(last):
                return last
        raise AssertionError(f"no fault frame with {what} within {timeout_s} s; last: {last}")


@dataclass
class Scenario:
    processes: ProcessGroup
    bus: BusConfig
    state_dir: Path
    time_scale: float = 1.0
    service_args: tuple[str, ...] = ()
    service: Process | None = None
    simulator: Process | None = None

    # --- the parts ------------------------------------------------------------------------

    def start_service(self) -> tuple[str, list[str]]:
        """``fdi-service run``; returns the model origin and the DTCs it starts with."""
        self.service = self.processes.start(
            "fdi-service",
            [console_script("fdi-service"), "run", *self.bus.args()]
            + ["--state-dir", str(self.state_dir), "--status-interval-s", "2"]
            + list(self.service_args),
        )
        service = self.service

        def started() -> re.Match[str] | None:
            service.assert_alive()
            return _STARTING.search(service.log())

        match = wait_for("the service to start", started, timeout_s=30 * self.time_scale)
        dtcs = match["dtcs"]
        return match["origin"], [] if dtcs == "none" else dtcs.split(",")

    def start_simulator(self, *, fault: bool) -> Process:
        argv = [console_script("engine-sim"), "run", *self.bus.args()]
        self.simulator = self.processes.start("engine-sim", argv + (["--fault", FAULT] * fault))
        simulator = self.simulator

        def broadcasting() -> bool | None:
            simulator.assert_alive()
            return True if "broadcasting from" in simulator.log() else None

        wait_for("the simulator to broadcast", broadcasting, timeout_s=30 * self.time_scale)
        return simulator

    def scan(self, *argv: str) -> Any:
        """``obd-scan ARGV --json`` on the bus; its JSON answer (exit status 0 required)."""
        done = run_command(
            [console_script("obd-scan"), *argv, "--json", *self.bus.args()]
            + ["--timeout", f"{0.5 * self.time_scale:g}"],
            timeout_s=60 * self.time_scale,
        )
        assert done.returncode == 0, f"obd-scan {' '.join(argv)}: exit {done.returncode}\n{done}"
        return done.json()

    def dtcs(self, details: bool = False) -> dict[str, Any]:
        (ecu,) = self.scan("dtc", *([] if details else ["--no-details"]))["ecus"]
        assert ecu["ecu_id"] == "0x7E8"
        return dict(ecu)

    def watch(self) -> FaultFrameWatch:
        return FaultFrameWatch(self.bus)

    # --- the steps ------------------------------------------------------------------------

    def check_confirmed_dtc_and_size(self) -> dict[str, Any]:
        """The fault becomes a confirmed DTC; ``obd-scan dtc`` tells its code and size."""
        watch = self.watch()
        try:
            frame = watch.wait(
                f"{CODE} confirmed",
                lambda f: str(f["DtcStatus"]) == "Confirmed" and f["ActiveDtc"] == 0x0106,
                timeout_s=60 * self.time_scale,
            )
        finally:
            watch.close()
        assert str(frame["MilStatus"]) == "On"
        assert str(frame["FaultType"]) == "ManifoldPressureSensor"
        assert frame["FaultSize"] == pytest.approx(SIZE_PERCENT, abs=SIZE_TOLERANCE)

        ecu = self.dtcs(details=True)
        (dtc,) = [d for d in ecu["dtcs"]["confirmed"] if d["code"] == CODE]
        assert only_lost_communication_besides(CODE, ecu["dtcs"]["confirmed"])
        assert dtc["description"].startswith("Manifold Absolute Pressure")
        (size,) = dtc["tests"]
        assert size["unit"] == "%" and not size["passed"]
        assert size["value"] == pytest.approx(SIZE_PERCENT, abs=SIZE_TOLERANCE)
        assert ecu["status"]["mil_on"]
        frame_0 = {v["name"]: v["value"] for v in ecu["freeze_frames"]["0"]}
        assert frame_0["FREEZE_DTC"] == CODE
        return ecu

    def check_health_checks(self) -> None:
        """The containers' HEALTHCHECK command sees both parts on the bus."""
        for frame_id in (FAULT_FRAME_ID, SENSOR_FRAME_ID):
            check = run_command(
                [sys.executable, str(HEALTHCHECK), "--frame-id", hex(frame_id)]
                + ["--timeout", f"{5 * self.time_scale:g}"],
                timeout_s=60 * self.time_scale,
                **self.bus.env(),
            )
            assert check.returncode == 0, check

    def restart_service_without_sensor_frames(self) -> None:
        """What must survive a restart: the confirmed DTC and the adapted model.

        The simulator is stopped first, so the restarted service cannot detect the fault
        anew: what it reports comes from its state directory.
        """
        assert self.simulator is not None and self.service is not None
        assert self.simulator.stop() == 0
        # A clean stop records every sample still queued before it saves: under emulation
        # (the SocketCAN VM) the diagnosis can be a minute of samples behind during a fault.
        assert self.service.stop(timeout_s=300.0) == 0, self.service.log()[-3000:]
        assert "stopped: " in self.service.log()
        assert (self.state_dir / "dtc-memory.json").is_file()
        assert (self.state_dir / "adapted-model.npz").is_file()

        origin, dtcs = self.start_service()
        assert origin == "adapted"
        assert CODE in dtcs
        ecu = self.dtcs()
        assert only_lost_communication_besides(CODE, ecu["dtcs"]["confirmed"])
        assert ecu["status"]["mil_on"]

    def clear_with_the_engine_off_then_run_healthy(self) -> None:
        """Mode 04 through ``obd-scan clear``, as a technician clears with the engine off.

        With no sensor frames the service can neither heal P0106 nor detect it anew, so what
        the clear did is what is read back however slowly the commands start: P0106 gone from
        the confirmed DTCs, still a permanent DTC (mode 04 does not erase those). Then the
        engine runs without the fault and the service diagnoses it without setting P0106.
        """
        assert self.simulator is not None and not self.simulator.alive()
        done = run_command(
            [console_script("obd-scan"), "clear", "--yes", *self.bus.args()]
            + ["--timeout", f"{0.5 * self.time_scale:g}"],
            timeout_s=60 * self.time_scale,
        )
        assert done.returncode == 0, done
        assert "cleared" in done.stdout
        assert "service 04: DTCs, freeze frame and monitor results cleared" in self.service_log()
        ecu = self.dtcs()
        confirmed = {d["code"] for d in ecu["dtcs"]["confirmed"]}
        # Only U0100 may be confirmed again: the sensor frames are still missing.
        assert confirmed <= {LOST_COMMUNICATION}, confirmed
        assert only_lost_communication_besides(CODE, ecu["dtcs"]["permanent"])
        if not confirmed:
            assert not ecu["status"]["mil_on"]

        watch = self.watch()
        try:
            self.start_simulator(fault=False)
            frame = watch.wait(
                "fresh sensor frames",
                lambda f: f["SensorCommLost"] == 0,
                timeout_s=30 * self.time_scale,
            )
            # No U0100 before the frames were seen in this cycle, so the frame may name the
            # permanent P0106 (mode 04 keeps it), never a confirmed or pending one.
            assert frame["ActiveDtc"] != 0x0106 or str(frame["DtcStatus"]) == "Permanent", frame
            # Twice the confirmation debounce (10 samples of 0.5 s) of healthy diagnosis.
            frames = watch.frames_for(10.0 * max(1.0, self.time_scale / 5))
        finally:
            watch.close()
        assert frames, "no fault frames while the engine ran healthy"
        # P0106 is not set again. Its permanent DTC may still show until the monitor's first
        # passing run erases it (10 samples; the first after the gap does not run).
        set_again = [
            f for f in frames if f["ActiveDtc"] == 0x0106 and str(f["DtcStatus"]) != "Permanent"
        ]
        assert not set_again, set_again[0]

    def service_log(self) -> str:
        assert self.service is not None
        return self.service.log()
