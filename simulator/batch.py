"""N engines at once: the model of simulator.model (eq. 1-4) integrated as numpy arrays.

:class:`BatchSimulation` runs N engines in lockstep on one time grid (the 5 ms RK4 step of
:class:`~simulator.simulation.EngineSimulation`), each engine with its own
:class:`~simulator.params.EngineParameters`, operating mode (open-loop throttle profile, or a
speed reference with its own PID state), load profile, faults (onsets, sizes, ramps) and
noise seed. It evaluates the same equations with the same held inputs, delayed fuel, PID and
noise draws as the single-engine simulation, so engine k of a batch agrees with an
``EngineSimulation`` of the same run to rounding (``tests/test_batch.py`` checks 1e-9 on every
state), and engine k's trace is identical whatever the batch around it.

Two differences from the single-engine simulation, both documented in docs/engine-model.md:
times are multiples of the step (``advance_to`` takes grid times; the frames' 10 ms ticks and
the data sets' sample times are), and a component fault whose onset falls between two steps
starts at the next step (the single engine cuts that step at the onset).

:func:`simulate_frames` is the batch API the benchmarks use: per-engine arrays of the sensor
signals at the broadcaster's frame times (``dbc/engine.dbc``: 0x120 throttle and speed every
10 ms, 0x121 pressure and temperature every 20 ms), with one noise draw per 10 ms tick as the
broadcaster measures, and the true fault magnitudes at every tick.
"""

from __future__ import annotations

import math
import multiprocessing
import os
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from functools import lru_cache
from multiprocessing import shared_memory

import numpy as np

from dbc import throttle
from dbc.states import Fault, FaultFamily
from simulator import model
from simulator.modes import NOMINAL_THROTTLE_DEG, Constant, OperatingMode, PidGains
from simulator.params import DEFAULT_PARAMETERS, EngineParameters
from simulator.profile_arrays import ProfileArray, rows
from simulator.simulation import DEFAULT_STEP_S, Measurement, reference_measurement

__all__ = [
    "EngineRun",
    "BatchSimulation",
    "FrameTraces",
    "simulate_frames",
    "FAMILY_CODES",
    "order_by_inputs",
]

_BETA2_SCALE = 1.0 / throttle.CHOKED_ROOT
# Seconds of fuel history kept for m_f(t - dtau_d), as the single-engine simulation keeps.
_FUEL_HISTORY_S = 1.0
# Measurements whose noise is drawn ahead per engine (one generator call per block).
_NOISE_BLOCK = 256
# The first blocks are shorter (16, 32, ... ticks): each is drawn while the one before is
# used, so the first measurement waits only for a short one.
_FIRST_NOISE_BLOCK = 16
# One thread draws every batch's next block of noise, in the order the blocks are asked for.
_NOISE_POOL = ThreadPoolExecutor(max_workers=1, thread_name_prefix="batch-noise")


def _new_noise_pool() -> None:
    # A forked child inherits the pool but not its thread: it would wait on it for ever.
    global _NOISE_POOL
    _NOISE_POOL = ThreadPoolExecutor(max_workers=1, thread_name_prefix="batch-noise")


os.register_at_fork(after_in_child=_new_noise_pool)
# Float values a chunk of simulate_frames may hold while it runs (8 per engine and tick).
_CHUNK_VALUES = 2**24
_COMPONENT = (FaultFamily.LEAK, FaultFamily.EGR)
_SENSOR = (FaultFamily.TEMP_SENSOR, FaultFamily.PRESSURE_SENSOR)
_FAMILIES = (*_COMPONENT, *_SENSOR)

FAMILY_CODES: dict[FaultFamily, int] = {
    FaultFamily.NONE: 0,
    FaultFamily.LEAK: 1,
    FaultFamily.EGR: 2,
    FaultFamily.TEMP_SENSOR: 3,
    FaultFamily.PRESSURE_SENSOR: 4,
}
"""Codes of :attr:`FrameTraces.fault_family`: the DBC's ``FaultType`` values."""


