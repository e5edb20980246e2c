"""The scan tool's pure decoders on recorded answers of real vehicles, checked against an
independent decoder (python-OBD) where it has one, and byte by byte where it has none."""

from __future__ import annotations

import obd
import pytest
from obd.protocols import ISO_15765_4_11bit_500k

from dbc import j2012
from scantool import decoders, monitors, pids


def elm(*lines: str) -> list[obd.protocols.protocol.Message]:
    """python-OBD's own ISO-TP reassembly of ELM327-style lines (one per CAN frame)."""
    return ISO_15765_4_11bit_500k([])(list(lines))


def payload(*lines: str) -> bytes:
    (message,) = elm(*lines)
    return bytes(message.data)


@pytest.mark.parametrize(
    ("line", "command"),
    [
        ("7E8 04 41 0C 14 5F 00 00 00", obd.commands.RPM),
        ("7E8 03 41 0B 26 00 00 00 00", obd.commands.INTAKE_PRESSURE),
        ("7E8 03 41 0F 39 00 00 00 00", obd.commands.INTAKE_TEMP),
        ("7E8 03 41 11 2B 00 00 00 00", obd.commands.THROTTLE_POS),
        ("7E8 03 41 05 5F 00 00 00 00", obd.commands.COOLANT_TEMP),
        ("7E8 03 41 04 57 00 00 00 00", obd.commands.ENGINE_LOAD),
        ("7E8 03 41 06 78 00 00 00 00", obd.commands.SHORT_FUEL_TRIM_1),
        ("7E8 03 41 0E 75 00 00 00 00", obd.commands.TIMING_ADVANCE),
        ("7E8 04 41 10 18 1F 00 00 00", obd.commands.MAF),
        ("7E8 04 41 42 39 D6 00 00 00", obd.commands.CONTROL_MODULE_VOLTAGE),
    ],
)
def test_mode01_values_agree_with_python_obd(line: str, command: obd.OBDCommand) -> None:
    (value,) = decoders.decode_current_data(payload(line))
    expected = command(elm(line)).value
    assert value.name == command.name
    assert value.value == pytest.approx(expected.magnitude, abs=0.01)


def test_engine_speed_and_units() -> None:
    (value,) = decoders.decode_current_data(bytes.fromhex("410C145F"))
    assert (value.value, value.unit, value.text) == (1303.75, "rpm", "1303.75 rpm")


def test_support_bitmap_41_00_be_3f_a8_13() -> None:
    (value,) = decoders.decode_current_data(payload("7E8 06 41 00 BE 3F A8 13"))
    bits = obd.commands.PIDS_A(elm("7E8 06 41 00 BE 3F A8 13")).value
    assert value.value == [i + 1 for i, bit in enumerate(bits) if bit]
    assert value.value[:6] == [0x01, 0x03, 0x04, 0x05, 0x06, 0x07]
    assert 0x20 in value.value  # the next bitmap is supported


OBD_TEST_NAMES = {"components": "COMPONENT_MONITORING"}


@pytest.mark.parametrize("data", ["0007A100", "8307FF00", "00076500"])
def test_monitor_status_agrees_with_python_obd(data: str) -> None:
    line = f"7E8 06 41 01 {' '.join(data[i : i + 2] for i in range(0, 8, 2))}"
    ours = decoders.decode_monitor_status(bytes.fromhex(data))
    theirs = obd.commands.STATUS(elm(line)).value
    assert (ours.mil_on, ours.dtc_count) == (theirs.MIL, theirs.DTC_count)
    assert theirs.ignition_type.startswith(ours.ignition)
    for name, monitor in ours.monitors.items():
        key = OBD_TEST_NAMES.get(
            name, name.upper().replace(" ", "_").replace("/", "_") + "_MONITORING"
        )
        test = getattr(theirs, key)
        assert monitor["supported"] == test.available, name
        if test.available:
            assert monitor["complete"] == test.complete, name
        else:
            assert monitor["complete"] is None, name


def test_monitor_status_reference_example() -> None:
    status = decoders.decode_monitor_status(bytes.fromhex("8307FF00"))
    assert status.mil_on and status.dtc_count == 3 and status.ignition == "spark"
    assert status.monitors["EGR/VVT system"] == {"supported": True, "complete": True}


