"""``engine-sim engines --count N --seed S --out DIR``: write a production batch of engines."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from simulator.engines import TOLERANCES, deviations, production_batch, write_engine_file


def add_parser(sub: Any, summary: str) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = sub.add_parser(
        "engines",
        help=summary,
        description="Draw engines uniformly within the production tolerances of "
        "docs/engine-model.md ("
        + ", ".join(
            f"{name} +-{t.amount:.0%}" if t.relative else f"{name} +-{t.amount:g}"
            for name, t in TOLERANCES.items()
        )
        + ") and write each as DIR/engine-KK.json, for engine-sim run --engine FILE.",
    )
    parser.add_argument("--count", type=int, default=5, help="how many engines (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="batch seed (default 0)")
    parser.add_argument("--out", metavar="DIR", required=True, help="output directory")
    parser.set_defaults(func=run, engines_parser=parser)
    return parser


def run(args: argparse.Namespace) -> int:
    parser: argparse.ArgumentParser = args.engines_parser
    if not 0 < args.count <= 10_000:
        parser.error(f"--count {args.count}: must be in 1-10000")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        for k, engine in enumerate(production_batch(args.count, args.seed)):
            path = out / f"engine-{k:02d}.json"
            write_engine_file(engine, path)
            changed = ", ".join(f"{n} {d:+.2%}" for n, d in deviations(engine).items())
            print(f"{path}: {changed}")
    except OSError as exc:
        parser.error(f"--out {args.out}: {exc.strerror or exc}")
    return 0
