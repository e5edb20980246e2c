"""``engine_load = "vehicle"``: the enable conditions, the IAT change test, the verdict that
never names the wrong one of a leak and a MAP reading low, and a PID-log replay of the
simulated engine with sensor faults and a leak, through the real replay."""

from __future__ import annotations

import numpy as np
import pytest
from obd import decoders

from dbc.states import FaultFamily
from service.assembly import debounce_config, engine_diagnosis, load_classifier
from service.classifier.online import Diagnosis
from service.diagnostics.dtc_table import MAP_THROTTLE_CORRELATION_DTC
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import DtcMemory, SampleVerdict
from service.diagnostics.vehicle_verdict import VEHICLE_SIZE_LIMITS_PERCENT, vehicle_verdict
from service.features.residuals import ResidualFrontEnd
from service.features.vehicle_enable import (
    OperatingState,
    TemperatureReference,
    VehicleEnableConditions,
)
from service.obd import EcuIdentity, EcuView, handle
from service.settings import load_settings
from tests.service.test_obd_handlers import messages
from tests.service.test_pid_log import carobd_rows, replay, report_of, write_config, write_log

IDLE = (15.0, 0.27, 0.75)
CRUISE = (20.0, 0.40, 1.60)


def _feed(conditions: VehicleEnableConditions, point: tuple[float, float, float], n: int):
    return [conditions.state(*point) for _ in range(n)][-1]


def test_states_of_a_drive() -> None:
    c = VehicleEnableConditions(calibrated_closed_deg=15.0, period_s=0.5)
    # the window (6 s) must fill before anything runs
    assert c.state(*IDLE) is OperatingState.TRANSIENT
    assert _feed(c, IDLE, 13) is OperatingState.IDLE
    assert c.closed_throttle_deg == 15.0  # learnt from a held idle
    assert _feed(c, CRUISE, 12) is OperatingState.TRANSIENT  # the pedal moved
    assert _feed(c, CRUISE, 1) is OperatingState.PART_LOAD
    # a gear shift: the speed drops 35 % at constant throttle
    assert c.state(20.0, 0.40, 1.04) is OperatingState.TRANSIENT
    assert _feed(c, (20.0, 0.40, 1.04), 13) is OperatingState.PART_LOAD  # 5 deg open
    # closed throttle above idle speed: a coasting car (fuel cut), at once
    assert c.state(15.3, 0.20, 2.2) is OperatingState.DECELERATION
    # a cold start's fast idle with the throttle 3 deg open is idle, not part load
    assert _feed(c, (18.0, 0.38, 1.05), 13) is OperatingState.IDLE
    c.reset()
    assert c.state(*CRUISE) is OperatingState.TRANSIENT


def test_monitors_enabled_per_state() -> None:
    disabled = VehicleEnableConditions.disabled
    assert disabled(OperatingState.IDLE) == {FaultFamily.EGR}
    assert disabled(OperatingState.PART_LOAD) == frozenset()
    everything = {FaultFamily.LEAK, FaultFamily.EGR, FaultFamily.PRESSURE_SENSOR}
    assert disabled(OperatingState.DECELERATION) >= everything
    assert disabled(OperatingState.TRANSIENT) >= everything


def test_temperature_reference_follows_a_soak_not_a_gain_fault() -> None:
    ref = TemperatureReference(period_s=0.5)
    assert ref.deviation(322.0) is None  # nothing to compare with yet
    worst = 0.0
    for k in range(2400):  # 20 min: a hot restart cooling by 2.5 K a minute for 4 min
        reading = 322.0 - 2.5 * min(k, 480) * 0.5 / 60.0
        deviation = ref.deviation(reading)
        if k * 0.5 < 60.0:
            assert deviation is None  # settling after the start: the test does not run
        else:
            assert deviation is not None
            worst = max(worst, abs(deviation))
        ref.track(reading, hold=False)
    limit = VEHICLE_SIZE_LIMITS_PERCENT[FaultFamily.TEMP_SENSOR][1] / 100.0
    assert 0.0 < worst < limit
    # a gain fault of the reading: 0.9 x (kelvin), seen through the 5 s filter
    for _ in range(30):
        deviation = ref.deviation(0.9 * 312.0)
        ref.track(0.9 * 312.0, hold=True)  # failing: the fault is not learnt
    assert deviation == pytest.approx(-0.1, abs=0.01)