def test_recorded_p0128_with_aa_padding() -> None:
    data = payload("7E8 04 43 01 01 28 AA AA AA")
    assert data == bytes.fromhex("43010128")
    (dtc,) = decoders.decode_dtc_list(data)
    code, text = obd.decoders.dtc(elm("7E8 04 43 01 01 28 AA AA AA"))[0]
    assert dtc == {"code": code, "description": j2012.describe("P0128")}
    assert dtc["description"] == text


def test_dtc_list_multi_frame_and_modes_07_0a() -> None:
    # Three DTCs need a first frame and a consecutive frame.
    data = payload("7E8 10 08 43 03 04 01 22 79", "7E8 21 C1 00 00 00 00 00 00")
    assert [d["code"] for d in decoders.decode_dtc_list(data)] == ["P0401", "P2279", "U0100"]
    assert decoders.decode_dtc_list(bytes.fromhex("4700")) == []
    assert decoders.decode_dtc_list(bytes.fromhex("4A010106"))[0]["code"] == "P0106"
    with pytest.raises(decoders.DecodeError, match="announces 2"):
        decoders.decode_dtc_list(bytes.fromhex("43020401"))


@pytest.mark.parametrize("code", ["P0106", "P0111", "P0401", "P2279", "P0128", "P0171", "U0100"])
def test_dtc_round_trip_and_descriptions_match_python_obd(code: str) -> None:
    raw = j2012.Dtc.parse(code).to_bytes()
    assert j2012.Dtc.from_bytes(raw).code == code
    assert j2012.describe(code)
    theirs = obd.codes.DTC.get(code)
    if theirs is not None:
        # Both tables hold SAE J2012 texts; wording differs in small ways, not in meaning.
        common = {w.strip("(),/").lower() for w in theirs.split()} & {
            w.strip("(),/").lower() for w in j2012.describe(code).split()
        }
        assert len(common) >= 2, (code, theirs)


def test_unknown_dtc_is_code_only() -> None:
    assert j2012.Dtc.from_bytes(b"\x3f\xff").code == "P3FFF"
    assert j2012.describe("P3FFF") is None
    with pytest.raises(ValueError, match="bad DTC 'X0100'"):
        j2012.Dtc.parse("X0100")


def test_mode06_egr_monitor_record_against_python_obd() -> None:
    lines = ("7E8 10 0A 46 31 BD 17 07 47", "7E8 21 00 63 FF FF 00 00 00")
    data = payload(*lines)
    (test,) = monitors.decode_test_results(data[1:])
    assert (test.mid, test.tid, test.uas_id, test.unit) == (0x31, 0xBD, 0x17, "kPa")
    assert test.monitor == "EGR Monitor Bank 1"
    theirs = obd.commands.MONITOR_EGR_B1(elm(*lines)).value[0xBD]
    assert test.value == theirs.value.magnitude == 18.63
    assert (test.minimum, test.maximum) == (theirs.min.magnitude, theirs.max.magnitude)
    assert test.passed


def test_mode06_signed_scaling_and_several_records() -> None:
    lines = (
        "7E8 10 13 46 A1 0B 24 00 00",
        "7E8 21 00 00 FF FF A1 0C 24",
        "7E8 22 00 00 00 00 FF FF 00",
    )
    results = monitors.decode_test_results(payload(*lines)[1:])
    theirs = obd.commands.MONITOR_MISFIRE_GENERAL(elm(*lines)).value
    assert [(t.tid, t.value, t.maximum, t.unit) for t in results] == [
        (0x0B, 0, 65535, "counts"),
        (0x0C, 0, 65535, "counts"),
    ]
    assert [theirs[t.tid].max.magnitude for t in results] == [65535, 65535]
    catalyst = monitors.decode_test_results(bytes.fromhex("21A98602E502D07FFF"))[0]
    assert catalyst.value == pytest.approx(0x02E5 * 0.000305)
    within = monitors.decode_test_results(bytes.fromhex("3180AFFF38FC180000"))[0]
    assert (within.value, within.minimum, within.unit) == (-2.0, -10.0, "%")
    assert within.passed
    below = monitors.decode_test_results(bytes.fromhex("3180AFFB50FC180000"))[0]
    assert below.value == -12.0 and not below.passed
    with pytest.raises(ValueError, match="9-byte records"):
        monitors.decode_test_results(bytes.fromhex("31BD17"))


