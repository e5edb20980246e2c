"""N engines at once: the model of simulator.model (eq. 1-4) integrated as numpy arrays.

:class:`BatchSimulation` runs N engines in lockstep on one time grid (the 5 ms RK4 step of
:class:`~simulator.simulation.EngineSimulation`), each engine with its own
:class:`~simulator.params.EngineParameters`, operating mode (open-loop throttle profile, or a
speed reference with its own PID state), load profile, ambient pressure and temperature
profiles (:class:`~simulator.modes.Ambient`), faults (onsets, sizes, ramps) and noise seed. It
evaluates the same equations with the same held inputs, delayed fuel, PID and noise draws as
the single-engine simulation, so engine k of a batch agrees with an
``EngineSimulation`` of the same run to rounding (tests/simulator/test_batch.py checks 1e-9 on
every state), and engine k's trace is identical whatever the batch around it. The faults as
arrays are :mod:`simulator.fault_arrays`, the noise :mod:`simulator.batch_noise`.

Two differences from the single-engine simulation, both documented in docs/engine-model.md:
times are multiples of the step (``advance_to`` takes grid times; the frames' 10 ms ticks and
the data sets' sample times are), and a component fault whose onset falls between two steps
starts at the next step (the single engine cuts that step at the onset).

:func:`simulator.frame_traces.simulate_frames` is the batch API the benchmarks use: per-engine
arrays of the sensor signals at the broadcaster's frame times.

Faults outside Table 1 (:class:`~dbc.states.UntrainedFault`, issue 21) are arrays like the
others: the EGR valve stuck open scales the EGR ratio e, the air filter's drop the throttle's
upstream pressure (its c_t and pressure ratio), the TPS and speed sensor faults the readings of
:meth:`BatchSimulation.measure`; an engine none of them touch runs the arithmetic it ran before.

A calibrated engine's tables (:mod:`dbc.engine_tables`: the throttle's effective area in place
of beta1, a volumetric efficiency factor on the port flow) are evaluated for the rows of the
engines that carry them; a batch without tables runs the arithmetic it ran before.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from dbc import engine_tables, throttle
from dbc.states import THROTTLE_TRAVEL_DEG, AnyFault, FaultFamily, UntrainedFamily
from simulator import model
from simulator.batch_noise import BatchNoise
from simulator.fault_arrays import FaultArray
from simulator.faults import check_faults
from simulator.modes import NOMINAL_THROTTLE_DEG, Ambient, Constant, OperatingMode, PidGains
from simulator.params import DEFAULT_PARAMETERS, EngineParameters
from simulator.profile_arrays import ProfileArray, rows
from simulator.simulation import (
    DEFAULT_STEP_S,
    ambient_noise_seed,
    ambient_noise_std,
    reference_measurement,
)

__all__ = [
    "EngineRun",
    "BatchSimulation",
    "FAMILY_CODES",
    "FAMILIES",
    "UNTRAINED_FAMILIES",
    "ALL_FAMILIES",
    "order_by_inputs",
]

_BETA2_SCALE = 1.0 / throttle.CHOKED_ROOT
# Seconds of fuel history kept for m_f(t - dtau_d), as the single-engine simulation keeps.
_FUEL_HISTORY_S = 1.0
_COMPONENT = (FaultFamily.LEAK, FaultFamily.EGR)
_SENSOR = (FaultFamily.TEMP_SENSOR, FaultFamily.PRESSURE_SENSOR)
FAMILIES = (*_COMPONENT, *_SENSOR)
"""The fault families of Table 1, in the order of :meth:`BatchSimulation.fault_rows`."""
UNTRAINED_FAMILIES = tuple(UntrainedFamily)
"""The families outside Table 1 (issue 21), simulated as well; codes ``truth_code`` (32-36)."""
ALL_FAMILIES: tuple[FaultFamily | UntrainedFamily, ...] = (*FAMILIES, *UNTRAINED_FAMILIES)
"""Every family a batch simulates, in the order of :meth:`BatchSimulation.all_fault_rows`."""

FAMILY_CODES: dict[FaultFamily, int] = {
    FaultFamily.NONE: 0,
    FaultFamily.LEAK: 1,
    FaultFamily.EGR: 2,
    FaultFamily.TEMP_SENSOR: 3,
    FaultFamily.PRESSURE_SENSOR: 4,
}
"""Codes of :meth:`BatchSimulation.fault_truth` (and ``FrameTraces.fault_family``): the DBC's
``FaultType`` values."""


@dataclass(frozen=True)
class EngineRun:
    """One engine of a batch: what an ``EngineSimulation`` is given, as data."""

    params: EngineParameters = DEFAULT_PARAMETERS
    mode: OperatingMode = field(
        default_factory=lambda: OperatingMode(throttle=Constant(value=NOMINAL_THROTTLE_DEG))
    )
    faults: tuple[AnyFault, ...] = ()
    noise_fraction: float = 0.0
    seed: int | None = None
    ambient: Ambient = field(default_factory=Ambient)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.noise_fraction) and 0.0 <= self.noise_fraction <= 0.5):
            raise ValueError(f"noise fraction {self.noise_fraction!r} must be in [0, 0.5]")
        object.__setattr__(self, "faults", tuple(self.faults))
        check_faults(self.faults)


# --- initial conditions (scalar model, cached: a batch often repeats them) ----------------------


@lru_cache(maxsize=4096)
def _start(
    params: EngineParameters,
    start_input: float,
    pid: PidGains | None,
    leak_fraction: float,
    egr_closed_fraction: float,
    load_factor: float,
    ambient_pressure_bar: float,
    ambient_temperature_k: float,
    egr_open_factor: float = 1.0,
    air_filter_drop: float = 0.0,
) -> tuple[float, float, float, float, float]:
    """(p, T, n, throttle, fuel) of the starting steady state, as EngineSimulation starts."""
    conditions = {
        "leak_fraction": leak_fraction,
        "egr_closed_fraction": egr_closed_fraction,
        "egr_open_factor": egr_open_factor,
        "air_filter_drop": air_filter_drop,
        "load_factor": load_factor,
        "ambient_pressure_bar": ambient_pressure_bar,
        "ambient_temperature_k": ambient_temperature_k,
    }
    if pid is not None:
        ss = model.steady_throttle_for_speed(
            params,
            start_input,
            throttle_range_deg=(pid.throttle_min_deg, pid.throttle_max_deg),
            **conditions,
        )
    else:
        ss = model.steady_state(params, start_input, **conditions)
    s = ss.state
    fuel = model.fuel_flow_kg_s(params, ss.flows)
    return (
        s.manifold_pressure_bar,
        s.manifold_temperature_k,
        s.engine_speed_krpm,
        ss.throttle_deg,
        fuel,
    )


@lru_cache(maxsize=4096)
def _noise_reference(params: EngineParameters) -> tuple[float, ...]:
    return tuple(float(v) for v in np.abs(reference_measurement(params).as_array()))


# --- the batch ---------------------------------------------------------------------------------


class BatchSimulation:
    """N engines integrated together (module docstring). Rows of every array are engines."""

    def __init__(self, runs: Sequence[EngineRun], *, step_s: float = DEFAULT_STEP_S) -> None:
        if not runs:
            raise ValueError("a batch needs at least one engine run")
        if not (math.isfinite(step_s) and 0.0 < step_s <= 0.05):
            raise ValueError(f"integration step {step_s!r} s must be in (0, 0.05]")
        self.runs = tuple(runs)
        self.step_s = step_s
        self.size = n = len(self.runs)
        self._k = 0
        self._pressures = ProfileArray([r.ambient.pressure_profile(r.params) for r in self.runs])
        self._temperatures = ProfileArray(
            [r.ambient.temperature_profile(r.params) for r in self.runs]
        )
        self._ambient_varies = not (self._pressures.constant and self._temperatures.constant)
        self._ambient_start = (
            self._pressures.start_values().copy(),
            self._temperatures.start_values().copy(),
        )
        self._constants([r.params for r in self.runs], *self._ambient_start)
        by_family: dict[FaultFamily | UntrainedFamily, list[list[AnyFault]]] = {
            family: [[] for _ in range(n)] for family in ALL_FAMILIES
        }
        for j, run in enumerate(self.runs):
            for fault in run.faults:
                if fault.family in by_family:
                    by_family[fault.family][j].append(fault)
        self._families = {family: FaultArray(family, f) for family, f in by_family.items()}
        self._filter = self._families[UntrainedFamily.AIR_FILTER]
        self._tps = (
            self._families[UntrainedFamily.TPS_GAIN],
            self._families[UntrainedFamily.TPS_OFFSET],
        )
        self._speed_sensor = self._families[UntrainedFamily.SPEED_SENSOR]
        modes = [r.mode for r in self.runs]
        self._loads = ProfileArray([m.load for m in modes])
        closed = [k for k, m in enumerate(modes) if m.closed_loop]
        opened = [k for k, m in enumerate(modes) if not m.closed_loop]
        # slices where the engines of a kind are consecutive (simulate_frames orders them)
        self._closed = rows(closed)
        self._open = rows(opened)
        self._closed_count = len(closed)
        self._open_count = len(opened)
        self._throttles = ProfileArray([modes[k].throttle for k in opened])  # type: ignore[misc]
        self._references = ProfileArray(
            [modes[k].speed_reference for k in closed]  # type: ignore[misc]
        )
        gains = [modes[k].pid for k in closed]
        self._kp = np.array([g.kp_deg_per_krpm for g in gains])
        self._ki = np.array([g.ki_deg_per_krpm_s for g in gains])
        self._kd = np.array([g.kd_deg_s_per_krpm for g in gains])
        self._kd_any = bool(np.any(self._kd != 0.0))
        self._throttle_min = np.array([g.throttle_min_deg for g in gains])
        self._throttle_max = np.array([g.throttle_max_deg for g in gains])
        self._previous_error = np.full(self._closed_count, np.nan)

        start = self._start_values(modes)
        self._y = np.array([start[:, 0], start[:, 1], start[:, 2]])
        self._y_spare = np.empty_like(self._y)
        self._throttle = start[:, 3].copy()
        self._integral = self._throttle[self._closed].copy()
        self._fuel_start = start[:, 4].copy()
        self._delay_steps = self._delay_k / step_s
        # The longest delay is at the lowest speed the model allows (0.3 krpm); reads reach
        # no further back than it, nor than the history EngineSimulation keeps.
        self._max_delay_s = float(self._delay_k.max()) / 0.3
        kept = int(math.ceil(_FUEL_HISTORY_S / step_s))
        self._delay_capped = self._max_delay_s / step_s > kept
        slots = min(kept, int(math.ceil(self._max_delay_s / step_s))) + 2
        # A ring of `slots` steps, kept twice over (row j and j + slots hold the same step) so
        # that the delayed reads index it without a modulo; filled with the starting fuel so
        # that no read before t = 0 meets garbage.
        self._fuel_slots = slots
        self._fuel_history = np.empty((2 * slots, n))
        self._fuel_history[:] = self._fuel_start
        self._columns = np.arange(n)
        self._stage = _Stage(self)

        std = np.array(
            [
                np.array(_noise_reference(r.params)) * r.noise_fraction
                if r.noise_fraction > 0.0
                else np.zeros(4)
                for r in self.runs
            ]
        )
        std[:, 0] = 0.0
        noisy = [k for k, r in enumerate(self.runs) if r.noise_fraction > 0.0]
        self._noise = BatchNoise([r.seed for r in self.runs], std, noisy)
        ambient_std = np.array([ambient_noise_std(r.noise_fraction) for r in self.runs])
        self._ambient_noise = BatchNoise(
            [ambient_noise_seed(r.seed) for r in self.runs], ambient_std, noisy
        )

    def _constants(
        self, params: Sequence[EngineParameters], pa: np.ndarray, ta: np.ndarray
    ) -> None:
        """Per-engine coefficients; ``pa`` / ``ta`` the ambient the run starts at."""

        def column(values: Iterator[float]) -> np.ndarray:
            return np.fromiter(values, dtype=np.float64, count=len(params))

        start = [(float(p0), float(t0)) for p0, t0 in zip(pa, ta, strict=True)]
        self._inv_pa = column(1.0 / p0 for p0, _ in start)
        self._pa = column(p0 for p0, _ in start)
        self._pc = column(p.critical_pressure_ratio for p in params)
        self._throttle_flow_coefficient = column(p.throttle_flow_coefficient for p in params)
        self._throttle_k = column(
            p.throttle_flow_coefficient * p0 / math.sqrt(t0)
            for p, (p0, t0) in zip(params, start, strict=True)
        )
        self._throttle_leak = column(p.throttle_leakage_kg_s for p in params)
        self._throttle_leak_any = bool(np.any(self._throttle_leak != 0.0))
        self._slope = column(p.port_flow_slope for p in params)
        self._offset = column(p.port_flow_offset_bar for p in params)
        self._port_k = column(p.displacement_m3 * 1000.0 / (120.0 * p.gas_constant) for p in params)
        self._egr_ratio = column(model.healthy_egr_ratio(p) for p in params)
        self._t_ambient = column(t0 for _, t0 in start)
        self._t_egr = column(p.egr_temperature_k for p in params)
        self._kappa_r_v = column(
            p.heat_capacity_ratio * p.gas_constant / p.manifold_volume_m3 for p in params
        )
        self._r_v = column(p.gas_constant / p.manifold_volume_m3 for p in params)
        self._inv_afr = column(
            1.0 / (p.stoichiometric_air_fuel_ratio * p.air_fuel_lambda) for p in params
        )
        lam = column(min(p.air_fuel_lambda, 1.0) for p in params)
        eta_lambda = -1.299 + 3.599 * lam - 1.332 * lam * lam
        self._hu_eta_lambda = column(p.fuel_heating_value_kj_kg for p in params) * eta_lambda
        displacement_l = column(p.displacement_l for p in params)
        self._friction_k = displacement_l / 1.27
        self._pumping_k = displacement_l / 1.2
        self._load_k = column(p.load_coefficient_kw_krpm3 for p in params)
        self._inertia = column(p.inertia_kw_s_krpm2 for p in params)
        self._delay_k = column(60.0 * p.torque_delay_revolutions / 1000.0 for p in params)
        self._undelayed = self._delay_k == 0.0
        self._undelayed_any = bool(np.any(self._undelayed))

    def _start_values(self, modes: Sequence[OperatingMode]) -> np.ndarray:
        leak0, _ = self._families[FaultFamily.LEAK].at(0.0)
        egr0, _ = self._families[FaultFamily.EGR].at(0.0)
        open0, _ = self._families[UntrainedFamily.EGR_OPEN].at(0.0)
        filter0, _ = self._filter.at(0.0)
        loads0 = self._loads.start_values()
        rows = []
        for k, (run, mode) in enumerate(zip(self.runs, modes, strict=True)):
            profile = mode.speed_reference if mode.closed_loop else mode.throttle
            assert profile is not None
            rows.append(
                _start(
                    run.params,
                    float(profile.start_value),
                    mode.pid if mode.closed_loop else None,
                    float(leak0[k]),
                    float(egr0[k]),
                    float(loads0[k]),
                    float(self._ambient_start[0][k]),
                    float(self._ambient_start[1][k]),
                    float(open0[k]),
                    float(filter0[k]),
                )
            )
        return np.array(rows)

    # --- clock and state ---------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self._k * self.step_s

    @property
    def throttle_deg(self) -> np.ndarray:
        """The throttle applied over the last step (the PID's output in closed loop)."""
        return self._throttle

    def states(self) -> np.ndarray:
        """(N, 3): p_i [bar], T_i [K], n [krpm] of every engine now."""
        return self._y.T.copy()

    def _grid_index(self, t_s: float) -> int:
        k = round(t_s / self.step_s)
        if not (math.isfinite(t_s) and abs(k * self.step_s - t_s) <= 1e-9):
            raise ValueError(
                f"batch time {t_s!r} s is not a multiple of the {self.step_s:g} s step"
            )
        return int(k)

    def advance_to(self, t_s: float) -> None:
        """Integrate every engine up to ``t_s`` (a multiple of the step; no-op if past)."""
        target = self._grid_index(t_s)
        while self._k < target:
            self._step()

    # --- one RK4 step of eq. 1-3 for every engine ------------------------------------------
    def _throttle_now(self, t_s: float, h: float) -> None:
        if self._open_count:
            self._throttle[self._open] = self._throttles.at(t_s)
        if self._closed_count:
            # SpeedController.update, vectorised (conditional-integration anti-windup).
            error = self._references.at(t_s) - self._y[2, self._closed]
            candidate = self._integral + self._ki * error * h
            unclamped = candidate + self._kp * error
            if self._kd_any:
                derivative = np.where(
                    np.isnan(self._previous_error), 0.0, (error - self._previous_error) / h
                )
                unclamped = unclamped + self._kd * derivative
            self._previous_error = error
            throttle = np.minimum(np.maximum(unclamped, self._throttle_min), self._throttle_max)
            integrate = (throttle == unclamped) | ((unclamped > throttle) != (error > 0.0))
            self._integral = np.where(integrate, candidate, self._integral)
            self._throttle[self._closed] = throttle

    def _step(self) -> None:
        h = self.step_s
        k = self._k
        t = k * h
        stage = self._stage
        leak, _ = self._families[FaultFamily.LEAK].at(t)
        closed, _ = self._families[FaultFamily.EGR].at(t)
        opened, _ = self._families[UntrainedFamily.EGR_OPEN].at(t)
        if self._ambient_varies:
            stage.set_ambient(self._pressures.at(t), self._temperatures.at(t))
        if leak is not stage.leak or closed is not stage.egr_closed or opened is not stage.egr_open:
            stage.set_faults(leak, closed, opened)
        if self._filter.present:
            drop, _ = self._filter.at(t)
            if self._ambient_varies or drop is not stage.filter_drop:
                stage.set_upstream(drop)
        self._throttle_now(t, h)
        stage.set_throttle(self._throttle)
        stage.set_load(self._loads.at(t))

        y0 = self._y
        charge0 = stage.charge(y0)
        present_fuel = stage.port(y0, charge0)
        present_fuel *= stage.fuel_coef
        slot = k % self._fuel_slots
        self._fuel_history[slot] = present_fuel
        self._fuel_history[slot + self._fuel_slots] = present_fuel
        stage.set_fuel(self._delayed_fuel(t, k, y0[2], present_fuel))
        half = 0.5 * h
        k1, k2, k3, k4 = stage.k
        y = stage.y
        stage.rates(y0, k1, charge0)
        np.multiply(k1, half, out=y)
        y += y0
        stage.rates(y, k2)
        np.multiply(k2, half, out=y)
        y += y0
        stage.rates(y, k3)
        np.multiply(k3, h, out=y)
        y += y0
        stage.rates(y, k4)
        # y0 + h/6 (k1 + 2 (k2 + k3) + k4)
        k2 += k3
        k2 *= 2.0
        k2 += k1
        k2 += k4
        k2 *= h / 6.0
        # the next state into the other buffer: y0 stays valid for whoever holds it
        self._y, self._y_spare = np.add(y0, k2, out=self._y_spare), y0
        self._k = k + 1

    def _delayed_fuel(
        self, t: float, k: int, speed: np.ndarray, present_fuel: np.ndarray
    ) -> np.ndarray:
        """m_f(t - dtau_d): the step-start fuel history, interpolated (as EngineSimulation)."""
        h = self.step_s
        slots = self._fuel_slots
        n = self.size
        # In steps: when = t - delay = (k - q) h lies between history entries k - c and
        # k - c + 1 with c = ceil(q), at the weight c - q from the earlier one. Entry k - c
        # is row (k mod slots) + slots - c of the doubled ring, 1 <= c <= slots - 2.
        steps = self._delay_steps / np.maximum(speed, 0.3)
        if self._delay_capped:
            steps = np.minimum(steps, slots - 2)
        back = np.ceil(steps)
        weight = back - steps
        back = np.maximum(back, 1.0)  # no delay (zero revolutions): overwritten below
        behind = back.astype(np.intp)
        flat = self._fuel_history.ravel()
        at = behind * -n
        at += self._columns + (k % slots + slots) * n
        earlier = flat[at]
        at += n
        later = flat[at]
        later -= earlier
        later *= weight
        fuel = earlier + later
        if t < self._max_delay_s:
            before = behind > k
            if before.any():
                # Before t = 0 the engine ran at its starting steady state: the history
                # holds (-1 s, that fuel) and (0 s, the fuel of the first step), as
                # EngineSimulation's does.
                when = t - steps * h
                first = self._fuel_history[0]
                w0 = np.clip(when + 1.0, 0.0, 1.0)
                fuel = np.where(before, self._fuel_start + w0 * (first - self._fuel_start), fuel)
        if self._undelayed_any:
            fuel = np.where(self._undelayed, present_fuel, fuel)
        return fuel

    # --- sensors -----------------------------------------------------------------------------
    def magnitudes(self) -> dict[FaultFamily | UntrainedFamily, np.ndarray]:
        """Every family's magnitude for every engine now (healthy where no fault)."""
        t = self.t_s
        return {family: self._families[family].at(t)[0].copy() for family in self._families}

    def fault_rows(self) -> list[np.ndarray]:
        """Every Table 1 family's magnitude for every engine now, in :data:`FAMILIES`' order:
        shared arrays, not to be written to, and the same objects while no fault changes (an
        onset or a ramp under way gives new ones)."""
        t = self.t_s
        return [self._families[family].at(t)[0] for family in FAMILIES]

    def all_fault_rows(self) -> list[np.ndarray]:
        """:meth:`fault_rows` of every family, in :data:`ALL_FAMILIES`' order."""
        t = self.t_s
        return [self._families[family].at(t)[0] for family in ALL_FAMILIES]

    def fault_truth(self) -> tuple[np.ndarray, np.ndarray]:
        """(family code, size in percent) of every engine now: the latest-onset active fault
        that is not healthy at this instant (code 0 and size 0 when none; among equal onsets
        the later family of :data:`ALL_FAMILIES`). Table 1's families have the DBC's
        ``FaultType`` codes (:data:`FAMILY_CODES`), those outside it their ``truth_code``
        (32-36) and ``UntrainedFault.size_percent``. Every fault present, when several are:
        :meth:`fault_mask`."""
        t = self.t_s
        code = np.zeros(self.size, dtype=np.int8)
        size = np.zeros(self.size)
        latest = np.full(self.size, -np.inf)
        for family, array in self._families.items():
            if not array.present:
                continue
            magnitude, onset = array.at(t)
            faulty = (magnitude != array.healthy) & (onset >= latest)
            if isinstance(family, UntrainedFamily):
                number = family.truth_code
                if family.is_gain:
                    percent = (magnitude - 1.0) * 100.0
                elif family is UntrainedFamily.TPS_OFFSET:
                    percent = magnitude / THROTTLE_TRAVEL_DEG * 100.0
                else:
                    percent = magnitude * 100.0
            else:
                number = FAMILY_CODES[family]
                percent = (magnitude - 1.0) * 100.0 if family.is_sensor else magnitude * 100.0
            code = np.where(faulty, number, code)
            size = np.where(faulty, percent, size)
            latest = np.where(faulty, onset, latest)
        return code, size

    def fault_mask(self) -> np.ndarray:
        """(N,) int16: bit i set when family ``ALL_FAMILIES[i]`` is active and not healthy now,
        every fault of a combination (:meth:`fault_truth` names one)."""
        t = self.t_s
        mask = np.zeros(self.size, dtype=np.int16)
        for bit, family in enumerate(ALL_FAMILIES):
            array = self._families[family]
            if array.present:
                magnitude, _ = array.at(t)
                mask |= np.where(magnitude != array.healthy, 1 << bit, 0).astype(np.int16)
        return mask

    def true_values(self) -> np.ndarray:
        """(N, 4) in Measurement's column order: the physics now, no sensor fault, no noise."""
        return np.column_stack([self._throttle, self._y[0], self._y[1], self._y[2]])

    def true_ambient(self) -> np.ndarray:
        """(N, 2) in Measurement.AMBIENT_COLUMNS' order: p_a [bar] and T_a [K] now."""
        t = self.t_s
        return np.column_stack([self._pressures.at(t), self._temperatures.at(t)])

    def measure_ambient(self, out: np.ndarray | None = None, *, noise: bool = True) -> np.ndarray:
        """(N, 2): the barometric pressure and ambient temperature sensors now, with one noise
        draw per engine from its ambient generator (as EngineSimulation.measure), into
        ``out`` if given; ``noise=False`` leaves it out (:meth:`ambient_noise_of`)."""
        t = self.t_s
        values = np.empty((self.size, 2)) if out is None else out
        values[:, 0] = self._pressures.at(t)
        values[:, 1] = self._temperatures.at(t)
        if self._ambient_noise.noisy and noise:
            values += self._ambient_noise.next()
        return values

    def ambient_noise_of(self, ticks: int) -> Iterator[tuple[int, np.ndarray]]:
        """:meth:`noise_of` for the ambient sensors: (engine, (ticks, 2) scaled noise)."""
        return self._ambient_noise.of(ticks)

    def measure(self, out: np.ndarray | None = None, *, noise: bool = True) -> np.ndarray:
        """(N, 4): sensor-fault factors active now, then one noise draw per engine (as
        EngineSimulation.measure, from each engine's own seeded generator), into ``out`` if
        given. ``noise=False`` leaves the noise out: a batch measured so throughout gets the
        draws afterwards from :meth:`noise_of` (what ``simulate_frames`` does)."""
        t = self.t_s
        pressure, _ = self._families[FaultFamily.PRESSURE_SENSOR].at(t)
        temperature, _ = self._families[FaultFamily.TEMP_SENSOR].at(t)
        values = np.empty((self.size, 4)) if out is None else out
        gain, offset = self._tps
        if gain.present or offset.present:
            # the TPS reads g theta + o (EngineSimulation.measure)
            np.multiply(self._throttle, gain.at(t)[0], out=values[:, 0])
            values[:, 0] += offset.at(t)[0]
        else:
            values[:, 0] = self._throttle
        np.multiply(self._y[0], pressure, out=values[:, 1])
        np.multiply(self._y[1], temperature, out=values[:, 2])
        if self._speed_sensor.present:
            np.multiply(self._y[2], self._speed_sensor.at(t)[0], out=values[:, 3])
        else:
            values[:, 3] = self._y[2]
        if self._noise.noisy and noise:
            values += self._noise.next()
        return values

    def noise_of(self, ticks: int) -> Iterator[tuple[int, np.ndarray]]:
        """(engine, (ticks, 4) scaled noise) for every noisy engine: the draws that ``ticks``
        calls of :meth:`measure` would add, from a fresh generator of the engine's seed (so
        for a batch that :meth:`measure` drew none from). One generator call per engine."""
        return self._noise.of(ticks)


class _Stage:
    """eq. 1-3 for every engine with the inputs held over one step, on reused arrays.

    The per-step coefficients fold the sub-models of simulator.model into a few products
    (m_at = c_t beta2, inflow = m_at (1 + e), enthalpy in = m_at (T_a + e T_EGR) with e the
    EGR ratio left by the valve, the losses of eq. 3 as one cubic in n, the inertia into every
    term of eq. 3), and eq. 2 is written through eq. 1's bracket, so that a stage is about
    forty-five array operations.
    """

    def __init__(self, sim: BatchSimulation) -> None:
        n = sim.size
        self.sim = sim
        self.k = tuple(np.empty((3, n)) for _ in range(4))
        self.y = np.empty((3, n))
        self._w = [np.empty(n) for _ in range(5)]
        self._ratio = np.empty(n)
        self._pc_max = float(sim._pc.max())
        # per engine, constant
        self._throttle_k = sim._throttle_k * _BETA2_SCALE
        # T_i m_ap = k_ap max(eta_v p_i - offset, 0) n (model.port_flow_kg_s times T_i)
        self._charge_slope = sim._port_k * sim._slope
        self._charge_offset = sim._port_k * sim._offset
        inv_inertia = self._inv_inertia = 1.0 / sim._inertia
        self._c1 = 0.272 * sim._friction_k * inv_inertia
        self._c2 = 0.0135 * sim._friction_k * inv_inertia
        self._c0 = (1.673 * sim._friction_k + sim._pumping_k * sim._pa) * inv_inertia
        self._pumping = sim._pumping_k * inv_inertia
        self._load_k = sim._load_k * inv_inertia
        self._fuel_k = sim._hu_eta_lambda * inv_inertia
        # per step
        self.leak: np.ndarray | None = None
        self.egr_closed: np.ndarray | None = None
        self.egr_open: np.ndarray | None = None
        self.filter_drop: np.ndarray | None = None
        self.throttle_coef = np.empty(n)
        self.cubic = np.empty(n)
        self.fuel_power = np.empty(n)
        self.fuel_coef = np.empty(n)
        # calibrated engines' tables (dbc.engine_tables): the rows that carry each distinct one
        params = [r.params for r in sim.runs]
        self._throttle_tables = _table_rows(params, ("throttle_table_deg", "throttle_table_area"))
        self._ve_tables = _table_rows(
            params,
            (
                "volumetric_efficiency_speed_krpm",
                "volumetric_efficiency_pressure_bar",
                "volumetric_efficiency",
            ),
        )

    def set_ambient(self, pa: np.ndarray, ta: np.ndarray) -> None:
        """The ambient of this step (p_a [bar], T_a [K]) into what it sets: the throttle's
        c_t (p_a / sqrt(T_a)) and pressure ratio (1 / p_a) of eq. 1, the fresh air's enthalpy
        (T_a) of eq. 1-2, eq. 3's pumping loss (p_a) in the cubic's constant term; the same
        arithmetic as the constants a batch at a fixed ambient starts with."""
        s = self.sim
        s._pa = pa.copy()
        s._inv_pa = 1.0 / pa
        s._t_ambient = ta.copy()
        s._throttle_k = s._throttle_flow_coefficient * pa / np.sqrt(ta)
        self._throttle_k = s._throttle_k * _BETA2_SCALE
        self._c0 = (1.673 * s._friction_k + s._pumping_k * s._pa) * self._inv_inertia
        if self.egr_closed is not None:
            self.enthalpy_coef = s._t_ambient + self._egr_now * s._t_egr

    def set_upstream(self, drop: np.ndarray) -> None:
        """A clogged air filter: the throttle's upstream pressure p_a (1 - d) into its c_t and
        pressure ratio (model.throttle_upstream_bar); eq. 3's pumping loss keeps p_a."""
        s = self.sim
        self.filter_drop = drop
        upstream = s._pa * (1.0 - drop)
        s._inv_pa = 1.0 / upstream
        s._throttle_k = s._throttle_flow_coefficient * upstream / np.sqrt(s._t_ambient)
        self._throttle_k = s._throttle_k * _BETA2_SCALE

    def set_faults(self, leak: np.ndarray, egr_closed: np.ndarray, egr_open: np.ndarray) -> None:
        s = self.sim
        self.leak, self.egr_closed, self.egr_open = leak, egr_closed, egr_open
        # (1 - closed) times the stuck-open factor (1.0 unless the valve is stuck open)
        ratio = self._egr_now = s._egr_ratio * (1.0 - egr_closed) * egr_open
        inflow_coef = 1.0 + ratio
        self.enthalpy_coef = s._t_ambient + ratio * s._t_egr
        self.leak_coef = leak * inflow_coef
        # eq. 2's own term: R/V (leak - 1)(1 + e), the inflow less the leak, per m_at T_i
        self.mixing_coef = (self.leak_coef - inflow_coef) * s._r_v
        self.fuel_coef = s._inv_afr / inflow_coef

    def set_throttle(self, throttle_deg: np.ndarray) -> None:
        """beta1 of the throttle angle (dbc.throttle.angle_coefficient) into c_t."""
        c = np.cos(np.radians(throttle_deg))
        beta1 = c * (throttle.ANGLE_COS2 * c - throttle.ANGLE_COS)
        beta1 += 1.0
        for engines, engine in self._throttle_tables:
            beta1[engines] = engine_tables.throttle_area(engine, throttle_deg[engines])
        np.multiply(beta1, self._throttle_k, out=self.throttle_coef)

    def set_load(self, load_factor: np.ndarray) -> None:
        np.multiply(load_factor, self._load_k, out=self.cubic)
        self.cubic += self._c2

    def set_fuel(self, fuel: np.ndarray) -> None:
        """H_u eta_lambda m_f(t - dtau) / I: eq. 3's fuel power per inertia."""
        np.multiply(fuel, self._fuel_k, out=self.fuel_power)

    def charge(self, y: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """T_i m_ap: the speed-density port flow (model.port_flow_kg_s) times T_i, the form
        eq. 1 and 2 use it in."""
        charge = np.multiply(self._charge_slope, y[0], out=out)
        charge -= self._charge_offset
        np.maximum(charge, 0.0, out=charge)
        speed = np.maximum(y[2], 0.0, out=self._w[4])
        for engines, engine in self._ve_tables:
            charge[engines] *= engine_tables.volumetric_correction(
                engine, speed[engines], y[0, engines]
            )
        charge *= speed
        return charge

    def port(self, y: np.ndarray, charge: np.ndarray) -> np.ndarray:
        """m_ap (model.port_flow_kg_s) from :meth:`charge`."""
        return charge / y[1]

    def rates(self, y: np.ndarray, out: np.ndarray, charge: np.ndarray | None = None) -> None:
        """``out`` (3, N) = dp_i/dt (eq. 1 and 4), dT_i/dt (eq. 2), dn/dt (eq. 3)."""
        s = self.sim
        p, temp, n = y[0], y[1], y[2]
        w0, w1, w2, w3, _ = self._w
        if charge is None:
            charge = self.charge(y, out=w3)
        ratio = np.multiply(p, s._inv_pa, out=self._ratio)
        # beta2 * 0.7404 (dbc.throttle; the 1/0.7404 is in c_t)
        beta2 = throttle.root_into(ratio, s._pc, (w0, w1), self._pc_max)
        air = np.multiply(beta2, self.throttle_coef, out=w0)
        if s._throttle_leak_any:
            air += s._throttle_leak
        # eq. 1 / eq. 4: kR/V (m_at (T_a + e T_EGR) - T_i (m_at leak (1 + e) + m_ap)); the
        # leak leaves at T_i like the port flow.
        bracket = np.multiply(temp, self.leak_coef, out=w1)
        np.subtract(self.enthalpy_coef, bracket, out=bracket)
        bracket *= air
        bracket -= charge
        np.multiply(bracket, s._kappa_r_v, out=out[0])
        # eq. 2: R T_i / (p_i V) (k enthalpy in - T_i ((k-1) out + in)), which is
        # T_i / p_i (dp_i/dt + R/V T_i (m_at (leak - 1)(1 + e) + m_ap)).
        mixing = np.multiply(temp, self.mixing_coef, out=w2)
        mixing *= air
        np.multiply(charge, s._r_v, out=w1)
        mixing += w1
        mixing += out[0]
        mixing *= temp
        np.divide(mixing, p, out=out[1])
        # eq. 3: n dn/dt = (H_u eta_i m_f(t - dtau) - (P_f + P_p + P_b)) / I.
        slow = np.maximum(n, 0.05, out=w0)
        eta = np.log(slow, out=w1)  # n^-0.36 as exp(-0.36 ln n): faster than np.power here
        eta *= -0.36
        np.exp(eta, out=eta)
        eta *= -0.558 * 0.392
        eta += 0.558
        eta_p = np.multiply(p, -0.1657, out=w2)
        eta_p += 0.2154
        eta_p *= p
        eta_p += 0.9301
        eta *= eta_p
        if s._undelayed_any:
            # no torque delay: the fuel follows the stage's own port flow
            fuel_power = np.where(
                s._undelayed, self.port(y, charge) * self.fuel_coef * self._fuel_k, self.fuel_power
            )
            eta *= fuel_power
        else:
            eta *= self.fuel_power
        # losses / I: n (1.673 k_f + k_p p_a - k_p p_i + n (0.272 k_f + n (0.0135 k_f + k_b)))
        loss = np.multiply(n, self.cubic, out=w2)
        loss += self._c1
        loss *= n
        np.multiply(p, self._pumping, out=w3)
        loss -= w3
        loss += self._c0
        loss *= n
        eta -= loss
        np.divide(eta, slow, out=out[2])


def _table_rows(
    params: Sequence[EngineParameters], fields: tuple[str, ...]
) -> list[tuple[np.ndarray, EngineParameters]]:
    """(rows, one engine of them) for each distinct table (the ``fields``) the engines carry;
    empty when none does, and the stage's arithmetic is then what it was without tables."""
    members: dict[tuple[object, ...], list[int]] = {}
    for k, p in enumerate(params):
        key = tuple(getattr(p, name) for name in fields)
        if key[-1] is not None:
            members.setdefault(key, []).append(k)
    return [(np.array(ks), params[ks[0]]) for ks in members.values()]


def _input_kinds(mode: OperatingMode) -> tuple[bool, str, str]:
    """What a batch vectorises per kind: open or closed loop, the input's and the load's kind."""
    profile = mode.speed_reference if mode.closed_loop else mode.throttle
    return (mode.closed_loop, type(profile).__name__, type(mode.load).__name__)


def order_by_inputs(runs: Sequence[EngineRun]) -> list[int]:
    """The run indices with engines of one kind of input side by side (open loop, then the
    PID; by profile kind; by load kind), so that a batch takes their profiles and PIDs as
    array slices: a :class:`BatchSimulation` of runs in this order is a little faster."""
    return sorted(range(len(runs)), key=lambda k: _input_kinds(runs[k].mode))
