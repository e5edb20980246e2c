"""The sensor-frame broadcaster: schedule, encoding, and frames on a python-can virtual bus."""

from __future__ import annotations

import logging
import sys

import can
import pytest

from dbc.codec import AliveCounterCheck
from dbc.states import Fault, FaultFamily
from simulator.broadcast import (
    CyclicFrame,
    FrameSchedule,
    SensorBroadcaster,
    SensorFrameEncoder,
    cyclic_frames,
    sensor_signals,
)
from simulator.cli import main as engine_sim
from simulator.modes import Ambient, parse_mode
from simulator.simulation import EngineSimulation
from tests.support import start_hub, wait_for

# -- the schedule, pure ----------------------------------------------------------------------


def test_sensor_frames_come_from_the_dbc(database):
    frames = cyclic_frames(database)
    assert [(f.name, f.frame_id, f.cycle_ms) for f in frames] == [
        (m.name, m.frame_id, m.cycle_time)
        for m in sorted(database.messages, key=lambda m: m.frame_id)
        if "ENGINE" in m.senders
    ]
    assert {f.name for f in frames} == {"EngineSpeedThrottle", "IntakeManifold", "Ambient"}


def test_schedule_counts_match_cycle_times_over_simulated_time(database):
    schedule = FrameSchedule.from_database(database)
    assert schedule.tick_ms == 10
    counts: dict[str, int] = {}
    for t_ms in schedule.ticks(0, 10_000):
        for frame in schedule.due_at(t_ms):
            counts[frame.name] = counts.get(frame.name, 0) + 1
    # [0, 10 s] inclusive of both ends: 10 s / cycle + 1
    assert counts == {"EngineSpeedThrottle": 1001, "IntakeManifold": 501, "Ambient": 101}


def test_schedule_between_and_off_ticks():
    schedule = FrameSchedule((CyclicFrame("A", 1, 20), CyclicFrame("B", 2, 50)))
    assert schedule.tick_ms == 10
    assert [f.name for f in schedule.due_at(100)] == ["A", "B"]
    assert [f.name for f in schedule.due_at(50)] == ["B"]
    assert schedule.due_at(10) == ()
    assert schedule.first_tick_at_or_after(0.0123 * 1000) == 20
    assert schedule.first_tick_at_or_after(30.0) == 30
    assert list(schedule.ticks(15, 45)) == [20, 30, 40]
    with pytest.raises(ValueError, match="cycle time"):
        FrameSchedule((CyclicFrame("C", 3, 0),))


def test_cyclic_frames_of_a_sender_without_any(database):
    with pytest.raises(ValueError, match="no cyclic frames sent by NOBODY"):
        cyclic_frames(database, "NOBODY")


# -- encoding, pure --------------------------------------------------------------------------


def test_encoder_counters_step_per_frame_and_checksums_hold(database, codec):
    encoder = SensorFrameEncoder(codec)
    (speed_frame, manifold_frame, ambient_frame) = cyclic_frames(database)
    signals = {
        "EngineSpeed": 3012.3,
        "ThrottleAngle": 30.0,
        "ManifoldPressure": 0.61,
        "ManifoldTemperature": 331.0,
        "BaroPressure": 0.8123,
        "AmbientTemperature": 268.15,
    }
    counters = []
    for _ in range(20):
        payload = encoder.encode(speed_frame, signals)
        counters.append(codec.decode(speed_frame.frame_id, payload)["EST_AliveCounter"])
    assert counters == [k % 16 for k in range(20)]
    # each frame ID has its own counter
    payload = encoder.encode(manifold_frame, signals)
    decoded = codec.decode(manifold_frame.frame_id, payload)  # raises on a bad checksum
    assert decoded["IM_AliveCounter"] == 0
    assert database.decode_message(manifold_frame.frame_id, payload)[
        "ManifoldPressure"
    ] == pytest.approx(0.61, abs=0.00005)
    decoded = codec.decode(ambient_frame.frame_id, encoder.encode(ambient_frame, signals))
    assert decoded["AMB_AliveCounter"] == 0
    assert decoded["BaroPressure"] == pytest.approx(0.8123, abs=0.00005)
    assert decoded["AmbientTemperature"] == pytest.approx(268.15, abs=0.005)


