"""Benchmark of the on-line RBF classifier: cost per sample and size, n_h = 60, 150 and 300.

``python -m bench.classifier_bench [--data sec5.npz]`` trains the 4:60:17, 4:150:17 and 4:300:17
networks on the 18 training sets of ``sec5`` (the paper's split, Sec. 5.2; the data set is
simulated when ``--data`` is not given), then on the two held-out sets measures

1. the cost of one ``OnlineClassifier.step`` (classify, eq. 10-11, and, adapting, eq. 9
   until eq. 12 or the cap, then RLS) in microseconds, fixed, adaptive and learning every
   sample, for these networks and the shipped model, and the learning step with the
   reference adaptation functions of ``rbf`` in the same run;
2. the model's size in bytes with float32 and float64 parameters: the fixed network
   (centres, widths, weights) and what adaptation adds (off-line widths for the floor, the
   RLS covariance, the residual history);
3. the misclassified samples, fixed and adaptive (the comparison of Sec. 5.3, Fig. 6-8).

It prints the figures and writes them to ``docs/classifier-bench.md``.
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy

from service.classifier.model_io import default_model_path, load_model
from service.classifier.online import OnlineClassifier
from service.classifier.online import misclassified as count_misclassified
from service.classifier.rbf import Array, WidthAdaptation
from service.classifier.training import residual_rows, train_classifier
from service.commands.train import paper_test_sets
from service.features.nominal_engine import NominalEngine
from simulator.datasets import Dataset, build_dataset, load_dataset

OUT = Path(__file__).resolve().parents[1] / "docs" / "classifier-bench.md"
# 60 and 150: the paper's networks (Sec. 5.2); 300: the size of the shipped service model.
SIZES = (60, 150, 300)
SEC6_SETS = ("ref-3.0", "ref-sine", "load-sine", "aged")
"""Sec. 6 data sets (speed-controlled, loads, ageing) also scored with the 4:60:17 network."""


def parameter_bytes(classifier: OnlineClassifier, itemsize: int) -> tuple[int, int]:
    """(fixed network, extra state for adaptation) in bytes at ``itemsize`` per number."""
    net = classifier.network
    fixed = net.centres_.size + net.widths_.size + net.weights_.size
    extra = net.initial_widths_.size + net.covariance_.size + classifier.history.size
    return fixed * itemsize, extra * itemsize


def _with_reference_adaptation(classifier: OnlineClassifier) -> None:
    """Make the classifier's network adapt by the readable reference functions
    (``RBFClassifier.reference_adaptation``) instead of ``service.classifier.adaptation``."""
    network = classifier.network

    def adapt_one(x: Array, target: Array, z2: Array | None = None) -> WidthAdaptation:
        widths, weights, covariance, report = network.reference_adaptation(x, target)
        network.widths_, network.weights_, network.covariance_ = widths, weights, covariance
        return report

    network.adapt_one = adapt_one  # type: ignore[method-assign]


def time_steps(
    classifier: OnlineClassifier,
    X: np.ndarray,
    adapt: bool,
    repeats: int,
    confident_learning: bool = True,
    reference: bool = False,
) -> tuple[float, float]:
    """(CPU, wall) time of one step in microseconds: of ``repeats`` passes over ``X``, the
    least thread CPU time per sample (what the step costs, whatever else the shared machine
    runs) and the median wall time per sample."""
    cpu, wall = [], []
    for _ in range(repeats):
        online = copy.deepcopy(classifier)
        online.adapt = adapt
        online.confident_learning = confident_learning
        if reference:
            _with_reference_adaptation(online)
        start_cpu, start = time.thread_time_ns(), time.perf_counter_ns()
        for x in X:
            online.step(x)
        wall.append((time.perf_counter_ns() - start) / len(X) / 1e3)
        cpu.append((time.thread_time_ns() - start_cpu) / len(X) / 1e3)
    return min(cpu), statistics.median(wall)


@dataclass(frozen=True)
class StepCosts:
    """Microseconds per step (thread CPU time unless named wall)."""

    fixed: float
    adaptive: float
    learning: float
    learning_wall: float
    reference: float


def step_costs(classifier: OnlineClassifier, X: np.ndarray, repeats: int) -> StepCosts:
    fixed, _ = time_steps(classifier, X, adapt=False, repeats=repeats)
    adaptive, _ = time_steps(classifier, X, adapt=True, repeats=repeats)
    learning, learning_wall = time_steps(
        classifier, X, adapt=True, repeats=repeats, confident_learning=False
    )
    reference, _ = time_steps(
        classifier, X, adapt=True, repeats=repeats, confident_learning=False, reference=True
    )
    return StepCosts(fixed, adaptive, learning, learning_wall, reference)


def misclassified(
    classifier: OnlineClassifier, data: Dataset, adapt: bool, confident_learning: bool = True
) -> int:
    """Misclassified samples, each set run from the trained network."""
    return sum(
        count_misclassified(
            classifier, part.X, part.state, adapt=adapt, confident_learning=confident_learning
        )
        for part in (data.subset([int(k)]) for k in np.unique(data.set_id))
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", help="a sec5 data set (.npz); simulated if not given")
    parser.add_argument("--repeats", type=int, default=5, help="timing passes")
    parser.add_argument("--out", type=Path, default=OUT, help="markdown file to write")
    parser.add_argument(
        "--no-sec6", action="store_true", help="do not simulate and score the Sec. 6 sets"
    )
    args = parser.parse_args(argv)

    data = load_dataset(args.data) if args.data else build_dataset("sec5")
    test_sets = paper_test_sets(data)
    test = data.subset(test_sets)
    rows = []
    sec6_rows = []
    for n_hidden in SIZES:
        classifier = train_classifier(data, test_sets, n_hidden=n_hidden)
        cost = step_costs(classifier, test.X, args.repeats)
        f32 = parameter_bytes(classifier, 4)
        f64 = parameter_bytes(classifier, 8)
        errors = (
            misclassified(classifier, test, False),
            misclassified(classifier, test, True),
            misclassified(classifier, test, True, confident_learning=False),
        )
        rows.append((f"4:{n_hidden}:17", cost, f32, f64, errors))
        if n_hidden == SIZES[0] and not args.no_sec6:
            for name in SEC6_SETS:
                other = build_dataset(name)
                sec6_rows.append(
                    (
                        name,
                        len(other),
                        misclassified(classifier, other, False),
                        misclassified(classifier, other, True),
                        misclassified(classifier, other, True, confident_learning=False),
                    )
                )
                print(
                    f"n_h={n_hidden} on {name}: misclassified {sec6_rows[-1][2:]} of {len(other)}"
                )
        print(f"n_h={n_hidden}: {cost}; misclassified {errors} of {len(test)}")
    shipped_timed = []
    for features in ("residual", "raw"):
        shipped = load_model(default_model_path(features))
        # Each model on its own inputs: the residual one on the same samples' residuals.
        inputs = (
            test.X
            if features == "raw"
            else residual_rows(test, NominalEngine(), settle_s=0.0, period_s=0.3)[0]
        )
        shipped_cost = step_costs(shipped, inputs, args.repeats)
        shipped_name = (
            f"shipped `{default_model_path(features).name}` "
            f"(4:{shipped.network.centres_.shape[0]}:{len(shipped.network.classes_)})"
        )
        print(f"{shipped_name}: {shipped_cost}")
        shipped_timed.append((shipped_name, shipped_cost))

    lines = [
        "# Classifier benchmark",
        "",
        "Written by `python -m bench.classifier_bench` (do not edit by hand). Networks trained",
        "on the 18 training sets of `sec5` (seed 0, 2 % noise) with the default settings of",
        "docs/classifier.md; timed and scored on the paper's two held-out sets (26 -> 34 and",
        f"34 -> 26 deg, {len(test)} samples), and the shipped models timed on the same samples",
        "(the residual one on their residuals).",
        "",
        "Step: `OnlineClassifier.step` per sample (raw input, normalisation, outputs,",
        "residuals, decision, and adapting eq. 9 until eq. 12 + RLS). The default adaptive",
        "classifier learns only from samples whose decided output reaches r_t, so its mean is",
        "below the cost of a learning step; 'learning' learns every sample (10 width epochs,",
        "eq. 12 is not met at sigma = 1e-5, plus one RLS update): the budget to reserve per",
        "sample. Times are thread CPU time per sample, the least of "
        f"{args.repeats} passes (the machine is shared:",
        "CPU time leaves out the time other processes held the core); 'wall' is the median",
        "wall time of the learning passes. 'reference' is the same learning step with the",
        "adaptation done by the readable functions of `rbf` (`reference_adaptation`:",
        "`adapt_widths`, then `rls_update`) instead of `service.classifier.adaptation`, in",
        "the same run; both give the same numbers to rounding (tests/service/test_adaptation.py).",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPU(s), Python "
        f"{platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}; "
        f"load average {os.getloadavg()[0]:.1f} when run.",
        "",
        "| network | step fixed [us] | step adaptive [us] | step learning [us] "
        "| learning, wall [us] | learning, reference adaptation [us] | reference / fast |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    timed = [(row[0], row[1]) for row in rows] + shipped_timed
    for name, cost in timed:
        lines.append(
            f"| {name} | {cost.fixed:.0f} | {cost.adaptive:.0f} | {cost.learning:.0f} "
            f"| {cost.learning_wall:.0f} | {cost.reference:.0f} "
            f"| {cost.reference / cost.learning:.1f} |"
        )
    lines += [
        "",
        "| network | fixed network f32 / f64 [B] | + adaptation state f32 / f64 [B] "
        "| misclassified: fixed | adaptive | adaptive, every sample learned |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, _, f32, f64, errors in rows:
        lines.append(
            f"| {name} | {f32[0]} / {f64[0]} | {f32[1]} / {f64[1]} | {errors[0]}/{len(test)} "
            f"| {errors[1]}/{len(test)} | {errors[2]}/{len(test)} |"
        )
    lines += [
        "",
        "The fixed network holds the centres (n_h x 4), widths (n_h) and weights (17 x n_h).",
        "Adapting adds the off-line widths (for the width floor), the RLS covariance",
        "(n_h x n_h, the bulk: it grows with the square of n_h) and the M x 17 residual",
        "history. The model files (`service/classifier/data/raw_model.npz`,",
        "`residual_model.npz`) store float64.",
        "The 4:300:17 here is trained like the others (2 % noise per row); the shipped raw",
        "model of that size is trained on period means (docs/classifier.md), so its",
        "misclassified counts are not these. The shipped residual model is a 4:60:17.",
        "",
        "Misclassified: samples whose decided state is not the simulated one. 'adaptive' is",
        "the default (a sample is learned only when its decided output reaches r_t);",
        "'every sample learned' is Fig. 4 as printed, which learns every undecided sample as",
        "'no fault' (docs/classifier.md, departures).",
        "",
    ]
    if sec6_rows:
        lines += [
            "The 4:60:17 network (trained on sec5 as above) on the Sec. 6 data sets (PID speed",
            "control, 0.5 s samples, 60 per state; `ref-sine` a sinusoidal speed reference,",
            "`load-sine` a sinusoidal load, `aged` displacement +1 %), misclassified samples:",
            "",
            "| data set | samples | fixed | adaptive | adaptive, every sample learned |",
            "| --- | ---: | ---: | ---: | ---: |",
        ]
        for name, n, fixed, adaptive, paper in sec6_rows:
            lines.append(f"| {name} | {n} | {fixed} | {adaptive} | {paper} |")
        lines.append("")
    args.out.write_text("\n".join(lines))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
