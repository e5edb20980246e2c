"""``fdi-service replay`` on OBD-II PID logs (CSV), through the real parts.

The logs are written here in the style of the carOBD files (docs/hardware.md): a header with
an empty unit in parentheses, CRLF line ends, a trailing comma on each row, rows every 0.5 s,
each PID refreshed every 1.8 s and held between polls, the time column in whole seconds,
engine-off rows before start (RPM 0, MAP at barometric), MAP in whole kPa, IAT in whole degC,
the throttle as a percentage of 90 deg. The values come from the simulated engine, so a
manifold pressure sensor fault in the simulation must be confirmed from its PID log. Then
every bad input: exit code 2, a message naming the file and what is wrong, no report.
And one real drive of the shared carOBD data set runs through (no diagnosis asserted: the
service is not calibrated for that car, issue 20).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from service.assembly import pid_map
from service.cli import main as service_main
from service.replay.pid_log import PidLogError, looks_like_pid_log, read_pid_log
from service.replay.report import ENGINE_OFF
from service.replay.run import replay_log
from service.settings import SettingsError, load_settings
from simulator.faults import parse_fault
from simulator.simulation import EngineSimulation

CAROBD = Path("/work/shared/data/carOBD")
HEADER = (
    "ENGINE_RUN_TINE ()",
    "ENGINE_RPM ()",
    "VEHICLE_SPEED ()",
    "THROTTLE ()",
    "INTAKE_MANIFOLD_PRESSURE ()",
    "INTAKE_AIR_TEMP ()",
    "ABSOLUTE_BAROMETRIC_PRESSURE ()",
)
CONFIG = """\
[fdi-service]
throttle_full_travel_deg = 90

[fdi-service.pid_log]
time_column = "{time}"
time_unit = "{unit}"

