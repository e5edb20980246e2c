"""The samples a calibration fits: each drive's sample periods, and which are quasi-steady.

A drive is read exactly as ``fdi-service replay`` reads it (:func:`service.replay.run.
replay_log`: a CAN log through the pipeline and sampler, a PID log through
:func:`service.replay.pid_log.read_pid_log` with the latest polled value per period), so the
samples fitted are the samples the service will later compare with the fitted engine.

**Quasi-steady** (:func:`quasi_steady`): the nominal engine is quasi-static (eq. 1 and 2 at
equilibrium), so only samples where the operating point holds still are fitted. A PID log
refreshes each PID only every 1-2 s and the four inputs are polled at different instants, so
the criterion looks at a window of :data:`STEADY_WINDOW_S` either side of the sample (at
least two polls of each PID) and asks, over that window: the engine running above
:data:`MIN_SPEED_KRPM`; the throttle signal within :data:`THROTTLE_SPREAD_DEG` (two counts of
an 8-bit percentage of 90 deg); the speed within :data:`SPEED_SPREAD` of its value (at least
:data:`SPEED_SPREAD_FLOOR_KRPM`: an idle wanders by tens of rpm); the
manifold pressure within :data:`PRESSURE_SPREAD_BAR` (whole kPa, so 3 counts). This is a
stricter cousin of the service's enable condition (``STEADY_LIMITS`` on the residuals' change
from one sample to the next): it does not need a fitted engine.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray

from service.replay.report import ENGINE_OFF
from service.replay.run import replay_log
from service.settings import ServiceSettings

__all__ = [
    "MIN_SPEED_KRPM",
    "PRESSURE_SPREAD_BAR",
    "SPEED_SPREAD",
    "SPEED_SPREAD_FLOOR_KRPM",
    "STEADY_WINDOW_S",
    "THROTTLE_SPREAD_DEG",
    "Drive",
    "quasi_steady",
    "read_drive",
]

Array = NDArray[np.float64]

STEADY_WINDOW_S = 3.0
THROTTLE_SPREAD_DEG = 0.75
SPEED_SPREAD = 0.06
SPEED_SPREAD_FLOOR_KRPM = 0.08
PRESSURE_SPREAD_BAR = 0.03
MIN_SPEED_KRPM = 0.5


@dataclass(frozen=True)
class Drive:
    """One log's sample periods: times, the raw inputs ``[alpha_deg, p_bar, T_k, n_krpm]``
    (rows of NaN where a period had no sample), and which periods had the engine off."""

    path: Path
    t_s: Array
    x_raw: Array
    engine_off: NDArray[np.bool_]
    period_s: float

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def running_s(self) -> float:
        """Seconds of sample periods with the engine running."""
        running = np.isfinite(self.x_raw[:, 3]) & ~self.engine_off
        return float(np.count_nonzero(running)) * self.period_s

    @property
    def steady(self) -> NDArray[np.bool_]:
        return quasi_steady(self.x_raw, self.period_s)


def read_drive(path: Path, settings: ServiceSettings, *, log_format_name: str = "auto") -> Drive:
    """The sample periods of the log at ``path``, as ``replay`` forms them.

    Raises what :func:`service.replay.run.replay_log` raises for a log it cannot read."""
    report = replay_log(path, settings, log_format_name=log_format_name)
    samples = report.samples
    x = np.full((len(samples), 4), np.nan)
    for k, sample in enumerate(samples):
        if sample.inputs is not None:
            x[k] = sample.inputs
    return Drive(
        path,
        np.array([s.t_s for s in samples], dtype=np.float64),
        x,
        np.array([s.state == ENGINE_OFF for s in samples], dtype=bool),
        settings.sample_period_s,
    )


def quasi_steady(x_raw: Array, period_s: float) -> NDArray[np.bool_]:
    """Which samples are quasi-steady (the module docstring's criterion)."""
    half = max(1, round(STEADY_WINDOW_S / period_s))
    count = len(x_raw)
    out = np.zeros(count, dtype=bool)
    if count < 2 * half + 1:
        return out
    windows = sliding_window_view(x_raw, 2 * half + 1, axis=0)  # (count - 2h, 4, 2h + 1)
    with np.errstate(invalid="ignore"):
        low = windows.min(axis=2)
        high = windows.max(axis=2)
        speed = x_raw[half : count - half, 3]
        ok = (
            np.all(np.isfinite(low), axis=1)
            & (low[:, 3] >= MIN_SPEED_KRPM)
            & (high[:, 0] - low[:, 0] <= THROTTLE_SPREAD_DEG)
            & (high[:, 3] - low[:, 3] <= np.maximum(SPEED_SPREAD * speed, SPEED_SPREAD_FLOOR_KRPM))
            & (high[:, 1] - low[:, 1] <= PRESSURE_SPREAD_BAR)
        )
    out[half : count - half] = ok
    return out


def stacked(drives: Sequence[Drive]) -> tuple[Array, NDArray[np.intp]]:
    """The quasi-steady samples of all drives, and each one's drive index."""
    xs = [d.x_raw[d.steady] for d in drives]
    index = [np.full(len(x), k, dtype=np.intp) for k, x in enumerate(xs)]
    if not xs:
        return np.zeros((0, 4)), np.zeros(0, dtype=np.intp)
    return np.concatenate(xs), np.concatenate(index)
