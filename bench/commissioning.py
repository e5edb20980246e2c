"""Commissioning in simulation: ``python -m bench.commissioning`` writes
docs/commissioning-bench.md.

An engine unlike the nominal one (:data:`ENGINE`: 1.6 L, throttle flow +20 %, volumetric
efficiency -8 %, EGR 12 % of the inflow instead of 1/6) is driven for 10 minutes of healthy
driving, logged as ``engine-sim run --log`` writes it (a BLF CAN log, 2 % noise), and that
log is all ``fdi-service calibrate`` is given (:func:`service.commands.calibrate.commission`,
the command's library function: the fit, the training on the calibrated engine, the config).
Then a reduced grid of ``bench.robustness`` (its cell functions: the same pipeline, scoring
and DTC memory) runs on that engine:

- **commissioned**: the written config (its nominal engine, model and
  ``trim_start = "commissioned"``), faults at 60 s and faults present at first start (t = 0);
- **uncalibrated**: the same engine with the default settings and the shipped model, the
  faults at 60 s (after the trims' learning phase) and from first start: the issue asks that
  it fail visibly, P1110 or unknown, never with a wrong DTC.

Each cell runs the fault (or none) for ``bench.robustness.FAULT_S`` after its onset. The
figures are printed and written to the report.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bench import robustness
from bench.robustness import Cell, Condition, fault_cases, grid_cells, init_models
from dbc.states import FaultFamily
from service.classifier.model_io import default_model_path
from service.commands.calibrate import commission
from service.settings import load_settings
from simulator.cli import main as engine_sim
from simulator.engines import write_engine_file
from simulator.params import DEFAULT_PARAMETERS, EngineParameters

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "commissioning-bench.md"

ENGINE = DEFAULT_PARAMETERS.model_copy(
    update={
        "displacement_l": 1.6,
        "throttle_flow_coefficient": DEFAULT_PARAMETERS.throttle_flow_coefficient * 1.2,
        "port_flow_slope": DEFAULT_PARAMETERS.port_flow_slope * 0.92,
        "egr_share_of_inflow": 0.12,
    }
)
"""The engine to commission: 1.6 L, throttle flow +20 %, volumetric efficiency -8 %, EGR 12 %."""

IDLE_S, IDLE_MODE = 150.0, "12"
DRIVE_S = 450.0
LOG_MODE = "pid:random:1.8:4.2:12:5"
LOG_LOAD = "random:0.8:1.2:25:5"
"""The healthy driving, 10 minutes in two logs: 150 s of idle (throttle 12 deg, 0.9 krpm),
then 450 s of PID speed control to random speeds 1.8-4.2 krpm held 12 s with a random load
0.8-1.2 held 25 s (the grid's conditions' throttle and speed)."""


def grid(engine: EngineParameters, quick: bool) -> list[Condition]:
    """A reduced bench.robustness grid on ``engine``."""
    cells = [
        Condition("throttle 24 deg", "throttle", "24", params=engine),
        Condition("PID sine 2.0-3.8 krpm, 30 s", "pid", "pid:sine:2.0:3.8:30", params=engine),
    ]
    if quick:
        return cells
    return cells + [
        Condition("throttle 32 deg", "throttle", "32", params=engine),
        Condition(
            "random throttle steps 20-40 deg every 7 s", "steps", "random:20:40:7:11", params=engine
        ),  # fmt: skip
        Condition(
            "PID 2.9 krpm, load saw 0.8-1.2, 30 s",
            "load",
            "pid:2.9",
            "saw:0.8:1.2:30",
            params=engine,
        ),  # fmt: skip
    ]


def log_drive(engine: EngineParameters, folder: Path) -> list[Path]:
    """10 minutes of healthy driving of ``engine`` as ``engine-sim run --log`` writes it."""
    engine_file = folder / "engine-under-test.json"
    write_engine_file(engine, engine_file)
    logs = []
    for name, seconds, mode, load in (
        ("idle", IDLE_S, IDLE_MODE, None),
        ("drive", DRIVE_S, LOG_MODE, LOG_LOAD),
    ):
        log = folder / f"{name}.blf"
        argv = ["run", "-i", "virtual", "--speed", "max", "--duration", f"{seconds:g}"]
        argv += ["--noise", "0.02", "--engine", str(engine_file), "--seed", "7"]
        argv += ["--mode", mode, "--log", str(log)] + ([] if load is None else ["--load", load])
        if engine_sim(argv) != 0:
            raise RuntimeError(f"engine-sim {' '.join(argv)} failed")
        logs.append(log)
    return logs


def _pct(x: float) -> str:
    return f"{100.0 * x:.0f} %"


def summarise(name: str, cells: Sequence[Cell]) -> list[str]:
    """The issue's figures for a set of cells (one configuration)."""
    faulty = [c for c in cells if c.family != FaultFamily.NONE.value]
    none = [c for c in cells if c.family == FaultFamily.NONE.value]
    confirmed = [c for c in faulty if c.confirmed_after_s is not None]
    within = [c for c in confirmed if c.confirmed_after_s is not None and c.confirmed_after_s <= 10]
    large = [c for c in faulty if c.large]
    large_ok = [c for c in large if c.confirmed_after_s is not None]
    wrong = [c for c in faulty if c.wrong_dtcs and set(c.wrong_dtcs) != {"P1110"}]
    p1110 = [c for c in cells if "P1110" in c.wrong_dtcs]
    families = [c.right_family for c in confirmed if c.right_family is not None]
    errors = np.array([e for c in confirmed for e in c.size_errors])
    hours = sum(c.fault_free_s for c in none) / 3600.0
    pending = sum(c.pending for c in none)
    false_confirmed = sum(c.confirmed for c in none)
    return [
        f"| {name} | {len(confirmed)}/{len(faulty)} | {len(large_ok)}/{len(large)} | "
        f"{len(within)}/{len(faulty)} | "
        + (f"{_pct(float(np.mean(families)))}" if families else "-")
        + " | "
        + (f"{np.median(errors):.1f} / {np.percentile(errors, 95):.1f}" if len(errors) else "-")
        + f" | {len(wrong)} | {len(p1110)} | {pending} / {false_confirmed} in {hours:.2f} h |"
    ]


