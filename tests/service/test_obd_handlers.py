"""The OBD-II service handlers, byte for byte and decoded independently by python-OBD.

Every positive response is cut into CAN frames by can-isotp's own state machine (with the
scan tool's flow control fed back, as on the bus), written as the ELM327 text lines python-OBD
parses, and decoded with python-OBD's commands and decoders: the values must come back.
"""

import random

import isotp
import obd
import pytest
from obd import decoders
from obd.protocols import ISO_15765_4_11bit_500k

from dbc.states import FaultFamily
from service.diagnostics.dtc_table import FAMILY_DTC, LOST_COMMUNICATION_DTC
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import DebounceConfig, DtcMemory, SampleVerdict
from service.obd import EcuIdentity, EcuView, handle, mode01, mode02, mode06

P0401 = FAMILY_DTC[FaultFamily.EGR]

# 0.61 bar, 331.2 K, 3420 rpm, 30 deg; both frames fresh.
LIVE = LiveValues(0.61, 331.2, 3.42, 30.0, True, True)
CONFIG = DebounceConfig(pending_after_samples=2, confirmed_after_samples=4, passed_after_samples=5)


def view(memory=None, live=LIVE, identity=None, can_clear=True):
    memory = memory if memory is not None else DtcMemory(CONFIG)
    return EcuView(
        live=live,
        memory=memory,
        identity=identity or EcuIdentity(),
        clear_diagnostics=memory.clear if can_clear else None,
    )


def ask(request_hex, ecu, functional=False):
    return handle(bytes.fromhex(request_hex), ecu, functional)


def hexes(data):
    return data.hex(" ").upper()


def fault(memory, family, size, n, live=LIVE):
    for _ in range(n):
        memory.record(SampleVerdict.fault(family, size), live)


def egr_confirmed(size=48.5):
    memory = DtcMemory(CONFIG)
    fault(memory, FaultFamily.EGR, size, 4)
    assert memory.confirmed_dtcs() == [P0401]
    return memory


# --- the wire: can-isotp frames, python-OBD decoding --------------------------------------------


def can_frames(payload):
    """The 8-byte CAN frames can-isotp sends for ``payload`` on 0x7E8 (flow control answered)."""
    sent, incoming = [], []
    layer = isotp.TransportLayerLogic(
        rxfn=lambda timeout: incoming.pop(0) if incoming else None,
        txfn=sent.append,
        address=isotp.Address(isotp.AddressingMode.Normal_11bits, txid=0x7E8, rxid=0x7E0),
        params={"tx_data_min_length": 8, "tx_padding": 0xAA, "stmin": 0, "blocksize": 0},
    )
    layer.send(payload)
    for _ in range(200):
        layer.process()
        if len(sent) == 1 and sent[0].data[0] >> 4 == 1 and not incoming:
            incoming.append(isotp.CanMessage(arbitration_id=0x7E0, dlc=8, data=b"\x30\0\0"))
        if not layer.transmitting():
            break
    assert all(m.arbitration_id == 0x7E8 and len(m.data) == 8 for m in sent)
    return [bytes(m.data) for m in sent]


def messages(payload):
    """python-OBD's messages parsed from the ELM lines of ``payload``'s frames."""
    lines = [f"7E8 {hexes(frame)}" for frame in can_frames(payload)]
    parsed = ISO_15765_4_11bit_500k([])(lines)
    assert len(parsed) == 1
    return parsed


def decode(command, payload):
    return command(messages(payload)).value


def decode_freeze_frame(pid, payload):
    """python-OBD's mode 02 decoding ignores the frame byte, so drop it before decoding."""
    parsed = messages(payload)
    parsed[0].data = parsed[0].data[:2] + parsed[0].data[3:]
    return obd.commands[1][pid](parsed).value


# --- service 01 ---------------------------------------------------------------------------------


