"""``fdi-service calibrate LOG... --out DIR``: commission the service for an engine.

Thin: reads the drives (:mod:`service.calibration.samples`), fits (:mod:`.fit`), reports and
refuses (:mod:`.report`), trains the classifier on the calibrated engine in simulation
(:mod:`service.calibration.retraining`), and writes ``DIR/model.npz``, ``DIR/engine.json``,
``DIR/calibration.json``, ``DIR/calibration.png`` and ``DIR/fdi.toml`` (the settings given,
with the fitted ``nominal_engine``, the model and ``trim_start = "commissioned"``), each
atomically and only once every check has passed (docs/commissioning.md).
:func:`commission` is the command as a library function.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from infra.atomic_file import write_bytes_atomically, write_text_atomically
from service.assembly import nominal_engine
from service.calibration.config_file import fitted_nominal_engine, settings_toml
from service.calibration.fit import fit_engine
from service.calibration.plot import plot_calibration
from service.calibration.report import (
    CalibrationRefused,
    CalibrationReport,
    build_report,
    check_input,
)
from service.calibration.retraining import Retraining, retrain
from service.calibration.samples import read_drive, stacked
from service.calibration.training_set import simulated_engine
from service.classifier.model_io import save_model
from service.commands.run import add_settings_arguments, settings_from_args
from service.replay.log_source import LogReadError
from service.replay.plot import PlotUnavailable
from service.replay.run import FORMATS
from service.settings import LIVE_ONLY_SETTINGS, ServiceSettings, SettingsError
from simulator.engines import write_engine_file

__all__ = ["Commissioned", "CommissioningError", "add_parser", "commission", "run"]

MODEL_FILE = "model.npz"
"""The classifier trained for the calibrated engine, beside fdi.toml (which names it)."""
ENGINE_FILE = "engine.json"
"""The calibrated engine as an ``engine-sim run --engine`` file."""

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
    parser.add_argument(
        "--training-sets",
        type=int,
        metavar="N",
        help="train the classifier on N simulated operating sets of the calibrated engine "
        "(17 runs of 40 s each; default: all the drives' range gives, about 40), 0: no "
        "training (the config keeps the shipped model)",
    )
    parser.add_argument(
        "--training-seed", type=int, default=0, help="seed of the training data and k-means (0)"
    )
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


@dataclass
class Commissioned:
    """What a calibration wrote into ``--out`` (the library face of the command)."""

    report: CalibrationReport
    settings_file: Path
    model_file: Path | None
    training: dict[str, Any] | None


class CommissioningError(Exception):
    """A calibration that cannot be done; ``exit_code`` 2 (the input) or 1 (the output)."""

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def commission(
    logs: Sequence[Path],
    settings: ServiceSettings,
    out: Path,
    *,
    config: Path | None = None,
    log_format: str = "auto",
    plot: bool = True,
    training_sets: int | None = None,
    training_seed: int = 0,
    progress: bool = False,
) -> Commissioned:
    """Calibrate on the healthy ``logs`` (fit, report, checks), train the classifier for the
    calibrated engine unless ``training_sets`` is 0, and write ``out``: ``model.npz``,
    ``calibration.json``, ``calibration.png`` (``plot``), ``engine.json`` (the calibrated
    engine as an ``engine-sim run --engine`` file) and last ``fdi.toml`` (the settings of
    ``config`` with the fitted engine, the model and ``trim_start = "commissioned"``), each
    atomically, nothing before every check has passed. Raises :class:`CommissioningError`."""
    try:
        base = nominal_engine(settings)
    except ValueError as exc:
        raise CommissioningError(str(exc)) from None
    started = time.perf_counter()
    drives = []
    try:
        for log in tqdm(logs, unit="log", desc="reading", disable=not progress):
            drives.append(read_drive(log, settings, log_format_name=log_format))
        steady_x, _ = stacked(drives)
        check_input(drives, steady_x)
        off = np.concatenate([d.x_raw[d.engine_off, 1] for d in drives])
        fit = fit_engine(base, steady_x, off)
        report = build_report(drives, fit, time.perf_counter() - started)
    except (LogReadError, SettingsError, CalibrationRefused) as exc:
        raise CommissioningError(str(exc)) from None
    except ValueError as exc:
        raise CommissioningError(f"the fit failed: {exc}") from None
    given = _given_settings(config)
    given["nominal_engine"] = fitted_nominal_engine(settings.nominal_engine, fit.engine)
    for key in _SETTINGS:
        value = getattr(settings, key)
        if key not in given and value is not None and key != "nominal_engine":
            given[key] = value if not hasattr(value, "model_dump") else value.model_dump()
    given["trim_start"] = "commissioned"
    retrained = None
    if training_sets != 0:
        fitted = settings.model_copy(update={"nominal_engine": given["nominal_engine"]})
        try:
            retrained = _retrain(fitted, steady_x, report, training_sets, training_seed, progress)
        except ValueError as exc:
            raise CommissioningError(f"training on the calibrated engine failed: {exc}") from None
        given["model"] = MODEL_FILE
        report.training = retrained.info
    header = (
        f"written by fdi-service calibrate from {', '.join(str(p) for p in logs)}\n"
        f"pressure residual p5 {report.fit['pressure']['p5_percent']:+.1f} % / p95 "
        f"{report.fit['pressure']['p95_percent']:+.1f} % on {fit.samples} quasi-steady samples"
        + (
            f"\nclassifier {MODEL_FILE}: trained on {retrained.info['training_rows']} rows of the "
            "calibrated engine in simulation"
            if retrained is not None
            else ""
        )
    )
    text = settings_toml(given, header)
    png = None
    if plot:
        try:
            png = plot_calibration(report)
        except PlotUnavailable as exc:
            raise CommissioningError(str(exc), exit_code=1) from None
    report.fit["seconds"] = round(time.perf_counter() - started, 2)
    try:
        out.mkdir(parents=True, exist_ok=True)
        model_file = None
        if retrained is not None:
            model_file = save_model(retrained.classifier, out / MODEL_FILE)
        write_engine_file(simulated_engine(fit.engine), out / ENGINE_FILE)
        write_text_atomically(
            out / "calibration.json", json.dumps(report.to_dict(), indent=1) + "\n"
        )
        if png is not None:
            write_bytes_atomically(out / "calibration.png", png)
        write_text_atomically(out / "fdi.toml", text)
    except OSError as exc:
        raise CommissioningError(f"--out {out}: {exc}", exit_code=1) from None
    return Commissioned(
        report, out / "fdi.toml", model_file, None if retrained is None else retrained.info
    )


def _retrain(
    fitted: ServiceSettings,
    steady_x: np.ndarray,
    report: CalibrationReport,
    training_sets: int | None,
    seed: int,
    progress: bool,
) -> Retraining:
    bar = tqdm(unit="run", desc="training data", disable=not progress)

    def total(runs: int) -> None:
        bar.total = runs
        bar.refresh()

    try:
        return retrain(
            fitted,
            steady_x[:, 0],
            steady_x[:, 3],
            float(report.covered["closed_throttle_deg"]),
            max_sets=training_sets,
            seed=seed,
            progress=bar.update,
            on_spec=total,
        )
    finally:
        bar.close()


def run(args: argparse.Namespace) -> int:
    name = "fdi-service calibrate"
    try:
        settings = settings_from_args(args, state_dir=Path("."))
    except (SettingsError, ValueError) as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    if args.training_sets is not None and args.training_sets < 0:
        print(f"{name}: --training-sets {args.training_sets}: must be >= 0", file=sys.stderr)
        return 2
    try:
        done = commission(
            args.logs,
            settings,
            args.out,
            config=args.config,
            log_format=args.log_format,
            plot=not args.no_plot,
            training_sets=args.training_sets,
            training_seed=args.training_seed,
            progress=not args.no_progress and sys.stderr.isatty(),
        )
    except CommissioningError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return exc.exit_code
    report = done.report
    s = report.fit["pressure"]
    print(
        f"calibrated on {report.fit['samples']} quasi-steady samples of {len(report.drives)} "
        f"drive(s): pressure residual p5 {s['p5_percent']:+.1f} % / "
        f"median {s['median_percent']:+.1f} % / p95 {s['p95_percent']:+.1f} %"
    )
    for region, group in report.regions.items():
        g = group["pressure"]
        if g["samples"]:
            print(
                f"  {region:16s} {g['samples']:5d} samples  p5 {g['p5_percent']:+6.1f} %  "
                f"p95 {g['p95_percent']:+6.1f} %"
            )
    if done.training is not None:
        t = done.training
        print(
            f"trained on the calibrated engine: {t['runs']} simulated runs, {t['training_rows']} "
            "rows "
            f"(simulation {t['simulation_s']:.0f} s, training {t['training_s']:.0f} s)"
        )
    print(f"done in {report.fit['seconds']:.1f} s")
    print(f"settings   {done.settings_file}\nreport     {args.out / 'calibration.json'}")
    if done.model_file is not None:
        print(f"model      {done.model_file}")
    return 0
