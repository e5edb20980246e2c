"""A drive at altitude for the ambient tests: the real engine simulation's sensor frames and
an ``Ambient`` frame (barometric pressure, ambient temperature; 0x122 every 100 ms) on a
python-can ``virtual`` bus, to the real service.

:func:`run_drive` writes the frames itself (with engine.dbc's codec), so that a test can give
the Ambient frame any reading (a jump, a stuck sensor) and put a key-on phase (engine
stopped, manifold at ambient: what a real ECU sends between key-on and cranking) before the
simulation's frames: the simulator has no engine-off state. :func:`run_simulator` sends the
simulator's own frames (``SensorBroadcaster``, the Ambient frame from its ambient sensors).
Before engine.dbc had the Ambient frame, :func:`ambient_database` wrote a copy with it, mapped
through ``sensor_dbc`` / ``sensor_signals`` as a foreign ECU's; it still does where it lacks it.
"""

from __future__ import annotations

import json
import math
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import can
import cantools

from dbc import load_engine_database
from dbc.codec import COUNTER_MODULO, FrameCodec
from service.runtime import SampleReport, Service
from service.settings import ServiceSettings, load_settings
from simulator.faults import Fault
from simulator.modes import Ambient
from simulator.params import EngineParameters
from simulator.simulation import EngineSimulation

ENGINE_DBC = Path(__file__).resolve().parents[2] / "dbc" / "engine.dbc"
AMBIENT_MESSAGE = """BO_ 290 Ambient: 8 ENGINE
 SG_ AMB_Checksum : 0|8@1+ (1,0) [0|255] "" FDI
 SG_ AMB_AliveCounter : 8|4@1+ (1,0) [0|15] "" FDI
 SG_ BaroPressure : 16|16@1+ (0.0001,0) [0|6.5535] "bar" FDI
 SG_ AmbientTemperature : 32|16@1+ (0.01,0) [0|655.35] "K" FDI

"""
SIGNALS = {
    "throttle_deg": ("EngineSpeedThrottle.ThrottleAngle", "deg"),
    "manifold_pressure_bar": ("IntakeManifold.ManifoldPressure", "bar"),
    "manifold_temperature_k": ("IntakeManifold.ManifoldTemperature", "K"),
    "engine_speed_krpm": ("EngineSpeedThrottle.EngineSpeed", "rpm"),
    "ambient_pressure_bar": ("Ambient.BaroPressure", "bar"),
    "ambient_temperature_k": ("Ambient.AmbientTemperature", "K"),
}
# Stamps off the 10 ms grid: no frame sits on a period boundary.
STAMP_OFFSET_S = 0.0005


def engine_has_ambient_frame() -> bool:
    return "Ambient" in {m.name for m in load_engine_database().messages}


def ambient_database(folder: Path) -> tuple[cantools.database.can.Database, Path | None]:
    """The database with the Ambient frame, and the DBC file to map (None: engine.dbc's)."""
    if engine_has_ambient_frame():
        return load_engine_database(), None
    text = ENGINE_DBC.read_text()
    text = text.replace("BO_ 976 FdiFaultStatus", AMBIENT_MESSAGE + "BO_ 976 FdiFaultStatus")
    text = text.replace(
        'BA_ "GenMsgCycleTime" BO_ 976',
        'BA_ "GenMsgCycleTime" BO_ 290 100;\nBA_ "GenMsgCycleTime" BO_ 976',
    )
    path = folder / "engine-ambient.dbc"
    path.write_text(text)
    database = cantools.database.load_file(str(path), strict=True)
    assert isinstance(database, cantools.database.can.Database)
    return database, path


def settings_for(
    folder: Path, dbc_path: Path | None, *, with_ambient_frame: bool, **overrides: object
) -> ServiceSettings:
    """The service's settings: engine.dbc (or the copy with the Ambient frame), with or
    without the ambient signals mapped."""
    config: dict[str, object] = {"watchdog_timeout_s": 0, **overrides}
    if dbc_path is not None or not with_ambient_frame:
        names = [n for n in SIGNALS if with_ambient_frame or not n.startswith("ambient")]
        config["sensor_signals"] = {
            n: {"signal": SIGNALS[n][0], "unit": SIGNALS[n][1], "protected": True} for n in names
        }
        config["sensor_dbc"] = str(dbc_path or ENGINE_DBC)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "fdi.json"
    path.write_text(json.dumps(config))
    return load_settings(path, state_dir=folder / "state")


@dataclass
class Drive:
    """What the service made of a drive."""

    reports: list[SampleReport]
    service: Service
    events: list[tuple[float, str, str]] = field(default_factory=list)
    """(end of period s, event kind, DTC code) in order."""

    def codes(self, kind: str) -> set[str]:
        return {code for _, k, code in self.events if k == kind}

    def first(self, kind: str, code: str) -> float | None:
        return next((t for t, k, c in self.events if k == kind and c == code), None)


