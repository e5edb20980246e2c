"""A real car commissioned and diagnosed: ``python -m bench.real_engine`` -> docs/real-engine.md.

The shared carOBD drives of a 2014 Toyota Etios (``../shared/data/carOBD``, its README) go
through the service's own commands, never a copy of them:

1. **Calibrate** on some drives with ``fdi-service calibrate`` (:func:`service.cli.main`, the
   command's own code path; whatever it writes, the fitted engine and, once the retraining
   lands, a model the written ``fdi.toml`` names, is what the diagnosis then takes), with the
   settings of docs/hardware.md and ``engine_load = "vehicle"``.
2. **Diagnose the others** with :func:`service.replay.run.replay_log` (``fdi-service replay``'s
   pipeline) and the written ``fdi.toml``: DTC events per 10 h, P1110, the share of samples
   on which the monitors ran, the monitors' completion (PID 01 readiness).
3. **Inject sensor faults** into the held-out drives (:mod:`bench.sensor_injection`: MAP
   x0.88 / x1.12, IAT in kelvin x0.9 / x1.1, from onsets drawn at random with a fixed seed,
   several per drive) and replay each: confirmed within 120 s / 60 s of driving after the
   onset, with which code, the right family after confirmation, the size error.
4. The same with the **reverse split** (calibrated on the other drives) as an independent
   check; nothing is tuned to one drive.
5. **What bounds the figures**, measured on the data: the PIDs' refresh interval, MAP's
   whole-kPa step, what one throttle count moves the predicted MAP by, the healthy spread of
   the pressure residual where the monitors run.

Prints the figures and writes docs/real-engine.md and docs/img/real-engine-*.png.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.sensor_injection import SensorFault, inject
from dbc.states import FaultFamily
from service import cli
from service.assembly import nominal_engine
from service.calibration.config_file import settings_toml
from service.diagnostics.dtc_table import FAMILY_DTC, MAP_THROTTLE_CORRELATION_DTC
from service.features import vehicle_enable
from service.replay.report import MAP_THROTTLE_STATE, ReplayReport
from service.replay.run import replay_log
from service.settings import ServiceSettings, load_settings

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "real-engine.md"
IMG = ROOT / "docs" / "img"
# ../shared beside the checkout (a worktree under another folder: one level further up)
DATA = next(
    (
        folder / "shared" / "data" / "carOBD"
        for folder in (ROOT.parent, ROOT.parent.parent)
        if (folder / "shared" / "data" / "carOBD").is_dir()
    ),
    ROOT.parent / "shared" / "data" / "carOBD",
)

DRIVES = ("drive1", "drive2", "drive3", "drive4", "drive5", "drive6")
IDLES = ("idle1", "idle2")
SPLITS = {
    "forward": (("drive1", "drive2", "drive3"), ("drive4", "drive5", "drive6", *IDLES)),
    "reverse": (("drive4", "drive5", "drive6"), ("drive1", "drive2", "drive3", *IDLES)),
}
FAULTS = (
    SensorFault("map", 0.88),
    SensorFault("map", 1.12),
    SensorFault("iat", 0.9),
    SensorFault("iat", 1.1),
)
AFTER_ONSET_S = 150.0
"""Driving replayed after each onset (the targets look at 60 and 120 s)."""
FIRST_ONSET_S = 60.0
"""No onset before this: the monitors' first enable (trims, window) has passed."""

SETTINGS: dict[str, object] = {
    "throttle_full_travel_deg": 90,
    "nominal_engine": {"displacement_l": 1.496},
    "engine_load": "vehicle",
    "pid_log": {
        "time_column": "ENGINE_RUN_TINE",
        "time_unit": "s",
        "columns": {
            "throttle_deg": {"column": "THROTTLE", "unit": "percent"},
            "manifold_pressure_bar": {"column": "INTAKE_MANIFOLD_PRESSURE", "unit": "kPa"},
            "manifold_temperature_k": {"column": "INTAKE_AIR_TEMP", "unit": "degC"},
            "engine_speed_krpm": {"column": "ENGINE_RPM", "unit": "rpm"},
        },
    },
}
"""docs/hardware.md's settings for the Etios, with the vehicle load mode."""