[fdi-service.pid_log.columns]
throttle_deg = {{ column = "THROTTLE", unit = "percent" }}
manifold_pressure_bar = {{ column = "{map}", unit = "kPa" }}
manifold_temperature_k = {{ column = "INTAKE_AIR_TEMP", unit = "degC" }}
engine_speed_krpm = {{ column = "ENGINE_RPM ()", unit = "rpm" }}
"""
ENGINE_OFF_ROW = ("0", "0", "0", "17.647058", "101", "30", "101")
POLL_S = 1.8
ROW_S = 0.5


def carobd_rows(faults: tuple[str, ...] = (), duration_s: float = 150.0) -> list[list[str]]:
    """Rows of a Carloop-style log of the simulated engine (module docstring)."""
    simulation = EngineSimulation(
        faults=[parse_fault(f) for f in faults], noise_fraction=0.02, seed=4
    )
    return [list(ENGINE_OFF_ROW) for _ in range(6)] + polled_rows(simulation, duration_s)


def polled_rows(
    simulation: EngineSimulation, duration_s: float, start_s: float = 0.0
) -> list[list[str]]:
    """Rows every 0.5 s of ``simulation`` from its time 0, each PID polled every 1.8 s and
    held, in the carOBD units; the run time column counts from ``start_s``."""
    rows: list[list[str]] = []
    held: list[float] | None = None
    polled = [-math.inf] * 5
    phase = (0.0, 0.45, 0.9, 1.35, 0.2)  # one PID after the other
    t = 0.0
    while t < duration_s:
        simulation.advance_to(t)
        m = simulation.measure()
        fresh = [
            float(math.floor(start_s + t)),
            round(m.engine_speed_krpm * 4000.0) / 4.0,
            round(m.throttle_deg / 90.0 * 255.0) * 100.0 / 255.0,
            float(round(m.manifold_pressure_bar * 100.0)),
            float(round(m.manifold_temperature_k - 273.15)),
        ]
        held = held or list(fresh)
        for i in range(5):
            if t + phase[i] - polled[i] >= POLL_S:
                held[i], polled[i] = fresh[i], t + phase[i]
        run, rpm, tps, map_kpa, iat = held
        rows.append([f"{v:.6f}" for v in (run, rpm, 0.0, tps, map_kpa, iat, 101.0)])
        t += ROW_S
    return rows


def write_log(path: Path, rows: list[list[str]], header: tuple[str, ...] = HEADER) -> Path:
    lines = [",".join(header)] + [", ".join(row) + "," for row in rows]  # trailing commas
    path.write_bytes(("\r\n".join(lines) + "\r\n").encode())
    return path


def write_config(
    folder: Path,
    *,
    time: str = "ENGINE_RUN_TINE",
    unit: str = "s",
    map_column: str = "INTAKE_MANIFOLD_PRESSURE",
) -> Path:
    path = folder / "fdi.toml"
    path.write_text(CONFIG.format(time=time, unit=unit, map=map_column))
    return path


def replay(log: Path, config: Path, *extra: str) -> int:
    return service_main(["replay", str(log), "--config", str(config), "--no-plot", *extra])


def report_of(log: Path) -> dict:
    return json.loads(log.with_name(log.name + ".report.json").read_text())


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("pid")
    return {
        "healthy": write_log(folder / "healthy.csv", carobd_rows()),
        "map-high": write_log(folder / "map-high.csv", carobd_rows(("pressure-sensor:1.2@60",))),
    }


def test_a_pid_log_of_a_pressure_sensor_fault_confirms_p0106(drives, tmp_path):
    config = write_config(tmp_path)
    assert replay(drives["map-high"], config) == 0
    report = report_of(drives["map-high"])
    assert report["log"]["format"] == "pid-csv"
    assert "P0106" in report["dtcs"]["confirmed"]
    confirmed = [e for e in report["events"] if e["kind"] == "confirmed"]
    assert confirmed[0]["code"] == "P0106" and 60.0 < confirmed[0]["t_s"] < 90.0
    assert report["dtcs"]["confirmed"] == ["P0106"]


def test_a_healthy_pid_log_confirms_nothing_and_engine_off_rows_are_no_fault(drives, tmp_path):
    config = write_config(tmp_path)
    assert replay(drives["healthy"], config) == 0
    report = report_of(drives["healthy"])
    assert report["dtcs"]["confirmed"] == [] and report["dtcs"]["permanent"] == []
    samples = report["samples"]
    # The six engine-off rows (t = 0, RPM 0) are samples of a stopped engine: no monitor ran.
    assert samples[0]["state"] == ENGINE_OFF
    assert report["counters"]["engine_off_samples"] >= 1
    assert report["counters"]["pid_log"]["engine_off_rows"] == 6
    assert all(e["code"] != "U0100" for e in report["events"])
    decided = [
        s for s in samples if s["state"] in ("none", "leak", "egr") or "sensor" in s["state"]
    ]
    assert len(decided) > 0.5 * len(samples)
    assert all(report["readiness"].values())  # every air-path monitor completed


def test_each_period_takes_the_latest_polled_value_in_classifier_units(drives, tmp_path):
    config = write_config(tmp_path)
    settings = load_settings(config, state_dir=tmp_path)
    mapping = pid_map(settings)
    log = read_pid_log(drives["healthy"], mapping)
    report = replay_log(drives["healthy"], settings)
    rows = log.rows
    checked = 0
    for sample in report.samples:
        if sample.inputs is None:
            continue
        before = [r for r in rows if r.t_s < sample.t_s]
        assert before
        latest = before[-1].inputs
        expected = (
            latest["throttle_deg"],
            latest["manifold_pressure_bar"],
            latest["manifold_temperature_k"],
            latest["engine_speed_krpm"],
        )
        assert sample.inputs == pytest.approx(expected)
        checked += 1
    assert checked > 200
    # Whole kPa and degC, percent of 90 deg, rpm: converted as sensor_signals would.
    some = rows[20].inputs
    assert some["manifold_pressure_bar"] * 100.0 == pytest.approx(
        round(some["manifold_pressure_bar"] * 100.0)
    )
    assert some["manifold_temperature_k"] - 273.15 == pytest.approx(
        round(some["manifold_temperature_k"] - 273.15)
    )
    assert 0.0 < some["throttle_deg"] < 90.0 and 1.0 < some["engine_speed_krpm"] < 9.0


def test_repeated_whole_second_stamps_are_spread_in_order(drives, tmp_path):
    mapping = pid_map(load_settings(write_config(tmp_path), state_dir=tmp_path))
    log = read_pid_log(drives["healthy"], mapping)
    times = [r.t_s for r in log.rows]
    assert log.times.startswith("spread")
    assert all(b >= a for a, b in zip(times, times[1:], strict=False))
    assert len(set(times)) > 0.9 * len(times)  # the logged stamps repeat 3-4 times
    # Each row stays within its logged second's next change (about 1 s).
    assert times[-1] == pytest.approx(len(times) * ROW_S - 6 * ROW_S, abs=2.0)
    assert log.refresh_s["manifold_pressure_bar"] == pytest.approx(POLL_S, abs=0.5)


def test_blank_cells_are_held_and_a_cut_last_row_is_dropped(tmp_path):
    rows = carobd_rows(duration_s=40.0)
    rows[30][4] = ""  # MAP not polled in this row
    rows[31][4] = "nan"
    rows[32] = rows[32][:5]  # a short row: its IAT and baro blank
    path = write_log(tmp_path / "blanks.csv", rows)
    with path.open("ab") as file:
        file.write(b"40.000000, 2510.250000, 0.0000")  # the logger stopped mid-row
    mapping = pid_map(load_settings(write_config(tmp_path), state_dir=tmp_path))
    log = read_pid_log(path, mapping)
    assert log.counters.blank_cells == 3
    assert log.counters.short_rows == 1
    assert log.counters.truncated_last_row
    assert log.counters.rows == len(rows)
    assert "manifold_pressure_bar" not in log.rows[30].inputs
    assert replay(path, write_config(tmp_path)) == 0


def test_blank_speed_before_start_is_no_sample_and_no_dtc(tmp_path):
    # A logger that writes nothing for the PIDs the ECU does not answer before start.
    rows = carobd_rows(duration_s=40.0)
    for row in rows[:6]:
        row[1] = row[4] = ""
    path = write_log(tmp_path / "blank-start.csv", rows)
    assert replay(path, write_config(tmp_path)) == 0
    report = report_of(path)
    assert report["samples"][0]["state"] == "no sample"
    assert not any(e["code"] == "U0100" for e in report["events"])
    assert report["events"][0]["t_s"] > 10.0  # nothing from the blank start
    assert report["dtcs"]["confirmed"] == []


def test_semicolon_separated_exports(tmp_path):
    rows = carobd_rows(duration_s=30.0)
    path = tmp_path / "semicolons.csv"
    lines = [";".join(HEADER)] + [";".join(row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    assert replay(path, write_config(tmp_path)) == 0
    assert report_of(path)["log"]["records"] == len(rows)


def test_absolute_and_millisecond_times(tmp_path):
    rows = carobd_rows(duration_s=30.0)
    header = ("Device Time", *HEADER[1:])
    iso = [[f"2024-03-01T10:00:{i * 0.5:06.3f}", *row[1:]] for i, row in enumerate(rows)]
    config = write_config(tmp_path, time="Device Time", unit="datetime")
    path = write_log(tmp_path / "iso.csv", iso, header)
    assert replay(path, config) == 0
    report = report_of(path)
    assert report["log"]["end_s"] - report["log"]["start_s"] == pytest.approx((len(rows) - 1) * 0.5)
    milli = [[f"{1_700_000_000_000 + i * 500}", *row[1:]] for i, row in enumerate(rows)]
    path = write_log(tmp_path / "ms.log", milli, header)  # any suffix, with --format
    assert (
        replay(path, write_config(tmp_path, time="Device Time", unit="ms"), "--format", "pid-csv")
        == 0
    )
    assert report_of(path)["log"]["times"] == "as logged"


def test_the_format_is_sniffed_from_the_header(tmp_path, drives):
    assert looks_like_pid_log(drives["healthy"])
    can_csv = tmp_path / "frames.csv"
    can_csv.write_text("timestamp,arbitration_id,extended,remote,error,dlc,data\n")
    assert not looks_like_pid_log(can_csv)
    assert not looks_like_pid_log(tmp_path / "drive.log")


def _bad(tmp_path: Path, case: str) -> tuple[Path, Path, str]:
    rows = carobd_rows(duration_s=20.0)
    config = write_config(tmp_path)
    if case == "no-running-engine":
        rows = [list(ENGINE_OFF_ROW) for _ in range(40)]
        expected = "no running engine: the engine speed (column 'ENGINE_RPM ()') never reaches 400"
    elif case == "missing-column":
        config = write_config(tmp_path, map_column="MAP_KPA")
        expected = (
            "no manifold_pressure_bar column 'MAP_KPA' (the columns are: 'ENGINE_RUN_TINE ()'"
        )
    elif case == "misnamed-time-column":
        config = write_config(tmp_path, time="ENGINE_RUN_TIME")
        expected = "no time column 'ENGINE_RUN_TIME' (the columns are:"
    elif case == "non-numeric-cell":
        rows[12][4] = "NO DATA"
        expected = (
            "line 14, column 'INTAKE_MANIFOLD_PRESSURE ()' (manifold_pressure_bar): "
            "'NO DATA' is not a number"
        )
    elif case == "time-goes-backwards":
        rows[20][0] = "3.000000"
        expected = "line 22, column 'ENGINE_RUN_TINE ()': the time goes backwards (3.000000 after"
    elif case == "non-numeric-time":
        rows[9][0] = "10:00:04"
        expected = "line 11, column 'ENGINE_RUN_TINE ()': time '10:00:04' is not a number"
    elif case == "extra-fields":
        rows[15].append("12.5")
        expected = "line 17 has 9 fields with values beyond the header's 7 columns"
    elif case == "header-only":
        rows = []
        expected = "no data rows after the header"
    else:
        raise AssertionError(case)
    return write_log(tmp_path / f"{case}.csv", rows), config, expected


BAD_CASES = (
    "no-running-engine",
    "missing-column",
    "misnamed-time-column",
    "non-numeric-cell",
    "time-goes-backwards",
    "non-numeric-time",
    "extra-fields",
    "header-only",
)


@pytest.mark.parametrize("case", BAD_CASES)
def test_bad_input_exits_2_naming_the_file_and_writes_nothing(tmp_path, capsys, case):
    log, config, expected = _bad(tmp_path, case)
    assert replay(log, config) == 2
    message = capsys.readouterr().err
    assert f"fdi-service replay: {log}: " in message
    assert expected in message
    assert not log.with_name(log.name + ".report.json").exists()
    assert not log.with_name(log.name + ".report.png").exists()


def test_a_pid_log_without_its_settings_is_refused(tmp_path, capsys, drives):
    config = tmp_path / "plain.toml"
    config.write_text("[fdi-service]\n")
    log = tmp_path / "drive.csv"
    log.write_bytes(drives["healthy"].read_bytes())
    assert replay(log, config) == 2
    message = capsys.readouterr().err
    assert f"{log} is an OBD-II PID log (CSV): it needs a [fdi-service.pid_log] table" in message
    assert not log.with_name(log.name + ".report.json").exists()


def test_a_bad_mapping_is_refused_naming_the_setting(tmp_path):
    config = tmp_path / "fdi.toml"
    config.write_text(
        CONFIG.format(time="T", unit="s", map="MAP").replace('unit = "kPa"', 'unit = "kpa"')
    )
    with pytest.raises(
        SettingsError, match=r"pid_log.columns: manifold_pressure_bar: unknown unit 'kpa'"
    ):
        pid_map(load_settings(config, state_dir=tmp_path))
    with pytest.raises(PidLogError, match="no such file"):
        read_pid_log(
            tmp_path / "none.csv",
            pid_map(load_settings(write_config(tmp_path), state_dir=tmp_path)),
        )


ETIOS = """\
[fdi-service]
throttle_full_travel_deg = 90
nominal_engine = { displacement_l = 1.496 }