def test_supported_pid_bitmaps():
    ecu = view()
    assert hexes(ask("0100", ecu)) == "41 00 C0 32 80 11"
    assert hexes(ask("0120", ecu)) == "41 20 00 00 20 01"  # 0x33 baro
    assert hexes(ask("0140", ecu)) == "41 40 84 0C 00 00"  # 0x41, 0x46 ambient T, 0x4D/0x4E
    listed = set()
    for base, command in ((0x00, obd.commands.PIDS_A), (0x20, obd.commands.PIDS_B),
                          (0x40, obd.commands.PIDS_C)):  # fmt: skip
        bits = decode(command, ask(f"01{base:02X}", ecu))
        listed |= {base + i + 1 for i, bit in enumerate(bits) if bit}
    assert listed == set(mode01.SUPPORTED_PIDS) | {0x20, 0x40}
    assert all(mode01.is_supported(pid) for pid in listed)
    assert hexes(ask("0160", ecu)) == "7F 01 12"
    assert ask("0160", ecu, functional=True) is None


def test_pid_02_is_the_dtc_that_stored_the_freeze_frame():
    memory = DtcMemory(CONFIG)
    assert hexes(ask("0102", view(memory))) == "41 02 00 00"
    # python-OBD's parse_dtc compares its bytearray with a tuple, so 00 00 comes out "P0000"
    assert decode(obd.commands.FREEZE_DTC, ask("0102", view(memory))) in (None, ("P0000", ""))
    fault(memory, FaultFamily.EGR, 40.0, 4)  # P0401 stores the frame
    fault(memory, FaultFamily.LEAK, 10.0, 4)  # a second DTC does not replace it
    assert hexes(ask("0102", view(memory))) == "41 02 04 01"
    code, _text = decode(obd.commands.FREEZE_DTC, ask("0102", view(memory)))
    assert code == "P0401"
    # the same code as mode 02 PID 02 of frame 0
    assert ask("020200", view(memory))[3:] == ask("0102", view(memory))[2:]
    memory.clear()
    assert hexes(ask("0102", view(memory))) == "41 02 00 00"


def test_live_pids_byte_for_byte_and_decoded():
    ecu = view()
    # 0.61 bar = 61 kPa; 3420 rpm * 4 = 0x3570; 331.2 K = 58.05 degC -> 98; 30/90 * 255 = 85.
    cases = [
        ("010B", "41 0B 3D", obd.commands.INTAKE_PRESSURE, 61, "kilopascal"),
        ("010C", "41 0C 35 70", obd.commands.RPM, 3420, "revolutions_per_minute"),
        ("010F", "41 0F 62", obd.commands.INTAKE_TEMP, 58, "degree_Celsius"),
        ("0111", "41 11 55", obd.commands.THROTTLE_POS, 100 / 3, "percent"),
    ]
    for request, expected, command, value, unit in cases:
        answer = ask(request, ecu)
        assert hexes(answer) == expected
        decoded = decode(command, answer)
        assert decoded.magnitude == pytest.approx(value, abs=1e-9)
        assert str(decoded.units) == unit
        assert ask(request, ecu, functional=True) == answer


@pytest.mark.parametrize(
    "live, request_hex, expected, decoded",
    [
        (LiveValues(3.0, 300.0, 1.0, 10.0, True, True), "010B", "41 0B FF", 255),
        (LiveValues(0.6, 500.0, 1.0, 10.0, True, True), "010F", "41 0F FF", 215),
        (LiveValues(0.6, 200.0, 1.0, 10.0, True, True), "010F", "41 0F 00", -40),
        (LiveValues(0.6, 233.15, 1.0, 10.0, True, True), "010F", "41 0F 00", -40),
        (LiveValues(0.6, 300.0, 20.0, 10.0, True, True), "010C", "41 0C FF FF", 16383.75),
        (LiveValues(0.6, 300.0, 1.0, 0.0, True, True), "0111", "41 11 00", 0),
        (LiveValues(0.6, 300.0, 1.0, 45.0, True, True), "0111", "41 11 80", 50.19607843),
        (LiveValues(0.6, 300.0, 1.0, 90.0, True, True), "0111", "41 11 FF", 100),
        (LiveValues(0.6, 300.0, 1.0, 95.0, True, True), "0111", "41 11 FF", 100),
    ],
)
def test_scaling_limits_clamp(live, request_hex, expected, decoded):
    answer = ask(request_hex, view(live=live))
    assert hexes(answer) == expected
    command = obd.commands[1][int(request_hex[2:], 16)]
    assert decode(command, answer).magnitude == pytest.approx(decoded)