def misses(cells: Sequence[Cell]) -> list[str]:
    out = []
    for c in cells:
        if c.family == FaultFamily.NONE.value:
            if c.pending or c.confirmed:
                out.append(
                    f"- {c.condition}, no fault: {c.pending} pending, {c.confirmed} confirmed"
                )
            continue
        if c.confirmed_after_s is None or c.wrong_dtcs:
            what = "not confirmed" if c.confirmed_after_s is None else (
                f"confirmed after {c.confirmed_after_s:.1f} s")  # fmt: skip
            wrong = f", other DTCs {', '.join(c.wrong_dtcs)}" if c.wrong_dtcs else ""
            out.append(f"- {c.condition}, {c.case}: {what}{wrong}")
    return out


HEADER = (
    "| configuration | confirmed (right DTC) | of them large | within 10 s | right family "
    "after | size error median / p95 [points] | wrong DTC | P1110 | fault-free pending / "
    "confirmed |",
    "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.commissioning", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="2 conditions, printed only")
    parser.add_argument("--training-sets", type=int, default=None, metavar="N")
    parser.add_argument("--out", type=Path, default=None, help=f"report (default {OUT})")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    cases = fault_cases()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        logs = log_drive(ENGINE, folder)
        logged = time.perf_counter()
        config = folder / "commissioned"
        settings = load_settings(None, state_dir=folder)
        done = commission(
            logs, settings, config, plot=False, training_sets=args.training_sets, progress=True
        )
        commissioned_s = time.perf_counter() - logged
        fitted = load_settings(done.settings_file, state_dir=folder)
        assert done.model_file is not None
        conditions = grid(ENGINE, args.quick)
        total = 4 * len(conditions) * len(cases)
        results: dict[str, list[Cell]] = {}
        with tqdm(total=total, desc="grid", unit="engine") as bar:
            init_models(str(default_model_path("raw")), str(done.model_file))
            config_name = ("residual-adaptive",)
            results["commissioned, fault at 60 s"] = grid_cells(
                conditions, cases, config_name, progress=bar.update, settings=fitted
            )
            results["commissioned, fault from first start"] = grid_cells(
                conditions, cases, config_name, progress=bar.update, settings=fitted, onset_s=0.0
            )
            init_models(str(default_model_path("raw")), str(default_model_path("residual")))
            results["uncalibrated (shipped model, learning phase), fault at 60 s"] = grid_cells(
                conditions, cases, config_name, progress=bar.update
            )
            results["uncalibrated, fault from first start"] = grid_cells(
                conditions, cases, config_name, progress=bar.update, onset_s=0.0
            )
        report = done.report
    lines = [
        "# Commissioning in simulation (`python -m bench.commissioning`)",
        "",
        "Written by `python -m bench.commissioning"
        + (" --quick" if args.quick else "")
        + "`"
        + (f" `--training-sets {args.training_sets}`" if args.training_sets else "")
        + f" in {time.perf_counter() - started:.0f} s on {os.cpu_count()} cores shared with "
        "other work; the method is in the module's docstring and docs/commissioning.md.",
        "",
        "The engine: 1.6 L, throttle flow +20 %, volumetric efficiency -8 % (port-flow slope "
        "x 0.92), EGR 12 % of the inflow (nominal: 1.275 L, 1/6). Its 10 minutes of healthy "
        f"driving, logged by `engine-sim run --noise 0.02 --log`: {IDLE_S:g} s at `--mode "
        f"{IDLE_MODE}` (idle), {DRIVE_S:g} s at `--mode {LOG_MODE} --load {LOG_LOAD}`.",
        "",
        f"Calibration and training: {commissioned_s:.0f} s; fit on {report.fit['samples']} "
        f"quasi-steady samples, pressure residual p5 {report.fit['pressure']['p5_percent']:+.1f}"
        f" % / p95 {report.fit['pressure']['p95_percent']:+.1f} %; training "
        + (
            f"{done.training['runs']} runs, {done.training['training_rows']} rows"
            if done.training
            else "none"
        )
        + ".",
        "",
        f"Grid: {len(conditions)} conditions ({', '.join(c.name for c in conditions)}) x "
        f"{len(cases)} fault cases (every Table 1 state and the sizes between, and none), "
        f"each {robustness.FAULT_S:g} s after the onset, the service's configuration "
        "(residual front end, trims, adaptive network).",
        "",
        *HEADER,
    ]
    for name, cells in results.items():
        lines += summarise(name, cells)
    for name, cells in results.items():
        lines += ["", f"### Misses and wrong DTCs: {name}", ""]
        lines += misses(cells) or ["- none"]
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.quick:
        (args.out or OUT).write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
