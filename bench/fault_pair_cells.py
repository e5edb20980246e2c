"""Two faults at once, faults outside Table 1 and three at once (issue 21): cells of
``bench.robustness`` in a section of their own.

Each cell runs an engine as ``bench.robustness`` does (the batch simulator's frames, 2 %
noise, the service's sampler arithmetic, residual front end, trims, classifier, the
two-fault / unknown test of service/diagnostics/isolation.py and the DTC memory, through
``service.assembly.offline_recorder``), in the service's configuration (residual-adaptive),
healthy for ``ONSET_S`` and then with the cell's faults, all from the same onset:

- every pair of the four families, twice: leak 10 % / 15 %, EGR 50 % / 75 % closed, sensors
  x1.10 / x0.90 (the first variant) and x0.88 / x1.12 (the second);
- each fault outside Table 1: EGR stuck open (x2 flow), TPS offset +3 deg, TPS gain x1.1,
  speed sensor x1.1 and x0.9, air filter 15 % pressure drop;
- three at once: leak + EGR + pressure sensor, leak + pressure + temperature sensors.

The conditions: :func:`conditions` (every fifth throttle angle of the robustness grid, 20-40
deg, and all of its other conditions; ``--quick``: three), on the same engines (nominal,
aged, batch).

``python -m bench.fault_pair_cells`` runs only these cells and rewrites their section of
docs/robustness.md; ``--single-check`` runs the Table 1 faults and fault-free drives on the
same conditions with and without the two-fault test (what the issue asks to stay as it was).
"""

from __future__ import annotations

import argparse
import copy
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np

from bench import robustness as rb
from dbc.states import AnyFault, FaultFamily, UntrainedFamily, UntrainedFault
from service.assembly import offline_recorder
from service.bus.sampling import Sample
from service.diagnostics.dtc_table import FAMILY_DTC, UNIDENTIFIED_FAULT_DTC
from service.diagnostics.memory import DtcEventKind
from simulator.faults import Fault
from simulator.sweep import Sweep, add_options, sweep_from_options

SECTION = "## Two faults at once, faults outside Table 1, three at once (issue 21)"
WITHIN_S = 15.0
SIZE_POINTS = 3.0
UNKNOWN = str(UNIDENTIFIED_FAULT_DTC)
TABLE1 = {str(d) for d in FAMILY_DTC.values()}


@dataclass(frozen=True)
class MultiCase:
    """Faults at ``ONSET_S``; ``kind`` pair, untrained or triple."""

    label: str
    kind: str
    faults: tuple[AnyFault, ...]

    @property
    def families(self) -> tuple[FaultFamily, ...]:
        return tuple(f.family for f in self.faults if isinstance(f, Fault))

    def size_of(self, family: FaultFamily) -> float:
        return next(
            f.size_percent for f in self.faults if isinstance(f, Fault) and f.family is family
        )


_SIZES = {
    FaultFamily.LEAK: (0.10, 0.15),
    FaultFamily.EGR: (0.50, 0.75),
    FaultFamily.PRESSURE_SENSOR: (1.10, 0.88),
    FaultFamily.TEMP_SENSOR: (0.90, 1.12),
}


