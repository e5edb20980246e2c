"""Plausibility of the barometric pressure and ambient air temperature signals.

The residual front end takes ambient pressure p_a and temperature T_a as inputs (eq. 1's
throttle flow, eq. 1-2's mixing temperature, eq. 3's pumping loss). A wrong p_a or T_a moves
the residuals as an air-path fault would: 10 % of p_a is a pressure residual of about 10 %,
10 K of T_a a temperature residual of about 2.5 %. So an implausible ambient signal is a
fault of its own, with its own DTC, and the air-path monitors must not run on it (they do
not run, rather than pass or fail: never a wrong air-path DTC because of ambient).

Pure classes, one call per sample, no clock or bus: :class:`BaroPlausibility` and
:class:`AmbientTemperaturePlausibility` each return an :class:`AmbientCheck` with one
:class:`Verdict` per check (passed, failed, or not run, with the DTC a failure would set) and
``usable``: whether the front end may use the signal this sample.

Checks and thresholds (the values of production ECUs where their manuals publish them):

Barometric pressure (SAE J2012: P2226 circuit, P2227 range/performance, P2228 circuit low,
P2229 circuit high, P2230 circuit intermittent/erratic):

- **no value** (P2226): the signal is not a number (a sensor's "not available" code decoded
  as NaN); the range checks do not run then.
- **out of range**: below 0.50 bar (P2228) or above 1.10 bar (P2229). The highest roads
  cars drive reach 5,000-5,800 m, about 0.50-0.55 bar; the sea-level record is 1.084 bar.
  (GM sets its baro DTC outside 50-115 kPa; Honda's range check is 38.5-116.5 kPa.)
- **jumping** (P2230): more than 0.05 bar between the highest and lowest reading within
  20 s (GM: 5 kPa in 20 s). The fastest road climb, 10 % at 100 km/h, is 2.8 m/s or
  3.3e-4 bar/s, 0.007 bar in 20 s; weather moves 1 kPa in hours. Quantisation (1 kPa) and a
  real sensor's noise (well below 1 kPa) are a fifth of the threshold.
- **disagreeing with MAP** (P2227): where the manifold pressure is a reference of baro (the
  engine stopped and the manifold settled, or near wide-open throttle at low speed, both
  from :class:`service.features.ambient.BaroLearner`), the sensor and the reference differ by
  more than 0.04 bar on ``disagree_events`` (2) reference samples in a row: MAP and baro
  sensor tolerances (1.5 kPa each), quantisation (0.5 kPa each) and the WOT ratio's model
  error (at most 0.5 %). Honda compares at engine-off with 1.5-2.5 kPa, but against a
  MAP sensor it trusts more than this service may (the MAP gain faults of Table 1 are
  what it diagnoses).
- **stuck** (P2227 as well): the same disagreement while the reading has not moved by more
  than one quantum (0.01 bar) over the last 10 min. An unchanged reading alone is *not* a
  failure: a real baro sensor quantised to 1 kPa reads the same value for hours on a flat
  road in settled weather (weather moves 0.1-0.3 kPa an hour), so "N identical samples"
  would fail healthy sensors. Only a reference that moved while the reading did not tells a
  stuck sensor.

Ambient air temperature (J2012: P0070 circuit, P0071 range/performance, P0072 circuit low,
P0073 circuit high, P0074 circuit intermittent):

- **no value** (P0070), as for baro.
- **out of range**: below -40 degC or above +60 degC. An NTC thermistor reads hot when its
  circuit is shorted low and cold (the -40 degC floor of OBD PID 0x46) when open, so a
  reading above the range is P0072 (circuit low) and below it P0073 (circuit high), as GM
  maps them. Air near cars is within -40..+57 degC (the records); a bumper sensor soaked on
  hot asphalt can read a few degrees more for minutes, hence +60 and not +50.
- **jumping** (P0074): more than 10 K between consecutive samples less than 1.5 s apart.
  The sensor is a thermal mass (time constant 10-60 s): even a car leaving a heated garage
  into frost (a 40 K step of the air) moves a 10 s sensor by 40 (1 - e^-0.1) = 3.8 K in
  one second; a loose connector moves it by tens of K at once.
- **disagreeing after a cold soak** (P0071): at the first sample of a drive cycle after the
  engine was off for at least 6 h, the ambient and manifold (intake) air temperatures agree
  within 10 K (Chrysler's P0071 test: 10 degC after 480 min). Without the soak time the
  check does not run. Unchanged readings are not a failure (1 K quantisation, settled
  weather), for the same reason as for baro.

A failed check makes the signal unusable for ``hold_s`` (10 s) after its last failure, so
that one good sample between two bad ones does not re-enable the monitors.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass, field

from dbc.j2012 import Dtc

__all__ = [
    "AMBIENT_DTC_TEXTS",
    "AmbientCheck",
    "AmbientTemperaturePlausibility",
    "AmbientTemperaturePlausibilityConfig",
    "BaroPlausibility",
    "BaroPlausibilityConfig",
    "CheckStatus",
    "Verdict",
]

AMBIENT_DTC_TEXTS: dict[str, str] = {
    "P0070": "Ambient Air Temperature Sensor Circuit",
    "P0071": "Ambient Air Temperature Sensor Range/Performance",
    "P0072": "Ambient Air Temperature Sensor Circuit Low",
    "P0073": "Ambient Air Temperature Sensor Circuit High",
    "P0074": "Ambient Air Temperature Sensor Circuit Intermittent",
    "P2226": "Barometric Pressure Circuit",
    "P2227": "Barometric Pressure Circuit Range/Performance",
    "P2228": "Barometric Pressure Circuit Low",
    "P2229": "Barometric Pressure Circuit High",
    "P2230": "Barometric Pressure Circuit Intermittent/Erratic",
}
"""SAE J2012 texts of the codes these checks set (the same as dbc/j2012.py's table)."""

_C_TO_K = 273.15


class CheckStatus(enum.Enum):
    PASSED = "passed"
    FAILED = "failed"
    NOT_RUN = "not_run"


@dataclass(frozen=True)
class Verdict:
    """One check's result for one sample, and the DTC a failure sets."""

    check: str
    status: CheckStatus
    dtc: Dtc
    detail: str = ""

    @property
    def failed(self) -> bool:
        return self.status is CheckStatus.FAILED


@dataclass(frozen=True)
class AmbientCheck:
    """All checks of one signal for one sample."""

    signal: str
    verdicts: tuple[Verdict, ...]
    usable: bool
    """The front end may use the signal (no check failed within the hold time)."""

    @property
    def failed(self) -> tuple[Verdict, ...]:
        return tuple(v for v in self.verdicts if v.failed)


def _range_verdicts(
    value: float, low: float, high: float, dtcs: tuple[str, str, str], unit: str
) -> tuple[Verdict, Verdict, Verdict]:
    """The circuit check (a value that is no number: the sensor's "not available") and the
    two range checks; ``dtcs`` = (circuit, below range, above range)."""
    circuit, low_dtc, high_dtc = (Dtc.parse(code) for code in dtcs)
    if not math.isfinite(value):
        return (
            Verdict("circuit", CheckStatus.FAILED, circuit, f"no value ({value})"),
            Verdict("range_low", CheckStatus.NOT_RUN, low_dtc),
            Verdict("range_high", CheckStatus.NOT_RUN, high_dtc),
        )
    below, above = value < low, value > high
    return (
        Verdict("circuit", CheckStatus.PASSED, circuit),
        Verdict(
            "range_low",
            CheckStatus.FAILED if below else CheckStatus.PASSED,
            low_dtc,
            f"{value:.3f} {unit} below {low:g}" if below else "",
        ),
        Verdict(
            "range_high",
            CheckStatus.FAILED if above else CheckStatus.PASSED,
            high_dtc,
            f"{value:.3f} {unit} above {high:g}" if above else "",
        ),
    )


@dataclass
class _Hold:
    """Unusable for ``hold_s`` after the last failed check."""

    hold_s: float
    failed_at_s: float | None = None

    def check(self, signal: str, verdicts: list[Verdict], time_s: float) -> AmbientCheck:
        if any(v.failed for v in verdicts):
            self.failed_at_s = time_s
        held = self.failed_at_s is not None and time_s - self.failed_at_s < self.hold_s
        return AmbientCheck(signal, tuple(verdicts), usable=not held)


@dataclass(frozen=True)
class BaroPlausibilityConfig:
    range_bar: tuple[float, float] = (0.50, 1.10)
    jump_bar: float = 0.05
    jump_window_s: float = 20.0
    disagree_bar: float = 0.04
    disagree_events: int = 2
    stuck_window_s: float = 600.0
    quantum_bar: float = 0.01
    hold_s: float = 10.0


@dataclass
class BaroPlausibility:
    """Range, jump, MAP disagreement and stuck checks of a barometric pressure sensor."""

    config: BaroPlausibilityConfig = field(default_factory=BaroPlausibilityConfig)
    _history: deque[tuple[float, float]] = field(init=False, default_factory=deque, repr=False)
    _disagreements: int = field(init=False, default=0, repr=False)
    _hold: _Hold = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._hold = _Hold(self.config.hold_s)

    def update(
        self, time_s: float, baro_bar: float, reference_bar: float | None = None
    ) -> AmbientCheck:
        """One sample of the sensor; ``reference_bar`` a MAP-based baro at this instant (the
        learner's value where its status is ``fresh``), None where there is none."""
        cfg = self.config
        low, high = cfg.range_bar
        in_range = low <= baro_bar <= high
        verdicts = list(_range_verdicts(baro_bar, low, high, ("P2226", "P2228", "P2229"), "bar"))
        history = self._history
        while history and time_s - history[0][0] > max(cfg.jump_window_s, cfg.stuck_window_s):
            history.popleft()
        if in_range:
            history.append((time_s, baro_bar))
        recent = [v for t, v in history if time_s - t <= cfg.jump_window_s]
        spread = max(recent) - min(recent) if recent else 0.0
        jump = in_range and spread > cfg.jump_bar
        verdicts.append(
            Verdict(
                "jump",
                CheckStatus.FAILED if jump else CheckStatus.PASSED,
                Dtc.parse("P2230"),
                f"moved {spread:.3f} bar within {cfg.jump_window_s:g} s" if jump else "",
            )
        )
        verdicts.append(self._performance(time_s, baro_bar, reference_bar, in_range))
        return self._hold.check("baro", verdicts, time_s)

    def _performance(
        self, time_s: float, baro_bar: float, reference_bar: float | None, in_range: bool
    ) -> Verdict:
        cfg = self.config
        dtc = Dtc.parse("P2227")
        if reference_bar is None or not in_range or not math.isfinite(reference_bar):
            return Verdict("performance", CheckStatus.NOT_RUN, dtc)
        difference = baro_bar - reference_bar
        self._disagreements = self._disagreements + 1 if abs(difference) > cfg.disagree_bar else 0
        if self._disagreements < cfg.disagree_events:
            return Verdict("performance", CheckStatus.PASSED, dtc)
        window = [v for t, v in self._history if time_s - t <= cfg.stuck_window_s]
        covered = bool(window) and time_s - self._history[0][0] >= 0.9 * cfg.stuck_window_s
        frozen = covered and max(window) - min(window) <= cfg.quantum_bar
        check = "stuck" if frozen else "performance"
        detail = f"sensor {baro_bar:.3f} bar, MAP reference {reference_bar:.3f} bar"
        if frozen:
            detail += f", unchanged for {cfg.stuck_window_s:g} s"
        return Verdict(check, CheckStatus.FAILED, dtc, detail)


@dataclass(frozen=True)
class AmbientTemperaturePlausibilityConfig:
    range_k: tuple[float, float] = (-40.0 + _C_TO_K, 60.0 + _C_TO_K)
    jump_k: float = 10.0
    jump_within_s: float = 1.5
    soak_s: float = 6 * 3600.0
    soak_agreement_k: float = 10.0
    hold_s: float = 10.0


@dataclass
class AmbientTemperaturePlausibility:
    """Range, jump and cold-soak checks of an ambient (inlet) air temperature sensor."""

    config: AmbientTemperaturePlausibilityConfig = field(
        default_factory=AmbientTemperaturePlausibilityConfig
    )
    _last: tuple[float, float] | None = field(init=False, default=None, repr=False)
    _hold: _Hold = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._hold = _Hold(self.config.hold_s)

    def update(
        self,
        time_s: float,
        temperature_k: float,
        *,
        manifold_temperature_k: float | None = None,
        engine_off_s: float | None = None,
    ) -> AmbientCheck:
        """One sample. ``engine_off_s`` (with ``manifold_temperature_k``) only at a drive
        cycle's first sample: how long the engine was off before it (the soak)."""
        cfg = self.config
        low, high = cfg.range_k
        in_range = low <= temperature_k <= high
        # An NTC sensor: reading hot is its circuit low (P0072), reading cold circuit high.
        verdicts = list(_range_verdicts(temperature_k, low, high, ("P0070", "P0073", "P0072"), "K"))
        last = self._last
        jump = (
            in_range
            and last is not None
            and 0.0 < time_s - last[0] <= cfg.jump_within_s
            and abs(temperature_k - last[1]) > cfg.jump_k
        )
        verdicts.append(
            Verdict(
                "jump",
                CheckStatus.FAILED if jump else CheckStatus.PASSED,
                Dtc.parse("P0074"),
                f"{last[1]:.1f} -> {temperature_k:.1f} K" if jump and last else "",
            )
        )
        if in_range:
            self._last = (time_s, temperature_k)
        verdicts.append(self._soak(temperature_k, manifold_temperature_k, engine_off_s, in_range))
        return self._hold.check("ambient_temperature", verdicts, time_s)

    def _soak(
        self,
        temperature_k: float,
        manifold_temperature_k: float | None,
        engine_off_s: float | None,
        in_range: bool,
    ) -> Verdict:
        cfg = self.config
        dtc = Dtc.parse("P0071")
        if (
            engine_off_s is None
            or manifold_temperature_k is None
            or engine_off_s < cfg.soak_s
            or not in_range
        ):
            return Verdict("cold_soak", CheckStatus.NOT_RUN, dtc)
        difference = temperature_k - manifold_temperature_k
        if abs(difference) > cfg.soak_agreement_k:
            detail = f"{difference:+.1f} K from the manifold after {engine_off_s / 3600:.1f} h off"
            return Verdict("cold_soak", CheckStatus.FAILED, dtc, detail)
        return Verdict("cold_soak", CheckStatus.PASSED, dtc)