[fdi-service.pid_log]
time_column = "ENGINE_RUN_TINE"

[fdi-service.pid_log.columns]
throttle_deg = { column = "THROTTLE", unit = "percent" }
manifold_pressure_bar = { column = "INTAKE_MANIFOLD_PRESSURE", unit = "kPa" }
manifold_temperature_k = { column = "INTAKE_AIR_TEMP", unit = "degC" }
engine_speed_krpm = { column = "ENGINE_RPM", unit = "rpm" }
"""


@pytest.mark.skipif(not (CAROBD / "drive5.csv").is_file(), reason="the shared carOBD drives")
@pytest.mark.parametrize("name", ["drive5.csv", "idle1.csv"])
def test_a_real_drive_of_the_shared_data_set_runs_through(tmp_path, name):
    # Not calibrated for this car (issue 20): no diagnosis outcome is asserted, only that the
    # real file, quirks and all, is read, diagnosed and reported.
    log = tmp_path / name
    log.write_bytes((CAROBD / name).read_bytes())
    config = tmp_path / "etios.toml"
    config.write_text(ETIOS)
    assert service_main(["replay", str(log), "--config", str(config)]) == 0
    report = report_of(log)
    assert report["log"]["format"] == "pid-csv"
    states = {s["state"] for s in report["samples"]}
    assert states & {"none", "leak", "egr", "temp-sensor", "pressure-sensor"}
    assert report["counters"]["internal_errors"] == 0
    assert log.with_name(log.name + ".report.png").stat().st_size > 10_000
    if name == "idle1.csv":  # its last row is cut short
        assert report["counters"]["pid_log"]["truncated_last_row"]
