"""``engine-sim dataset NAME --out FILE``: write one of the paper's data sets."""

from __future__ import annotations

import argparse
import sys

from tqdm import tqdm

from simulator.datasets import DATASETS, DEFAULT_NOISE, Dataset, build_dataset, get_spec
from simulator.engines import load_engine_file
from simulator.params import EngineParameters
from simulator.sweep import add_options, sweep_from_options


def add_parser(sub: argparse._SubParsersAction, summary: str) -> argparse.ArgumentParser:
    parser = sub.add_parser(
        "dataset",
        help=summary,
        description="Simulate a named data set of the paper (Sec. 5.1 / Table 2, Sec. 6) and "
        "write it as .npz (X, state, set_id, t_s, meta) or CSV.",
    )
    parser.add_argument("name", nargs="?", metavar="NAME", help="data set name (see --list)")
    parser.add_argument("--list", action="store_true", help="list the data sets and exit")
    parser.add_argument("--out", metavar="FILE", help="output file")
    parser.add_argument("--csv", action="store_true", help="write CSV instead of .npz")
    parser.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    parser.add_argument(
        "--noise",
        type=float,
        default=DEFAULT_NOISE,
        help=f"noise standard deviation as a fraction of each signal (default {DEFAULT_NOISE})",
    )
    parser.add_argument(
        "--sets",
        metavar="IDS",
        help="only these set ids, comma-separated (e.g. 0,5 of sec5)",
    )
    parser.add_argument(
        "--period-mean",
        type=float,
        metavar="S",
        help="each row the mean of the sensor frames of an S-second period ending at the "
        "sample time, as the diagnostic service samples (default: one measurement a row)",
    )
    parser.add_argument(
        "--engine",
        metavar="FILE",
        help="the nominal engine: a JSON/TOML table of EngineParameters fields (the aged sets "
        "age it); default the calibrated engine",
    )
    add_sweep_options(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run, parser=parser)
    return parser


def add_sweep_options(parser: argparse.ArgumentParser) -> None:
    """``--workers`` / ``--scheduler`` of a build (also ``fdi-service train --build``). One
    process by default: a build of the paper's sets takes seconds, less than starting
    workers costs (docs/simulator-bench.md)."""
    add_options(parser, 1, "build's engine batches")


def simulate(
    parser: argparse.ArgumentParser,
    option: str,
    name: str,
    *,
    seed: int,
    noise: float,
    period_mean_s: float | None,
    set_ids: list[int] | None = None,
    quiet: bool = False,
    params: EngineParameters | None = None,
    sweep_args: argparse.Namespace | None = None,
) -> Dataset:
    """Check the data set options, then build it with a progress bar, on the workers of
    ``sweep_args`` (the options of :func:`add_sweep_options`; default in this process).

    Shared by ``engine-sim dataset`` and ``fdi-service train --build``; a bad value exits
    through ``parser.error`` naming ``option`` (or the option that holds it).
    """
    try:
        spec = get_spec(name)
    except ValueError as exc:
        parser.error(f"{option}: {exc}")
    if not 0.0 <= noise <= 0.5:
        parser.error(f"--noise {noise}: must be a fraction in [0, 0.5]")
    if period_mean_s is not None and not 0.0 < period_mean_s <= 60.0:
        parser.error(f"--period-mean {period_mean_s}: must be in (0, 60] s")
    try:
        total = spec.runs(set_ids)
    except ValueError as exc:
        parser.error(f"--sets: {exc}")
    sweep_args = sweep_args or argparse.Namespace(workers=1, scheduler=None)
    with (
        sweep_from_options(parser, sweep_args) as sweep,
        tqdm(total=total, unit="run", desc=spec.name, disable=quiet) as bar,
    ):
        try:
            return build_dataset(
                spec.name,
                seed=seed,
                noise=noise,
                progress=bar.update,
                set_ids=set_ids,
                period_mean_s=period_mean_s,
                params=params,
                sweep=sweep,
            )
        except ValueError as exc:
            parser.error(f"{option} {name}: {exc}")


def run(args: argparse.Namespace) -> int:
    parser: argparse.ArgumentParser = args.parser
    if args.list:
        for spec in DATASETS.values():
            rows = sum(len(s.sample_times_s) for s in spec.sets) * 17
            print(f"{spec.name:<14} {rows:>5} rows  {spec.description}")
        return 0
    if args.name is None:
        parser.error("NAME is required (or --list)")
    if args.out is None:
        parser.error("--out FILE is required")
    set_ids = None
    if args.sets:
        try:
            set_ids = [int(v) for v in args.sets.split(",")]
        except ValueError:
            parser.error(f"--sets {args.sets!r}: expected comma-separated integers")
    params = None
    if args.engine is not None:
        try:
            params = load_engine_file(args.engine)
        except ValueError as exc:
            parser.error(f"--engine: {exc}")
    dataset = simulate(
        parser,
        "NAME",
        args.name,
        seed=args.seed,
        noise=args.noise,
        period_mean_s=args.period_mean,
        set_ids=set_ids,
        quiet=args.quiet,
        params=params,
        sweep_args=args,
    )
    try:
        if args.csv:
            dataset.save_csv(args.out)
        else:
            dataset.save_npz(args.out)
    except OSError as exc:
        print(
            f"engine-sim dataset: error: --out {args.out}: {exc.strerror or exc}", file=sys.stderr
        )
        return 1
    print(f"wrote {len(dataset)} rows of {dataset.name} to {args.out}")
    return 0