def _diagnosis(family: FaultFamily, unknown: bool = False) -> Diagnosis:
    return Diagnosis(
        state=0,
        family=family,
        size_percent=0.0,
        size_estimate_percent=0.0,
        outputs=np.zeros(17),
        residuals=np.zeros(17),
        fired=family is not FaultFamily.NONE,
        unknown=unknown,
    )


def _verdict(family, r_p, r_m=0.0, size=None, temp=0.0, state=OperatingState.PART_LOAD):
    return vehicle_verdict(
        _diagnosis(family),
        state,
        np.array([r_p, 0.0, r_m, 0.0]),
        100.0 * r_p if size is None else size,
        temp,
        ready=True,
        steady=True,
        at_limit=False,
    )


@pytest.mark.parametrize("family", [FaultFamily.LEAK, FaultFamily.PRESSURE_SENSOR])
def test_a_low_map_is_p0068_never_a_guess(family: FaultFamily) -> None:
    v = _verdict(family, -0.12, 0.12)
    assert v.correlation_failing is True and v.size_estimate_percent == pytest.approx(-12.0)
    assert {FaultFamily.LEAK, FaultFamily.PRESSURE_SENSOR} <= v.disabled
    memory = DtcMemory()
    for _ in range(10):
        memory.record(v, LiveValues())
    assert memory.confirmed_dtcs() == [MAP_THROTTLE_CORRELATION_DTC]


def test_map_high_is_p0106_and_a_small_deviation_passes() -> None:
    high = _verdict(FaultFamily.PRESSURE_SENSOR, 0.12)
    assert high.family is FaultFamily.PRESSURE_SENSOR and high.correlation_failing is False
    small = _verdict(FaultFamily.PRESSURE_SENSOR, 0.05)
    assert small.family is FaultFamily.NONE and small.correlation_failing is False
    small_low = _verdict(FaultFamily.LEAK, -0.05)
    assert small_low.family is FaultFamily.NONE and small_low.correlation_failing is False
    # a "leak" with MAP above the model is no leak: no air-path monitor runs
    odd = _verdict(FaultFamily.LEAK, 0.05)
    assert odd.correlation_failing is None and FaultFamily.LEAK in odd.disabled


def test_iat_change_test_and_egr_signature() -> None:
    iat = _verdict(FaultFamily.NONE, 0.0, -0.11, temp=-0.10, state=OperatingState.TRANSIENT)
    assert iat.family is FaultFamily.TEMP_SENSOR and iat.size_estimate_percent == -10.0
    egr = _verdict(FaultFamily.EGR, -0.10, 0.14, size=60.0, temp=-0.08)
    assert egr.family is FaultFamily.EGR
    at_idle = _verdict(FaultFamily.EGR, -0.10, 0.14, size=60.0, state=OperatingState.IDLE)
    assert at_idle.family is FaultFamily.NONE and FaultFamily.EGR in at_idle.disabled


def test_vehicle_front_end_and_assembly() -> None:
    x = np.array([30.0, 0.6, 310.0, 2.6])
    paper, vehicle = ResidualFrontEnd(), ResidualFrontEnd(engine_load="vehicle")
    r_paper, r_vehicle = paper(x), vehicle(x)
    assert r_vehicle[3] == 0.0 and vehicle.model_speed_krpm is None
    assert np.array_equal(r_paper[:3], r_vehicle[:3])
    with pytest.raises(ValueError, match="engine_load"):
        ResidualFrontEnd(engine_load="road")
    settings = load_settings(engine_load="vehicle")
    classifier, _ = load_classifier(settings, None)
    diagnosis = engine_diagnosis(classifier, settings)
    assert diagnosis.vehicle is not None and diagnosis.front_end is not None
    assert diagnosis.front_end.engine_load == "vehicle"
    limits = debounce_config(settings).size_limits_percent
    assert (
        limits[FaultFamily.PRESSURE_SENSOR]
        == VEHICLE_SIZE_LIMITS_PERCENT[FaultFamily.PRESSURE_SENSOR]
    )
    paper_diagnosis = engine_diagnosis(classifier, load_settings())
    assert paper_diagnosis.vehicle is None
    assert SampleVerdict(FaultFamily.NONE).correlation_failing is None