def cases(onset_s: float = rb.ONSET_S) -> list[MultiCase]:
    families = list(_SIZES)
    out = []
    for i, a in enumerate(families):
        for b in families[i + 1 :]:
            for v in range(2):
                fa = Fault(a, _SIZES[a][v], onset_s)
                fb = Fault(b, _SIZES[b][v], onset_s)
                label = f"{a.value} {fa.size_percent:+.0f} + {b.value} {fb.size_percent:+.0f}"
                out.append(MultiCase(label, "pair", (fa, fb)))
    untrained = [
        (UntrainedFamily.EGR_OPEN, 2.0),
        (UntrainedFamily.TPS_OFFSET, 3.0),
        (UntrainedFamily.TPS_GAIN, 1.1),
        (UntrainedFamily.SPEED_SENSOR, 1.1),
        (UntrainedFamily.SPEED_SENSOR, 0.9),
        (UntrainedFamily.AIR_FILTER, 0.15),
    ]
    for family, magnitude in untrained:
        fault = UntrainedFault(family, magnitude, onset_s)
        out.append(MultiCase(f"{family.value} {magnitude:g}", "untrained", (fault,)))
    leak, egr = Fault(FaultFamily.LEAK, 0.10, onset_s), Fault(FaultFamily.EGR, 0.5, onset_s)
    p_up = Fault(FaultFamily.PRESSURE_SENSOR, 1.1, onset_s)
    t_down = Fault(FaultFamily.TEMP_SENSOR, 0.9, onset_s)
    out.append(MultiCase("leak 10 + EGR 50 + pressure x1.1", "triple", (leak, egr, p_up)))
    out.append(MultiCase("leak 10 + pressure x1.1 + temp. x0.9", "triple", (leak, p_up, t_down)))
    return out


def conditions(quick: bool = False) -> list[rb.Condition]:
    grid = rb.conditions(quick)
    if quick:
        return grid
    return [c for c in grid if c.group != "throttle" or int(c.mode) % 5 == 0]


@dataclass
class MultiTrace:
    """One engine: DTC events and, per sample, the size each family's monitor was given."""

    end_s: np.ndarray
    events: list[tuple[float, str, str]] = field(default_factory=list)
    sizes: dict[str, np.ndarray] = field(default_factory=dict)
    no_fault: np.ndarray | None = None
    """Per sample: the verdict was no fault (classified, no family, not unidentified)."""


def engine_trace(
    job: tuple[Sequence[str], np.ndarray, np.ndarray, np.ndarray], isolation: bool = True
) -> MultiTrace:
    """One engine through the service's configuration (in a worker: models loaded)."""
    _, x, residuals, ends = job
    classifier = copy.deepcopy(rb._models().residual)
    recorder = offline_recorder(classifier, trims=True)
    if not isolation:
        recorder.diagnosis.isolation = None
    classifier.adapt = True
    classifier.reset()
    n = len(ends)
    trace = MultiTrace(ends, [], {f.value: np.full(n, np.nan) for f in FAMILY_DTC})
    trace.no_fault = np.zeros(n, dtype=bool)
    for i in range(n):
        sample = Sample(float(ends[i]) - rb.PERIOD_S, float(ends[i]), tuple(x[i]), ())
        period = recorder.classify(sample, residuals[i])
        assert period is not None
        for event in recorder.record(period):
            if event.kind in (DtcEventKind.PENDING, DtcEventKind.CONFIRMED):
                trace.events.append((float(ends[i]), event.kind.value, str(event.dtc)))
        verdict = period.verdict
        trace.no_fault[i] = verdict.family is FaultFamily.NONE
        for family in FAMILY_DTC:
            size = verdict.size_of(family)
            if size is not None:
                trace.sizes[family.value][i] = size
    return trace


def _without_isolation(job: tuple[Sequence[str], np.ndarray, np.ndarray, np.ndarray]) -> MultiTrace:
    return engine_trace(job, isolation=False)


def run(
    runs: Sequence[rb.EngineRun],
    duration_s: float,
    sweep: Sweep | None,
    progress: Callable[[int], object] | None = None,
    tasks: Sequence[Callable[..., MultiTrace]] = (engine_trace,),
) -> list[list[MultiTrace]]:
    """Per task, every run's trace (the frames simulated once for all tasks)."""
    out: list[list[MultiTrace]] = [[] for _ in tasks]
    for jobs in rb.engine_jobs(runs, duration_s, (rb.CONFIGS[-1],)):
        for traces, task in zip(out, tasks, strict=True):
            if sweep is None:
                traces += [task(j) for j in jobs]
            else:
                traces += list(sweep.map(task, jobs, chunksize=8))
        if progress is not None:
            progress(len(jobs))
    return out


