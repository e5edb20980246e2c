"""How well classifier models detect each fault as the diagnostic service sees the engine.

``python -m bench.model_quality`` trains models on the ``sec5`` layout (Table 2, the paper's
two test sets held out) in two ways, and scores them on engine runs sampled as the service
samples them:

- **paper**: each row one measurement with 2 % noise (Sec. 5.1), as ``engine-sim dataset
  sec5`` and the paper's experiments (``bench.paper``) have it;
- **service**: each row the mean of the sensor frames of the 0.5 s period ending at the
  sample time, each frame with its own 2 % noise (``build_dataset(period_mean_s=0.5)``): what
  ``service.bus.sampling.SampleAssembler`` delivers, about 2 % / sqrt(50) = 0.28 % on speed and
  2 % / sqrt(25) = 0.4 % on pressure and temperature (their frame comes every 20 ms).

Both at n_h = 60, 150 and 300. The shipped models (``service/classifier/data/``: the residual
model behind its front end and trims, docs/diagnosis.md, and the raw-input model) are
scored too. Each scenario runs the engine for 40 s with the fault (one of the 16 of Table 1,
or none) from t = 10 s; the simulator measures every 10 ms tick with 2 % noise, the frames'
values go through the service's own ``SampleAssembler`` (pressure and temperature at the
ticks where their 20 ms frame is due), and the on-line classifier (adapting, as the service
runs it) steps on each 0.5 s sample. Scenarios: constant throttle at sec5's angles 22, 26,
30, 34, 38 deg (Table 2's sets step between these five values only), between them at 24, 28,
32, 36 deg, and outside its range at 20 and 40 deg; throttle steps 26 -> 34 and 34 -> 26 deg
at t = 25 s; the PID at 3.0 krpm and on a 2.5-3.5 krpm sine of 30 s.

Per (model, state, scenario), over the samples from 2 s after the onset on: **detection**
(some fault fired), **isolation** (the right family), **misclassification** (another state
than the true one) and **confirmed**: ``confirmed_after_samples`` (10) consecutive samples of
the right family, which is what makes the service's DTC confirmed. For the fault-free runs, a
**false DTC** is ``pending_after_samples`` (3) consecutive samples of one fault family.
Last, the real service (``bench.service_bench.detection``: simulator and ``Service`` on a
python-can virtual bus, constant 30 deg, 2 % noise, the shipped model, default debouncing)
for each Table 1 fault from t = 10 s and a fault-free run, 40 s each: the confirmed DTC,
when, and the mode 06 size. It prints the tables and writes them to ``docs/model-quality.md``.

Each (scenario, state) run is a task (``simulator.sweep``: ``--workers`` local processes, or
a Dask cluster with ``--scheduler tcp://HOST:8786``; each worker is given the models first),
so the figures do not depend on what runs them. The data sets, the training and the real
service's runs stay in this process.
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from bench.service_bench import detection, simulated_run
from dbc.states import STATES, FaultFamily
from service.bus.sampling import Sample, SampleAssembler
from service.classifier.model_io import default_model_path, load_model
from service.classifier.online import OnlineClassifier
from service.classifier.training import train_classifier
from service.diagnostics.memory import DebounceConfig
from service.engine_monitor import EngineDiagnosis
from service.features.baseline import BaselineTrims
from service.features.residuals import ResidualFrontEnd
from simulator.broadcast import SIGNAL_SOURCES
from simulator.datasets import Dataset, build_dataset, frame_cycles_ms
from simulator.modes import OperatingMode, parse_mode
from simulator.simulation import EngineSimulation
from simulator.sweep import Sweep, add_options, sweep_from_options

OUT = Path(__file__).resolve().parents[1] / "docs" / "model-quality.md"
NOISE = 0.02
PERIOD_S = 0.5
TICK_MS = 10
ONSET_S = 10.0
RUN_S = 40.0
SETTLE_S = 2.0
HELD_OUT = (5, 14)  # sec5's 26 -> 34 and 34 -> 26 deg (Sec. 5.2)
SEC5_ANGLES = ("22", "26", "30", "34", "38")  # the only throttle values in Table 2's sets
BETWEEN = ("24", "28", "32", "36")
PID = ("pid:3.0", "pid:sine:2.5:3.5:30")
STEPS = ("step:26:34@25", "step:34:26@25")
OUTSIDE = ("20", "40")
SIZES = (60, 150, 300)
_DEBOUNCE = DebounceConfig()


@dataclass(frozen=True)
class Score:
    detection: float
    isolation: float
    misclassification: float
    confirmed: bool  # faulty run: the right family long enough to confirm
    false_dtc: bool  # fault-free run: one fault family long enough to go pending


def service_samples(mode: OperatingMode, state: int, seed: int) -> list[Sample]:
    """The samples the service forms from the simulator's frames (see the module docstring)."""
    faults = [] if state == 0 else [STATES[state].fault(ONSET_S)]
    sim = EngineSimulation(mode=mode, faults=faults, noise_fraction=NOISE, seed=seed)
    cycles = frame_cycles_ms()
    assembler = SampleAssembler(period_s=PERIOD_S)
    samples: list[Sample] = []
    for t_ms in range(0, int(RUN_S * 1000) + TICK_MS, TICK_MS):
        sim.advance_to(t_ms / 1000.0)
        measured = sim.measure()
        values = {
            name: float(getattr(measured, source.attribute)) * source.scale
            for name, source in SIGNAL_SOURCES.items()
            if t_ms % cycles[source.attribute] == 0
        }
        samples += [o for o in assembler.add(t_ms / 1000.0, values) if isinstance(o, Sample)]
    return samples


