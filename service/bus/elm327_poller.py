"""Poll a car's engine ECU through an ELM327 adapter (serial, Bluetooth rfcomm or WiFi) with
python-OBD (``fdi-service run --poll elm327:PORT``; PyPI ``obd``, the ``elm327`` extra).

python-OBD connects (``ATZ``, protocol search), reads the support bitmaps itself, and asks one
PID per request: the four input PIDs, and 0x33 / 0x46 where the car supports them
(service/bus/polled_pids.py), one after the other and again, as fast as the adapter answers.
python-OBD runs in its ``fast`` mode: it appends the response count to each request
(``010C1``), so that the adapter returns at the first answer rather than waiting out its
timeout for more ECUs (without it, about 5 PIDs/s: docs/polling-bench.md). Each value goes to
``on_inputs`` stamped at its arrival. An adapter that cannot be opened, or a car that stops
answering, is retried every few seconds: the service's watchdog makes the silence lost
communication (U0100), and the answers bring it back.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from dbc.obd_pids import (
    PID_AMBIENT_AIR_TEMPERATURE,
    PID_BAROMETRIC_PRESSURE,
    PID_ENGINE_SPEED,
    PID_INTAKE_AIR_TEMPERATURE,
    PID_MANIFOLD_PRESSURE,
    PID_THROTTLE_POSITION,
)
from service.bus.pid_poller import OnInputs, PollCounters
from service.bus.polled_pids import PollPlan, PollPlanError, plan_poll

__all__ = ["Elm327PidPoller", "PYTHON_OBD_COMMANDS"]

log = logging.getLogger(__name__)

PYTHON_OBD_COMMANDS = {
    PID_ENGINE_SPEED: ("RPM", "rpm"),
    PID_MANIFOLD_PRESSURE: ("INTAKE_PRESSURE", "kilopascal"),
    PID_INTAKE_AIR_TEMPERATURE: ("INTAKE_TEMP", "degC"),
    PID_THROTTLE_POSITION: ("THROTTLE_POS", "percent"),
    PID_BAROMETRIC_PRESSURE: ("BAROMETRIC_PRESSURE", "kilopascal"),
    PID_AMBIENT_AIR_TEMPERATURE: ("AMBIANT_AIR_TEMP", "degC"),  # python-OBD's spelling
}
"""python-OBD's command of each PID, and the unit its value is read in (J1979's)."""

_RECONNECT_S = 3.0


class Elm327PidPoller:
    """Poll through an ELM327 adapter at ``port`` with python-OBD."""

    def __init__(
        self,
        port: str,
        on_inputs: OnInputs,
        *,
        answer_timeout_s: float = 0.1,
        interval_s: float = 0.0,
        throttle_full_travel_deg: float | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.port = port
        self.on_inputs = on_inputs
        self.answer_timeout_s = answer_timeout_s
        self.interval_s = interval_s
        self.throttle_full_travel_deg = throttle_full_travel_deg
        self.clock = clock
        self.counters = PollCounters()
        self.plan: PollPlan | None = None
        self._connection: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def describe(self) -> str:
        return f"ELM327 adapter at {self.port} (python-OBD)"

    @property
    def listened_ids(self) -> tuple[int, ...]:
        return ()  # the car is behind the adapter, not on the service's bus

    def start(self) -> None:
        try:
            import obd  # noqa: F401  (checked here so that a missing extra is said at start)
        except ImportError:
            raise RuntimeError(
                "--poll elm327 needs python-OBD: pip install 'airpath-fdi[elm327]'"
            ) from None
        self._stop.clear()
        self.counters = PollCounters()
        self._thread = threading.Thread(target=self._run, name="fdi-poll-elm327", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        self._close()

    def _close(self) -> None:
        if self._connection is not None:
            try:
                self._connection.close()
            except Exception:  # the adapter already gone
                log.debug("ELM327 close failed", exc_info=True)
            self._connection = None

    def _connect(self) -> bool:
        import obd

        connection = obd.OBD(self.port, fast=True, timeout=max(0.1, self.answer_timeout_s))
        if not connection.is_connected():
            log.warning(
                "ELM327 at %s: no car connected (%s); trying again in %g s",
                self.port,
                connection.status(),
                _RECONNECT_S,
            )
            connection.close()
            return False
        supported = {
            pid
            for pid, (name, _) in PYTHON_OBD_COMMANDS.items()
            if connection.supports(obd.commands[name])
        }
        try:
            self.plan = plan_poll(supported, throttle_full_travel_deg=self.throttle_full_travel_deg)
        except PollPlanError as exc:
            log.error("ELM327 at %s: %s", self.port, exc)
            connection.close()
            return False
        self._connection = connection
        log.info(
            "polling through the ELM327 at %s (%s): %s",
            self.port,
            connection.protocol_name(),
            self.plan.describe(),
        )
        return True

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                if self._connection is None and not self._connect():
                    self._stop.wait(_RECONNECT_S)
                    continue
                self._poll_once()
            except Exception:
                log.exception("ELM327 polling failed; reconnecting")
                self._close()
                self._stop.wait(_RECONNECT_S)
            if self.interval_s > 0:
                self._stop.wait(self.interval_s)

    def _poll_once(self) -> None:
        import obd

        plan = self.plan
        assert plan is not None and self._connection is not None
        for pid in plan.pids:
            if self._stop.is_set():
                return
            name, unit = PYTHON_OBD_COMMANDS[pid]
            self.counters.requests += 1
            response = self._connection.query(obd.commands[name])
            if response.is_null():
                self.counters.timeouts += 1
                continue
            value = float(response.value.to(unit).magnitude)
            self.counters.answers += 1
            self.on_inputs(self.clock(), plan.value_inputs({pid: value}))
