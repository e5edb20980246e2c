"""``fdi-service calibrate LOG... --out DIR``: fit the nominal engine to healthy drives.

Thin: reads the drives (:mod:`service.calibration.samples`), fits (:mod:`.fit`), reports and
refuses (:mod:`.report`), and writes ``DIR/fdi.toml`` (the settings given, with the fitted
``nominal_engine``), ``DIR/calibration.json`` and ``DIR/calibration.png``, each atomically and
only once every check has passed (docs/commissioning.md).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from infra.atomic_file import write_bytes_atomically, write_text_atomically
from service.assembly import nominal_engine
from service.calibration.config_file import fitted_nominal_engine, settings_toml
from service.calibration.fit import fit_engine
from service.calibration.plot import plot_calibration
from service.calibration.report import CalibrationRefused, build_report, check_input
from service.calibration.samples import read_drive, stacked
from service.commands.run import add_settings_arguments, settings_from_args
from service.replay.log_source import LogReadError
from service.replay.plot import PlotUnavailable
from service.replay.run import FORMATS
from service.settings import LIVE_ONLY_SETTINGS, SettingsError

__all__ = ["add_parser", "run"]

_SETTINGS = ("throttle_full_travel_deg", "nominal_engine", "sample_period_s", "pid_log")


def add_parser(sub: Any, summary: str) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = sub.add_parser(
        "calibrate",
        help=summary,
        description=(
            "Fit the nominal engine (throttle flow table over the throttle signal as logged, "
            "volumetric efficiency table over speed and pressure, ambient) to the quasi-"
            "steady samples of healthy drives, report the fit by operating region, and write "
            "a settings file for run/replay --config. Refuses (exit 2, nothing written) "
            "drives too short, covering too little or not looking healthy."
        ),
        epilog="example: fdi-service calibrate drive1.csv drive2.csv --config car.toml "
        "--out commissioned && fdi-service replay drive3.csv --config commissioned/fdi.toml",
    )
    parser.add_argument("logs", type=Path, nargs="+", metavar="LOG", help="healthy drives")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.add_argument("--format", choices=FORMATS, default="auto", dest="log_format")
    parser.add_argument("--no-plot", action="store_true", help="write no PNG")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_settings_arguments(parser, skip=LIVE_ONLY_SETTINGS)
    parser.set_defaults(func=run)
    return parser


def _given_settings(path: Path | None) -> dict[str, Any]:
    if path is None:
        return {}
    text = path.read_text(encoding="utf-8")
    data = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    section = data.get("fdi-service", data)
    return dict(section) if isinstance(section, dict) else {}


def run(args: argparse.Namespace) -> int:
    name = "fdi-service calibrate"
    try:
        settings = settings_from_args(args, state_dir=Path("."))
        base = nominal_engine(settings)
    except (SettingsError, ValueError) as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    started = time.perf_counter()
    progress = not args.no_progress and sys.stderr.isatty()
    drives = []
    try:
        for log in tqdm(args.logs, unit="log", desc="reading", disable=not progress):
            drives.append(read_drive(log, settings, log_format_name=args.log_format))
        steady_x, _ = stacked(drives)
        check_input(drives, steady_x)
        off = np.concatenate([d.x_raw[d.engine_off, 1] for d in drives])
        fit = fit_engine(base, steady_x, off)
        report = build_report(drives, fit, time.perf_counter() - started)
    except (LogReadError, SettingsError, CalibrationRefused) as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"{name}: the fit failed: {exc}", file=sys.stderr)
        return 2
    given = _given_settings(args.config)
    given["nominal_engine"] = fitted_nominal_engine(settings.nominal_engine, fit.engine)
    for key in _SETTINGS:
        value = getattr(settings, key)
        if key not in given and value is not None and key != "nominal_engine":
            given[key] = value if not hasattr(value, "model_dump") else value.model_dump()
    header = (
        f"written by fdi-service calibrate from {', '.join(str(p) for p in args.logs)}\n"
        f"pressure residual p5 {report.fit['pressure']['p5_percent']:+.1f} % / p95 "
        f"{report.fit['pressure']['p95_percent']:+.1f} % on {fit.samples} quasi-steady samples"
    )
    text = settings_toml(given, header)
    png = None
    if not args.no_plot:
        try:
            png = plot_calibration(report)
        except PlotUnavailable as exc:
            print(f"{name}: {exc}", file=sys.stderr)
            return 1
    try:
        args.out.mkdir(parents=True, exist_ok=True)
        write_text_atomically(
            args.out / "calibration.json", json.dumps(report.to_dict(), indent=1) + "\n"
        )
        if png is not None:
            write_bytes_atomically(args.out / "calibration.png", png)
        write_text_atomically(args.out / "fdi.toml", text)
    except OSError as exc:
        print(f"{name}: --out {args.out}: {exc}", file=sys.stderr)
        return 1
    s = report.fit["pressure"]
    print(
        f"calibrated on {fit.samples} quasi-steady samples of {len(drives)} drive(s) in "
        f"{report.fit['seconds']:.1f} s: pressure residual p5 {s['p5_percent']:+.1f} % / "
        f"median {s['median_percent']:+.1f} % / p95 {s['p95_percent']:+.1f} %"
    )
    for region, group in report.regions.items():
        g = group["pressure"]
        if g["samples"]:
            print(
                f"  {region:16s} {g['samples']:5d} samples  p5 {g['p5_percent']:+6.1f} %  "
                f"p95 {g['p95_percent']:+6.1f} %"
            )
    print(f"settings   {args.out / 'fdi.toml'}\nreport     {args.out / 'calibration.json'}")
    return 0
