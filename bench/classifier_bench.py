"""Benchmark of the on-line RBF classifier: cost per sample and size, n_h = 60, 150 and 300.

``python -m bench.classifier_bench [--data sec5.npz]`` trains the 4:60:17, 4:150:17 and 4:300:17
networks on the 18 training sets of ``sec5`` (the paper's split, Sec. 5.2; the data set is
simulated when ``--data`` is not given), then on the two held-out sets measures

1. the wall time of one ``OnlineClassifier.step`` (classify, eq. 10-11, and, adapting, eq. 9
   until eq. 12 or the cap, then RLS) in microseconds, fixed and adaptive;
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
from pathlib import Path

import numpy as np
import scipy

from service.classifier.online import OnlineClassifier
from service.classifier.online import misclassified as count_misclassified
from service.classifier.training import train_classifier
from service.commands.train import paper_test_sets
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


def time_steps(
    classifier: OnlineClassifier,
    X: np.ndarray,
    adapt: bool,
    repeats: int,
    confident_learning: bool = True,
) -> float:
    """Median over ``repeats`` passes of the mean wall time of one step, in microseconds."""
    per_sample = []
    for _ in range(repeats):
        online = copy.deepcopy(classifier)
        online.adapt = adapt
        online.confident_learning = confident_learning
        start = time.perf_counter_ns()
        for x in X:
            online.step(x)
        per_sample.append((time.perf_counter_ns() - start) / len(X) / 1e3)
    return statistics.median(per_sample)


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
    parser.add_argument("--repeats", type=int, default=5, help="timing passes (median)")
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
        fixed_us = time_steps(classifier, test.X, adapt=False, repeats=args.repeats)
        adaptive_us = time_steps(classifier, test.X, adapt=True, repeats=args.repeats)
        learning_us = time_steps(
            classifier, test.X, adapt=True, repeats=args.repeats, confident_learning=False
        )
        f32 = parameter_bytes(classifier, 4)
        f64 = parameter_bytes(classifier, 8)
        errors = (
            misclassified(classifier, test, False),
            misclassified(classifier, test, True),
            misclassified(classifier, test, True, confident_learning=False),
        )
        rows.append((n_hidden, fixed_us, adaptive_us, learning_us, f32, f64, errors))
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
        print(
            f"n_h={n_hidden}: step {fixed_us:.0f} us fixed, {adaptive_us:.0f} us adaptive, "
            f"{learning_us:.0f} us learning every sample; "
            f"size fixed {f32[0]} B (f32) / {f64[0]} B (f64), +{f32[1]} / +{f64[1]} B to adapt; "
            f"misclassified {errors[0]}/{len(test)} fixed, {errors[1]}/{len(test)} adaptive, "
            f"{errors[2]}/{len(test)} adaptive learning every sample"
        )

    lines = [
        "# Classifier benchmark",
        "",
        "Written by `python -m bench.classifier_bench` (do not edit by hand). Networks trained",
        "on the 18 training sets of `sec5` (seed 0, 2 % noise) with the default settings of",
        "docs/classifier.md; timed and scored on the paper's two held-out sets (26 -> 34 and",
        f"34 -> 26 deg, {len(test)} samples). Step time: median of {args.repeats} passes of the",
        "mean wall time of `OnlineClassifier.step` per sample (raw input, normalisation,",
        "outputs, residuals, decision, and for the adaptive one eq. 9 + RLS). The default",
        "adaptive classifier learns only from samples whose decided output reaches r_t, so",
        "its mean is below the cost of a learning step; 'learning every sample' is that cost",
        "(10 width epochs, eq. 12 is not met at sigma = 1e-5, plus one RLS update), the",
        "budget to reserve per sample.",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPU(s), Python "
        f"{platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}; "
        f"load average {os.getloadavg()[0]:.1f} when run (the machine is shared: figures are "
        "upper bounds).",
        "",
        "| n_h | step fixed [us] | step adaptive [us] | step learning every sample [us] "
        "| fixed network f32 / f64 [B] "
        "| + adaptation state f32 / f64 [B] | misclassified: fixed | adaptive "
        "| adaptive, every sample learned |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for n_hidden, fixed_us, adaptive_us, learning_us, f32, f64, errors in rows:
        lines.append(
            f"| {n_hidden} | {fixed_us:.0f} | {adaptive_us:.0f} | {learning_us:.0f} "
            f"| {f32[0]} / {f64[0]} "
            f"| {f32[1]} / {f64[1]} | {errors[0]}/{len(test)} | {errors[1]}/{len(test)} "
            f"| {errors[2]}/{len(test)} |"
        )
    lines += [
        "",
        "The fixed network holds the centres (n_h x 4), widths (n_h) and weights (17 x n_h).",
        "Adapting adds the off-line widths (for the width floor), the RLS covariance",
        "(n_h x n_h, the bulk: it grows with the square of n_h) and the M x 17 residual",
        "history. The model file (`service/classifier/data/default_model.npz`) stores float64.",
        "n_h = 300 is the size of the shipped service model; here it is trained like the",
        "others (2 % noise per row), so its cost is the shipped model's but its misclassified",
        "counts are not (that model is trained on period means: docs/classifier.md).",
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