def test_several_pids_in_one_request():
    answer = ask("010C0B0F", view())
    assert hexes(answer) == "41 0C 35 70 0B 3D 0F 62"
    frames = can_frames(answer)
    assert [hexes(f) for f in frames] == [
        "10 08 41 0C 35 70 0B 3D",
        "21 0F 62 AA AA AA AA AA",
    ]
    # Unsupported PIDs among them are left out, as J1979 asks.
    assert hexes(ask("01050C", view())) == "41 0C 35 70"


# 0.795 bar (2,000 m), 268.15 K (-5 degC).
AMBIENT = LiveValues(
    0.61, 331.2, 3.42, 30.0, True, True, barometric_pressure_bar=0.795, ambient_temperature_k=268.15
)


@pytest.mark.parametrize(
    "live, request_hex, expected, command, value, unit",
    [
        (AMBIENT, "0133", "41 33 50", obd.commands.BAROMETRIC_PRESSURE, 80, "kilopascal"),
        (AMBIENT, "0146", "41 46 23", obd.commands.AMBIANT_AIR_TEMP, -5, "degree_Celsius"),
        (
            LiveValues(barometric_pressure_bar=1.013),
            "0133",
            "41 33 65",
            obd.commands.BAROMETRIC_PRESSURE,
            101,
            "kilopascal",
        ),
        (
            LiveValues(ambient_temperature_k=213.15),
            "0146",
            "41 46 00",
            obd.commands.AMBIANT_AIR_TEMP,
            -40,
            "degree_Celsius",
        ),
        (
            LiveValues(ambient_temperature_k=318.15),
            "0146",
            "41 46 55",
            obd.commands.AMBIANT_AIR_TEMP,
            45,
            "degree_Celsius",
        ),
    ],
)
def test_ambient_pids_byte_for_byte_and_decoded(live, request_hex, expected, command, value, unit):
    answer = ask(request_hex, view(live=live))
    assert hexes(answer) == expected
    decoded = decode(command, answer)
    assert decoded.magnitude == pytest.approx(value)
    assert str(decoded.units) == unit


def test_the_scan_tools_table_decodes_the_ambient_pids():
    from scantool.pids import PIDS

    for pid, value in ((0x33, 80), (0x46, -5)):
        data = ask(f"01{pid:02X}", view(live=AMBIENT))[2:]
        assert len(data) == PIDS[pid].length
        assert PIDS[pid].decode(data) == pytest.approx(value)


def test_ambient_pids_without_a_value_are_not_available():
    # No baro sensor and nothing learnt; no ambient temperature sensor: not made up.
    for pid in ("33", "46"):
        assert hexes(ask(f"01{pid}", view())) == "7F 01 22"
        assert ask(f"01{pid}", view(), functional=True) is None
    # Asked with a PID that is there, the missing one is left out.
    assert hexes(ask("010B33", view())) == "41 0B 3D"


def test_freeze_frame_keeps_the_ambient_values():
    memory = DtcMemory(CONFIG)
    fault(memory, FaultFamily.EGR, 48.5, 2, live=AMBIENT)
    answer = ask("0233004600", view(memory=memory))  # the live values now have none
    assert hexes(answer) == "42 33 00 50 46 00 23"