# -- frames on a python-can virtual bus, through the real simulation -------------------------

RESOLUTION = {  # half a DBC step: the most rounding may move a value
    "EngineSpeed": 0.25 / 2,
    "ThrottleAngle": 0.01 / 2,
    "ManifoldPressure": 0.0001 / 2,
    "ManifoldTemperature": 0.01 / 2,
    "BaroPressure": 0.0001 / 2,
    "AmbientTemperature": 0.01 / 2,
}


@pytest.fixture
def virtual_bus(request):
    """A sending bus that keeps the broadcaster's simulated-time stamps, and a receiver."""
    channel = f"test-broadcast-{request.node.name}"
    sender = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    receiver = can.Bus(interface="virtual", channel=channel)
    yield sender, receiver
    receiver.shutdown()
    sender.shutdown()


def drain(bus: can.BusABC) -> list[can.Message]:
    messages = []
    while (msg := bus.recv(timeout=0)) is not None:
        messages.append(msg)
    return messages


def decoded_by_name(database, messages):
    """(simulated time, {signal: value}) per frame, by message name; cantools decodes."""
    frames: dict[str, list[tuple[float, dict]]] = {}
    for msg in messages:
        message = database.get_message_by_frame_id(msg.arbitration_id)
        frames.setdefault(message.name, []).append(
            (msg.timestamp, message.decode(msg.data, decode_choices=False))
        )
    return frames


def test_frames_match_the_model_state_within_the_dbc_resolution(virtual_bus, database):
    sender, receiver = virtual_bus
    # A throttle step and a climb, so that every signal moves while the frames are sent.
    simulation = EngineSimulation(
        mode=parse_mode("step:22:38@0.5"),
        ambient=Ambient(pressure="ramp:1.013:0.9:0:2", temperature="ramp:298:288:0.5:1"),
    )
    broadcaster = SensorBroadcaster(sender, simulation)
    truth = {}
    while broadcaster.next_tick_s <= 2.0:
        broadcaster.step()
        truth[round(simulation.t_s, 3)] = sensor_signals(simulation.true_measurement())
    frames = decoded_by_name(database, drain(receiver))
    assert {name: len(v) for name, v in frames.items()} == {
        "EngineSpeedThrottle": 201,
        "IntakeManifold": 101,
        "Ambient": 21,
    }
    checked = 0
    for name, received in frames.items():
        for t_s, values in received:
            for signal, value in values.items():
                if signal in RESOLUTION:
                    assert value == pytest.approx(
                        truth[round(t_s, 3)][signal], abs=RESOLUTION[signal] + 1e-9
                    ), (name, signal, t_s)
                    checked += 1
    assert checked == 2 * (201 + 101 + 21)
    speeds = [values["EngineSpeed"] for _, values in frames["EngineSpeedThrottle"]]
    assert speeds[-1] > speeds[0] + 100  # the step really moved the engine
    baro = [values["BaroPressure"] for _, values in frames["Ambient"]]
    assert baro[0] == pytest.approx(1.013) and baro[-1] == pytest.approx(0.9)
    assert frames["Ambient"][-1][1]["AmbientTemperature"] == pytest.approx(288.0)


def test_frames_arrive_at_the_dbc_cycle_times_over_simulated_time(virtual_bus, database):
    sender, receiver = virtual_bus
    broadcaster = SensorBroadcaster(sender, EngineSimulation(noise_fraction=0.02, seed=3))
    assert broadcaster.run_until(10.0) == 1001 + 501 + 101
    received = drain(receiver)
    for message in database.messages:
        if "ENGINE" not in message.senders:
            continue
        stamps = [m.timestamp for m in received if m.arbitration_id == message.frame_id]
        assert len(stamps) == round(10_000 / message.cycle_time) + 1
        gaps = {round(b - a, 6) for a, b in zip(stamps, stamps[1:], strict=False)}
        assert gaps == {message.cycle_time / 1000}
    assert broadcaster.send_errors == 0