def _longest_run(flags: Sequence[bool]) -> int:
    best = run = 0
    for flag in flags:
        run = run + 1 if flag else 0
        best = max(best, run)
    return best


def score(model: OnlineClassifier, samples: Sequence[Sample], state: int) -> Score:
    online = copy.deepcopy(model)
    online.reset()
    # As the service runs it: a residual model behind its front end and baseline trims.
    pipeline = (
        EngineDiagnosis(online, ResidualFrontEnd(), BaselineTrims())
        if online.features == "residual"
        else EngineDiagnosis(online)
    )
    truth = STATES[state]
    fired, family, states = [], [], []
    for sample in samples:
        diagnosis = pipeline.step(sample.x_raw).diagnosis
        if sample.end_s > ONSET_S + SETTLE_S:
            fired.append(diagnosis.fired)
            family.append(diagnosis.family)
            states.append(diagnosis.state)
    right = [f is truth.family for f in family]
    pending = max(
        _longest_run([f is fam for f in family])
        for fam in FaultFamily
        if fam is not FaultFamily.NONE
    )
    return Score(
        detection=float(np.mean(fired)),
        isolation=float(np.mean(right)),
        misclassification=float(np.mean([s != state for s in states])),
        confirmed=state != 0 and _longest_run(right) >= _DEBOUNCE.confirmed_after_samples,
        false_dtc=state == 0 and pending >= _DEBOUNCE.pending_after_samples,
    )


_MODELS: dict[str, OnlineClassifier] = {}


def use_models(models: dict[str, OnlineClassifier]) -> None:
    """The models the scenario tasks score (a sweep's worker setup)."""
    global _MODELS
    _MODELS = dict(models)


def _scenario_task(task: tuple[str, int, int]) -> dict[str, Score]:
    scenario, state, seed = task
    samples = service_samples(parse_mode(scenario), state, seed)
    return {name: score(model, samples, state) for name, model in _MODELS.items()}


def scenario_scores(
    scenarios: Sequence[str],
    sweep: Sweep,
    states: Sequence[int] = tuple(range(len(STATES))),
    done: Callable[[str], object] | None = None,
) -> dict[tuple[str, str, int], Score]:
    """Every model's score on every (scenario, state) run, keyed (model, scenario, state),
    the runs on ``sweep``'s workers (set up with :func:`use_models`); ``done(scenario)`` as
    each scenario's runs are in."""
    # seeds by position: adding a scenario at the end leaves the others' noise alone
    tasks = [(sc, state, 1000 * k + state) for k, sc in enumerate(scenarios) for state in states]
    scores: dict[tuple[str, str, int], Score] = {}
    for (scenario, state, _), by_model in zip(tasks, sweep.map(_scenario_task, tasks), strict=True):
        for name, result in by_model.items():
            scores[(name, scenario, state)] = result
        if done is not None and state == states[-1]:
            done(scenario)
    return scores