def test_stale_frames_are_not_answered_with_made_up_values():
    stale = view(live=LiveValues())
    for pid in ("0B", "0C", "0F", "11"):
        assert hexes(ask(f"01{pid}", stale)) == "7F 01 22"
        assert ask(f"01{pid}", stale, functional=True) is None
    assert hexes(ask("010B1C", stale)) == "41 1C 05"
    half = view(live=LiveValues(engine_speed_krpm=3.42, throttle_deg=30.0,
                                engine_speed_throttle_valid=True))  # fmt: skip
    assert hexes(ask("010B0C", half)) == "41 0C 35 70"


def test_monitor_status_fresh_after_fault_and_decoded():
    fresh = ask("0101", view())
    assert hexes(fresh) == "41 01 00 44 80 80"
    status = decode(obd.commands.STATUS, fresh)
    assert not status.MIL and status.DTC_count == 0
    assert status.ignition_type == "spark"
    assert status.COMPONENT_MONITORING.available and not status.COMPONENT_MONITORING.complete
    assert status.EGR_VVT_SYSTEM_MONITORING.available
    assert not status.EGR_VVT_SYSTEM_MONITORING.complete
    assert not status.MISFIRE_MONITORING.available
    assert not status.FUEL_SYSTEM_MONITORING.available
    assert not status.CATALYST_MONITORING.available

    memory = egr_confirmed()
    fault(memory, FaultFamily.LEAK, 10.0, 4)  # a second confirmed DTC
    answer = ask("0101", view(memory))
    # MIL on, 2 DTCs. Complete: the EGR and leak monitors (they detected their faults) and the
    # MAP and IAT monitors (a passing run of 5 samples that were not theirs).
    assert hexes(answer) == "41 01 82 04 80 00"
    status = decode(obd.commands.STATUS, answer)
    assert status.MIL and status.DTC_count == 2
    assert status.COMPONENT_MONITORING.complete and status.EGR_VVT_SYSTEM_MONITORING.complete


def test_monitor_status_this_cycle():
    memory = egr_confirmed()
    ecu = view(memory)
    # EGR detected in this cycle; MAP/IAT/leak have not yet passed a 5-sample run in it.
    answer = ask("0141", ecu)
    assert hexes(answer) == "41 41 00 44 80 00"
    status = decode(obd.commands.STATUS_DRIVE_CYCLE, answer)
    assert status.EGR_VVT_SYSTEM_MONITORING.complete
    assert not status.COMPONENT_MONITORING.complete
    fault(memory, FaultFamily.NONE, 0.0, 5)
    assert hexes(ask("0141", ecu)) == "41 41 00 04 80 00"
    memory.end_operation_cycle()  # a new cycle: nothing complete in it yet
    assert hexes(ask("0141", ecu)) == "41 41 00 44 80 80"
    assert hexes(ask("0101", ecu)) == "41 01 81 04 80 00"  # since clear: all complete


def test_obd_standard_is_configurable_and_decoded():
    answer = ask("011C", view())
    assert hexes(answer) == "41 1C 05"
    assert decode(obd.commands.OBD_COMPLIANCE, answer) == "Not OBD compliant"
    eobd = view(identity=EcuIdentity(obd_standard=6))
    assert decode(obd.commands.OBD_COMPLIANCE, ask("011C", eobd)) == "EOBD (Europe)"


def test_time_with_mil_on_and_since_clear():
    memory = DtcMemory(DebounceConfig(pending_after_samples=1, confirmed_after_samples=1,
                                      sample_period_s=10.0))  # fmt: skip
    fault(memory, FaultFamily.EGR, 40.0, 13)  # MIL on from the first sample: 130 s
    ecu = view(memory)
    assert hexes(ask("014D", ecu)) == "41 4D 00 02"
    assert hexes(ask("014E", ecu)) == "41 4E 00 02"
    assert decode(obd.commands.RUN_TIME_MIL, ask("014D", ecu)).magnitude == 2
    assert decode(obd.commands.TIME_SINCE_DTC_CLEARED, ask("014E", ecu)).magnitude == 2


