"""The batch simulator against the single-engine one, its determinism, and its frames."""

from __future__ import annotations

import uuid

import can
import numpy as np
import pytest

from dbc import load_engine_database
from dbc.codec import FrameCodec
from dbc.states import FaultFamily
from simulator.batch import FAMILY_CODES, BatchSimulation, EngineRun
from simulator.broadcast import SIGNAL_SOURCES, SensorBroadcaster
from simulator.faults import parse_fault
from simulator.frame_traces import simulate_frames
from simulator.modes import OperatingMode, PidGains, parse_load, parse_mode
from simulator.params import DEFAULT_PARAMETERS
from simulator.simulation import EngineSimulation, Measurement

P = DEFAULT_PARAMETERS


def _varied_runs() -> list[EngineRun]:
    """Every kind of input the batch vectorises, each engine different."""
    kd_mode = OperatingMode(
        speed_reference=parse_mode("pid:step:3.0:3.4@1").speed_reference,
        load=parse_load("sine:0.8:1.2:7"),
        pid=PidGains(kd_deg_s_per_krpm=0.5, throttle_max_deg=34.0),
    )
    return [
        EngineRun(mode=parse_mode("step:22:38@0")),
        EngineRun(
            mode=parse_mode("pid:sine:2.5:3.5:30", load="saw:0.8:1.2:30"),
            faults=(parse_fault("leak:0.1@2s"),),
            noise_fraction=0.02,
            seed=3,
        ),
        EngineRun(
            params=P.aged(0.03),
            mode=parse_mode("random:20:40:3"),
            faults=(parse_fault("egr:0.5@1s/5s"), parse_fault("pressure-sensor:1.1@3s")),
            noise_fraction=0.02,
            seed=4,
        ),
        EngineRun(mode=parse_mode("pid:3.0"), faults=(parse_fault("leak-20"),)),
        EngineRun(
            params=P.model_copy(update={"torque_delay_revolutions": 0.0, "inertia_kg_m2": 0.3}),
            mode=parse_mode("saw:24:36:4"),
            faults=(
                parse_fault("leak:0.05@1/2"),
                parse_fault("leak:0.15@6"),
                parse_fault("temp-sensor:0.9@0.5/3"),
            ),
        ),  # fmt: skip
        EngineRun(
            params=P.model_copy(update={"egr_temperature_k": 520.0, "displacement_l": 1.29}),
            mode=kd_mode,
            noise_fraction=0.01,
            seed=11,
        ),
    ]


def _single(run: EngineRun) -> EngineSimulation:
    return EngineSimulation(
        run.params,
        mode=run.mode,
        faults=run.faults,
        noise_fraction=run.noise_fraction,
        seed=run.seed,
        ambient=run.ambient,
    )


def worst_disagreement(runs: list[EngineRun], seconds: float = 10.0) -> dict[str, float]:
    """The largest relative difference between a batch of ``runs`` and each run's
    EngineSimulation over ``seconds`` of 10 ms ticks (as the broadcaster measures): in the
    states, the throttle, the four sensor signals and the two ambient ones."""
    batch = BatchSimulation(runs)
    singles = [_single(r) for r in runs]
    worst = dict.fromkeys(("state", "throttle", "measure", "ambient"), 0.0)

    def note(name: str, got: np.ndarray, expected: np.ndarray) -> None:
        worst[name] = max(worst[name], float(np.max(np.abs(got / expected - 1.0))))

    for t in np.arange(1, round(seconds * 100) + 1) * 0.01:
        batch.advance_to(t)
        measured, ambient, states = batch.measure(), batch.measure_ambient(), batch.states()
        for k, sim in enumerate(singles):
            sim.advance_to(t)
            s = sim.state
            note("state", states[k], np.array([s.manifold_pressure_bar, s.manifold_temperature_k,
                                               s.engine_speed_krpm]))  # fmt: skip
            note("throttle", batch.throttle_deg[k], np.array(sim.throttle_deg))
            single = sim.measure()
            note("measure", measured[k], single.as_array())
            note("ambient", ambient[k], np.array([single.barometric_pressure_bar,
                                                  single.ambient_temperature_k]))  # fmt: skip
    return worst


def test_batch_agrees_with_the_single_engine_simulation_on_every_state():
    worst = worst_disagreement(_varied_runs())
    assert max(worst.values()) < 1e-9, worst


def test_engine_trace_is_identical_alone_and_in_a_batch_of_100():
    modes = ["pid:sine:2.5:3.5:30", "step:24:36@2", "random:20:40:2", "pid:3.2"]
    faults = ["leak:0.1@1s", "egr:0.5@0/3", "pressure-over-10@2", "temp-sensor:0.85@1/1"]
    runs = [
        EngineRun(
            params=P.aged(0.01 * (k % 4)),
            mode=parse_mode(modes[k % 4], load="sine:0.8:1.2:9" if k % 3 else None),
            faults=(parse_fault(faults[k % 4]),) if k % 5 else (),
            noise_fraction=0.02,
            seed=1000 + k,
        )
        for k in range(100)
    ]
    together = simulate_frames(runs, 3.0, chunk=37, fault_magnitudes=True, true_values=True)
    in_processes = simulate_frames(
        runs, 3.0, chunk=16, workers=2, fault_magnitudes=True, true_values=True
    )
    for column in Measurement.COLUMNS:
        assert np.array_equal(in_processes.values[column], together.values[column])
    assert np.array_equal(in_processes.fault_family, together.fault_family)
    assert np.array_equal(in_processes.fault_size_percent, together.fault_size_percent)
    assert np.array_equal(in_processes.true_values, together.true_values)
    assert in_processes.magnitudes.keys() == together.magnitudes.keys()
    for family, magnitude in together.magnitudes.items():
        assert np.array_equal(in_processes.magnitudes[family], magnitude)
    for k in (0, 41, 99):
        alone = simulate_frames([runs[k]], 3.0)
        for column in Measurement.COLUMNS:
            assert np.array_equal(alone.values[column][0], together.values[column][k]), column
        assert np.array_equal(alone.fault_size_percent[0], together.fault_size_percent[k])


