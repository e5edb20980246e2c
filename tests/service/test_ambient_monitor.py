"""The service side of ambient, piece by piece: the optional ambient inputs of the signal map
and the sampler, the per-sample AmbientMonitor (sources, fallbacks, checks to DTC results),
the diagnosis with ambient not ready, the DTC memory's ambient monitors and the settings.

Samples come from the simulator's steady states at the ambient of each case; no mocks.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from dbc import load_engine_database
from dbc.j2012 import Dtc
from dbc.states import FaultFamily
from service.assembly import configure
from service.bus.sampling import Sample, SampleAssembler, StaleSignals
from service.bus.signal_map import build_signal_map
from service.classifier.online import OnlineClassifier
from service.diagnostics.live_values import LiveValues
from service.diagnostics.memory import DebounceConfig, DtcMemory, SampleVerdict
from service.engine_monitor import EngineDiagnosis
from service.features.ambient import AmbientInputs
from service.features.ambient_checks import AmbientCheck, CheckStatus, Verdict
from service.features.ambient_monitor import (
    AmbientMonitor,
    BaroSourceSetting,
    check_results,
)
from service.features.baseline import BaselineConfig, BaselineTrims
from service.features.residuals import ResidualFrontEnd
from service.obd import EcuView, handle
from service.settings import SettingsError, load_settings
from simulator import model
from simulator.params import EngineParameters

PERIOD_S = 0.5


def _steady_x(pa: float, throttle_deg: float = 30.0, ta: float = 298.0, **kw: float):
    params = EngineParameters(ambient_pressure_bar=pa, ambient_temperature_k=ta)
    s = model.steady_state(params, throttle_deg, **kw).state
    return (throttle_deg, s.manifold_pressure_bar, s.manifold_temperature_k, s.engine_speed_krpm)


# --- the signal map and the sampler ------------------------------------------------------------


def test_the_default_map_takes_the_ambient_frame_only_where_the_database_has_it(tmp_path):
    engine = load_engine_database()
    mapping = build_signal_map(engine)
    has_frame = "Ambient" in {m.name for m in engine.messages}
    assert mapping.ambient_inputs == (
        ("ambient_pressure_bar", "ambient_temperature_k") if has_frame else ()
    )


def test_a_foreign_ecu_maps_the_ambient_inputs_in_its_units(tmp_path):
    dbc = tmp_path / "ecu.dbc"
    dbc.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: ECM\n\n'
        'BO_ 790 DME1: 8 ECM\n SG_ RPM : 0|16@1+ (0.25,0) [0|16383] "rpm" ECM\n'
        ' SG_ TPS : 16|16@1+ (0.01,0) [0|100] "deg" ECM\n\n'
        'BO_ 809 DME2: 8 ECM\n SG_ MAP : 0|16@1+ (0.01,0) [0|655] "kPa" ECM\n'
        ' SG_ IAT : 16|16@1+ (0.01,-40) [-40|600] "degC" ECM\n'
        ' SG_ BARO : 32|16@1+ (0.01,0) [0|655] "kPa" ECM\n'
        ' SG_ AAT : 48|16@1+ (0.01,-40) [-40|600] "degC" ECM\n'
    )
    signals = {
        "throttle_deg": {"signal": "DME1.TPS", "unit": "deg"},
        "manifold_pressure_bar": {"signal": "DME2.MAP", "unit": "kPa"},
        "manifold_temperature_k": {"signal": "DME2.IAT", "unit": "degC"},
        "engine_speed_krpm": {"signal": "DME1.RPM", "unit": "rpm"},
        "ambient_pressure_bar": {"signal": "DME2.BARO", "unit": "kPa"},
    }
    settings = load_settings(sensor_dbc=dbc, sensor_signals=signals, state_dir=tmp_path)
    mapping = configure(settings).signal_map
    assert mapping.ambient_inputs == ("ambient_pressure_bar",)
    inputs = mapping.inputs(809, {"MAP": 55.0, "IAT": 50.0, "BARO": 80.0, "AAT": -5.0})
    assert inputs["ambient_pressure_bar"] == pytest.approx(0.80)
    assert "ambient_temperature_k" not in inputs
    # 'sensor' needs the baro signal mapped; without it the setting is refused by name.
    without = {k: v for k, v in signals.items() if k != "ambient_pressure_bar"}
    refused = load_settings(
        sensor_dbc=dbc, sensor_signals=without, state_dir=tmp_path, baro_source="sensor"
    )
    with pytest.raises(SettingsError, match="baro_source"):
        configure(refused)
    with pytest.raises(SettingsError, match="baro_source"):
        load_settings(baro_source="barometer", state_dir=tmp_path)


def _feed(assembler, t_end_s, ambient_every=10, ambient_until=math.inf, baro=0.8):
    outcomes = []
    for tick in range(int(round(t_end_s * 100)) + 1):
        t = tick / 100
        outcomes += assembler.add(t, {"throttle_deg": 30.0, "engine_speed_krpm": 3.0})
        if tick % 2 == 0:
            outcomes += assembler.add(
                t, {"manifold_pressure_bar": 0.6, "manifold_temperature_k": 330.0}
            )
        if tick % ambient_every == 0 and t < ambient_until:
            outcomes += assembler.add(t, {"ambient_pressure_bar": baro})
    return outcomes


def _assembler(**kw):
    names = ("throttle_deg", "manifold_pressure_bar", "manifold_temperature_k", "engine_speed_krpm")
    return SampleAssembler(
        period_s=PERIOD_S,
        signals=tuple((n, 1.0) for n in names),
        optional_signals=(("ambient_pressure_bar", 1.0),),
        **kw,
    )


def test_optional_signals_are_averaged_and_never_make_a_period_stale():
    outcomes = _feed(_assembler(optional_timeout_s=3.0), 10.0, ambient_until=4.0)
    assert all(isinstance(o, Sample) for o in outcomes)
    by_end = {o.end_s: o for o in outcomes}
    assert by_end[1.0].ambient_pressure_bar == pytest.approx(0.8)
    assert by_end[1.0].ambient_temperature_k is None  # not mapped
    # A 1 s cycle (two of three periods without a frame) holds the latest value...
    slow = _feed(_assembler(optional_timeout_s=3.0), 6.0, ambient_every=100)
    assert all(o.ambient_pressure_bar == pytest.approx(0.8) for o in slow)
    # ...until it is older than the timeout: then not available, still a sample.
    assert by_end[6.5].ambient_pressure_bar == pytest.approx(0.8)
    assert math.isnan(by_end[7.5].ambient_pressure_bar)
    # Before the first ambient frame there is no value.
    late = _feed(_assembler(), 1.0, ambient_until=-1.0)
    assert all(math.isnan(o.ambient_pressure_bar) for o in late if isinstance(o, Sample))
    # The classifier's signals still go stale as before.
    stale = _assembler().add(0.0, {"ambient_pressure_bar": 0.8}) + _assembler().add(
        1.0, {"ambient_pressure_bar": 0.8}
    )
    assert not any(isinstance(o, Sample) for o in stale)
    assert all(isinstance(o, StaleSignals) for o in stale)


# --- the monitor ------------------------------------------------------------------------------


def _run(monitor: AmbientMonitor, x, samples: int, t0: float = 0.0, **kw):
    steps = []
    for k in range(samples):
        steps.append(monitor.update(t0 + (k + 1) * PERIOD_S, x, **kw))
    return steps


def test_auto_without_a_sensor_is_the_nominal_engine_until_something_is_learnt():
    monitor = AmbientMonitor()
    step = _run(monitor, _steady_x(1.013), 4)[-1]
    assert step.inputs == AmbientInputs(1.013, 298.0, ready=True)
    assert step.results == ()
    assert math.isnan(step.barometric_pressure_bar)  # PID 0x33: not available
    # A key-on reading at 2,000 m is learnt and used at once.
    stopped = (0.0, 0.80, 298.0, 0.0)
    _run(monitor, stopped, 8, t0=10.0)
    running = _run(monitor, _steady_x(0.80), 2, t0=14.0)[-1]
    assert running.inputs.ready and running.inputs.pressure_bar == pytest.approx(0.80)
    assert running.barometric_pressure_bar == pytest.approx(0.80)
    assert monitor.value_to_store() == pytest.approx(0.80)
    # The next drive cycle starts from the stored value in 'auto' ...
    stored = AmbientMonitor(stored_bar=0.80)
    first = _run(stored, _steady_x(0.80), 1)[0]
    assert first.inputs.ready and first.inputs.pressure_bar == pytest.approx(0.80)
    # ... and waits for a reading of this cycle in 'learnt'.
    learnt = AmbientMonitor(baro_source=BaroSourceSetting.LEARNT, stored_bar=0.80)
    waiting = _run(learnt, _steady_x(0.80), 20)
    assert not any(s.inputs.ready for s in waiting)
    assert waiting[-1].inputs.reason == "baro not learnt"


def test_the_baro_sensor_is_used_checked_and_its_dtc_suspends_it():
    monitor = AmbientMonitor(has_baro_sensor=True, has_temperature_sensor=True)
    x = _steady_x(0.80, ta=268.15)
    ok = _run(monitor, x, 4, ambient_pressure_bar=0.80, ambient_temperature_k=268.15)[-1]
    assert ok.inputs == AmbientInputs(0.80, 268.15, ready=True)
    codes = {dtc.code: failing for dtc, failing in ok.results}
    assert codes == {
        "P2226": False,
        "P2228": False,
        "P2229": False,
        "P2230": False,
        "P0070": False,
        "P0072": False,
        "P0073": False,
        "P0074": False,
    }  # P2227 / P0071 had no reference: not run
    # A stored DTC of its own: the reading is not used, the learner is not ready -> wait.
    held = monitor.update(3.0, x, ambient_pressure_bar=0.80, baro_dtc_stored=True)
    assert not held.inputs.ready and held.inputs.reason == "baro sensor implausible"
    # No value (the frame lost): the circuit code only, the other checks not run.
    lost = monitor.update(3.5, x, ambient_pressure_bar=math.nan, ambient_temperature_k=268.15)
    assert [(d.code, f) for d, f in lost.results if d.code.startswith("P22")] == [("P2226", True)]
    assert not lost.inputs.ready
    # 'learnt' uses the learner even with a sensor: its checks still run.
    learnt = AmbientMonitor(baro_source="learnt", has_baro_sensor=True)
    step = learnt.update(0.5, x, ambient_pressure_bar=0.80)
    assert not step.inputs.ready and step.results
    with pytest.raises(ValueError, match="sensor"):
        AmbientMonitor(baro_source="sensor")


def test_a_pending_air_path_dtc_holds_the_learner():
    monitor = AmbientMonitor(baro_source="learnt")
    _run(monitor, (0.0, 0.80, 298.0, 0.0), 8, hold=True)
    assert not monitor.learner.status.ready


def test_check_results_one_per_dtc():
    p2227 = Dtc.parse("P2227")
    check = AmbientCheck(
        "baro",
        (
            Verdict("circuit", CheckStatus.PASSED, Dtc.parse("P2226")),
            Verdict("performance", CheckStatus.NOT_RUN, p2227),
            Verdict("stuck", CheckStatus.FAILED, p2227),
            Verdict("jump", CheckStatus.PASSED, Dtc.parse("P2230")),
        ),
        usable=False,
    )
    assert check_results(check) == (
        (Dtc.parse("P2226"), False),
        (p2227, True),
        (Dtc.parse("P2230"), False),
    )
    assert check_results(None) == ()


# --- the diagnosis and the DTC memory -----------------------------------------------------------


@pytest.fixture
def engine(shipped_residual: OnlineClassifier) -> EngineDiagnosis:
    trims = BaselineTrims(config=BaselineConfig(warmup_samples=4))
    return EngineDiagnosis(copy.deepcopy(shipped_residual), ResidualFrontEnd(), trims)


def test_ambient_not_ready_is_an_unknown_verdict_and_nothing_learns(engine: EngineDiagnosis):
    x = np.array(_steady_x(0.80))
    waiting = AmbientInputs(1.013, 298.0, ready=False, reason="baro not learnt")
    weights = engine.classifier.network.weights_.copy()
    steps = [engine.step(x, ambient=waiting) for _ in range(10)]
    assert all(not s.ready and s.verdict.family is None for s in steps)
    assert engine.trims is not None and engine.trims.learnt_samples == 0
    assert np.array_equal(engine.classifier.network.weights_, weights)
    # Told the altitude, the healthy engine at 2,000 m passes after the trims' phase.
    known = AmbientInputs(0.80, 298.0, ready=True)
    steps = [engine.step(x, ambient=known) for _ in range(10)]
    assert steps[-1].ready and steps[-1].verdict.family is FaultFamily.NONE
    # (the speed model still settles from the samples at the wrong p_a)
    assert np.all(np.abs(steps[-1].residuals[:3]) < 1e-9) and abs(steps[-1].residuals[3]) < 0.02


def test_at_the_nominal_ambient_the_step_is_the_one_without_ambient(
    shipped_residual: OnlineClassifier,
):
    x = np.array(_steady_x(1.013, 26.0))
    plain = EngineDiagnosis(copy.deepcopy(shipped_residual), ResidualFrontEnd())
    told = EngineDiagnosis(copy.deepcopy(shipped_residual), ResidualFrontEnd())
    nominal = AmbientInputs(1.013, 298.0, ready=True)
    for _ in range(5):
        a, b = plain.step(x), told.step(x, ambient=nominal)
        assert np.array_equal(a.residuals, b.residuals)
        assert a.verdict == b.verdict and a.size_percent == b.size_percent


def test_the_ambient_monitors_in_the_dtc_memory():
    memory = DtcMemory(DebounceConfig(pending_after_samples=2, confirmed_after_samples=4))
    p2230, p0070 = Dtc.parse("P2230"), Dtc.parse("P0070")
    live = LiveValues(barometric_pressure_bar=0.9)
    results = ((p2230, True), (p0070, False))
    for _ in range(4):
        memory.record(SampleVerdict(None, ambient_results=results), live)
    assert memory.confirmed_dtcs() == [p2230] and memory.mil_on
    assert memory.freeze_frame is not None and memory.freeze_frame.dtc == p2230
    assert memory.record_of(p0070).ran_this_cycle and not memory.record_of(p0070).pending
    # Not run where absent: the streak stands still.
    memory.record(SampleVerdict(FaultFamily.NONE), live)
    assert memory.record_of(p2230).fail_streak == 4
    assert handle(b"\x03", EcuView(live, memory), False) == b"\x43\x01\x22\x30"
    assert handle(b"\x07", EcuView(live, memory), False) == b"\x47\x01\x22\x30"
    assert handle(b"\x02\x02\x00", EcuView(live, memory), False) == b"\x42\x02\x00\x22\x30"
    assert handle(b"\x02\x33\x00", EcuView(live, memory), False) == b"\x42\x33\x00\x5a"
    # A round trip of the state keeps them; lost communication runs none.
    assert DtcMemory.from_dict(memory.to_dict()).confirmed_dtcs() == [p2230]
    with pytest.raises(ValueError, match="communication"):
        SampleVerdict.lost_communication().__class__(
            None, communication_lost=True, ambient_results=results
        )
    with pytest.raises(ValueError, match="not an ambient"):
        SampleVerdict(None, ambient_results=((Dtc.parse("P0401"), True),))


# --- sea level unchanged; the state kept at key-off -------------------------------------------


def test_auto_without_a_sensor_or_a_learning_condition_is_the_service_before_ambient(
    shipped_residual: OnlineClassifier,
):
    """A noisy sea-level drive with a leak, sample by sample: the recorder with the default
    AmbientMonitor gives the very residuals and verdicts of the one without."""
    from service.recorder import PeriodRecorder
    from simulator.faults import parse_fault
    from simulator.simulation import EngineSimulation

    def recorder(ambient: AmbientMonitor | None) -> PeriodRecorder:
        trims = BaselineTrims(config=BaselineConfig(warmup_samples=20))
        diagnosis = EngineDiagnosis(copy.deepcopy(shipped_residual), ResidualFrontEnd(), trims)
        return PeriodRecorder(diagnosis, DtcMemory(), ambient=ambient)

    plain, told = recorder(None), recorder(AmbientMonitor())
    simulation = EngineSimulation(faults=[parse_fault("leak:0.08@15")], noise_fraction=0.02)
    for k in range(60):
        rows = simulation.sample(np.arange(k * 50, (k + 1) * 50) / 100.0)
        sample = Sample(k * PERIOD_S, (k + 1) * PERIOD_S, tuple(rows.mean(axis=0)), (50,) * 4)
        a, b = plain.classify(sample), told.classify(sample)
        assert a is not None and b is not None and b.step is not None and a.step is not None
        assert np.array_equal(a.step.residuals, b.step.residuals)
        assert a.verdict == b.verdict and a.live == b.live
        plain.record(a), told.record(b)
    assert plain.memory.confirmed_dtcs() == told.memory.confirmed_dtcs() == [Dtc.parse("P2279")]


def test_the_baro_and_the_soak_come_back_from_the_state_directory(tmp_path):
    import json
    import time

    from service.assembly import AMBIENT_FILE, ambient_monitor, ambient_state
    from service.state_store import StateStore

    store = StateStore(tmp_path)
    config = configure(load_settings(state_dir=tmp_path))
    learnt = AmbientMonitor()
    _run(learnt, (0.0, 0.80, 298.0, 0.0), 8)
    now = time.time()
    store.write_json(AMBIENT_FILE, ambient_state(learnt, now - 7 * 3600.0))
    monitor = ambient_monitor(config, config.nominal_engine, store, now)
    assert monitor.stored_bar == pytest.approx(0.80)
    assert monitor.engine_off_s == pytest.approx(7 * 3600.0)
    # A corrupt file is set aside by name; nothing is stored then.
    (tmp_path / AMBIENT_FILE).write_text(json.dumps({"version": 9}))
    fresh = ambient_monitor(config, config.nominal_engine, store, now)
    assert fresh.stored_bar is None and store.set_aside


def test_a_mapped_signal_never_received_is_no_sensor_but_for_baro_source_sensor():
    """A log recorded before the Ambient frame existed replays as before; 'sensor' expects
    the frame from the start."""
    x = _steady_x(1.013)
    auto = AmbientMonitor(has_baro_sensor=True, has_temperature_sensor=True)
    steps = _run(auto, x, 6, ambient_pressure_bar=math.nan, ambient_temperature_k=math.nan)
    assert all(s.results == () and s.inputs == AmbientInputs(1.013, 298.0, True) for s in steps)
    assert not auto.uses_sensor
    strict = AmbientMonitor(baro_source="sensor", has_baro_sensor=True)
    step = _run(strict, x, 2, ambient_pressure_bar=math.nan)[-1]
    assert (Dtc.parse("P2226"), True) in step.results and not step.inputs.ready


def test_learnt_baro_not_updated_for_a_while_is_not_ready_in_learnt_mode():
    stopped, running = (0.0, 0.80, 298.0, 0.0), _steady_x(0.80)
    learnt = AmbientMonitor(baro_source="learnt", learnt_max_age_s=150.0)
    _run(learnt, stopped, 8)
    steps = _run(learnt, running, 320, t0=4.0)
    ready = [s.inputs.ready for s in steps]
    # Learnt at 4.0 s: ready up to 154 s, then waiting (no WOT at 30 deg to update from).
    assert all(ready[:299]) and not any(ready[301:])
    assert steps[-1].inputs.reason == "baro not learnt"
    # 'auto' keeps using it (the documented risk); so does 'learnt' without an age limit.
    for monitor in (AmbientMonitor(), AmbientMonitor(baro_source="learnt", learnt_max_age_s=None)):
        _run(monitor, stopped, 8)
        assert all(s.inputs.ready for s in _run(monitor, running, 320, t0=4.0))