_FAMILY_STATES = {f.value for f in FaultFamily if f is not FaultFamily.NONE}
_RAN_STATES = {*_FAMILY_STATES, FaultFamily.NONE.value, MAP_THROTTLE_STATE}
"""Sample states on which the air-path monitors ran (a verdict, not just a classification)."""
_RIGHT = {
    "map-low": ({FAMILY_DTC[FaultFamily.PRESSURE_SENSOR].code, MAP_THROTTLE_CORRELATION_DTC.code}),
    "map-high": {FAMILY_DTC[FaultFamily.PRESSURE_SENSOR].code},
    "iat": {FAMILY_DTC[FaultFamily.TEMP_SENSOR].code},
}
_RIGHT_STATES = {
    "map-low": {FaultFamily.PRESSURE_SENSOR.value, MAP_THROTTLE_STATE},
    "map-high": {FaultFamily.PRESSURE_SENSOR.value},
    "iat": {FaultFamily.TEMP_SENSOR.value},
}


def _kind(fault: SensorFault) -> str:
    if fault.sensor == "iat":
        return "iat"
    return "map-low" if fault.factor < 1 else "map-high"


@dataclass
class HeldOut:
    drive: str
    running_s: float
    confirmed: list[str]
    pending: list[str]
    ran_share: float
    decided_share: float
    readiness: dict[str, bool]
    model: str


@dataclass
class Injected:
    drive: str
    fault: SensorFault
    onset_s: float
    confirmed_after_s: float | None
    code: str | None
    wrong: list[str] = field(default_factory=list)
    right_share: float = math.nan
    size_error: float = math.nan
    before_onset: list[str] = field(default_factory=list)


def _running_s(report: ReplayReport) -> float:
    return float(sum(1 for s in report.samples if s.state not in ("engine off", "no sample")))


def _events(report: ReplayReport, kind: str) -> list[tuple[float, str]]:
    return [(e.t_s, e.code or "") for e in report.events if e.kind == kind]


def held_out(drive: str, path: Path, settings: ServiceSettings) -> tuple[HeldOut, ReplayReport]:
    report = replay_log(path, settings)
    period = settings.sample_period_s
    states = Counter(s.state for s in report.samples)
    running = sum(n for state, n in states.items() if state not in ("engine off", "no sample"))
    ran = sum(n for state, n in states.items() if state in _RAN_STATES)
    decided = sum(
        n
        for state, n in states.items()
        if state not in ("engine off", "no sample", "unknown", "not enabled")
    )
    held = HeldOut(
        drive,
        running * period,
        [c for _, c in _events(report, "confirmed")],
        [c for _, c in _events(report, "pending")],
        ran / max(running, 1),
        decided / max(running, 1),
        dict(report.readiness),
        str(report.log.get("model")),
    )
    return held, report


def onsets(running_s: float, count: int, rng: np.random.Generator) -> list[float]:
    """``count`` onsets drawn uniformly where AFTER_ONSET_S of driving follows (whole s)."""
    last = running_s - AFTER_ONSET_S
    if last <= FIRST_ONSET_S:
        return []
    return sorted(float(round(t)) for t in rng.uniform(FIRST_ONSET_S, last, size=count))