def test_counters_step_and_checksums_hold_on_the_bus(virtual_bus, codec):
    sender, receiver = virtual_bus
    SensorBroadcaster(sender, EngineSimulation(noise_fraction=0.02, seed=4)).run_until(1.0)
    checks: dict[int, AliveCounterCheck] = {}
    counters: dict[int, list[int]] = {}
    for msg in drain(receiver):
        values = codec.decode(msg.arbitration_id, bytes(msg.data))  # raises on a bad CRC
        counter = values[codec.counter_signal(msg.arbitration_id)]
        counters.setdefault(msg.arbitration_id, []).append(counter)
        assert checks.setdefault(msg.arbitration_id, AliveCounterCheck()).accept(counter)
    assert set(counters) == {0x120, 0x121, 0x122}
    for frame_id, sequence in counters.items():
        assert sequence == [k % 16 for k in range(len(sequence))]
        assert checks[frame_id].jumps == 0 and checks[frame_id].repeats == 0


def test_a_fault_at_a_time_shows_in_the_decoded_frames(virtual_bus, database):
    sender, receiver = virtual_bus
    simulation = EngineSimulation()
    broadcaster = SensorBroadcaster(sender, simulation)
    broadcaster.inject_fault(Fault(FaultFamily.PRESSURE_SENSOR, 1.2, onset_s=1.0))
    broadcaster.run_until(2.0)
    manifold = decoded_by_name(database, drain(receiver))["IntakeManifold"]
    before = [v for t, v in manifold if t < 1.0 - 1e-9]
    after = [v for t, v in manifold if t >= 1.0 - 1e-9]
    assert len(before) == 50 and len(after) == 51
    p0 = before[-1]["ManifoldPressure"]
    assert all(v["ManifoldPressure"] == pytest.approx(p0, abs=1e-4) for v in before)
    # a sensor fault multiplies the measurement only; the engine and T_i stay where they were
    assert all(v["ManifoldPressure"] == pytest.approx(1.2 * p0, abs=2e-4) for v in after)
    t0 = before[-1]["ManifoldTemperature"]
    assert all(v["ManifoldTemperature"] == pytest.approx(t0, abs=0.02) for v in after)


def test_a_fault_injected_while_running_in_a_thread(virtual_bus, database, caplog):
    sender, receiver = virtual_bus
    caplog.set_level(logging.INFO, logger="simulator.broadcast")
    simulation = EngineSimulation()
    broadcaster = SensorBroadcaster(sender, simulation, speed=50.0)
    broadcaster.start()
    try:
        wait_for("0.5 simulated s", lambda: True if broadcaster.t_s >= 0.5 else None, 10, 0.01)
        leak = broadcaster.inject_fault(Fault(FaultFamily.LEAK, 0.2))  # onset 0: now
        wait_for(
            "the leak's effect",
            lambda: True if broadcaster.t_s > leak.onset_s + 2 else None,
            20,
            0.01,
        )
    finally:
        broadcaster.stop()
    assert not broadcaster.running
    assert leak.onset_s >= 0.5
    frames = decoded_by_name(database, drain(receiver))
    manifold = frames["IntakeManifold"]
    p_before = [v["ManifoldPressure"] for t, v in manifold if t < leak.onset_s - 1e-9]
    p_after = [v["ManifoldPressure"] for t, v in manifold if t > leak.onset_s + 1.5]
    assert p_before and p_after
    # A leak of 20 % of the air intake (eq. 4) lowers p_i at a fixed throttle.
    assert p_after[-1] < p_before[-1] - 0.02
    # and the last frame (0x120 goes out at every tick) is the state where the thread stopped
    last_t, last = frames["EngineSpeedThrottle"][-1]
    assert last_t == pytest.approx(simulation.t_s)
    assert last["EngineSpeed"] == pytest.approx(
        sensor_signals(simulation.true_measurement())["EngineSpeed"],
        abs=RESOLUTION["EngineSpeed"],
    )
    assert f"t={leak.onset_s:.3f} s: fault active: leak 0.2" in caplog.text


def test_a_bus_that_refuses_frames_is_counted_not_raised(virtual_bus, caplog):
    sender, _ = virtual_bus
    broadcaster = SensorBroadcaster(sender, EngineSimulation())
    sender.shutdown()  # a closed bus raises CanOperationError on send
    assert broadcaster.run_until(0.1) == 0
    assert broadcaster.send_errors == 11 + 6 + 2
    assert broadcaster.t_s == pytest.approx(0.1)  # the engine ran on
    assert "0x120 not sent (1 send errors so far)" in caplog.text
    assert len(caplog.records) == 1  # one warning, not one per frame


