"""Training data on a calibrated engine, over the operating range its drives cover.

``fdi-service calibrate`` fits the nominal engine to healthy drives (:mod:`.fit`); the shipped
classifier was trained on the nominal engine's envelope (20-40 deg, 2.0-3.8 krpm), which a
car's idle and cruise are far from. This module chooses where to simulate the calibrated
engine (the fitted tables in the simulator's ``EngineParameters``) so that its data cover the
(throttle, speed) region the drives' quasi-steady samples hold, and builds the data set with
the batch simulator (docs/commissioning.md, "Training on the calibrated engine").

The simulator's speed comes from eq. 3's power balance with the load ``L k_b n^3``: at a
throttle angle the engine settles where the net power equals the load. So for a target
(throttle, speed) the load factor that holds it there is the one that closes eq. 3,
``L = (H_u eta_i m_f - P_f - P_p) / (k_b n^3)`` at the healthy steady pressure
(:func:`load_factor_for`). Targets the engine cannot hold (too little power for the speed,
``L`` not positive: a closed throttle at cruising speed, which on a car is the fuel cut of a
deceleration) are reached as transients instead: closed-throttle decelerations from the
covered cruise points to idle.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from service.features.nominal_engine import NominalEngine
from simulator import model
from simulator.datasets import Dataset as SimulatedDataset
from simulator.datasets import DatasetSpec, SetSpec, build_datasets
from simulator.modes import Constant, OperatingMode, PidGains, Profile, Ramp, Step
from simulator.params import DEFAULT_PARAMETERS, EngineParameters

__all__ = [
    "OperatingPoint",
    "TRAINING_NAME",
    "build_training_data",
    "load_factor_for",
    "operating_points",
    "simulated_engine",
    "training_spec",
]

TRAINING_NAME = "commissioning"
"""The training data set's name (its runs' noise seeds derive from it)."""

RUN_S = 40.0
SAMPLE_S = 0.5
LOAD_RANGE = (-20.0, 25.0)
"""Load factors the training sets use (negative: the engine motored, as a car engine idling
on less air than the model's friction needs is in the simulator); outside, the point is left
out."""
IDLE_MARGIN_DEG = 0.35
"""A point at the closed throttle gets the load of this much more throttle (a count of a
0.39 % sensor over 90 deg), so that the speed controller holds it with room on both sides:
below the closed position the throttle table holds its edge and the controller has no say."""
DECELERATION_S = 8.0
OPEN_LOOP_MIN_LOAD = 0.2
"""Points with at least this load factor are also run open loop (constant throttle and load):
the load law k_b n^3 holds their speed stably."""
SETS_PER_BATCH = 8
"""Sets simulated together (136 engines): big enough for the batch simulator's fixed cost
per step to matter little, small enough for the progress bar to move."""
LOAD_RAMP_S = 4.0
"""A deceleration keeps its point's load until the idle speed, then ramps it to the idle's
over this time: an idle's motoring load at cruising speed would drive the engine up."""
BELOW_CLOSED_DEG = 3.0
THROTTLE_QUANTILES = (0.0, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0)
SPEED_QUANTILES = (0.1, 0.5, 0.9)


@dataclass(frozen=True)
class OperatingPoint:
    """A steady point to simulate: the throttle, the speed and the load factor holding it."""

    throttle_deg: float
    speed_krpm: float
    load_factor: float


def simulated_engine(engine: NominalEngine) -> EngineParameters:
    """The simulator's engine for a (calibrated) nominal engine: every field they share from
    ``engine`` (tables included), the simulator's defaults for the rest (manifold volume,
    torque delay, inertia, ...). Its throttle table goes :data:`BELOW_CLOSED_DEG` below the
    closed position (the first segment's slope, at least 30 % of the closed area), where a
    car's idle air control takes air away that its throttle signal does not show: the speed
    controller of the training sets needs that room to hold the idle under a fault that
    gives the engine more power (an EGR valve stuck closed)."""
    shared = {
        name: getattr(engine, name)
        for name in NominalEngine.model_fields
        if name in EngineParameters.model_fields
    }
    deg, area = engine.throttle_table_deg, engine.throttle_table_area
    if deg is not None and area is not None:
        slope = (area[1] - area[0]) / (deg[1] - deg[0])
        lowest = max(area[0] - slope * BELOW_CLOSED_DEG, 0.3 * area[0])
        shared["throttle_table_deg"] = (deg[0] - BELOW_CLOSED_DEG, *deg)
        shared["throttle_table_area"] = (lowest, *area)
    return DEFAULT_PARAMETERS.model_copy(update=shared)


def load_factor_for(params: EngineParameters, throttle_deg: float, speed_krpm: float) -> float:
    """The load factor L at which ``params`` holds ``speed_krpm`` at ``throttle_deg`` (eq. 3:
    net power at the healthy steady pressure over k_b n^3)."""
    temp = model.mixing_temperature_k(params)
    pa, ta = params.ambient_pressure_bar, params.ambient_temperature_k
    p = model._steady_pressure(params, throttle_deg, temp, speed_krpm, 0.0, 0.0, pa, ta)
    state = model.AirPathState(p, temp, speed_krpm)
    rates = model.derivatives(params, state, throttle_deg, load_factor=0.0)
    net_kw = rates.engine_speed_krpm_s * params.inertia_kw_s_krpm2 * speed_krpm
    return float(net_kw / (params.load_coefficient_kw_krpm3 * speed_krpm**3))


def operating_points(
    params: EngineParameters, throttle_deg: ArrayLike, speed_krpm: ArrayLike
) -> list[OperatingPoint]:
    """Steady points covering the quasi-steady samples' (throttle, speed) region.

    Throttle levels at the samples' quantiles :data:`THROTTLE_QUANTILES` (the closed position
    and the largest opening included); at each level, the speeds of the samples near it
    (halfway to the neighbouring levels) at :data:`SPEED_QUANTILES`. Each point gets the load
    factor holding it (:func:`load_factor_for`; at the closed position, with
    :data:`IDLE_MARGIN_DEG` more throttle); those outside :data:`LOAD_RANGE` are left out.
    Sorted by throttle, then speed.
    """
    alpha = np.asarray(throttle_deg, dtype=np.float64)
    n = np.asarray(speed_krpm, dtype=np.float64)
    keep = np.isfinite(alpha) & np.isfinite(n) & (n > 0.3)
    alpha, n = alpha[keep], n[keep]
    if len(alpha) == 0:
        raise ValueError("no quasi-steady samples to choose training points from")
    levels = np.unique(np.round(np.quantile(alpha, THROTTLE_QUANTILES), 2))
    edges = np.r_[-np.inf, (levels[1:] + levels[:-1]) / 2, np.inf]
    points: dict[tuple[float, float], OperatingPoint] = {}
    for k, level in enumerate(levels):
        near = n[(alpha >= edges[k]) & (alpha < edges[k + 1])]
        if len(near) == 0:
            continue
        for speed in np.unique(np.round(np.quantile(near, SPEED_QUANTILES), 2)):
            margin = IDLE_MARGIN_DEG if k == 0 else 0.0
            try:
                load = load_factor_for(params, float(level) + margin, float(speed))
            except ValueError:  # no pressure closes the balance there
                continue
            if LOAD_RANGE[0] <= load <= LOAD_RANGE[1]:
                points[(float(level), float(speed))] = OperatingPoint(
                    float(level), float(speed), load
                )
    return [points[key] for key in sorted(points)]


def training_spec(
    points: Sequence[OperatingPoint],
    closed_deg: float,
    *,
    max_sets: int | None = None,
    sample_s: float = SAMPLE_S,
) -> DatasetSpec:
    """The training data set's sets over ``points``, each under the simulator's speed
    controller (the PID on the throttle, at the point's load factor, its throttle no lower
    than :data:`BELOW_CLOSED_DEG` below the closed position ``closed_deg``): each point
    held; a step between each pair of neighbouring points (speed and load together, so that
    it ends at the next point); a deceleration from each point above the idle to the idle
    (the lowest-speed point at the closed throttle, else the lowest-speed point) over
    :data:`DECELERATION_S`, on which the controller closes the throttle, then the idle's
    load over :data:`LOAD_RAMP_S`; and each point above the closed throttle of a load factor
    of at least :data:`OPEN_LOOP_MIN_LOAD` held open loop too (constant throttle and load:
    there a leak or an EGR fault moves the speed, which the controller hides). The
    controller holds the points that a negative load factor holds (a motored engine), which
    open loop would leave. ``max_sets`` (the
    calibrate command's ``--training-sets``) keeps that many sets, spread evenly over the
    list; each run :data:`RUN_S` long, a row every ``sample_s`` (the service's period)."""
    if not points:
        raise ValueError(
            "no operating point of the drives can be held by the calibrated engine in "
            "simulation: nothing to train on"
        )
    gains = PidGains(
        throttle_min_deg=max(0.0, closed_deg - BELOW_CLOSED_DEG), throttle_max_deg=90.0
    )

    def held(reference: Profile, load: Profile) -> OperatingMode:
        return OperatingMode(speed_reference=reference, load=load, pid=gains)

    modes: list[tuple[str, OperatingMode]] = [
        (
            f"{p.speed_krpm:g} krpm at {p.throttle_deg:g} deg, load {p.load_factor:.2f}",
            held(Constant(value=p.speed_krpm), Constant(value=p.load_factor)),
        )
        for p in points
    ]
    # Open loop where the point is an open-loop equilibrium (a positive load): there a leak
    # or an EGR fault moves the speed as well, which the controller would hide.
    modes += [
        (
            f"throttle {p.throttle_deg:g} deg, load {p.load_factor:.2f} (open loop, "
            f"{p.speed_krpm:g} krpm)",
            OperatingMode.open_loop(Constant(value=p.throttle_deg), Constant(value=p.load_factor)),
        )
        for p in points
        if p.load_factor >= OPEN_LOOP_MIN_LOAD and p.throttle_deg > closed_deg + 1e-9
    ]
    for a, b in zip(points, points[1:], strict=False):
        modes.append(
            (
                f"step {a.speed_krpm:g} -> {b.speed_krpm:g} krpm, {a.throttle_deg:g} -> "
                f"{b.throttle_deg:g} deg at 20 s",
                held(
                    Step(initial=a.speed_krpm, final=b.speed_krpm, at_s=20.0),
                    Step(initial=a.load_factor, final=b.load_factor, at_s=20.0),
                ),
            )
        )
    closed = [p for p in points if p.throttle_deg <= closed_deg + 1e-9]
    idle = min(closed or points, key=lambda p: p.speed_krpm)
    for p in points:
        if p.speed_krpm > idle.speed_krpm * 1.2:
            modes.append(
                (
                    f"deceleration {p.speed_krpm:g} -> {idle.speed_krpm:g} krpm from 10 s",
                    held(
                        Ramp(
                            start=p.speed_krpm,
                            end=idle.speed_krpm,
                            at_s=10.0,
                            duration_s=DECELERATION_S,
                        ),
                        Ramp(
                            start=p.load_factor,
                            end=idle.load_factor,
                            at_s=10.0 + DECELERATION_S,
                            duration_s=LOAD_RAMP_S,
                        ),
                    ),
                )
            )
    if max_sets is not None and max_sets < len(modes):
        if max_sets < 1:
            raise ValueError(f"--training-sets {max_sets}: at least 1")
        picked = np.unique(np.round(np.linspace(0, len(modes) - 1, max_sets)).astype(int))
        modes = [modes[k] for k in picked]
    times = tuple(round(sample_s * k, 9) for k in range(1, int(round(RUN_S / sample_s)) + 1))
    sets = tuple(SetSpec(k, text, mode, times) for k, (text, mode) in enumerate(modes))
    return DatasetSpec(
        TRAINING_NAME,
        f"calibrated engine: {len(sets)} sets over the drives' range, 17 states x "
        f"{RUN_S:g} s at {sample_s:g} s, each fault's size drawn within its size class",
        sample_s,
        sets,
        size_classes=True,
    )


def build_training_data(
    params: EngineParameters,
    spec: DatasetSpec,
    *,
    seed: int = 0,
    progress: Callable[[int], object] | None = None,
    sets_per_batch: int = SETS_PER_BATCH,
) -> SimulatedDataset:
    """The data set of ``spec`` on the simulated calibrated engine, each row the mean of a
    sample period's frames as the service samples them (as the shipped model's), simulated
    ``sets_per_batch`` sets at a time (``progress(k)`` after each batch of k runs)."""
    ids = [s.set_id for s in spec.sets]
    parts = [
        build_datasets(
            [spec],
            seed,
            params=params,
            period_mean_s=spec.sample_s,
            selection={spec.name: (ids[k : k + sets_per_batch], None)},
            progress=progress,
        )[0]
        for k in range(0, len(ids), sets_per_batch)
    ]
    meta = dict(parts[0].meta)
    meta["sets"] = [entry for part in parts for entry in part.meta["sets"]]
    return SimulatedDataset(
        np.concatenate([d.X for d in parts]),
        np.concatenate([d.state for d in parts]),
        np.concatenate([d.set_id for d in parts]),
        np.concatenate([d.t_s for d in parts]),
        meta,
    )