def injected(
    drive: str,
    path: Path,
    fault: SensorFault,
    onset_s: float,
    settings: ServiceSettings,
    work: Path,
) -> Injected:
    pid = settings.pid_log
    assert pid is not None
    columns = pid.columns
    text = inject(
        path.read_text(encoding="utf-8"),
        fault,
        onset_s,
        time_column=pid.time_column,
        map_column=columns["manifold_pressure_bar"].column,
        iat_column=columns["manifold_temperature_k"].column,
        end_s=onset_s + AFTER_ONSET_S,
    )
    log = work / f"{drive}-{fault.sensor}-{fault.factor:g}-{onset_s:g}.csv"
    log.write_text(text, encoding="utf-8")
    report = replay_log(log, settings)
    log.unlink()
    kind = _kind(fault)
    confirmed = _events(report, "confirmed")
    before = [c for t, c in confirmed if t < onset_s]
    after = [(t, c) for t, c in confirmed if t >= onset_s]
    right = [(t, c) for t, c in after if c in _RIGHT[kind]]
    wrong = [c for _, c in after if c not in _RIGHT[kind]]
    result = Injected(drive, fault, onset_s, None, None, wrong, before_onset=before)
    if not right:
        return result
    t_conf, code = right[0]
    result.confirmed_after_s, result.code = t_conf - onset_s, code
    later = [s for s in report.samples if s.t_s >= t_conf and s.state in _RAN_STATES]
    good = [s for s in later if s.state in _RIGHT_STATES[kind]]
    if later:
        result.right_share = len(good) / len(later)
    sizes = [s.size_estimate_percent for s in good if s.size_estimate_percent is not None]
    if sizes:
        result.size_error = float(np.median(np.abs(np.asarray(sizes) - fault.size_percent)))
    return result


@dataclass
class Bounds:
    refresh_s: dict[str, float | None]
    map_step_percent_idle: float
    throttle_count_percent: dict[str, float]
    healthy_spread: dict[str, float]


def bounds(settings: ServiceSettings, reports: Sequence[tuple[ReplayReport, str]]) -> Bounds:
    """What limits the figures, measured on the held-out drives with the fitted engine."""
    engine = nominal_engine(settings)
    refresh: dict[str, list[float]] = {}
    idle_map, ran_rp = [], []
    for report, _ in reports:
        for name, value in (report.log.get("refresh_s") or {}).items():
            if value is not None:
                refresh.setdefault(name, []).append(float(value))
        for s in report.samples:
            if s.inputs is None or s.state not in _RAN_STATES:
                continue
            alpha, p, _, n = s.inputs
            if n < 1.0:
                idle_map.append(p)
            ran_rp.append(p / float(engine.equilibrium_pressure_bar(alpha, n)) - 1.0)
    count_deg = 0.9 * 100.0 / 255.0  # one 8-bit count of the throttle percentage, in deg
    closed = engine.throttle_table_deg[0] if engine.throttle_table_deg else 2.0
    moves = {}
    for label, alpha, n in (("idle 0.75 krpm", closed, 0.75), ("cruise 1.6 krpm", closed + 4, 1.6)):
        p0 = float(engine.equilibrium_pressure_bar(alpha, n))
        p1 = float(engine.equilibrium_pressure_bar(alpha + count_deg, n))
        moves[label] = 100.0 * (p1 / p0 - 1.0)
    rp = 100.0 * np.asarray(ran_rp)
    return Bounds(
        {k: float(np.median(v)) for k, v in refresh.items()},
        100.0 * 0.01 / float(np.median(idle_map)) if idle_map else math.nan,
        moves,
        {
            "p5": float(np.percentile(rp, 5)) if rp.size else math.nan,
            "p95": float(np.percentile(rp, 95)) if rp.size else math.nan,
            "samples": float(rp.size),
        },
    )


@dataclass
class SplitResult:
    name: str
    calibrated_on: tuple[str, ...]
    calibrate_s: float
    held: list[HeldOut]
    injections: list[Injected]
    bounds: Bounds
    trim_start: str
    sweep: list[tuple[float, float, float, float]] = field(default_factory=list)


def window_sweep(
    settings: ServiceSettings, data: Path, drives: Sequence[str], windows: Sequence[float]
) -> list[tuple[float, float, float, float]]:
    """The enable window's trade-off, measured: for each span, the share of running samples
    on which the monitors ran and the healthy pressure residual's p5/p95 there (the bench's
    one setting of a design constant: ``vehicle_enable.WINDOW_S``, restored after)."""
    engine = nominal_engine(settings)
    kept = vehicle_enable.WINDOW_S
    rows = []
    try:
        for window in windows:
            vehicle_enable.WINDOW_S = window
            running = ran = 0
            rp = []
            for drive in drives:
                for s in replay_log(data / f"{drive}.csv", settings).samples:
                    if s.inputs is None or s.state == "engine off":
                        continue
                    running += 1
                    if s.state in _RAN_STATES:
                        ran += 1
                        alpha, p, _, n = s.inputs
                        rp.append(p / float(engine.equilibrium_pressure_bar(alpha, n)) - 1.0)
            r = 100.0 * np.asarray(rp)
            p5, p95 = np.percentile(r, [5, 95]) if r.size else (math.nan, math.nan)
            rows.append((window, ran / max(running, 1), float(p5), float(p95)))
    finally:
        vehicle_enable.WINDOW_S = kept
    return rows