def _train(data: Dataset, n_hidden: int) -> OnlineClassifier:
    return train_classifier(data, n_hidden=n_hidden)  # data holds the training sets only


def _table(
    names: Sequence[str],
    scores: dict[tuple[str, str, int], Score],
    scenarios: Sequence[str],
) -> list[str]:
    lines = [
        "| state | " + " | ".join(names) + " |",
        "| --- |" + " --- |" * len(names),
    ]
    for state in STATES:
        cells = []
        for name in names:
            runs = [scores[(name, sc, state.index)] for sc in scenarios]
            if state.index == 0:
                cells.append(f"{sum(r.false_dtc for r in runs)} false")
            else:
                confirmed = sum(r.confirmed for r in runs)
                isolation = np.mean([r.isolation for r in runs])
                cells.append(f"{confirmed}/{len(runs)} ({isolation:.0%})")
        lines.append(f"| {state.slug} | " + " | ".join(cells) + " |")
    totals = []
    for name in names:
        faulty = [scores[(name, sc, s)] for sc in scenarios for s in range(1, len(STATES))]
        totals.append(
            f"{sum(r.confirmed for r in faulty)}/{len(faulty)}, "
            f"miscl. {np.mean([r.misclassification for r in faulty]):.0%}"
        )
    lines.append("| **all faults** | " + " | ".join(totals) + " |")
    return lines


