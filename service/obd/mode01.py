"""Service 01: current powertrain data (SAE J1979 / ISO 15031-5 on CAN).

``01 PID [PID ...]`` (up to six PIDs) -> ``41 PID data [PID data ...]``, answering the supported
PIDs among those asked. Supported here:

====  =====================================  ====================================================
PID   meaning                                data (J1979 scaling)
====  =====================================  ====================================================
0x00  supported PIDs 0x01-0x20               4-byte bitmap (also 0x20, 0x40)
0x01  monitor status since DTCs cleared      A: MIL bit 7, confirmed DTC count; B-D: monitors
0x02  DTC that stored the freeze frame       A B: the J2012 code, ``00 00`` when none is stored
0x0B  intake manifold absolute pressure      A kPa
0x0C  engine speed                           (256 A + B) / 4 rpm
0x0F  intake air temperature                 A - 40 degC (manifold temperature; -40..215 degC)
0x11  throttle position                      100 A / 255 % of 90 deg full travel
0x1C  OBD standard this vehicle conforms to  A (configurable; 5 = not OBD compliant)
0x33  absolute barometric pressure           A kPa (the baro sensor, else baro learnt from MAP)
0x41  monitor status this drive cycle     A: 0; B-D: monitors enabled / not complete this cycle
0x46  ambient air temperature                A - 40 degC (the ambient temperature sensor)
0x4D  time run with MIL on                   256 A + B minutes
0x4E  time since trouble codes cleared       256 A + B minutes
====  =====================================  ====================================================

A live PID whose frame is stale is not available: if nothing asked can be answered, the request
is rejected with "conditions not correct" rather than answered with a made-up value. So are
0x33 on a vehicle without a baro sensor before anything is learnt, and 0x46 on one without
an ambient temperature sensor (the nominal engine's T_a is no measurement).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from dbc.obd_pids import (
    PID_AMBIENT_AIR_TEMPERATURE,
    PID_BAROMETRIC_PRESSURE,
    PID_ENGINE_SPEED,
    PID_INTAKE_AIR_TEMPERATURE,
    PID_MANIFOLD_PRESSURE,
    PID_THROTTLE_POSITION,
    THROTTLE_FULL_TRAVEL_DEG,
    encode_pid,
)
from dbc.states import FaultFamily
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import DtcMemory
from service.obd.ecu_view import EcuView
from service.obd.responses import (
    NRC_CONDITIONS_NOT_CORRECT,
    NRC_SUBFUNCTION_NOT_SUPPORTED,
    POSITIVE_OFFSET,
    RequestRejected,
    is_bitmap_id,
    supported_bitmap,
)

__all__ = [
    "SID",
    "SUPPORTED_PIDS",
    "LIVE_PIDS",
    "THROTTLE_FULL_TRAVEL_DEG",
    "encode_live_pid",
    "is_supported",
    "monitor_status",
    "monitor_status_this_cycle",
    "handle",
]

SID = 0x01
MAX_PIDS_PER_REQUEST = 6

PID_MONITOR_STATUS = 0x01
PID_FREEZE_FRAME_DTC = 0x02
PID_OBD_STANDARD = 0x1C
PID_MONITOR_STATUS_THIS_CYCLE = 0x41
PID_TIME_WITH_MIL_ON = 0x4D
PID_TIME_SINCE_CLEAR = 0x4E


_KELVIN_AT_0_DEGC = 273.15


def _word(value: float) -> bytes:
    return min(0xFFFF, max(0, round(value))).to_bytes(2, "big")


def _manifold_pressure(live: LiveValues) -> bytes | None:
    if not live.intake_manifold_valid:
        return None
    return encode_pid(PID_MANIFOLD_PRESSURE, live.manifold_pressure_bar * 100.0)  # kPa


def _intake_air_temperature(live: LiveValues) -> bytes | None:
    if not live.intake_manifold_valid:
        return None
    # J1979 reads A - 40 degC, so values clamp to -40..215 degC.
    return encode_pid(PID_INTAKE_AIR_TEMPERATURE, live.manifold_temperature_k - _KELVIN_AT_0_DEGC)


def _engine_speed(live: LiveValues) -> bytes | None:
    if not live.engine_speed_throttle_valid:
        return None
    return encode_pid(PID_ENGINE_SPEED, live.engine_speed_krpm * 1000.0)  # rpm


def _throttle_position(live: LiveValues) -> bytes | None:
    if not live.engine_speed_throttle_valid:
        return None
    return encode_pid(PID_THROTTLE_POSITION, live.throttle_deg / THROTTLE_FULL_TRAVEL_DEG * 100.0)


def _barometric_pressure(live: LiveValues) -> bytes | None:
    if not math.isfinite(live.barometric_pressure_bar):
        return None
    return encode_pid(PID_BAROMETRIC_PRESSURE, live.barometric_pressure_bar * 100.0)  # kPa


def _ambient_air_temperature(live: LiveValues) -> bytes | None:
    if not math.isfinite(live.ambient_temperature_k):
        return None
    return encode_pid(PID_AMBIENT_AIR_TEMPERATURE, live.ambient_temperature_k - _KELVIN_AT_0_DEGC)


LIVE_PIDS: dict[int, Callable[[LiveValues], bytes | None]] = {
    PID_MANIFOLD_PRESSURE: _manifold_pressure,
    PID_ENGINE_SPEED: _engine_speed,
    PID_INTAKE_AIR_TEMPERATURE: _intake_air_temperature,
    PID_THROTTLE_POSITION: _throttle_position,
    PID_BAROMETRIC_PRESSURE: _barometric_pressure,
    PID_AMBIENT_AIR_TEMPERATURE: _ambient_air_temperature,
}
"""The PIDs read from live values; service 02 reads the same from the freeze frame."""

SUPPORTED_PIDS = frozenset(
    {
        PID_MONITOR_STATUS,
        PID_FREEZE_FRAME_DTC,
        PID_OBD_STANDARD,
        PID_MONITOR_STATUS_THIS_CYCLE,
        PID_TIME_WITH_MIL_ON,
        PID_TIME_SINCE_CLEAR,
    }
    | set(LIVE_PIDS)
)


def encode_live_pid(pid: int, live: LiveValues) -> bytes | None:
    """The data bytes of a live-value PID, None when its frame is not valid."""
    return LIVE_PIDS[pid](live)


_COMPONENT_MONITORS = (FaultFamily.LEAK, FaultFamily.PRESSURE_SENSOR, FaultFamily.TEMP_SENSOR)


def _readiness(complete: Callable[[FaultFamily], bool]) -> bytes:
    """Bytes B-D of PIDs 0x01/0x41 (spark ignition: B bit 3 = 0).

    B bit 2: comprehensive components monitored (the leak, MAP and IAT monitors), bit 6 set
    while any of them is not complete; misfire and fuel system are not monitored. C bit 7:
    EGR system monitored, D bit 7 set while it is not complete.
    """
    components_done = all(complete(f) for f in _COMPONENT_MONITORS)
    b = 0x04 | (0 if components_done else 0x40)
    d = 0 if complete(FaultFamily.EGR) else 0x80
    return bytes((b, 0x80, d))


def monitor_status(memory: DtcMemory) -> bytes:
    """PID 0x01: MIL and confirmed DTC count, readiness since the DTCs were cleared."""
    count = min(len(memory.confirmed_dtcs()), 0x7F)
    a = (0x80 if memory.mil_on else 0) | count
    return bytes((a,)) + _readiness(memory.monitor_complete)


def monitor_status_this_cycle(memory: DtcMemory) -> bytes:
    """PID 0x41: byte A reserved (0); every monitor is enabled in every cycle, so B-D are
    those of PID 0x01 with completion counted within the current operation cycle."""
    return b"\0" + _readiness(memory.monitor_complete_this_cycle)


def _minutes(seconds: float) -> bytes:
    return _word(math.floor(seconds / 60.0))


def is_supported(pid: int) -> bool:
    """Listed in the bitmaps; a bitmap ID is supported when a PID above it is."""
    if is_bitmap_id(pid):
        return any(p > pid for p in SUPPORTED_PIDS)
    return pid in SUPPORTED_PIDS


def _answer(pid: int, ecu: EcuView) -> bytes | None:
    if is_bitmap_id(pid):
        return supported_bitmap(pid, SUPPORTED_PIDS)
    if pid in LIVE_PIDS:
        return encode_live_pid(pid, ecu.live)
    if pid == PID_MONITOR_STATUS:
        return monitor_status(ecu.memory)
    if pid == PID_FREEZE_FRAME_DTC:
        # J1979: the DTC that caused the freeze frame to be stored; 0000 with no frame.
        frame = ecu.memory.freeze_frame
        return b"\0\0" if frame is None else frame.dtc.to_bytes()
    if pid == PID_MONITOR_STATUS_THIS_CYCLE:
        return monitor_status_this_cycle(ecu.memory)
    if pid == PID_OBD_STANDARD:
        return bytes((ecu.identity.obd_standard,))
    if pid == PID_TIME_WITH_MIL_ON:
        return _minutes(ecu.memory.mil_on_s)
    if pid == PID_TIME_SINCE_CLEAR:
        return _minutes(ecu.memory.since_clear_s)
    return None


def handle(request: bytes, ecu: EcuView) -> bytes:
    pids = request[1:]
    if not 1 <= len(pids) <= MAX_PIDS_PER_REQUEST:
        raise RequestRejected(
            NRC_SUBFUNCTION_NOT_SUPPORTED, f"service 01 takes 1-6 PIDs, got {len(pids)}"
        )
    out = bytearray((SID + POSITIVE_OFFSET,))
    unavailable = False
    for pid in pids:
        supported = is_supported(pid)
        data = _answer(pid, ecu) if supported else None
        if data is None:
            unavailable |= supported
            continue
        out += bytes((pid,)) + data
    if len(out) == 1:
        if unavailable:
            raise RequestRejected(NRC_CONDITIONS_NOT_CORRECT, "the sensor frames are stale")
        raise RequestRejected(
            NRC_SUBFUNCTION_NOT_SUPPORTED, f"PID(s) {pids.hex(' ')} not supported"
        )
    return bytes(out)