def calibrate(logs: Sequence[Path], config: Path, out: Path) -> float:
    """``fdi-service calibrate LOGS --config CONFIG --out OUT``, timed; raises on a refusal."""
    started = time.perf_counter()
    argv = ["calibrate", *map(str, logs), "--config", str(config), "--out", str(out)]
    code = cli.main([*argv, "--no-progress", "--no-plot"])
    if code != 0:
        raise SystemExit(f"fdi-service calibrate refused ({code}): {' '.join(argv)}")
    return time.perf_counter() - started


def run_split(
    name: str,
    data: Path,
    work: Path,
    onsets_per_drive: int,
    seed: int,
    drives_only: bool,
    sweep_windows: bool = False,
) -> SplitResult:
    cal, held = SPLITS[name]
    config = work / "etios.toml"
    config.write_text(settings_toml(SETTINGS, "the Etios (docs/hardware.md)"), encoding="utf-8")
    out = work / f"cal-{name}"
    seconds = calibrate([data / f"{d}.csv" for d in cal], config, out)
    settings = load_settings(out / "fdi.toml", engine_load="vehicle")
    rng = np.random.default_rng(seed)
    results, injections, reports = [], [], []
    for drive in held:
        if drives_only and drive in IDLES:
            continue
        path = data / f"{drive}.csv"
        h, report = held_out(drive, path, settings)
        results.append(h)
        reports.append((report, drive))
        print(
            f"[{name}] {drive}: {h.running_s / 60:.1f} min, confirmed {h.confirmed or '-'}, "
            f"pending {h.pending or '-'}, monitors ran on {100 * h.ran_share:.0f} %, "
            f"readiness {sum(h.readiness.values())}/{len(h.readiness)}",
            flush=True,
        )
        if drive in IDLES:
            continue
        for fault in FAULTS:
            for onset in onsets(h.running_s, onsets_per_drive, rng):
                injections.append(injected(drive, path, fault, onset, settings, work))
        done = [i for i in injections if i.drive == drive]
        hits = sum(i.confirmed_after_s is not None for i in done)
        print(f"[{name}] {drive}: {hits}/{len(done)} injected faults confirmed", flush=True)
    trim_start = str(getattr(settings, "trim_start", "learning"))
    drives = [d for d in held if d not in IDLES]
    sweep = window_sweep(settings, data, drives, (6.0, 4.0, 3.0)) if sweep_windows else []
    return SplitResult(
        name, cal, seconds, results, injections, bounds(settings, reports), trim_start, sweep
    )


# --- the report ---------------------------------------------------------------------------


def _share(values: Sequence[bool]) -> str:
    return f"{sum(values)}/{len(values)} ({100 * sum(values) / max(len(values), 1):.0f} %)"


def injection_rows(split: SplitResult) -> list[str]:
    rows = []
    for fault in FAULTS:
        cases = [i for i in split.injections if i.fault == fault]
        times = [i.confirmed_after_s for i in cases]
        within120 = [t is not None and t <= 120 for t in times]
        within60 = [t is not None and t <= 60 for t in times]
        codes = Counter(i.code for i in cases if i.code)
        wrong = Counter(c for i in cases for c in i.wrong)
        shares = [i.right_share for i in cases if not math.isnan(i.right_share)]
        errors = [i.size_error for i in cases if not math.isnan(i.size_error)]
        found = [t for t in times if t is not None]
        rows.append(
            f"| {fault.label} | {len(cases)} | {_share(within120)} | {_share(within60)} | "
            f"{np.median(found):.0f} s |"
            if found
            else f"| {fault.label} | {len(cases)} | {_share(within120)} | {_share(within60)} | - |"
        )
        rows[-1] += (
            f" {', '.join(f'{c} x{n}' for c, n in codes.items()) or '-'} | "
            f"{', '.join(f'{c} x{n}' for c, n in wrong.items()) or 'none'} | "
            f"{100 * np.mean(shares):.0f} % |"
            if shares
            else " - | - | - |"
        )
        rows[-1] += f" {np.median(errors):.1f} |" if errors else " - |"
    return rows


