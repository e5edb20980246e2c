"""``fdi-service train``: off-line training of the RBF classifier on a simulator data set.

    fdi-service train --build envelope-ambient --period-mean 0.5 --features residual \
        --test-sets none --out service/classifier/data/residual_model.npz
    fdi-service train --build sec5 --period-mean 0.5 --hidden 300 \
        --out service/classifier/data/raw_model.npz

regenerate the shipped models (docs/classifier.md, "The shipped models"): ``--build``
simulates the data set in-process (as ``engine-sim dataset`` would), ``--period-mean`` makes
each row the mean of a service period's frames, ``--features residual`` trains on the
residual front end's outputs (``service.features``) instead of the raw measurements.
``--data FILE`` trains on a data set file instead. By default the paper's two test sets of
``sec5`` (26 -> 34 and 34 -> 26 deg, Sec. 5.2) are held out of training and the fixed and
adaptive classifiers are scored on them.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np

from service.classifier.model_io import save_model
from service.classifier.online import misclassified
from service.classifier.training import residual_rows, train_classifier
from service.features.nominal_engine import NominalEngine
from simulator.commands.dataset import add_sweep_options, simulate
from simulator.datasets import (
    DEFAULT_NOISE,
    TABLE2_STEPS,
    Dataset,
    load_dataset,
)

PAPER_TEST_STEPS = ((26.0, 34.0), (34.0, 26.0))
"""Sec. 5.2: the acceleration and deceleration sets kept for testing."""


def paper_test_sets(dataset: Dataset) -> list[int]:
    """The set ids of Sec. 5.2's two test sets present in a ``sec5`` data set (none for
    other data sets)."""
    if dataset.name != "sec5":
        return []
    present = set(np.unique(dataset.set_id).tolist())
    return [k for k in (TABLE2_STEPS.index(step) for step in PAPER_TEST_STEPS) if k in present]


def add_parser(sub: Any, summary: str) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = sub.add_parser(
        "train",
        help=summary,
        description="Off-line training of Sec. 3.2/5.2: k-means centres, P-nearest widths, "
        "batch least-squares weights; then the fixed and adaptive classifiers are scored "
        "on the held-out sets.",
        epilog="the shipped models: fdi-service train --build envelope-ambient --period-mean 0.5 "
        "--features residual --test-sets none --out service/classifier/data/residual_model.npz"
        " and fdi-service train --build sec5 --period-mean 0.5 --hidden 300 "
        "--out service/classifier/data/raw_model.npz; from a file: "
        "engine-sim dataset sec5 --out sec5.npz && "
        "fdi-service train --data sec5.npz --out model.npz",
    )
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--data", metavar="DATASET", help="data set file (.npz/.csv)")
    source.add_argument(
        "--build",
        metavar="NAME",
        help="simulate the named data set here instead (see engine-sim dataset --list)",
    )
    parser.add_argument(
        "--noise",
        type=float,
        default=DEFAULT_NOISE,
        help=f"with --build: noise per frame as a fraction of each signal ({DEFAULT_NOISE})",
    )
    parser.add_argument(
        "--period-mean",
        type=float,
        metavar="S",
        help="with --build: each row the mean of the frames of an S-second period, as the "
        "service samples (default: the paper's sampled rows)",
    )
    parser.add_argument("--data-seed", type=int, default=0, help="with --build: noise seed (0)")
    parser.add_argument("--out", required=True, metavar="MODEL", help="model file to write")
    parser.add_argument("--hidden", type=int, default=60, help="hidden nodes n_h (default 60)")
    parser.add_argument("--p-nearest", type=int, default=2, help="P of the width rule (2)")
    parser.add_argument("--seed", type=int, default=0, help="k-means seed (default 0)")
    parser.add_argument(
        "--test-sets",
        metavar="IDS",
        default="paper",
        help="set ids held out of training, comma-separated, or 'none'; default 'paper': "
        "those of the two test sets of Sec. 5.2 in a sec5 data set, none otherwise",
    )
    parser.add_argument(
        "--features",
        choices=("raw", "residual"),
        default="raw",
        help="the classifier's inputs: the raw measurements (the paper, default) or their "
        "residuals against the nominal engine (the service's default model)",
    )
    parser.add_argument(
        "--settle",
        type=float,
        default=8.0,
        metavar="S",
        help="with --features residual: seconds left out at the start of each run (8)",
    )
    parser.add_argument("--residual-window", type=int, default=1, help="M of eq. 10 (1)")
    parser.add_argument("--threshold", type=float, default=0.5, help="r_t of eq. 11 (0.5)")
    parser.add_argument("--no-score", action="store_true", help="skip scoring the test sets")
    add_sweep_options(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar for --build")
    parser.set_defaults(func=run, parser=parser)
    return parser


def run(args: argparse.Namespace) -> int:
    parser: argparse.ArgumentParser = args.parser
    if args.build is None:
        for option, given in (
            ("--noise", args.noise != DEFAULT_NOISE),
            ("--period-mean", args.period_mean is not None),
            ("--data-seed", args.data_seed != 0),
            ("--workers", args.workers != 1),
            ("--scheduler", args.scheduler is not None),
        ):
            if given:
                parser.error(f"{option} applies to --build only (a --data file is as it was built)")
        try:
            dataset = load_dataset(args.data)
        except ValueError as exc:
            parser.error(f"--data: {exc}")
    else:
        dataset = _build(parser, args)
    if args.test_sets == "paper":
        test_sets = paper_test_sets(dataset)
    elif args.test_sets == "none":
        test_sets = []
    else:
        try:
            test_sets = [int(v) for v in args.test_sets.split(",")]
        except ValueError:
            parser.error(f"--test-sets {args.test_sets!r}: expected comma-separated set ids")
    source = args.data if args.build is None else f"--build {args.build}"
    present = set(np.unique(dataset.set_id).tolist())
    if not set(test_sets) <= present:
        missing = sorted(set(test_sets) - present)
        parser.error(f"--test-sets: sets {missing} are not in {source} (sets {sorted(present)})")
    if args.hidden < 2:
        parser.error(f"--hidden {args.hidden}: need at least 2 hidden nodes")
    if not 1 <= args.p_nearest < args.hidden:
        parser.error(f"--p-nearest {args.p_nearest}: must be between 1 and --hidden - 1")
    if args.residual_window < 1:
        parser.error(f"--residual-window {args.residual_window}: must be >= 1")
    if not args.settle >= 0:
        parser.error(f"--settle {args.settle}: must be >= 0")
    if not args.threshold > 0:
        parser.error(f"--threshold {args.threshold}: must be > 0")
    try:
        classifier = train_classifier(
            dataset,
            test_sets,
            n_hidden=args.hidden,
            p_nearest=args.p_nearest,
            seed=args.seed,
            residual_window=args.residual_window,
            threshold=args.threshold,
            features=args.features,
            settle_s=args.settle,
        )
    except ValueError as exc:
        parser.error(f"cannot train on {source}: {exc}")
    try:
        save_model(classifier, args.out)
    except OSError as exc:
        print(f"fdi-service train: error: --out {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    prov = classifier.provenance
    print(f"trained 4:{args.hidden}:17 on {prov['training_rows']} rows; wrote {args.out}")
    if not args.no_score:
        for set_id in test_sets:
            part = dataset.subset([set_id])
            inputs, states = part.X, part.state
            if args.features == "residual":
                inputs, states, _ = residual_rows(part, NominalEngine(), args.settle)
            fixed = misclassified(classifier, inputs, states, adapt=False)
            adaptive = misclassified(classifier, inputs, states, adapt=True)
            print(
                f"test set {set_id}: misclassified {fixed}/{len(states)} fixed, "
                f"{adaptive}/{len(states)} adaptive"
            )
    return 0


def _build(parser: argparse.ArgumentParser, args: argparse.Namespace) -> Dataset:
    """Simulate ``--build NAME`` (all its sets: the held-out ones are scored)."""
    return simulate(
        parser,
        "--build",
        args.build,
        seed=args.data_seed,
        noise=args.noise,
        period_mean_s=args.period_mean,
        quiet=args.quiet,
        sweep_args=args,
    )