# --- services 03, 07, 0A ------------------------------------------------------------------------


def test_no_dtcs():
    ecu = view()
    for request, expected in (("03", "43 00"), ("07", "47 00"), ("0A", "4A 00")):
        answer = ask(request, ecu)
        assert hexes(answer) == expected
        assert [hexes(f) for f in can_frames(answer)] == [f"02 {expected} AA AA AA AA AA"]
    assert decode(obd.commands.GET_DTC, ask("03", ecu)) == []
    assert decode(obd.commands.GET_CURRENT_DTC, ask("07", ecu)) == []


def test_one_confirmed_dtc_single_frame_like_a_real_car():
    answer = ask("03", view(egr_confirmed()))
    assert hexes(answer) == "43 01 04 01"
    assert [hexes(f) for f in can_frames(answer)] == ["04 43 01 04 01 AA AA AA"]
    codes = decode(obd.commands.GET_DTC, answer)
    assert [(code.upper(), text) for code, text in codes] == [("P0401", codes[0][1])]


def test_four_dtcs_need_a_multi_frame_answer_and_all_decode():
    memory = DtcMemory(CONFIG)
    for family in (FaultFamily.EGR, FaultFamily.LEAK, FaultFamily.PRESSURE_SENSOR,
                   FaultFamily.TEMP_SENSOR):  # fmt: skip
        fault(memory, family, 15.0, 4)
    ecu = view(memory)
    answer = ask("03", ecu)
    assert hexes(answer) == "43 04 04 01 22 79 01 06 01 11"
    frames = can_frames(answer)
    assert [hexes(f) for f in frames] == ["10 0A 43 04 04 01 22 79", "21 01 06 01 11 AA AA AA"]
    codes = [c.upper() for c, _ in decode(obd.commands.GET_DTC, answer)]
    assert codes == ["P0401", "P2279", "P0106", "P0111"]
    # Pending: the last family is still failing, the others have since passed a run or not.
    pending = ask("07", ecu)
    assert pending[:2] == bytes((0x47, len(memory.pending_dtcs())))
    assert [c.upper() for c, _ in decode(obd.commands.GET_CURRENT_DTC, pending)] == [
        d.code for d in memory.pending_dtcs()
    ]
    permanent = ask("0A", ecu)
    assert hexes(permanent) == "4A 04 04 01 22 79 01 06 01 11"
    # python-OBD has no mode 0A command: its DTC-list decoder reads the same layout.
    assert [c.upper() for c, _ in decoders.dtc(messages(permanent))] == codes


def test_lost_communication_dtc_decodes_as_u0100():
    memory = DtcMemory(CONFIG)
    memory.record(SampleVerdict.unknown(), LiveValues())  # the frames seen once in the cycle
    for _ in range(4):
        memory.record(SampleVerdict.lost_communication(), LiveValues())
    answer = ask("03", view(memory, live=LiveValues()))
    assert hexes(answer) == "43 01 C1 00"
    assert [c.upper() for c, _ in decode(obd.commands.GET_DTC, answer)] == ["U0100"]
    assert memory.confirmed_dtcs() == [LOST_COMMUNICATION_DTC]


# --- service 02 ---------------------------------------------------------------------------------


def test_freeze_frame_absent():
    ecu = view()
    assert hexes(ask("020200", ecu)) == "42 02 00 00 00"
    # J1979: 00 00 = no freeze frame; python-OBD's single_dtc prints that as P0000.
    assert decode_freeze_frame(0x02, ask("020200", ecu))[0] == "P0000"
    assert hexes(ask("020B00", ecu)) == "7F 02 12"
    assert ask("020B00", ecu, functional=True) is None
    # 0x02, 0x0B, 0x0C, 0x0F, 0x11, and 0x20 set: 0x33 and 0x46 lie beyond it.
    assert hexes(ask("020000", ecu)) == "42 00 00 40 32 80 01"
    assert hexes(ask("022000", ecu)) == "42 20 00 00 00 20 01"
    assert hexes(ask("024000", ecu)) == "42 40 00 04 00 00 00"
    assert hexes(ask("026000", ecu)) == "7F 02 12"