def _service_on_a_channel(settings: ServiceSettings) -> tuple[can.BusABC, can.BusABC, Drive]:
    """An engine-side bus (stamps preserved) and the real service on a fresh virtual channel,
    with an observer collecting the DTC events."""
    channel = f"ambient-{uuid.uuid4().hex[:8]}"
    engine_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    service_bus = can.Bus(interface="virtual", channel=channel)
    drive = Drive([], Service(service_bus, settings))

    def observe(report: SampleReport) -> None:
        drive.reports.append(report)
        drive.events.extend(
            (report.end_s, e.kind.value, e.dtc.code) for e in report.events if e.dtc
        )

    drive.service.add_observer(observe)
    return engine_bus, service_bus, drive


def run_drive(
    settings: ServiceSettings,
    database: cantools.database.can.Database,
    params: EngineParameters,
    duration_s: float,
    *,
    faults: tuple[Fault, ...] = (),
    key_on_s: float = 0.0,
    baro: Callable[[float], float] | None = None,
    ambient_temperature: Callable[[float], float] | None = None,
    noise_fraction: float = 0.02,
    seed: int = 7,
    recorders: tuple[can.Listener, ...] = (),
    ambient: Ambient | None = None,
) -> Drive:
    """Run the real service on a virtual bus over ``key_on_s`` of engine stopped and then
    ``duration_s`` of the simulation (the faults' onsets on the simulation's clock); the
    Ambient frame carries ``baro(t)`` / ``ambient_temperature(t)`` (t: the drive's time),
    none when both are None; ``recorders`` (python-can's ``can.Logger``) get every frame.
    The service is stopped at the end (state saved)."""
    codec = FrameCodec(database)
    ecu_bus, service_bus, drive = _service_on_a_channel(settings)
    service = drive.service
    simulation = EngineSimulation(
        params, faults=list(faults), noise_fraction=noise_fraction, seed=seed, ambient=ambient
    )
    counters: dict[str, int] = {}

    def frame(name: str, signals: dict[str, float], t_s: float) -> can.Message:
        counter = counters.get(name, 0)
        counters[name] = (counter + 1) % COUNTER_MODULO
        message = codec.message(name)
        return can.Message(
            arbitration_id=message.frame_id,
            data=codec.encode(name, signals, counter),
            is_extended_id=False,
            timestamp=t_s,
        )

    service.start()
    last_s = 0.0
    try:
        steps = round((key_on_s + duration_s) * 100)
        for step in range(steps + 1):
            t_s = step / 100 + STAMP_OFFSET_S
            if t_s < key_on_s:
                speed_rpm, throttle = 0.0, 0.0
                pressure, temperature = params.ambient_pressure_bar, params.ambient_temperature_k
            else:
                simulation.advance_to(t_s - key_on_s)
                m = simulation.measure()
                speed_rpm, throttle = m.engine_speed_krpm * 1000.0, m.throttle_deg
                pressure, temperature = m.manifold_pressure_bar, m.manifold_temperature_k
            frames = [
                frame(
                    "EngineSpeedThrottle",
                    {"EngineSpeed": max(speed_rpm, 0.0), "ThrottleAngle": max(throttle, 0.0)},
                    t_s,
                )
            ]
            if step % 2 == 0:
                frames.append(
                    frame(
                        "IntakeManifold",
                        {"ManifoldPressure": pressure, "ManifoldTemperature": temperature},
                        t_s,
                    )
                )
            if step % 10 == 0 and (baro is not None or ambient_temperature is not None):
                frames.append(
                    frame(
                        "Ambient",
                        {
                            "BaroPressure": baro(t_s) if baro else params.ambient_pressure_bar,
                            "AmbientTemperature": ambient_temperature(t_s)
                            if ambient_temperature
                            else params.ambient_temperature_k,
                        },
                        t_s,
                    )
                )
            for message in frames:
                ecu_bus.send(message)
                for recorder in recorders:
                    recorder.on_message_received(message)
            last_s = t_s
        assert service.wait_for_sample(math.floor(last_s / 0.5) * 0.5, timeout_s=60.0)
    finally:
        service.stop()
        ecu_bus.shutdown()
        service_bus.shutdown()
        for recorder in recorders:
            recorder.stop()
    return drive


def run_simulator(
    settings: ServiceSettings, simulation: EngineSimulation, duration_s: float
) -> Drive:
    """The simulator's own frames (``SensorBroadcaster``: 0x120, 0x121 and, where engine.dbc
    has it, the Ambient frame 0x122 from the simulation's ambient sensors) to the real
    service on a virtual bus, as fast as it goes."""
    from simulator.broadcast import SensorBroadcaster

    engine_bus, service_bus, drive = _service_on_a_channel(settings)
    service = drive.service
    broadcaster = SensorBroadcaster(engine_bus, simulation, speed=math.inf)
    service.start()
    try:
        broadcaster.run_until(duration_s)
        assert service.wait_for_sample(math.floor(duration_s / 0.5) * 0.5, timeout_s=60.0)
    finally:
        service.stop()
        engine_bus.shutdown()
        service_bus.shutdown()
    return drive