def real_service_runs(quick: bool) -> list[str]:
    """The shipped model in the real service at 30 deg (see the module docstring)."""
    lines = [
        "## The real service, shipped (residual) model, 30 deg",
        "",
        "Simulator and service on a python-can virtual bus (`bench.service_bench.detection`), "
        f"fault from t = {ONSET_S:g} s, {RUN_S:g} s each, default debouncing.",
        "",
        "| injected | confirmed DTC | confirmed at (s) | mode 06 size (%) | Table 1 size (%) |",
        "| --- | --- | --- | --- | --- |",
    ]
    states = (STATES[1], STATES[8]) if quick else STATES[1:]
    with tempfile.TemporaryDirectory() as tmp:
        for state in states:
            text = f"{state.family.value}:{state.magnitude:g}@{ONSET_S:g}"
            found = detection(text, Path(tmp) / state.slug, RUN_S)
            at = "-" if found.confirmed_s is None else f"{found.confirmed_s:.1f}"
            size = "-" if found.size_percent is None else f"{found.size_percent:+.1f}"
            lines.append(
                f"| {text} | {found.dtc or 'none'} | {at} | {size} | {state.size_percent:+g} |"
            )
        _, service = simulated_run(None, Path(tmp) / "no-fault", RUN_S)
        memory = service.memory
        dtcs = memory.confirmed_dtcs() + memory.pending_dtcs()
        lines.append(f"| none | {', '.join(map(str, dtcs)) or 'none'} | - | - | 0 |")
    print("real service runs done", flush=True)
    return [*lines, ""]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="n_h 60 and 300, 30 deg only")
    parser.add_argument("--no-write", action="store_true", help=f"do not write {OUT.name}")
    add_options(parser, os.cpu_count() or 1, "scenario runs")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    training = [k for k in range(20) if k not in HELD_OUT]
    sizes = (60, 300) if args.quick else SIZES
    data = {
        "paper": build_dataset("sec5", noise=NOISE, set_ids=training),
        "service": build_dataset("sec5", noise=NOISE, set_ids=training, period_mean_s=PERIOD_S),
    }
    models: dict[str, OnlineClassifier] = {
        "shipped-residual": load_model(default_model_path("residual")),
        "shipped-raw": load_model(default_model_path("raw")),
    }
    for kind, dataset in data.items():
        for n_hidden in sizes:
            models[f"{kind}-{n_hidden}"] = _train(dataset, n_hidden)
    print(f"data sets and models: {time.perf_counter() - started:.0f} s")

    groups = {
        "angles": ("30",) if args.quick else SEC5_ANGLES,
        "steps": () if args.quick else STEPS,
        "between": () if args.quick else BETWEEN,
        "pid": () if args.quick else PID,
        "outside": () if args.quick else OUTSIDE,
    }
    every = [sc for group in groups.values() for sc in group]

    def done(scenario: str) -> None:
        print(f"scenario {scenario}: {time.perf_counter() - started:.0f} s", flush=True)

    with sweep_from_options(parser, args, partial(use_models, models)) as sweep:
        where = sweep.where
        scores = scenario_scores(every, sweep, done=done)

    names = list(models)
    shipped = models["shipped-raw"]
    lines = [
        "# Model quality as the service sees the engine",
        "",
        "Written by `python -m bench.model_quality` (module docstring: method). Models: "
        "`paper-N` trained on sec5 rows of one measurement with 2 % noise (the paper's data, "
        "and before this the shipped model's, as `paper-60`); `service-N` on sec5 rows that are "
        "the mean of a 0.5 s period of 10 ms frames each with 2 % noise, as the service samples; "
        "`shipped-residual` is the service's default model (`residual_model.npz`, 4:60:17 on "
        "the residual front end's inputs, trained on the `envelope` data set, run behind its "
        "front end and baseline trims, docs/diagnosis.md); `shipped-raw` is `raw_model.npz` "
        f"(4:{shipped.network.n_hidden}:17, "
        f"provenance {shipped.provenance.get('dataset')}, period mean "
        f"{shipped.provenance.get('dataset_period_mean_s')} s). All trained on the 18 training "
        "sets, k-means seed 0, r_t = 0.5, M = 1, adapting on-line as in the service.",
        "",
        "Each cell: in how many scenarios the fault is **confirmed** (10 consecutive samples of "
        "the right family, the service's debouncing), and in brackets the mean **isolation** "
        "(share of samples from 2 s after the onset with the right family); the no-fault row "
        "counts runs with a **false DTC** (3 consecutive samples of one fault family: pending). "
        "The last row: faults confirmed over all faulty runs, and the mean misclassification "
        "(samples decided as another state than the true one, which includes a wrong size).",
        "",
    ]
    titles = {
        "angles": "Constant throttle at sec5's angles 22, 26, 30, 34, 38 deg",
        "steps": "Throttle steps 26 -> 34 and 34 -> 26 deg at t = 25 s (fault from 10 s)",
        "between": "Constant throttle between sec5's angles: 24, 28, 32, 36 deg",
        "pid": "PID speed control: 3.0 krpm, and a 2.5-3.5 krpm sine of 30 s",
        "outside": "Constant throttle 20 and 40 deg (outside sec5's 22-38 deg)",
    }
    lines += [
        "## Per scenario",
        "",
        "Faults confirmed of the 16, and `F` where the fault-free run raised a false DTC.",
        "",
        "| scenario | " + " | ".join(names) + " |",
        "| --- |" + " --- |" * len(names),
    ]
    for scenario in every:
        cells = []
        for name in names:
            runs = [scores[(name, scenario, s)] for s in range(len(STATES))]
            false = " F" if runs[0].false_dtc else ""
            cells.append(f"{sum(r.confirmed for r in runs[1:])}{false}")
        lines.append(f"| {scenario} | " + " | ".join(cells) + " |")
    lines.append("")
    for group, scenarios in groups.items():
        if not scenarios:
            continue
        lines += [f"## {titles[group]}", "", f"Scenarios: {', '.join(scenarios)}.", ""]
        lines += _table(names, scores, scenarios)
        lines.append("")
    lines += real_service_runs(quick=args.quick)
    detect = {
        name: np.mean([scores[(name, sc, s)].detection for sc in groups["angles"] for s in (1, 2)])
        for name in names
    }
    lines += [
        "Detection (some fault fired) of leaks 5 and 10 % at sec5's angles, mean over the "
        "scenarios: " + ", ".join(f"{n} {v:.0%}" for n, v in detect.items()) + ".",
        "",
        "What this means for the service and why the shipped model is what it is: "
        'docs/classifier.md, "The shipped models"; across the whole envelope: '
        "docs/robustness.md.",
        "",
        f"Run: {time.strftime('%Y-%m-%d')}, {platform.python_version()}, "
        f"{time.perf_counter() - started:.0f} s{' (--quick)' if args.quick else ''}, "
        f"scenario runs {where}.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_write and not args.quick:
        OUT.write_text(text)
        print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    # main() of the module as imported, not of __main__: its tasks are then pickled by name
    # for a Dask worker (which imports bench.model_quality), not by value with globals of
    # their own
    from bench.model_quality import main as imported_main

    raise SystemExit(imported_main())