def test_freeze_frame_holds_the_conditions_when_the_dtc_was_set():
    memory = DtcMemory(CONFIG)
    at_onset = LiveValues(0.85, 318.15, 2.0, 45.0, True, True)
    fault(memory, FaultFamily.EGR, 48.5, 4, live=at_onset)
    ecu = view(memory)  # the live values have moved on since
    cases = [
        ("020200", "42 02 00 04 01", 0x02, ("P0401",)),
        ("020B00", "42 0B 00 55", 0x0B, 85),
        ("020C00", "42 0C 00 1F 40", 0x0C, 2000),
        ("020F00", "42 0F 00 55", 0x0F, 45),
        ("021100", "42 11 00 80", 0x11, 50.19607843),
    ]
    for request, expected, pid, value in cases:
        answer = ask(request, ecu)
        assert hexes(answer) == expected
        decoded = decode_freeze_frame(pid, answer)
        if pid == 0x02:
            assert decoded[0].upper() == value[0]
        else:
            assert decoded.magnitude == pytest.approx(value)
    assert memory.freeze_frame.fault_size_percent == 48.5
    # Several (PID, frame) pairs in one request; frame 1 does not exist.
    assert hexes(ask("020B000C00", ecu)) == "42 0B 00 55 0C 00 1F 40"
    assert hexes(ask("020B01", ecu)) == "7F 02 12"
    listed = set()
    for base in (0x00, 0x20, 0x40):
        bits = decode_freeze_frame(0x00, ask(f"02{base:02X}00", ecu))
        listed |= {base + i + 1 for i, bit in enumerate(bits) if bit}
    assert listed == set(mode02.SUPPORTED_PIDS) | {0x20, 0x40}


@pytest.mark.parametrize("request_hex", ["02", "020B", "020B000C", "02" + "0B00" * 4])
def test_malformed_freeze_frame_requests(request_hex):
    assert hexes(ask(request_hex, view(egr_confirmed()))) == "7F 02 12"
    assert ask(request_hex, view(egr_confirmed()), functional=True) is None


# --- service 04 ---------------------------------------------------------------------------------


@pytest.mark.parametrize("functional", [False, True])
def test_clear_erases_all_but_permanent_dtcs(functional):
    memory = egr_confirmed()
    ecu = view(memory)
    assert hexes(ask("0631", ecu)) != "46 31 80 AF 00 00 00 00 00 00"
    assert hexes(ask("04", ecu, functional)) == "44"
    assert hexes(ask("03", ecu)) == "43 00"
    assert hexes(ask("07", ecu)) == "47 00"
    assert hexes(ask("0A", ecu)) == "4A 01 04 01"
    assert hexes(ask("020200", ecu)) == "42 02 00 00 00"
    assert hexes(ask("0101", ecu)) == "41 01 00 44 80 80"
    assert hexes(ask("0631", ecu)) == "46 31 80 AF 00 00 00 00 00 00"


def test_clear_refused_when_it_cannot_act_or_is_malformed():
    memory = egr_confirmed()
    assert hexes(ask("04", view(memory, can_clear=False))) == "7F 04 22"
    assert ask("04", view(memory, can_clear=False), functional=True) is None
    assert hexes(ask("0400", view(memory))) == "7F 04 12"
    assert memory.confirmed_dtcs() == [P0401]


# --- service 06 ---------------------------------------------------------------------------------