def test_vin_and_ecu_names_from_recorded_frames() -> None:
    vin_lines = (
        "7E8 10 14 49 02 01 57 56 57",
        "7E8 21 41 41 37 41 4A 31 43",
        "7E8 22 57 32 39 30 37 35 33",
    )
    vin = decoders.decode_vehicle_info(payload(*vin_lines))
    assert vin.value == "WVWAA7AJ1CW290753" == obd.commands.VIN(elm(*vin_lines)).value.decode()
    name = decoders.decode_vehicle_info(
        payload(
            "7E8 10 17 49 0A 01 45 43 4D",
            "7E8 21 00 2D 45 6E 67 69 6E",
            "7E8 22 65 43 6F 6E 74 72 6F",
            "7E8 23 6C 00 00 00 00 00 00",
        )
    )
    assert (name.name, name.value) == ("ECU name", "ECM-EngineControl")


def test_freeze_frame_with_frame_byte() -> None:
    # python-OBD ignores mode 02's frame byte, so this one is checked byte by byte.
    (stored,) = decoders.decode_freeze_frame(bytes.fromhex("4202000401"))
    assert (stored.frame, stored.value.name, stored.value.value) == (0, "FREEZE_DTC", "P0401")
    (rpm,) = decoders.decode_freeze_frame(bytes.fromhex("420C001AF8"))
    assert rpm.value.value == 1726.0
    (empty,) = decoders.decode_freeze_frame(bytes.fromhex("4202010000"))
    assert empty.frame == 1 and empty.value.value is None


def test_negative_responses_by_meaning() -> None:
    nrc = decoders.negative_response(bytes.fromhex("7F0212"))
    assert nrc is not None
    assert nrc.meaning == "sub-function not supported or invalid format"
    assert str(decoders.negative_response(bytes.fromhex("7F0611"))).startswith(
        "service not supported"
    )
    assert decoders.negative_response(bytes.fromhex("7F0178")).pending
    assert "0x99" in decoders.negative_response(bytes.fromhex("7F0199")).meaning
    assert decoders.negative_response(bytes.fromhex("410C1AF8")) is None


def test_pid_lookup_by_name_alias_or_hex() -> None:
    assert decoders.lookup_pid("rpm") == 0x0C
    assert decoders.lookup_pid("INTAKE_PRESSURE") == decoders.lookup_pid("map") == 0x0B
    assert decoders.lookup_pid("0x11") == decoders.lookup_pid("11") == 0x11
    with pytest.raises(KeyError, match="unknown PID 'boost'"):
        decoders.lookup_pid("boost")


def test_pid_table_agrees_with_python_obd_commands() -> None:
    # Number, name and data length of every row python-OBD's mode 01 table also has (its
    # ``bytes`` counts the ``41 PID`` header); PIDS_D-G are beyond its table.
    theirs = {c.pid: c for c in obd.commands[1]}
    for pid, spec in pids.PIDS.items():
        if pid in theirs:
            assert (spec.name, spec.length) == (theirs[pid].name, theirs[pid].bytes - 2), spec
        else:
            assert spec.name in {"PIDS_D", "PIDS_E", "PIDS_F", "PIDS_G"}, spec
    assert pids.BITMAP_PIDS == (0x00, 0x20, 0x40, 0x60, 0x80, 0xA0, 0xC0)
    assert set(pids.ALIASES.values()) <= {spec.name for spec in pids.PIDS.values()}


def test_truncated_answers_raise_decode_errors() -> None:
    with pytest.raises(decoders.DecodeError, match="PID 0x0C truncated"):
        decoders.decode_current_data(bytes.fromhex("410C1A"))
    with pytest.raises(decoders.DecodeError, match="expected a mode 0x01"):
        decoders.decode_current_data(bytes.fromhex("430100"))


@pytest.mark.parametrize(
    ("request_hex", "answer_hex", "matches"),
    [
        ("010c", "410c1af8", True),
        ("010c", "410d32", False),  # a late answer to 01 0D
        ("010c0d", "410d32", True),  # several PIDs: the first one the ECU supports
        ("0902", "490201574657", True),
        ("0902", "490a01", False),
        ("03", "430101280000", True),
        ("03", "470100", False),
        ("020200", "42020001", True),
        ("0600", "4600bfff", True),
        ("010c", "7f0112", True),  # refused: a negative answer to service 01
        ("010c", "7f0312", False),  # a refusal of service 03
        ("04", "44", True),
        ("010c", "", False),
    ],
)
def test_answers_request(request_hex: str, answer_hex: str, matches: bool) -> None:
    assert (
        decoders.answers_request(bytes.fromhex(request_hex), bytes.fromhex(answer_hex)) is matches
    )