# -- engine-sim run --------------------------------------------------------------------------


@pytest.fixture
def no_bus_config(monkeypatch, tmp_path):
    """No CAN_* variables and no python-can config file in reach."""
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--speed", "0"], "argument --speed: '0': times real time must be > 0"),
        (["--speed", "fast"], "argument --speed: 'fast' is not a number"),
        (["--duration", "-1"], "argument --duration: '-1'"),
        (["--fault", "leak:2@1s"], "argument --fault: leak fault magnitude 2.0 outside"),
        (["--fault", "valve:0.5@1"], "argument --fault: unknown fault family 'valve'"),
        (["--fault", "leak-7@1"], "argument --fault: unknown engine state 'leak-7'"),
        (["--fault", "leak:0.1@soon"], "argument --fault: bad fault onset time 'soon'"),
        (["--mode", "step:22"], "argument --mode: bad profile 'step:22'"),
        (["--load", "sine:1"], "argument --load: bad profile 'sine:1'"),
        (
            ["--ambient-pressure", "101.3"],
            "argument --ambient-pressure: ambient pressure 101.3 bar",
        ),
        (["--ambient-pressure", "ramp:1:0.8"], "argument --ambient-pressure: bad profile"),
        (
            ["--ambient-temperature", "20"],
            "argument --ambient-temperature: ambient temperature 20 K",
        ),
        (["--noise", "0.9"], "argument --noise: '0.9'"),
        (["--seed", "x"], "argument --seed: invalid int value: 'x'"),
        (["--interface", "nonsense"], "argument -i/--interface: invalid choice: 'nonsense'"),
        (["--scenario", "missing.json"], "argument --scenario: cannot read scenario file"),
        ([], "no CAN interface: give --interface"),
        (["--obd-answer-ms", "2000"], "argument --obd-answer-ms: '2000': the answer time is"),
        (["--obd-pids", "0C,99"], "argument --obd-pids: PID 99 is not served"),
        (["--obd-pids", "0C,zz"], "argument --obd-pids: 'zz' is not a hex PID"),
        (["-i", "virtual", "--no-frames"], "argument --no-frames: only with --obd-ecu"),
    ],
)
def test_cli_option_errors_name_the_option(options, message, capsys, no_bus_config):
    with pytest.raises(SystemExit) as exit_info:
        engine_sim(["run", *options])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_cli_bad_scenario_file_is_named(tmp_path, capsys, no_bus_config):
    scenario = tmp_path / "bad.json"
    scenario.write_text('{"mode": {"throttle": {"kind": "constant", "value": 30}}, "x": 1}')
    with pytest.raises(SystemExit):
        engine_sim(["run", "-i", "virtual", "--scenario", str(scenario)])
    err = capsys.readouterr().err
    assert f"argument --scenario: bad scenario file {scenario}" in err
    assert "x" in err


def _cli_run(database, channel: str, options: list[str]) -> dict[str, list[tuple[float, dict]]]:
    """``engine-sim run`` unpaced on a virtual ``channel``: the frames it sent, decoded."""
    receiver = can.Bus(interface="virtual", channel=channel)
    try:
        code = engine_sim(
            ["run", "-i", "virtual", "-c", channel, "--bus-kwargs", "preserve_timestamps=True"]
            + [*options, "--speed", "max"]
        )
        messages = drain(receiver)
    finally:
        receiver.shutdown()
    assert code == 0
    return decoded_by_name(database, messages)