@pytest.fixture(scope="module")
def vehicle_replays(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    folder = tmp_path_factory.mktemp("vehicle")
    config = write_config(folder)
    cases = {
        "healthy": (),
        "map-low": ("pressure-sensor:0.88@60",),
        "map-high": ("pressure-sensor:1.12@60",),
        "leak": ("leak:0.12@60",),
        "iat-low": ("temp-sensor:0.9@90",),  # after the IAT test's 60 s settling
    }
    reports = {}
    for name, faults in cases.items():
        log = write_log(folder / f"{name}.csv", carobd_rows(faults, duration_s=180.0))
        assert replay(log, config, "--engine-load", "vehicle") == 0
        reports[name] = report_of(log)
    return reports


def _confirmed(report: dict) -> list[tuple[float, str]]:
    return [(e["t_s"], e["code"]) for e in report["events"] if e["kind"] == "confirmed"]


def test_vehicle_replay_healthy_sets_nothing(vehicle_replays) -> None:
    report = vehicle_replays["healthy"]
    assert report["dtcs"]["confirmed"] == [] and report["dtcs"]["pending"] == []
    states = {s["state"] for s in report["samples"]}
    assert "none" in states  # the monitors ran


@pytest.mark.parametrize(
    ("case", "code", "onset_s"),
    [
        ("map-low", "P0068", 60.0),
        ("leak", "P0068", 60.0),  # a leak is never P0106, a MAP reading low never P2279
        ("map-high", "P0106", 60.0),
        ("iat-low", "P0111", 90.0),
    ],
)
def test_vehicle_replay_finds_the_fault_and_never_the_wrong_one(
    vehicle_replays, case, code, onset_s
):
    confirmed = _confirmed(vehicle_replays[case])
    assert confirmed, vehicle_replays[case]["events"]
    assert {c for _, c in confirmed} == {code}
    assert onset_s <= confirmed[0][0] < onset_s + 60.0


def test_readiness_and_mode_06_on_a_vehicle_through_the_obd_responder() -> None:
    """PID 01 readiness completes on a vehicle's normal driving (idle and part load, the
    enable conditions' states), and mode 06 MID 0xE4 reports P0068's MAP deviation against
    the vehicle limits, as python-OBD decodes them."""
    config = debounce_config(load_settings(engine_load="vehicle"))
    memory = DtcMemory(config)
    ecu = EcuView(live=LiveValues(), memory=memory, identity=EcuIdentity(), clear_diagnostics=None)

    def drive(family, r_p, state, n):
        for _ in range(n):
            memory.record(_verdict(family, r_p, state=state), LiveValues())

    assert handle(bytes.fromhex("0101"), ecu, False).hex() == "410100448080"
    drive(FaultFamily.NONE, 0.0, OperatingState.IDLE, 12)  # leak, MAP, IAT pass at idle
    assert handle(bytes.fromhex("0101"), ecu, False).hex() == "410100048080"  # EGR not yet
    drive(FaultFamily.NONE, 0.0, OperatingState.PART_LOAD, 12)
    status = decoders.status(messages(handle(bytes.fromhex("0101"), ecu, False)))
    assert status.COMPONENT_MONITORING.complete and status.EGR_VVT_SYSTEM_MONITORING.complete
    drive(FaultFamily.LEAK, -0.121, OperatingState.PART_LOAD, 10)
    assert memory.confirmed_dtcs() == [MAP_THROTTLE_CORRELATION_DTC]
    answer = handle(bytes.fromhex("06E4"), ecu, False)
    # -12.1 % = -1210 = 0xFB46; limits -9 % = 0xFC7C and +9 % = 0x0384
    assert answer.hex(" ").upper() == "46 E4 80 AF FB 46 FC 7C 03 84"
    (test,) = decoders.monitor(messages(answer)).tests
    assert test.value.magnitude == pytest.approx(-12.1) and not test.passed
    # the MAP and leak monitors did not run on those samples: no P0106, no P2279 result
    (leak,) = decoders.monitor(messages(handle(bytes.fromhex("06E1"), ecu, False))).tests
    assert leak.value.magnitude == 0.0 and leak.passed