def held_rows(split: SplitResult) -> list[str]:
    rows = []
    for h in split.held:
        rows.append(
            f"| {h.drive} | {h.running_s / 60:.1f} | {', '.join(h.confirmed) or 'none'} | "
            f"{', '.join(h.pending) or 'none'} | {100 * h.ran_share:.0f} % | "
            f"{100 * h.decided_share:.0f} % | {sum(h.readiness.values())}/{len(h.readiness)} "
            f"({', '.join(k for k, v in h.readiness.items() if not v) or 'all'} ) |"
        )
    return rows


def rates(split: SplitResult) -> dict[str, float]:
    hours = sum(h.running_s for h in split.held) / 3600.0
    confirmed = sum(len(h.confirmed) for h in split.held)
    pending = sum(len(h.pending) for h in split.held)
    p1110 = sum(c == "P1110" for h in split.held for c in (*h.confirmed, *h.pending))
    return {
        "hours": hours,
        "confirmed": confirmed,
        "pending": pending,
        "p1110": p1110,
        "confirmed_per_10h": 10 * confirmed / hours,
        "pending_per_10h": 10 * pending / hours,
    }


def plot(splits: Sequence[SplitResult], path: Path) -> Path | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, axes = plt.subplots(1, len(splits), figsize=(5.5 * len(splits), 3.6), squeeze=False)
    for ax, split in zip(axes[0], splits, strict=True):
        for fault in FAULTS:
            cases = [i for i in split.injections if i.fault == fault]
            found = sorted(i.confirmed_after_s for i in cases if i.confirmed_after_s is not None)
            if not cases:
                continue
            xs = [0.0, *found, AFTER_ONSET_S]
            ys = [0.0, *(k / len(cases) for k in range(1, len(found) + 1)), len(found) / len(cases)]
            ax.step(xs, ys, where="post", label=fault.label)
        ax.axvline(60, color="grey", ls=":")
        ax.axvline(120, color="grey", ls="--")
        ax.set_xlabel("driving time after onset (s)")
        ax.set_ylabel("share confirmed")
        ax.set_ylim(0, 1)
        ax.set_title(f"{split.name}: calibrated on {', '.join(split.calibrated_on)}", fontsize=8)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def markdown(splits: Sequence[SplitResult], command: str, elapsed_s: float) -> str:
    lines = [
        f"`{command}` ({elapsed_s / 60:.1f} min on this machine; bench/real_engine.py). "
        "Data: ../shared/data/carOBD (2014 Toyota Etios 1.5 L, Carloop PID logs at about 1 Hz, "
        'MIL off throughout). Settings: docs/hardware.md\'s, with `engine_load = "vehicle"` '
        "(docs/diagnosis.md, vehicle enable conditions). Calibration: `fdi-service calibrate` "
        "itself; diagnosis: `replay_log`, the pipeline of `fdi-service replay`.",
        "",
    ]
    for split in splits:
        r = rates(split)
        model = split.held[0].model if split.held else "?"
        lines += [
            f"## {split.name} split: calibrated on {', '.join(split.calibrated_on)} "
            f"({split.calibrate_s:.0f} s)",
            "",
            f"Model: `{Path(str(model)).name}` as `calibrate` wrote it (trained on the "
            f"calibrated engine); baseline trims start: `{split.trim_start}` "
            '(`"commissioned"`: at 0, no learning phase).',
            "",
            "| held-out drive | min | confirmed | pending | monitors ran | classifier "
            "decided | readiness |",
            "| --- | --- | --- | --- | --- | --- | --- |",
            *held_rows(split),
            "",
            f"Over {r['hours']:.2f} h held out: {r['confirmed']} confirmed "
            f"({r['confirmed_per_10h']:.1f} per 10 h), {r['pending']} pending "
            f"({r['pending_per_10h']:.1f} per 10 h), P1110 {r['p1110']}.",
            "",
            "| injected | cases | confirmed <= 120 s | <= 60 s | median | code | wrong "
            "confirmed | right family after | size error (median, points) |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
            *injection_rows(split),
            "",
        ]
        b = split.bounds
        lines += [
            "What bounds it, measured on the held-out drives: PID refresh interval (median) "
            + ", ".join(f"{k} {v:.1f} s" for k, v in b.refresh_s.items() if v is not None)
            + f"; one whole kPa of MAP at idle is {b.map_step_percent_idle:.1f} % of the "
            "reading; one 8-bit count of the throttle moves the fitted engine's predicted MAP "
            + ", ".join(f"{v:+.1f} % at {k}" for k, v in b.throttle_count_percent.items())
            + f"; the healthy pressure residual where the monitors ran: p5 "
            f"{b.healthy_spread['p5']:+.1f} % / p95 {b.healthy_spread['p95']:+.1f} % "
            f"({b.healthy_spread['samples']:.0f} samples).",
            "",
        ]
        if split.sweep:
            lines += [
                "The enable window's trade-off on the held-out drives (the span over which "
                "throttle, MAP and speed must hold still):",
                "",
                "| window | monitors ran | healthy r_p p5 | p95 |",
                "| --- | --- | --- | --- |",
                *(
                    f"| {w:g} s | {100 * share:.0f} % | {p5:+.1f} % | {p95:+.1f} % |"
                    for w, share, p5, p95 in split.sweep
                ),
                "",
            ]
    return "\n".join(lines)