def test_cli_run_on_a_virtual_bus_ends_by_duration(tmp_path, database, caplog, no_bus_config):
    scenario = tmp_path / "scenario.json"
    scenario.write_text(
        '{"mode": {"throttle": {"kind": "constant", "value": 25}},'
        ' "faults": ["pressure-over-20@0.5"]}'
    )
    frames = _cli_run(
        database,
        "test-broadcast-cli",
        ["--scenario", str(scenario), "--fault", "temp-sensor:0.9@0.7s", "--duration", "1"],
    )
    assert len(frames["EngineSpeedThrottle"]) == 101
    assert len(frames["IntakeManifold"]) == 51
    assert all(v["ThrottleAngle"] == pytest.approx(25) for _, v in frames["EngineSpeedThrottle"])
    pressure = {round(t, 3): v["ManifoldPressure"] for t, v in frames["IntakeManifold"]}
    temperature = {round(t, 3): v["ManifoldTemperature"] for t, v in frames["IntakeManifold"]}
    assert pressure[0.5] == pytest.approx(1.2 * pressure[0.48], abs=3e-4)
    assert temperature[0.7] == pytest.approx(0.9 * temperature[0.68], abs=0.02)
    assert "t=0.500 s: fault active: pressure-sensor 1.2" in caplog.text
    assert "t=0.700 s: fault active: temp-sensor 0.9" in caplog.text
    assert len(frames["Ambient"]) == 11
    assert "stopped at t=1.000 s: 163 frames sent, 0 send errors" in caplog.text


def test_cli_run_with_ambient_profiles_from_the_scenario_and_the_options(
    tmp_path, database, caplog, no_bus_config
):
    """A climb from the scenario file, a temperature from the command line over the file's:
    the Ambient frame carries them, and the thinner air lowers the manifold pressure."""
    scenario = tmp_path / "climb.json"
    scenario.write_text(
        '{"mode": {"throttle": {"kind": "constant", "value": 30}},'
        ' "ambient_pressure": "ramp:1.013:0.80:0.5:1", "ambient_temperature": 300}'
    )
    frames = _cli_run(
        database,
        "test-broadcast-cli-ambient",
        ["--scenario", str(scenario), "--ambient-temperature", "ramp:268:258:0:2"]
        + ["--duration", "2"],
    )
    ambient = {round(t, 3): v for t, v in frames["Ambient"]}
    assert len(ambient) == 21
    assert ambient[0.0]["BaroPressure"] == pytest.approx(1.013)
    assert ambient[1.0]["BaroPressure"] == pytest.approx(0.9065)
    assert ambient[2.0]["BaroPressure"] == pytest.approx(0.80)
    assert ambient[0.0]["AmbientTemperature"] == pytest.approx(268.0)
    assert ambient[1.0]["AmbientTemperature"] == pytest.approx(263.0)
    pressure = {round(t, 3): v["ManifoldPressure"] for t, v in frames["IntakeManifold"]}
    assert pressure[2.0] < pressure[0.0] - 0.05
    assert "ambient: pressure ramp bar (start=1.013, end=0.8" in caplog.text


def test_engine_sim_run_process_on_a_remote_hub(processes, database):
    hub = start_hub(processes)
    receiver = can.Bus(interface="remote", channel=hub.channel)
    try:
        sim = processes.start(
            "engine-sim",
            [sys.executable, "-m", "simulator.cli", "run", *hub.args()]
            + ["--duration", "2", "--speed", "20", "--fault", "leak-20@1s"],
        )
        assert sim.popen.wait(timeout=60) == 0
        counts = {0x120: 0, 0x121: 0, 0x122: 0}

        def all_frames():
            while (msg := receiver.recv(timeout=0.05)) is not None:
                database.decode_message(msg.arbitration_id, msg.data)
                counts[msg.arbitration_id] += 1
            return True if sum(counts.values()) >= 323 else None

        wait_for("the 323 frames of 2 simulated seconds", all_frames, timeout_s=20, every_s=0)
    finally:
        receiver.shutdown()
    assert counts == {0x120: 201, 0x121: 101, 0x122: 21}
    log_text = sim.log()
    assert "t=1.000 s: fault active: leak 0.2" in log_text
    assert "stopped at t=2.000 s: 323 frames sent" in log_text


def test_engine_sim_run_process_stops_cleanly_on_sigterm(processes):
    hub = start_hub(processes)
    sim = processes.start("engine-sim", [sys.executable, "-m", "simulator.cli", "run", *hub.args()])
    wait_for("the broadcast to start", lambda: True if "broadcasting" in sim.log() else None, 60)
    assert sim.stop() == 0
    assert "SIGTERM: stopping" in sim.log()
    assert "stopped at t=" in sim.log()