@dataclass(frozen=True)
class EngineRun:
    """One engine of a batch: what an ``EngineSimulation`` is given, as data."""

    params: EngineParameters = DEFAULT_PARAMETERS
    mode: OperatingMode = field(
        default_factory=lambda: OperatingMode(throttle=Constant(value=NOMINAL_THROTTLE_DEG))
    )
    faults: tuple[Fault, ...] = ()
    noise_fraction: float = 0.0
    seed: int | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.noise_fraction) and 0.0 <= self.noise_fraction <= 0.5):
            raise ValueError(f"noise fraction {self.noise_fraction!r} must be in [0, 0.5]")
        object.__setattr__(self, "faults", tuple(self.faults))


# --- initial conditions (scalar model, cached: a batch often repeats them) ----------------------


@lru_cache(maxsize=4096)
def _start(
    params: EngineParameters,
    start_input: float,
    pid: PidGains | None,
    leak_fraction: float,
    egr_closed_fraction: float,
    load_factor: float,
) -> tuple[float, float, float, float, float]:
    """(p, T, n, throttle, fuel) of the starting steady state, as EngineSimulation starts."""
    conditions = {
        "leak_fraction": leak_fraction,
        "egr_closed_fraction": egr_closed_fraction,
        "load_factor": load_factor,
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


# --- faults as arrays ------------------------------------------------------------------------


class _FamilyArray:
    """The faults of one family for N engines: (N, K) onsets, sizes and ramps, by onset."""

    def __init__(self, family: FaultFamily, per_engine: Sequence[Sequence[Fault]]) -> None:
        self.family = family
        self.healthy = family.healthy_magnitude
        count = max((len(f) for f in per_engine), default=0)
        n = len(per_engine)
        self.present = count > 0
        self.onset = np.full((n, max(count, 1)), np.inf)
        self.size = np.full((n, max(count, 1)), self.healthy)
        self.ramp = np.zeros((n, max(count, 1)))
        for j, faults in enumerate(per_engine):
            # Stable by onset: among equal onsets the later one in the list wins, as in
            # FaultMagnitudes.at.
            for i, fault in enumerate(sorted(faults, key=lambda f: f.onset_s)):
                self.onset[j, i] = fault.onset_s
                self.size[j, i] = fault.magnitude
                self.ramp[j, i] = fault.ramp_s
        self.ramp_end = self.onset + self.ramp
        self.ramp_safe = np.where(self.ramp > 0.0, self.ramp, 1.0)
        self._healthy_row = np.full(n, self.healthy)
        self._no_onset = np.full(n, -np.inf)
        self._row = np.arange(n)
        # Between two events (onsets, ramp ends) the magnitudes are constant unless a ramp
        # is under way: those intervals' results are computed once.
        finite = np.isfinite(self.onset)
        self._events = np.unique(np.concatenate([self.onset[finite], self.ramp_end[finite]]))
        starts = np.concatenate([[-np.inf], self._events])
        growing = finite & (self.ramp > 0.0)
        self._ramping = [
            bool(np.any(growing & (self.onset <= t0) & (self.ramp_end > t0))) for t0 in starts
        ]
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(magnitude, onset of the winning fault or -inf) of every engine at ``t_s``.

        The arrays returned are shared: do not write to them.
        """
        if not self.present:
            return self._healthy_row, self._no_onset
        interval = int(np.searchsorted(self._events, t_s, side="right"))
        if self._ramping[interval]:
            return self._compute(t_s)
        cached = self._cache.get(interval)
        if cached is None:
            cached = self._cache[interval] = self._compute(t_s)
        return cached

    def _compute(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        progress = np.maximum(t_s - self.onset, 0.0) / self.ramp_safe
        value = np.where(
            t_s >= self.ramp_end, self.size, self.healthy + (self.size - self.healthy) * progress
        )
        active = t_s >= self.onset
        if self.onset.shape[1] == 1:
            return (
                np.where(active[:, 0], value[:, 0], self.healthy),
                np.where(active[:, 0], self.onset[:, 0], -np.inf),
            )
        latest = active.sum(axis=1) - 1
        pick = np.maximum(latest, 0)
        return (
            np.where(latest >= 0, value[self._row, pick], self.healthy),
            np.where(latest >= 0, self.onset[self._row, pick], -np.inf),
        )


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
        self._constants([r.params for r in self.runs])
        by_family: dict[FaultFamily, list[list[Fault]]] = {
            family: [[] for _ in range(n)] for family in _FAMILIES
        }
        for j, run in enumerate(self.runs):
            for fault in run.faults:
                if fault.family in by_family:
                    by_family[fault.family][j].append(fault)
        self._families = {family: _FamilyArray(family, f) for family, f in by_family.items()}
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

        self._noise_std = np.array(
            [
                np.array(_noise_reference(r.params)) * r.noise_fraction
                if r.noise_fraction > 0.0
                else np.zeros(4)
                for r in self.runs
            ]
        )
        self._noise_std[:, 0] = 0.0
        self._noisy = [k for k, r in enumerate(self.runs) if r.noise_fraction > 0.0]
        # made by the noise thread with the first block (they cost some 10 us each)
        self._rngs: dict[int, np.random.Generator] = {}
        # (block, engine, 4), scaled: one generator call fills an engine's next block of draws
        self._noise = np.zeros((0, n, 4))
        self._noise_used = 0
        self._noise_block = _FIRST_NOISE_BLOCK
        self._noise_buffer = 1
        self._next_noise: Future[np.ndarray] | None = None

    def _constants(self, params: Sequence[EngineParameters]) -> None:
        def column(values: Iterator[float]) -> np.ndarray:
            return np.fromiter(values, dtype=np.float64, count=len(params))

        self._inv_pa = column(1.0 / p.ambient_pressure_bar for p in params)
        self._pa = column(p.ambient_pressure_bar for p in params)
        self._pc = column(p.critical_pressure_ratio for p in params)
        self._throttle_k = column(
            p.throttle_flow_coefficient
            * p.ambient_pressure_bar
            / math.sqrt(p.ambient_temperature_k)
            for p in params
        )
        self._throttle_leak = column(p.throttle_leakage_kg_s for p in params)
        self._throttle_leak_any = bool(np.any(self._throttle_leak != 0.0))
        self._slope = column(p.port_flow_slope for p in params)
        self._offset = column(p.port_flow_offset_bar for p in params)
        self._port_k = column(p.displacement_m3 * 1000.0 / (120.0 * p.gas_constant) for p in params)
        self._egr_ratio = column(model.healthy_egr_ratio(p) for p in params)
        self._t_ambient = column(p.ambient_temperature_k for p in params)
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
        if leak is not stage.leak or closed is not stage.egr_closed:
            stage.set_faults(leak, closed)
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
    def magnitudes(self) -> dict[FaultFamily, np.ndarray]:
        """Every family's magnitude for every engine now (healthy where no fault)."""
        t = self.t_s
        return {family: self._families[family].at(t)[0].copy() for family in self._families}

    def fault_truth(self) -> tuple[np.ndarray, np.ndarray]:
        """(family code, size in percent) of every engine now: the latest-onset active fault
        that is not healthy at this instant (code 0 and size 0 when none)."""
        t = self.t_s
        code = np.zeros(self.size, dtype=np.int8)
        size = np.zeros(self.size)
        latest = np.full(self.size, -np.inf)
        for family, array in self._families.items():
            magnitude, onset = array.at(t)
            faulty = (magnitude != array.healthy) & (onset >= latest)
            code = np.where(faulty, FAMILY_CODES[family], code)
            percent = (magnitude - 1.0) * 100.0 if family.is_sensor else magnitude * 100.0
            size = np.where(faulty, percent, size)
            latest = np.where(faulty, onset, latest)
        return code, size

    def _draw_noise_block(self, ticks: int, into: int) -> np.ndarray:
        """The next ``ticks`` of every engine's noise, scaled, tick-major: (ticks, N, 4), in
        buffer ``into`` (0 or 1: one is drawn while the other is used)."""
        if not self._rngs:
            self._rngs = {k: np.random.default_rng(self.runs[k].seed) for k in self._noisy}
            # reused block after block: fresh arrays this size cost as much in page faults
            self._noise_draws = np.zeros((self.size, _NOISE_BLOCK, 4))
            self._noise_scaled = np.zeros((2, _NOISE_BLOCK, self.size, 4))
        block = self._noise_draws[:, :ticks]
        for j in self._noisy:
            self._rngs[j].standard_normal(out=block[j])
        # Each engine fills its own rows (its generator's stream); a tick then reads one
        # contiguous (N, 4) slice instead of N rows a block apart.
        scaled = self._noise_scaled[into, :ticks]
        for first in range(0, self.size, 64):  # in tiles: the transposed copy stays in cache
            tile = slice(first, first + 64)
            np.multiply(block[tile].transpose(1, 0, 2), self._noise_std[tile], out=scaled[:, tile])
        return scaled

    def _submit_noise_block(self) -> Future[np.ndarray]:
        ticks = self._noise_block
        self._noise_block = min(2 * ticks, _NOISE_BLOCK)
        self._noise_buffer = 1 - self._noise_buffer
        return _NOISE_POOL.submit(self._draw_noise_block, ticks, self._noise_buffer)

    def true_values(self) -> np.ndarray:
        """(N, 4) in Measurement's column order: the physics now, no sensor fault, no noise."""
        return np.column_stack([self._throttle, self._y[0], self._y[1], self._y[2]])

    def measure(self, out: np.ndarray | None = None, *, noise: bool = True) -> np.ndarray:
        """(N, 4): sensor-fault factors active now, then one noise draw per engine (as
        EngineSimulation.measure, from each engine's own seeded generator), into ``out`` if
        given. ``noise=False`` leaves the noise out: a batch measured so throughout gets the
        draws afterwards from :meth:`noise_of` (what :func:`simulate_frames` does)."""
        t = self.t_s
        pressure, _ = self._families[FaultFamily.PRESSURE_SENSOR].at(t)
        temperature, _ = self._families[FaultFamily.TEMP_SENSOR].at(t)
        values = np.empty((self.size, 4)) if out is None else out
        values[:, 0] = self._throttle
        np.multiply(self._y[0], pressure, out=values[:, 1])
        np.multiply(self._y[1], temperature, out=values[:, 2])
        values[:, 3] = self._y[2]
        if self._noisy and noise:
            if self._noise_used == len(self._noise):
                # The next block is drawn on another thread while this one is used (numpy's
                # generators release the GIL while filling); blocks follow one another per
                # engine, so each engine's stream is the one EngineSimulation draws.
                pending = self._next_noise or self._submit_noise_block()
                self._noise = pending.result()
                self._next_noise = self._submit_noise_block()
                self._noise_used = 0
            values += self._noise[self._noise_used]
            self._noise_used += 1
        return values

    def noise_of(self, ticks: int) -> Iterator[tuple[int, np.ndarray]]:
        """(engine, (ticks, 4) scaled noise) for every noisy engine: the draws that ``ticks``
        calls of :meth:`measure` would add, from a fresh generator of the engine's seed (so
        for a batch that :meth:`measure` drew none from). One generator call per engine."""
        for j in self._noisy:
            draws = np.random.default_rng(self.runs[j].seed).standard_normal((ticks, 4))
            draws *= self._noise_std[j]
            yield j, draws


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
        inv_inertia = 1.0 / sim._inertia
        self._c1 = 0.272 * sim._friction_k * inv_inertia
        self._c2 = 0.0135 * sim._friction_k * inv_inertia
        self._c0 = (1.673 * sim._friction_k + sim._pumping_k * sim._pa) * inv_inertia
        self._pumping = sim._pumping_k * inv_inertia
        self._load_k = sim._load_k * inv_inertia
        self._fuel_k = sim._hu_eta_lambda * inv_inertia
        # per step
        self.leak: np.ndarray | None = None
        self.egr_closed: np.ndarray | None = None
        self.throttle_coef = np.empty(n)
        self.cubic = np.empty(n)
        self.fuel_power = np.empty(n)
        self.fuel_coef = np.empty(n)

    def set_faults(self, leak: np.ndarray, egr_closed: np.ndarray) -> None:
        s = self.sim
        self.leak, self.egr_closed = leak, egr_closed
        ratio = s._egr_ratio * (1.0 - egr_closed)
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
        charge *= np.maximum(y[2], 0.0, out=self._w[4])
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


def _input_kinds(mode: OperatingMode) -> tuple[bool, str, str]:
    """What a batch vectorises per kind: open or closed loop, the input's and the load's kind."""
    profile = mode.speed_reference if mode.closed_loop else mode.throttle
    return (mode.closed_loop, type(profile).__name__, type(mode.load).__name__)


def order_by_inputs(runs: Sequence[EngineRun]) -> list[int]:
    """The run indices with engines of one kind of input side by side (open loop, then the
    PID; by profile kind; by load kind), so that a batch takes their profiles and PIDs as
    array slices: a :class:`BatchSimulation` of runs in this order is a little faster."""
    return sorted(range(len(runs)), key=lambda k: _input_kinds(runs[k].mode))


# --- the frame-time API --------------------------------------------------------------------------


@dataclass
class FrameTraces:
    """Per-engine sensor signals at the broadcaster's frame times, and the true faults.

    ``values[column]`` is (N, len(times_s[column])) for each column of
    :attr:`Measurement.COLUMNS` (throttle_deg, manifold_pressure_bar, manifold_temperature_k,
    engine_speed_krpm), at the ticks its frame is sent (``times_s[column]``, seconds from 0).
    ``tick_times_s`` (every 10 ms tick) is the time base of ``fault_family`` (codes of
    :data:`FAMILY_CODES`), ``fault_size_percent`` and, when asked for, ``magnitudes`` (per
    family), all (N, ticks); ``true_values`` (N, ticks, 4) when asked for.
    """

    runs: tuple[EngineRun, ...]
    tick_times_s: np.ndarray
    times_s: dict[str, np.ndarray]
    values: dict[str, np.ndarray]
    fault_family: np.ndarray
    fault_size_percent: np.ndarray
    magnitudes: dict[FaultFamily, np.ndarray]
    cycles_ms: dict[str, int]
    true_values: np.ndarray | None = None

    def engine(self, k: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Engine k's signals: column -> (frame times, values)."""
        return {c: (self.times_s[c], self.values[c][k]) for c in self.values}


def simulate_frames(
    runs: Sequence[EngineRun],
    duration_s: float,
    *,
    cycles_ms: dict[str, int] | None = None,
    true_values: bool = False,
    fault_magnitudes: bool = False,
    chunk: int = 2048,
    workers: int = 1,
    step_s: float = DEFAULT_STEP_S,
) -> FrameTraces:
    """Simulate every run for ``duration_s`` and return its frames (:class:`FrameTraces`).

    At every tick t = 0, 10 ms, ... <= ``duration_s`` each engine is advanced to t and
    measured once (sensor-fault factors, then noise from its own generator seeded by its
    run's ``seed``), as :class:`~simulator.broadcast.SensorBroadcaster` does; each signal is
    kept at the ticks its frame is due (``cycles_ms``: column -> cycle; by default the DBC's
    ``GenMsgCycleTime``). The true fault family and size come at every tick; with
    ``fault_magnitudes`` every family's magnitude too, with ``true_values`` the physics.

    Runs are integrated ``chunk`` engines at a time (fewer for long runs, so that a chunk's
    working arrays stay near 128 MB), the chunks in this process or, with ``workers`` > 1,
    in that many worker processes that write their rows of the result into shared memory:
    engine k's trace is the same whatever the batch, the chunk or the number of workers. The
    result takes about 33 bytes per engine and 10 ms tick (4 signals, family and size), 32
    more with ``fault_magnitudes`` and 32 more with ``true_values``: a thousand engines for
    60 s are some 200 MB; split longer grids into several calls (the traces do not depend on
    it).
    """
    if not (math.isfinite(duration_s) and duration_s >= 0.0):
        raise ValueError(f"duration {duration_s!r} s must be a finite time >= 0")
    if chunk < 1 or workers < 1:
        raise ValueError(f"chunk {chunk!r} and workers {workers!r} must be >= 1")
    if cycles_ms is None:
        from simulator.broadcast import frame_cycles_ms

        cycles_ms = frame_cycles_ms()
    tick_ms = math.gcd(*cycles_ms.values())
    ticks_ms = np.arange(0, int(math.floor(duration_s * 1000.0 + 1e-6)) + 1, tick_ms)
    layout = _TraceLayout(
        ticks_ms=ticks_ms,
        due={c: ticks_ms % cycles_ms[c] == 0 for c in Measurement.COLUMNS},
        fault_magnitudes=fault_magnitudes,
        true_values=true_values,
        step_s=step_s,
    )
    n = len(runs)
    chunk = max(1, min(chunk, _CHUNK_VALUES // (ticks_ms.size * 8)))
    # Engines of one kind of input side by side: their profiles and PIDs are array slices.
    order = order_by_inputs(runs)
    chunks = [np.array(order[first : first + chunk]) for first in range(0, n, chunk)]
    if workers > 1 and len(chunks) > 1:
        arrays = _fill_in_processes(runs, chunks, layout, workers)
    else:
        arrays = layout.allocate(n)
        for members in chunks:
            _fill_chunk([runs[k] for k in members], members, layout, arrays)
    columns = Measurement.COLUMNS
    return FrameTraces(
        runs=tuple(runs),
        tick_times_s=ticks_ms / 1000.0,
        times_s={c: ticks_ms[layout.due[c]] / 1000.0 for c in columns},
        values={c: arrays[f"values:{c}"] for c in columns},
        fault_family=arrays["family"],
        fault_size_percent=arrays["size"],
        magnitudes={f: arrays[f"magnitude:{f.value}"] for f in _FAMILIES if fault_magnitudes},
        cycles_ms=dict(cycles_ms),
        true_values=arrays.get("truth"),
    )



@dataclass(frozen=True)
class _TraceLayout:
    """What a chunk of :func:`simulate_frames` needs to fill its engines' rows: the ticks,
    the ticks each frame is due at, which optional arrays are kept, the step."""

    ticks_ms: np.ndarray
    due: dict[str, np.ndarray]
    fault_magnitudes: bool
    true_values: bool
    step_s: float

    def shapes(self, n: int) -> dict[str, tuple[tuple[int, ...], type]]:
        count = self.ticks_ms.size
        shapes: dict[str, tuple[tuple[int, ...], type]] = {
            f"values:{c}": ((n, int(self.due[c].sum())), np.float64) for c in self.due
        }
        shapes["family"] = ((n, count), np.int8)
        shapes["size"] = ((n, count), np.float64)
        if self.fault_magnitudes:
            for f in _FAMILIES:
                shapes[f"magnitude:{f.value}"] = ((n, count), np.float64)
        if self.true_values:
            shapes["truth"] = ((n, count, 4), np.float64)
        return shapes

    def nbytes(self, n: int) -> int:
        return sum(_aligned(_nbytes(shape, dtype)) for shape, dtype in self.shapes(n).values())

    def allocate(self, n: int, buffer: memoryview | None = None) -> dict[str, np.ndarray]:
        """The result arrays by name, fresh or laid out one after another in ``buffer``."""
        if buffer is None:
            return {name: np.empty(shape, dtype) for name, (shape, dtype) in self.shapes(n).items()}
        arrays, offset = {}, 0
        for name, (shape, dtype) in self.shapes(n).items():
            arrays[name] = np.ndarray(shape, dtype, buffer=buffer, offset=offset)
            offset += _aligned(_nbytes(shape, dtype))
        return arrays


def _nbytes(shape: tuple[int, ...], dtype: type) -> int:
    return int(np.prod(shape)) * np.dtype(dtype).itemsize


def _aligned(nbytes: int) -> int:
    return -(-nbytes // 64) * 64


def _fill_chunk(
    runs: Sequence[EngineRun],
    members: np.ndarray,
    layout: _TraceLayout,
    out: dict[str, np.ndarray],
) -> None:
    """Simulate one chunk of engines and write their rows (``members``) of ``out``."""
    sim = BatchSimulation(runs, step_s=layout.step_s)
    count = layout.ticks_ms.size
    # tick-major while running (each tick writes contiguous members), engine-major after
    measured = np.empty((count, sim.size, 4))
    codes = np.empty((count, sim.size), dtype=np.int8)
    sizes = np.empty((count, sim.size))
    by_family = {f: np.empty((count, sim.size)) for f in _FAMILIES if layout.fault_magnitudes}
    physics = np.empty((count, sim.size, 4)) if layout.true_values else None
    previous: list[np.ndarray] = []
    for i, t_ms in enumerate(layout.ticks_ms):
        sim.advance_to(t_ms / 1000.0)
        sim.measure(measured[i], noise=False)
        now = [sim._families[f].at(sim.t_s)[0] for f in _FAMILIES]
        if i and all(a is b for a, b in zip(now, previous, strict=True)):
            # piecewise constant between onsets (ramps recompute): as the last tick
            codes[i], sizes[i] = codes[i - 1], sizes[i - 1]
            for f in by_family:
                by_family[f][i] = by_family[f][i - 1]
        else:
            codes[i], sizes[i] = sim.fault_truth()
            for f, m in zip(_FAMILIES, now, strict=True):
                if f in by_family:
                    by_family[f][i] = m
        previous = now
        if physics is not None:
            physics[i] = sim.true_values()
    # Each engine's noise in one draw afterwards: the stream and the arithmetic (values +
    # draw * std) of measuring with noise, without the tick-by-tick draws and their thread.
    for j, noise in sim.noise_of(count):
        measured[:, j, :] += noise
    for j, c in enumerate(Measurement.COLUMNS):
        out[f"values:{c}"][members] = measured[layout.due[c], :, j].T
    out["family"][members] = codes.T
    out["size"][members] = sizes.T
    for f in by_family:
        out[f"magnitude:{f.value}"][members] = by_family[f].T
    if physics is not None:
        out["truth"][members] = physics.transpose(1, 0, 2)


def _fill_in_processes(
    runs: Sequence[EngineRun], chunks: list[np.ndarray], layout: _TraceLayout, workers: int
) -> dict[str, np.ndarray]:
    """:func:`_fill_chunk` for every chunk in worker processes, into one shared block."""
    n = len(runs)
    block = shared_memory.SharedMemory(create=True, size=max(layout.nbytes(n), 1))
    try:
        pool = _worker_pool(workers)
        pending = [
            pool.submit(
                _fill_shared_chunk, block.name, n, layout, [runs[k] for k in members], members
            )
            for members in chunks
        ]
        try:
            for future in pending:
                future.result()
        except BrokenProcessPool:
            del _POOLS[workers]  # a worker died: the next call starts new ones
            raise
        shared = layout.allocate(n, block.buf)
        arrays = {name: array.copy() for name, array in shared.items()}
        del shared
        return arrays
    finally:
        block.close()
        block.unlink()


def _fill_shared_chunk(
    name: str, n: int, layout: _TraceLayout, runs: list[EngineRun], members: np.ndarray
) -> None:
    block = shared_memory.SharedMemory(name=name)
    try:
        out = layout.allocate(n, block.buf)
        _fill_chunk(runs, members, layout, out)
        del out
    finally:
        block.close()


_POOLS: dict[int, ProcessPoolExecutor] = {}


def _worker_pool(workers: int) -> ProcessPoolExecutor:
    """``workers`` worker processes, started on the first call and kept for the next ones
    (a worker's start, importing the caller's main module, costs a good part of a second).
    They are forked from a server that has imported this module and numpy, so they are
    clear of the caller's threads, which a plain fork would copy; they end with the
    interpreter."""
    pool = _POOLS.get(workers)
    if pool is None:
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(["simulator.batch"])
        pool = _POOLS[workers] = ProcessPoolExecutor(workers, mp_context=context)
    return pool