def test_monitor_support_bitmaps():
    ecu = view()
    assert hexes(ask("0600", ecu)) == "46 00 00 00 00 01"
    assert hexes(ask("0620", ecu)) == "46 20 00 00 80 01"
    for mid in range(0x40, 0xE0, 0x20):
        assert hexes(ask(f"06{mid:02X}", ecu)) == f"46 {mid:02X} 00 00 00 01"
    assert hexes(ask("06E0", ecu)) == "46 E0 F0 00 00 00"  # E1-E4 (E4: P0068, vehicle mode)
    assert hexes(ask("060020", ecu)) == "46 00 00 00 00 01 20 00 00 80 01"
    listed = set()
    for base in range(0, 0x100, 0x20):
        data = ask(f"06{base:02X}", ecu)[2:]
        bits = int.from_bytes(data, "big")
        listed |= {base + i for i in range(1, 0x21) if bits >> (0x20 - i) & 1}
    assert listed - {0x20, 0x40, 0x60, 0x80, 0xA0, 0xC0, 0xE0} == set(mode06.MONITORS)
    # python-OBD reads the first bitmap the same way.
    bits = decode(obd.commands.MIDS_B, ask("0620", ecu))
    assert [0x20 + i + 1 for i, bit in enumerate(bits) if bit] == [0x31, 0x40]


def test_egr_monitor_result_byte_for_byte_and_decoded():
    answer = ask("0631", view(egr_confirmed(48.5)))
    # 48.5 % = 4850 = 0x12F2 counts of 0.01 %; limits 0 and 12.5 % = 0x04E2.
    assert hexes(answer) == "46 31 80 AF 12 F2 00 00 04 E2"
    assert [hexes(f) for f in can_frames(answer)] == [
        "10 0A 46 31 80 AF 12 F2",
        "21 00 00 04 E2 AA AA AA",
    ]
    monitor = decode(obd.commands.MONITOR_EGR_B1, answer)
    (test,) = monitor.tests
    assert test.tid == 0x80
    assert test.value.magnitude == pytest.approx(48.5)
    assert test.min.magnitude == 0 and test.max.magnitude == pytest.approx(12.5)
    assert str(test.value.units) == "percent"
    assert not test.passed  # python-OBD applies the limits itself


def test_signed_sensor_results_and_manufacturer_mids():
    memory = DtcMemory(CONFIG)
    fault(memory, FaultFamily.PRESSURE_SENSOR, -19.4, 1)
    ecu = view(memory)
    answer = ask("06E2", ecu)
    # -19.4 % = -1940 = 0xF86C; limits -5 % = 0xFE0C and 5 % = 0x01F4 (UASID 0xAF is signed).
    assert hexes(answer) == "46 E2 80 AF F8 6C FE 0C 01 F4"
    (test,) = decoders.monitor(messages(answer)).tests
    assert test.value.magnitude == pytest.approx(-19.4)
    assert test.min.magnitude == pytest.approx(-5.0)
    assert test.max.magnitude == pytest.approx(5.0)
    # The other monitors ran on that sample and saw no fault of theirs.
    assert hexes(ask("06E1", ecu)) == "46 E1 80 AF 00 00 00 00 00 FA"
    assert hexes(ask("06E3", ecu)) == "46 E3 80 AF 00 00 FE 0C 01 F4"
    (leak,) = decoders.monitor(messages(ask("06E1", ecu))).tests
    assert leak.passed


def test_monitor_results_are_zero_before_the_monitor_runs():
    ecu = view()
    for mid in mode06.MONITORS:
        assert hexes(ask(f"06{mid:02X}", ecu)) == f"46 {mid:02X} 80 AF 00 00 00 00 00 00"


@pytest.mark.parametrize("request_hex", ["06", "0632", "063120", "0600" * 4, "06E5"])
def test_bad_monitor_requests(request_hex):
    assert hexes(ask(request_hex, view())) == "7F 06 12"
    assert ask(request_hex, view(), functional=True) is None


# --- service 09 ---------------------------------------------------------------------------------


