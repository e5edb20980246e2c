"""A running engine: the model of simulator.model integrated in time, with faults and sensors.

:class:`EngineSimulation` integrates eq. 1-4 with a fixed-step classical Runge-Kutta scheme
(5 ms by default; the fastest eigenvalues of the manifold are about -50 1/s, so the step is
well inside RK4's stability region and cheap enough for real-time broadcasting). Inputs
(throttle, load, fault magnitudes, the delayed fuel flow of eq. 3) are held over a step, as a
digital controller holds its output; steps are cut at fault onsets so a fault starts exactly
at its time. Sensor faults and noise act on :meth:`EngineSimulation.measure` only.

The ambient pressure and temperature follow the profiles of an :class:`~simulator.modes.Ambient`
(by default the engine's constant ``ambient_pressure_bar`` / ``ambient_temperature_k``): held
over a step like the other inputs, they set the throttle flow and the fresh air's enthalpy of
eq. 1-2 and the pumping loss of eq. 3; two more sensors read them (barometric pressure and
ambient air temperature), with noise from a generator of their own so that the air-path
sensors' noise stream is the one it was before they existed.

Faults outside Table 1 (:class:`~dbc.states.UntrainedFault`, issue 21) run alongside: the EGR
valve stuck open and the air filter restriction change the physics (simulator.model), the
throttle position sensor (offset and gain: g theta + o) and the speed sensor (gain) act on
:meth:`EngineSimulation.measure` only. Several faults at once compose (docs/engine-model.md);
:func:`simulator.faults.check_faults` refuses the combinations that have no meaning.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from dbc.states import AnyFault, FaultFamily, UntrainedFamily
from simulator import model
from simulator.faults import check_faults
from simulator.modes import (
    NOMINAL_THROTTLE_DEG,
    Ambient,
    Constant,
    OperatingMode,
    SpeedController,
)
from simulator.params import DEFAULT_PARAMETERS, EngineParameters

__all__ = [
    "Measurement",
    "FaultMagnitudes",
    "EngineSimulation",
    "reference_measurement",
    "AMBIENT_SENSOR_NOISE_STD",
    "ambient_noise_seed",
    "ambient_noise_std",
    "DEFAULT_STEP_S",
]

DEFAULT_STEP_S = 0.005


@dataclass(frozen=True)
class Measurement:
    """The four signals the classifier sees, in the data sets' column order (:attr:`COLUMNS`,
    :meth:`as_array`), and the two ambient sensors (:attr:`AMBIENT_COLUMNS`: barometric
    pressure and ambient air temperature; NaN when not measured)."""

    COLUMNS: ClassVar[tuple[str, ...]] = (
        "throttle_deg",
        "manifold_pressure_bar",
        "manifold_temperature_k",
        "engine_speed_krpm",
    )
    AMBIENT_COLUMNS: ClassVar[tuple[str, ...]] = (
        "barometric_pressure_bar",
        "ambient_temperature_k",
    )

    throttle_deg: float
    manifold_pressure_bar: float
    manifold_temperature_k: float
    engine_speed_krpm: float
    barometric_pressure_bar: float = math.nan
    ambient_temperature_k: float = math.nan

    def as_array(self) -> np.ndarray:
        return np.array(
            [
                self.throttle_deg,
                self.manifold_pressure_bar,
                self.manifold_temperature_k,
                self.engine_speed_krpm,
            ]
        )


@dataclass(frozen=True)
class FaultMagnitudes:
    """The effective magnitude of each fault family at one instant (healthy by default),
    those of Table 1 and those outside it."""

    leak_fraction: float = 0.0
    egr_closed_fraction: float = 0.0
    temperature_factor: float = 1.0
    pressure_factor: float = 1.0
    egr_open_factor: float = 1.0
    throttle_offset_deg: float = 0.0
    throttle_gain: float = 1.0
    speed_factor: float = 1.0
    air_filter_drop: float = 0.0

    @classmethod
    def at(cls, faults: Iterable[AnyFault], t_s: float) -> FaultMagnitudes:
        """Magnitudes of the faults active at ``t_s``; per family the latest onset wins."""
        latest: dict[FaultFamily | UntrainedFamily, AnyFault] = {}
        for fault in faults:
            if fault.active(t_s):
                known = latest.get(fault.family)
                if known is None or fault.onset_s >= known.onset_s:
                    latest[fault.family] = fault

        def size(family: FaultFamily | UntrainedFamily) -> float:
            fault = latest.get(family)
            return fault.magnitude_at(t_s) if fault is not None else family.healthy_magnitude

        return cls(
            leak_fraction=size(FaultFamily.LEAK),
            egr_closed_fraction=size(FaultFamily.EGR),
            temperature_factor=size(FaultFamily.TEMP_SENSOR),
            pressure_factor=size(FaultFamily.PRESSURE_SENSOR),
            egr_open_factor=size(UntrainedFamily.EGR_OPEN),
            throttle_offset_deg=size(UntrainedFamily.TPS_OFFSET),
            throttle_gain=size(UntrainedFamily.TPS_GAIN),
            speed_factor=size(UntrainedFamily.SPEED_SENSOR),
            air_filter_drop=size(UntrainedFamily.AIR_FILTER),
        )

    def physics(self) -> dict[str, float]:
        """The keyword arguments of the faults that change the physics (simulator.model)."""
        return {
            "leak_fraction": self.leak_fraction,
            "egr_closed_fraction": self.egr_closed_fraction,
            "egr_open_factor": self.egr_open_factor,
            "air_filter_drop": self.air_filter_drop,
        }


AMBIENT_SENSOR_NOISE_STD = (0.0005, 0.1)
"""The ambient sensors' noise (standard deviation per frame) at the paper's 2 % noise of the
air-path sensors (Sec. 5.1): a production barometric sensor reads 0.05 kPa (accuracy about
+-1 kPa, noise well under 0.1 kPa), an ambient (inlet) temperature sensor, a thermal mass
of 10-60 s, 0.1 K (noise under 0.2 K). Both scale with the run's noise fraction
(:func:`ambient_noise_std`): docs/engine-model.md."""

AMBIENT_NOISE_AT_FRACTION = 0.02
"""The noise fraction at which the ambient sensors carry :data:`AMBIENT_SENSOR_NOISE_STD`."""


def ambient_noise_std(noise_fraction: float) -> np.ndarray:
    """The ambient sensors' noise standard deviations [bar, K] for a run of
    ``noise_fraction``: :data:`AMBIENT_SENSOR_NOISE_STD` scaled by the fraction over
    :data:`AMBIENT_NOISE_AT_FRACTION` (none without noise). The ambient sensors are not
    air-path sensors: their noise is their own, not a fraction of the ambient."""
    return np.array(AMBIENT_SENSOR_NOISE_STD) * (noise_fraction / AMBIENT_NOISE_AT_FRACTION)


def ambient_noise_seed(seed: int | None) -> np.random.SeedSequence:
    """The seed of the ambient sensors' noise: a stream of its own, derived from ``seed``
    (the air-path sensors draw from ``default_rng(seed)`` as before the ambient sensors)."""
    return np.random.SeedSequence(seed, spawn_key=(1,))


def reference_measurement(params: EngineParameters | None = None) -> Measurement:
    """The normalisation reference of Sec. 5.1: the healthy steady state at 30 deg."""
    ss = model.steady_state(params or DEFAULT_PARAMETERS, NOMINAL_THROTTLE_DEG)
    return Measurement(
        ss.throttle_deg,
        ss.state.manifold_pressure_bar,
        ss.state.manifold_temperature_k,
        ss.state.engine_speed_krpm,
    )


class EngineSimulation:
    """The engine running in an operating mode, with faults that start at given times.

    The run starts at time 0 from the steady state of the mode's starting input (throttle, or
    the throttle that holds the starting speed reference) with the faults whose onset is 0
    already present, i.e. the engine has been running like that. Fault onsets are times on
    this simulation's clock. Measurement noise (Sec. 5.1) is zero-mean normal with a standard
    deviation of ``noise_fraction`` times each sensor signal's value at the 30 deg reference
    (the ambient sensors have noise of their own: :func:`ambient_noise_std`);
    the throttle is the known input and carries none. The PID acts on the true speed, so the
    noise seed never changes the engine's trajectory.

    ``ambient`` gives the ambient pressure and temperature profiles (default: the engine's
    constants); the run starts at their values at time 0.
    """

    def __init__(
        self,
        params: EngineParameters | None = None,
        *,
        mode: OperatingMode | None = None,
        faults: Sequence[AnyFault] = (),
        noise_fraction: float = 0.0,
        seed: int | None = None,
        step_s: float = DEFAULT_STEP_S,
        ambient: Ambient | None = None,
    ) -> None:
        if not (math.isfinite(noise_fraction) and noise_fraction >= 0.0):
            raise ValueError(f"noise fraction {noise_fraction!r} must be >= 0")
        if not (math.isfinite(step_s) and 0.0 < step_s <= 0.05):
            raise ValueError(f"integration step {step_s!r} s must be in (0, 0.05]")
        self.params = params or DEFAULT_PARAMETERS
        self.mode = mode or OperatingMode(throttle=Constant(value=NOMINAL_THROTTLE_DEG))
        self.noise_fraction = noise_fraction
        self.step_s = step_s
        self._faults: list[AnyFault] = list(faults)
        check_faults(self._faults)
        self._t = 0.0
        self._rng = np.random.default_rng(seed)
        reference = reference_measurement(self.params)
        self._noise_std = noise_fraction * np.abs(reference.as_array())
        self._noise_std[0] = 0.0
        self.ambient = ambient or Ambient()
        self._pressure = self.ambient.pressure_profile(self.params)
        self._temperature = self.ambient.temperature_profile(self.params)
        self._ambient_fixed = isinstance(self._pressure, Constant) and isinstance(
            self._temperature, Constant
        )
        self._ambient_rng = np.random.default_rng(ambient_noise_seed(seed))
        self._ambient_noise_std = ambient_noise_std(noise_fraction)

        start = FaultMagnitudes.at(self._faults, 0.0)
        conditions = {
            **start.physics(),
            "load_factor": self.mode.load.start_value,
            "ambient_pressure_bar": self._pressure.start_value,
            "ambient_temperature_k": self._temperature.start_value,
        }
        self._controller: SpeedController | None = None
        if self.mode.speed_reference is not None:
            pid = self.mode.pid
            ss = model.steady_throttle_for_speed(
                self.params,
                self.mode.speed_reference.start_value,
                throttle_range_deg=(pid.throttle_min_deg, pid.throttle_max_deg),
                **conditions,
            )
            self._controller = SpeedController(pid, ss.throttle_deg)
        else:
            assert self.mode.throttle is not None
            ss = model.steady_state(self.params, self.mode.throttle.start_value, **conditions)
        self._state = ss.state
        self._throttle_deg = ss.throttle_deg
        fuel = model.fuel_flow_kg_s(self.params, ss.flows)
        # (time, fuel flow) at step starts, for m_f(t - dtau_d) of eq. 3.
        self._fuel_history: deque[tuple[float, float]] = deque([(-1.0, fuel), (0.0, fuel)])

    # --- clock and state -------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self._t

    @property
    def state(self) -> model.AirPathState:
        return self._state

    @property
    def throttle_deg(self) -> float:
        """The throttle angle applied now (the PID's output in closed loop)."""
        return self._throttle_deg

    @property
    def faults(self) -> tuple[AnyFault, ...]:
        return tuple(self._faults)

    def add_fault(self, fault: AnyFault) -> None:
        """Inject a fault; its ``onset_s`` is on this clock (active now if already past).
        ``ValueError`` (and the fault left out) if it breaks :func:`check_faults`' rules."""
        check_faults([*self._faults, fault])
        self._faults.append(fault)

    def active_faults(self) -> tuple[AnyFault, ...]:
        return tuple(f for f in self._faults if f.active(self._t))

    def magnitudes(self) -> FaultMagnitudes:
        return FaultMagnitudes.at(self._faults, self._t)

    def ambient_at(self, t_s: float) -> tuple[float, float]:
        """(p_a [bar], T_a [K]) at ``t_s``: the ambient profiles' values."""
        if self._ambient_fixed:
            return self._pressure.start_value, self._temperature.start_value
        return self._pressure(t_s), self._temperature(t_s)

    def flows(self) -> model.Flows:
        m = self.magnitudes()
        pa, ta = self.ambient_at(self._t)
        return model.flows(
            self.params,
            self._state,
            self._throttle_deg,
            **m.physics(),
            ambient_pressure_bar=pa,
            ambient_temperature_k=ta,
        )

    # --- integration -------------------------------------------------------------------------
    def advance_to(self, t_s: float) -> None:
        """Integrate the true state up to ``t_s`` (no-op if it is not ahead of the clock)."""
        if not math.isfinite(t_s):
            raise ValueError(f"time {t_s!r} s must be finite")
        while self._t < t_s - 1e-12:
            t_next = min(self._t + self.step_s, t_s)
            for fault in self._faults:
                # Component faults change the physics: a step must start at their onset.
                # Sensor faults act on measure() only and leave the steps alone.
                if not fault.family.is_sensor and self._t + 1e-12 < fault.onset_s < t_next:
                    t_next = fault.onset_s
            self._step(t_next)
        # A remainder below 1e-12 s is rounding of the summed steps: land on t_s exactly.
        self._t = max(self._t, t_s)

    def _delayed_fuel(self, delay_s: float) -> float:
        when = self._t - delay_s
        history = self._fuel_history
        later_t, later_fuel = history[-1]
        for earlier_t, earlier_fuel in reversed(history):
            if earlier_t <= when:
                if later_t == earlier_t:
                    return earlier_fuel
                w = (when - earlier_t) / (later_t - earlier_t)
                return earlier_fuel + w * (later_fuel - earlier_fuel)
            later_t, later_fuel = earlier_t, earlier_fuel
        return history[0][1]

    def _step(self, t_next: float) -> None:
        params = self.params
        t = self._t
        h = t_next - t
        m = FaultMagnitudes.at(self._faults, t)
        physics = m.physics()
        load = self.mode.load(t)
        pa, ta = self.ambient_at(t)
        if self._controller is not None:
            assert self.mode.speed_reference is not None
            error = self.mode.speed_reference(t) - self._state.engine_speed_krpm
            self._throttle_deg = self._controller.update(error, h)
        else:
            assert self.mode.throttle is not None
            self._throttle_deg = self.mode.throttle(t)
        throttle = self._throttle_deg
        state = self._state
        present = model.flows(
            params,
            state,
            throttle,
            **physics,
            ambient_pressure_bar=pa,
            ambient_temperature_k=ta,
        )
        self._fuel_history[-1] = (t, model.fuel_flow_kg_s(params, present))
        delay = model.torque_delay_s(params, state.engine_speed_krpm)
        # Without a delay the fuel follows each Runge-Kutta stage; with one, the fuel injected
        # a delay ago is held over the step (an injection per cycle, far longer than a step).
        fuel = self._delayed_fuel(delay) if delay > 0.0 else None

        def rate(p: float, temp: float, n: float) -> model.Derivatives:
            return model.derivatives(
                params,
                model.AirPathState(p, temp, n),
                throttle,
                **physics,
                load_factor=load,
                delayed_fuel_kg_s=fuel,
                ambient_pressure_bar=pa,
                ambient_temperature_k=ta,
            )

        p0 = state.manifold_pressure_bar
        t0 = state.manifold_temperature_k
        n0 = state.engine_speed_krpm
        k1 = rate(p0, t0, n0)
        k2 = rate(
            p0 + 0.5 * h * k1.manifold_pressure_bar_s,
            t0 + 0.5 * h * k1.manifold_temperature_k_s,
            n0 + 0.5 * h * k1.engine_speed_krpm_s,
        )
        k3 = rate(
            p0 + 0.5 * h * k2.manifold_pressure_bar_s,
            t0 + 0.5 * h * k2.manifold_temperature_k_s,
            n0 + 0.5 * h * k2.engine_speed_krpm_s,
        )
        k4 = rate(
            p0 + h * k3.manifold_pressure_bar_s,
            t0 + h * k3.manifold_temperature_k_s,
            n0 + h * k3.engine_speed_krpm_s,
        )
        sixth = h / 6.0
        self._state = model.AirPathState(
            p0
            + sixth
            * (
                k1.manifold_pressure_bar_s
                + 2.0 * (k2.manifold_pressure_bar_s + k3.manifold_pressure_bar_s)
                + k4.manifold_pressure_bar_s
            ),
            t0
            + sixth
            * (
                k1.manifold_temperature_k_s
                + 2.0 * (k2.manifold_temperature_k_s + k3.manifold_temperature_k_s)
                + k4.manifold_temperature_k_s
            ),
            n0
            + sixth
            * (
                k1.engine_speed_krpm_s
                + 2.0 * (k2.engine_speed_krpm_s + k3.engine_speed_krpm_s)
                + k4.engine_speed_krpm_s
            ),
        )
        self._t = t_next
        self._fuel_history.append((self._t, self._fuel_history[-1][1]))
        # Keep about a second of history: far more than the longest delay (~0.25 s at idle).
        while len(self._fuel_history) > 2 and self._fuel_history[1][0] < self._t - 1.0:
            self._fuel_history.popleft()

    # --- sensors -----------------------------------------------------------------------------
    def true_measurement(self) -> Measurement:
        """The physical values now: no sensor fault, no noise."""
        s = self._state
        return Measurement(
            self._throttle_deg,
            s.manifold_pressure_bar,
            s.manifold_temperature_k,
            s.engine_speed_krpm,
            *self.ambient_at(self._t),
        )

    def measure(self) -> Measurement:
        """What the sensors report now: sensor-fault factors active now, then seeded noise
        (the ambient sensors' from their own generator, :func:`ambient_noise_seed`). The TPS
        reads g theta + o (gain, then offset), the speed sensor k n."""
        m = self.magnitudes()
        s = self._state
        throttle = self._throttle_deg
        if m.throttle_gain != 1.0 or m.throttle_offset_deg != 0.0:
            throttle = throttle * m.throttle_gain + m.throttle_offset_deg
        speed = s.engine_speed_krpm
        if m.speed_factor != 1.0:
            speed = speed * m.speed_factor
        values = np.array(
            [
                throttle,
                s.manifold_pressure_bar * m.pressure_factor,
                s.manifold_temperature_k * m.temperature_factor,
                speed,
            ]
        )
        ambient = np.array(self.ambient_at(self._t))
        if self.noise_fraction > 0.0:
            values = values + self._rng.normal(0.0, 1.0, 4) * self._noise_std
            ambient = ambient + self._ambient_rng.normal(0.0, 1.0, 2) * self._ambient_noise_std
        return Measurement(*(float(v) for v in values), *(float(v) for v in ambient))

    def sample(self, times_s: Iterable[float]) -> np.ndarray:
        """Advance to each time in turn and measure: rows x 4 in Measurement's column order."""
        rows = []
        for t in times_s:
            self.advance_to(t)
            rows.append(self.measure().as_array())
        return np.array(rows).reshape(-1, 4)