@dataclass(frozen=True)
class MultiCell:
    condition: str
    group: str
    case: str
    kind: str
    all_confirmed_after_s: float | None  # pairs: both DTCs; untrained/triple: P1111
    other_confirmed: tuple[str, ...]  # confirmed DTCs of no fault present (pairs: any but the
    # two; untrained: Table 1 DTCs; triple: none counted)
    size_errors: tuple[float, ...] = ()  # pairs: |mean reported - true| per family
    any_confirmed: bool = False
    no_fault_share: float = 0.0  # share of samples 15 s after onset deciding no fault


def score(condition: rb.Condition, case: MultiCase, trace: MultiTrace, onset_s: float) -> MultiCell:
    confirmed: dict[str, float] = {}
    for t, kind, code in trace.events:
        if kind == "confirmed" and t > onset_s:
            confirmed.setdefault(code, t)
    if case.kind == "pair":
        wanted = [str(FAMILY_DTC[f]) for f in case.families]
        other = tuple(sorted(c for c in confirmed if c not in wanted))
    else:
        wanted = [UNKNOWN]
        other = (
            tuple(sorted(c for c in confirmed if c in TABLE1)) if case.kind == "untrained" else ()
        )
    at = (
        max((confirmed[c] for c in wanted), default=None)
        if all(c in confirmed for c in wanted)
        else None
    )
    errors: list[float] = []
    if case.kind == "pair" and at is not None:
        post = trace.end_s >= at
        for family in case.families:
            reported = trace.sizes[family.value][post]
            reported = reported[np.isfinite(reported)]
            if reported.size:
                errors.append(abs(float(reported.mean()) - case.size_of(family)))
            else:
                errors.append(float("inf"))
    late = trace.end_s >= onset_s + WITHIN_S
    assert trace.no_fault is not None
    return MultiCell(
        condition.name,
        condition.group,
        case.label,
        case.kind,
        None if at is None else at - onset_s,
        other,
        tuple(errors),
        bool(confirmed),
        float(trace.no_fault[late].mean()) if late.any() else 0.0,
    )


def multi_cells(
    grid: Sequence[rb.Condition],
    sweep: Sweep | None = None,
    progress: Callable[[int], object] | None = None,
) -> list[MultiCell]:
    all_cases = cases()
    cells = [
        (c, case, rb._run(c, case.faults, rb._seed(21, i, j)))
        for i, c in enumerate(grid)
        for j, case in enumerate(all_cases)
    ]
    (traces,) = run([r for _, _, r in cells], rb.ONSET_S + rb.FAULT_S, sweep, progress)
    return [score(c, case, t, rb.ONSET_S) for (c, case, _), t in zip(cells, traces, strict=True)]


def _share(n: int, total: int) -> str:
    return f"{n} / {total} ({100.0 * n / total:.1f} %)" if total else "none"