def test_vehicle_information():
    # python-OBD strips the characters 0, 1, 2, x and backslash from both ends of a VIN (it means to
    # strip NUL/01/02 padding), so this VIN neither starts nor ends with one of them.
    ecu = view(identity=EcuIdentity(vin="WFDXSVC0000000049", ecu_name="FDI-AirPathDiag"))
    assert hexes(ask("0900", ecu)) == "49 00 40 40 00 00"
    bits = decode(obd.commands.PIDS_9A, ask("0900", ecu))
    assert [i + 1 for i, bit in enumerate(bits) if bit] == [0x02, 0x0A]
    vin = ask("0902", ecu)
    assert vin == bytes.fromhex("490201") + b"WFDXSVC0000000049"
    frames = can_frames(vin)
    assert [hexes(f) for f in frames] == [
        "10 14 49 02 01 57 46 44",
        "21 58 53 56 43 30 30 30",
        "22 30 30 30 30 30 34 39",
    ]
    assert decode(obd.commands.VIN, vin) == b"WFDXSVC0000000049"
    name = ask("090A", ecu)
    assert name == bytes.fromhex("490A01") + b"FDI\0-AirPathDiag\0\0\0\0"
    assert hexes(can_frames(name)[0]) == "10 17 49 0A 01 46 44 49"
    assert messages(name)[0].data == bytearray(name)  # python-OBD reassembles all 23 bytes


@pytest.mark.parametrize("request_hex", ["09", "0904", "090200", "0920"])
def test_bad_vehicle_information_requests(request_hex):
    assert hexes(ask(request_hex, view())) == "7F 09 12"
    assert ask(request_hex, view(), functional=True) is None


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"vin": "1FDXSVC000000004"}, "vin"),
        ({"vin": "1FDXSVC00000000O4"}, "I, O or Q"),
        ({"vin": "1fdxsvc0000000042"}, "upper-case"),
        ({"ecu_name": "ECM"}, "ACRONYM-Name"),
        ({"ecu_name": "ECMXX-Name"}, "ACRONYM-Name"),
        ({"ecu_name": "ECM-" + "x" * 16}, "ACRONYM-Name"),
        ({"obd_standard": 0}, "obd_standard"),
        ({"obd_standard": 300}, "obd_standard"),
    ],
)
def test_identity_validation_names_the_field(kwargs, message):
    with pytest.raises(ValueError, match=message):
        EcuIdentity(**kwargs)


# --- negative responses and garbage -------------------------------------------------------------


@pytest.mark.parametrize(
    "request_hex, physical",
    [
        ("05", "7F 05 11"),  # O2 sensor monitoring: not on CAN
        ("08", "7F 08 11"),
        ("22F190", "7F 22 11"),  # a UDS request
        ("41", "7F 41 11"),  # a response sent back as a request
        ("01", "7F 01 12"),
        ("0100000000000000", "7F 01 12"),  # seven PIDs
        ("0103", "7F 01 12"),  # fuel system status: this ECU does not know it
        ("0300", "7F 03 12"),
        ("0701", "7F 07 12"),
        ("0A0A", "7F 0A 12"),
    ],
)
def test_negative_responses_physical_and_silence_functional(request_hex, physical):
    ecu = view(egr_confirmed())
    assert hexes(ask(request_hex, ecu)) == physical
    assert ask(request_hex, ecu, functional=True) is None


def test_empty_request_gets_no_answer():
    assert handle(b"", view(), False) is None
    assert handle(b"", view(), True) is None


def test_random_requests_never_raise_nor_change_the_memory():
    rng = random.Random(5)
    memory = egr_confirmed()
    before = memory.to_dict()
    ecu = view(memory)
    for _ in range(3000):
        request = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 9)))
        if request[:1] == b"\x04":
            continue  # the one request that is meant to change it
        for functional in (False, True):
            answer = handle(request, ecu, functional)
            if answer is None:
                assert functional or not request
            elif answer[0] == 0x7F:
                assert not functional and answer[1] == request[0] and len(answer) == 3
            else:
                assert answer[0] == request[0] + 0x40
    assert memory.to_dict() == before