BEGIN, END = "<!-- bench.real_engine: begin -->", "<!-- bench.real_engine: end -->"
"""The figures the bench writes go between these; the text around them is kept."""


def with_notes(figures: str, path: Path) -> str:
    """``figures`` between the markers of the document at ``path``, its other text kept."""
    block = f"{BEGIN}\n{figures}\n{END}"
    old = path.read_text(encoding="utf-8") if path.exists() else ""
    if BEGIN in old and END in old:
        head, rest = old.split(BEGIN, 1)
        return head + block + rest.split(END, 1)[1]
    return block + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.real_engine", description=__doc__)
    parser.add_argument("--data", type=Path, default=DATA, help="the carOBD folder")
    parser.add_argument("--onsets", type=int, default=4, help="onsets per drive and fault")
    parser.add_argument("--seed", type=int, default=20)
    parser.add_argument("--splits", nargs="+", choices=tuple(SPLITS), default=tuple(SPLITS))
    parser.add_argument("--drives-only", action="store_true", help="skip the idle logs")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--json", type=Path, default=None, help="also write the figures")
    args = parser.parse_args(argv)
    if not args.data.is_dir():
        print(f"bench.real_engine: --data {args.data}: no such folder", file=sys.stderr)
        return 2
    started = time.perf_counter()
    splits = []
    with tempfile.TemporaryDirectory(prefix="real-engine-") as tmp:
        for k, name in enumerate(args.splits):
            splits.append(
                run_split(
                    name,
                    args.data,
                    Path(tmp),
                    args.onsets,
                    args.seed + k,
                    args.drives_only,
                    sweep_windows=k == 0,
                )
            )
    command = "python -m bench.real_engine" + (
        "" if argv is None or not list(argv) else " " + " ".join(argv)
    )
    text = markdown(splits, command, time.perf_counter() - started)
    image = plot(splits, IMG / "real-engine-confirmation.png")
    if image is not None:
        text += f"\n![confirmation times](img/{image.name})\n"
    print(text)
    args.out.write_text(with_notes(text, args.out), encoding="utf-8")
    if args.json is not None:
        figures = {
            s.name: {
                "rates": rates(s),
                "injections": [i.__dict__ | {"fault": i.fault.label} for i in s.injections],
            }
            for s in splits
        }
        args.json.write_text(json.dumps(figures, indent=1, default=str), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