def report_lines(
    cells: Sequence[MultiCell], wall_s: float, quick: bool, every: int = 1
) -> list[str]:
    pairs = [c for c in cells if c.kind == "pair"]
    untrained = [c for c in cells if c.kind == "untrained"]
    triple = [c for c in cells if c.kind == "triple"]
    conditions_count = len({c.condition for c in cells})
    within = [
        c
        for c in pairs
        if c.all_confirmed_after_s is not None and c.all_confirmed_after_s <= WITHIN_S
    ]
    other = [c for c in pairs if c.other_confirmed]
    errors = [e for c in pairs for e in c.size_errors]
    sized = sum(1 for e in errors if e <= SIZE_POINTS)
    wrong = [c for c in untrained if c.other_confirmed]
    unknown = [
        c
        for c in untrained
        if c.all_confirmed_after_s is not None and c.all_confirmed_after_s <= WITHIN_S
    ]
    triple_any = [c for c in triple if c.any_confirmed]
    lines = [
        SECTION,
        "",
        "Generated by `python -m bench.fault_pair_cells"
        + (" --quick" if quick else "")
        + (f" --every {every}" if every > 1 else "")
        + f"` ({wall_s:.0f} s wall; {len(cells)} cells on {conditions_count} conditions: "
        + ", ".join(dict.fromkeys(c.condition for c in cells))
        + "). What it runs: the module docstring of `bench/fault_pair_cells.py`; the method:"
        " docs/diagnosis.md, two faults at once.",
        "",
        "| target | measured | verdict |",
        "| --- | --- | --- |",
        _row("pairs: both DTCs confirmed within 15 s in >= 90 % of cells", within, pairs, 0.9),
        _row("pairs: a DTC of neither fault confirmed in <= 2 % of cells", other, pairs, -0.02),
        f"| pairs: each size within 3 points (of the faults confirmed) | "
        f"{_share(sized, len(errors))} | {_met(bool(errors) and sized == len(errors))} |",
        _row(
            "untrained: a wrong Table 1 DTC confirmed in <= 5 % of cells", wrong, untrained, -0.05
        ),
        _row("untrained: P1111 confirmed within 15 s in >= 90 % of cells", unknown, untrained, 0.9),
        _row("three at once: some DTC confirmed (never only no fault)", triple_any, triple, 1.0),
        "",
        "By case (cells where the case's DTCs, both for a pair and P1111 otherwise, are "
        "confirmed within 15 s; cells confirming a DTC of no fault present; size errors' "
        "median / largest, points):",
        "",
        "| case | kind | within 15 s | other DTC confirmed | which | size error |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for label in dict.fromkeys(c.case for c in cells):
        xs = [c for c in cells if c.case == label]
        ok = sum(
            1
            for c in xs
            if c.all_confirmed_after_s is not None and c.all_confirmed_after_s <= WITHIN_S
        )
        bad = [c for c in xs if c.other_confirmed]
        codes = sorted({code for c in bad for code in c.other_confirmed})
        errs = [e for c in xs for e in c.size_errors if np.isfinite(e)]
        err = f"{np.median(errs):.1f} / {max(errs):.1f}" if errs else "-"
        if xs[0].kind == "triple":
            ok_text = (
                f"{sum(1 for c in xs if c.any_confirmed)}/{len(xs)} some DTC, P1111 {ok}/{len(xs)}"
            )
        else:
            ok_text = f"{ok}/{len(xs)}"
        which = " ".join(codes) or "-"
        lines.append(f"| {label} | {xs[0].kind} | {ok_text} | {len(bad)} | {which} | {err} |")
    return lines


def _met(ok: bool) -> str:
    return "met" if ok else "missed"


def _row(target: str, hits: Sequence[MultiCell], cells: Sequence[MultiCell], share: float) -> str:
    """A target row: ``share`` > 0 an at-least share, < 0 an at-most share."""
    ok = len(hits) >= share * len(cells) if share > 0 else len(hits) <= -share * len(cells)
    return f"| {target} | {_share(len(hits), len(cells))} | {_met(ok)} |"


def splice(text: str, section: Sequence[str]) -> str:
    """``text`` with its issue 21 section replaced by ``section`` (appended if it has none)."""
    body = "\n".join(section) + "\n"
    if SECTION not in text:
        return text.rstrip("\n") + "\n\n" + body
    head, rest = text.split(SECTION, 1)
    after = rest.find("\n## ")
    tail = "" if after < 0 else rest[after + 1 :]
    return head + body + ("\n" + tail if tail else "")


def single_check(
    grid: Sequence[rb.Condition], sweep: Sweep | None, drives: int, drive_s: float
) -> list[str]:
    """The Table 1 cases and fault-free drives on ``grid``, with and without the test."""
    table1 = rb.fault_cases()
    cells = [
        (
            c,
            case,
            rb._run(
                c,
                () if case.family is FaultFamily.NONE else (case.fault(rb.ONSET_S),),
                rb._seed(1, i, j),
            ),
        )
        for i, c in enumerate(grid)
        for j, case in enumerate(table1)
    ]
    free, _ = rb.fault_free_drives(False)
    free = free[:drives]
    free_runs = [rb._run(d, (), rb._seed(2, j)) for j, d in enumerate(free)]
    lines = ["| | with the two-fault test | without |", "| --- | --- | --- |"]
    rows: dict[str, list[str]] = {}
    tasks = (engine_trace, _without_isolation)
    fault_traces = run([r for _, _, r in cells], rb.ONSET_S + rb.FAULT_S, sweep, tasks=tasks)
    drive_traces = run(free_runs, drive_s, sweep, tasks=tasks)
    for traces, free_traces in zip(fault_traces, drive_traces, strict=True):
        large = right = wrong = total_large = 0
        for (c, case, _), t in zip(cells, traces, strict=True):
            if case.family is FaultFamily.NONE:
                continue
            dtc = str(FAMILY_DTC[case.family])
            after = [(tt, k, code) for tt, k, code in t.events if tt > rb.ONSET_S]
            confirmed = [tt for tt, k, code in after if k == "confirmed" and code == dtc]
            wrong += any(k == "confirmed" and code != dtc for _, k, code in after)
            cell = rb.Cell(c.name, c.group, case.label, "", case.family.value, case.size_percent)
            if cell.large:
                total_large += 1
                large += bool(confirmed) and confirmed[0] - rb.ONSET_S <= 10.0
            right += bool(confirmed)
        after_free = [k for t in free_traces for tt, k, _ in t.events if tt > rb.ONSET_S]
        pending, conf = after_free.count("pending"), after_free.count("confirmed")
        hours = len(free_traces) * (drive_s - rb.ONSET_S) / 3600.0
        faults = sum(1 for _, case, _ in cells if case.family is not FaultFamily.NONE)
        rows.setdefault("large faults confirmed within 10 s", []).append(f"{large} / {total_large}")
        rows.setdefault("faults confirmed (right DTC)", []).append(f"{right} / {faults}")
        rows.setdefault("fault cells with another DTC confirmed", []).append(f"{wrong}")
        rows.setdefault(f"fault-free pending / confirmed in {hours:.1f} h", []).append(
            f"{pending} / {conf}"
        )
    lines += [f"| {name} | {a} | {b} |" for name, (a, b) in rows.items()]
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m bench.fault_pair_cells", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--quick", action="store_true", help="three conditions, printed only")
    parser.add_argument("--seed", type=int, default=0, help="training data seed (0)")
    parser.add_argument(
        "--single-check",
        action="store_true",
        help="Table 1 cells and fault-free drives with and without the test",
    )
    parser.add_argument(
        "--every", type=int, default=1, help="every n-th condition of the grid (1: all)"
    )
    parser.add_argument(
        "--drives", type=int, default=30, help="fault-free drives of 6 min for --single-check (30)"
    )
    add_options(parser, os.cpu_count() or 1, "engines' passes through the pipeline")
    parser.add_argument("--residual-model", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=None, help=f"report file (default {rb.OUT})")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    grid = conditions(args.quick)
    # Only the residual model runs here; the workers' set-up loads two, so it stands for both.
    residual = (args.residual_model or _default_residual()).read_bytes()
    setup = partial(rb.init_models_from_bytes, residual, residual)
    with sweep_from_options(parser, args, setup) as sweep:
        if args.single_check:
            lines = single_check(grid[:: args.every], sweep, args.drives, 360.0)
            print("\n".join(lines))
            print(f"{time.perf_counter() - start:.0f} s wall")
            return 0
        cells = multi_cells(grid[:: args.every], sweep=sweep)
    wall = time.perf_counter() - start
    section = report_lines(cells, wall, args.quick, args.every)
    print("\n".join(section))
    if not args.quick or args.out:
        out = args.out or rb.OUT
        out.write_text(splice(out.read_text() if out.exists() else "", section))
        print(f"wrote {out}")
    return 0


def _default_residual() -> Path:
    from service.classifier.model_io import default_model_path

    return default_model_path("residual")


if __name__ == "__main__":
    from bench.fault_pair_cells import main as imported_main

    raise SystemExit(imported_main())