def test_frames_are_what_the_broadcaster_sends_on_a_virtual_bus():
    run = EngineRun(
        mode=parse_mode("pid:sine:2.5:3.5:10"),
        faults=(parse_fault("leak:0.10@0.5s"), parse_fault("pressure-sensor:1.1@1s")),
        noise_fraction=0.02,
        seed=7,
    )
    traces = simulate_frames([run], 2.0)
    database = load_engine_database()
    codec = FrameCodec(database)
    channel = f"batch-{uuid.uuid4()}"
    with (
        can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) as sender,
        can.Bus(interface="virtual", channel=channel) as receiver,
    ):
        broadcaster = SensorBroadcaster(sender, _single(run), codec=codec, speed=float("inf"))
        broadcaster.run_until(2.0)
        received: dict[str, list[tuple[float, float]]] = {c: [] for c in traces.values}
        while (message := receiver.recv(timeout=0.5)) is not None:
            decoded = codec.decode(message.arbitration_id, bytes(message.data))
            for name, value in decoded.items():
                source = SIGNAL_SOURCES.get(name)
                if source is not None:
                    received[source.attribute].append((message.timestamp, value / source.scale))
    resolution = {
        SIGNAL_SOURCES[s.name].attribute: s.scale / SIGNAL_SOURCES[s.name].scale
        for m in database.messages
        for s in m.signals
        if s.name in SIGNAL_SOURCES
    }
    assert list(traces.values) == [*Measurement.COLUMNS, *Measurement.AMBIENT_COLUMNS]
    for column in traces.values:
        times = np.array([t for t, _ in received[column]])
        values = np.array([v for _, v in received[column]])
        assert times == pytest.approx(traces.times_s[column])
        assert values == pytest.approx(traces.values[column][0], abs=resolution[column] * 0.51)
    assert traces.times_s["manifold_pressure_bar"][1] == pytest.approx(0.02)
    assert traces.times_s["engine_speed_krpm"][1] == pytest.approx(0.01)
    assert traces.times_s["barometric_pressure_bar"][1] == pytest.approx(0.1)


def test_fault_truth_follows_onsets_and_ramps():
    runs = [
        EngineRun(faults=(parse_fault("leak:0.20@1s/2s"),)),
        EngineRun(faults=(parse_fault("egr-50-closed@0.5"), parse_fault("temp-under-10@1.5"))),
        EngineRun(),
    ]
    traces = simulate_frames(runs, 4.0, fault_magnitudes=True)
    t = traces.tick_times_s
    leak = traces.magnitudes[FaultFamily.LEAK][0]
    assert leak[t < 1.0] == pytest.approx(0.0)
    assert leak[np.isclose(t, 2.0)] == pytest.approx([0.10])
    assert leak[t >= 3.0] == pytest.approx(0.20)
    assert traces.fault_size_percent[0][np.isclose(t, 1.5)] == pytest.approx([5.0])
    assert set(traces.fault_family[0][t > 1.0]) == {FAMILY_CODES[FaultFamily.LEAK]}
    codes = traces.fault_family[1]
    assert codes[t < 0.5].max() == 0
    assert set(codes[(t >= 0.5) & (t < 1.5)]) == {FAMILY_CODES[FaultFamily.EGR]}
    assert set(codes[t >= 1.5]) == {FAMILY_CODES[FaultFamily.TEMP_SENSOR]}
    assert traces.fault_size_percent[1][t >= 1.5] == pytest.approx(-10.0)
    assert traces.fault_family[2].max() == 0


def test_component_fault_between_steps_starts_at_the_next_step():
    between = BatchSimulation([EngineRun(faults=(parse_fault("leak:0.1@1.0025"),))])
    on_step = BatchSimulation([EngineRun(faults=(parse_fault("leak:0.1@1.005"),))])
    for sim in (between, on_step):
        sim.advance_to(3.0)
    assert np.array_equal(between.states(), on_step.states())


def test_bad_batch_input_is_a_clear_error():
    with pytest.raises(ValueError, match="at least one"):
        BatchSimulation([])
    sim = BatchSimulation([EngineRun()])
    with pytest.raises(ValueError, match="not a multiple of the 0.005 s step"):
        sim.advance_to(0.0123)
    with pytest.raises(ValueError, match="noise fraction"):
        EngineRun(noise_fraction=0.9)
    with pytest.raises(ValueError, match="duration"):
        simulate_frames([EngineRun()], -1.0)
