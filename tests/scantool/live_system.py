"""The real engine simulator and diagnostic service on one python-can ``virtual`` channel,
each with its own bus object, for the scan tool's end-to-end tests (``obd-scan`` and the
ELM327 bridge).

The engine runs with a manifold pressure sensor reading 20 % over from t = 2 s (the
service's DTC P0106), without measurement noise so that read values can be compared with
the service's own: first as fast as possible until the DTC is confirmed, then in real time
so that the sensor frames stay fresh while a client asks.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import can

from service.runtime import Service
from service.settings import load_settings
from simulator.broadcast import SensorBroadcaster
from simulator.faults import parse_fault
from simulator.simulation import EngineSimulation

FAULT = "pressure-sensor:1.2@2"
FAST_UNTIL_S = 9.0


@dataclass
class LiveSystem:
    channel: str
    service: Service
    broadcaster: SensorBroadcaster


@contextmanager
def live_system(state_dir: Path, prefix: str) -> Iterator[LiveSystem]:
    channel = f"{prefix}-{uuid.uuid4().hex[:8]}"
    engine_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    service_bus = can.Bus(interface="virtual", channel=channel)
    service = Service(service_bus, load_settings(state_dir=state_dir))
    simulation = EngineSimulation(faults=[parse_fault(FAULT)], noise_fraction=0.0)
    broadcaster = SensorBroadcaster(engine_bus, simulation, speed=1.0)
    service.start()
    try:
        broadcaster.run_until(FAST_UNTIL_S)
        assert service.wait_for_sample(FAST_UNTIL_S - 0.5, timeout_s=20.0)
        broadcaster.start()  # real time from here on: fresh frames while a client asks
        yield LiveSystem(channel, service, broadcaster)
    finally:
        broadcaster.stop()
        service.stop()
        engine_bus.shutdown()
        service_bus.shutdown()
