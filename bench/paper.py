"""Reproduce the paper's experiments (Sec. 5.3 and 6): ``python -m bench.paper``.

Builds the data sets with the engine simulation, trains the fixed and adaptive RBF networks,
runs them on-line over the test sequences with M = 1 and 3, r_t = 0.5, prints the tables and
writes ``docs/results.md`` and the output plots ``docs/img/paper-*.png``. ``--quick`` is a
reduced run (few sets, small networks, no Sec. 6) that prints its tables and writes files
only where ``--out`` / ``--img-dir`` say.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from tqdm import tqdm

from bench.experiments import (
    ExperimentConfig,
    Learning,
    Result,
    paper_config,
    quick_config,
    run_experiments,
    total_work,
)
from bench.report import Claim, analysis, check_claims, claims_table, scenario_tables
from infra.atomic_file import write_text_atomically
from service.classifier.rbf import RBFClassifier

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results.md"
IMAGES = ROOT / "docs" / "img"


def plotted(results: Sequence[Result]) -> list[Result]:
    """The runs drawn as figures: M = 1 (as the paper's figures), the fixed networks and the
    paper's adaptive one; in Sec. 5.3 all noise-free tests and the noisy 26 -> 34 test."""
    keep = []
    for r in results:
        if r.window != 1 or r.network.learning not in (Learning.FIXED, Learning.ADAPTIVE):
            continue
        if r.scenario.order is not None:
            continue
        key = r.scenario.key
        if key.startswith("sec5") and key.endswith("noise2") and "26-34" not in key:
            continue
        keep.append(r)
    return keep


SETUP = """\
## How it was run

- **Data** (`simulator.datasets`, the engine model of docs/engine-model.md). Sec. 5.3: the
  `sec5` data set, Table 2's 20 throttle-step sets, each 17 states x 20 samples at 0.3 s
  across the transient after the step; training on the 18 sets other than 26 -> 34 and
  34 -> 26 deg. The third test set, throttle constant at 30 deg, is not in Table 2; this
  benchmark makes it in the same layout (17 states x 20 samples at 0.3 s, each state's run
  started at its own steady state). "Noise 2 %" is Sec. 5.1's normal noise of 2 % of each
  sensor signal at the 30 deg reference, in training and test data alike. Sec. 6: the
  speed-controlled sets (PID, 0.5 s samples, 17 states x 60 samples = 30 s per state, one
  period of the 30 s saw-tooth or sine profiles) all with 2 % noise: the paper does not say
  which noise Sec. 6 used, and with a fixed reference the noise-free data of a state is one
  repeated point, too few distinct points for the k-means of 60-100 centres.
- **Networks** (`service.classifier.rbf.RBFClassifier`): k-means++ centres (seed below), P-nearest
  widths, least-squares weights, 4 inputs normalised by the 30 deg steady state (Sec. 5.1).
  Node counts: Sec. 5.3 4:60:17 fixed and adaptive, 4:150:17 fixed (Sec. 5.2). Sec. 6: the
  fixed networks as the figure captions state (100 in Fig. 12, 90 in Fig. 14, 60 in
  Fig. 17; not stated for Fig. 16 and 18, where 60 is used); the adaptive network 4:60:17
  throughout (the size of Sec. 5, and Sec. 7's 'much smaller network'); where the fixed one
  is larger, a fixed 4:60:17 is run too. On-line parameters: the classifier's defaults,
  `{params}`.
- **Decision** (`service.classifier.online.OnlineClassifier`, Fig. 4): residuals of eq. 10 over the
  last M samples against the no-fault target, a fault fires when its residual reaches
  r_t = 0.5 (eq. 11), the decided state is the fired fault with the largest residual, else
  no fault. Fixed networks are decided by the same rule.
- **Ways of running a network**: *fixed* (no adaptation); *adaptive* (the paper's Fig. 4:
  adapt after every sample toward the target of the state the classifier decided);
  *adaptive, service gates* (the service's defaults: learn only from samples whose decided
  output reaches r_t and that lie within 1.5x the training radius of a centre -- a
  departure from the paper); *adaptive, true-state target (diagnostic)* -- not the
  paper's method: decide without adapting, then adapt toward the true state. It shows what
  adaptation could reach if the target were always right.
- **Test order**: each test set is run as stored: the 17 states of Table 1 in order, one
  block per state (20 samples in Sec. 5.3, 60 in Sec. 6), as the paper's test sets and
  X_o of Fig. 5. The on-line classifier carries its adapted network and its residual window
  from block to block, so every state change (16 per set) is an abrupt jump from the end of
  one state's run to the start of the next, and what the adaptive network learnt in one
  block is where it starts the next. The order matters for the adaptive runs: they do not
  see the faults in random order or with no-fault stretches between them. As a check, the
  three noise-free Sec. 5.3 tests are also run with the blocks in reverse order (16 ... 0,
  "order check" below).
- **Metrics** (`bench.metrics.score`): misclassification = samples whose decided state is
  not the true one; false alarm = no-fault samples decided as a fault; missed detection =
  fault samples decided as no fault; isolation = fault samples decided as a fault whose
  fault family (leak, EGR, temperature or pressure sensor) is right; size error = mean
  |estimated - true| fault size (percentage points of Table 1's sizes) over the fault
  samples with the right family, the estimate being `Diagnosis.size_estimate_percent`;
  delay = samples from a state change until the first sample decided as the new state,
  averaged over the changes caught within their block ("changes caught"). "unknown" counts
  samples the classifier flagged as far from the trained region. "argmax misclass." is the
  misclassification had the largest output been decided instead of eq. 10-11 (not the
  paper's rule; it shows what the residual rule costs).
"""


def render(
    config: ExperimentConfig,
    results: Sequence[Result],
    command: str,
    wall_s: float,
    images: Sequence[Path],
    image_dir: Path | None,
    out: Path | None,
) -> str:
    claims = check_claims(config, results)
    params = ", ".join(
        f"{k}={v}" for k, v in RBFClassifier().get_params().items() if k != "n_hidden"
    )
    parts = [
        "# The paper's experiments, reproduced\n\n"
        "Generated by `bench/paper.py`; do not edit by hand.\n\n"
        f"- Command: `{command}`\n"
        f"- Run: {config.name}; seed {config.seed} (noise of every data set, k-means++ "
        f"seeding); M = {', '.join(map(str, config.windows))}; r_t = {config.threshold:g}\n"
        f"- Wall time: {wall_s:.0f} s on {os.cpu_count()} cores shared with other work "
        f"({platform.python_implementation()} {platform.python_version()}, "
        f"{platform.machine()})\n",
        _summary(claims),
        SETUP.format(params=params),
        "## The paper's claims and ours\n\n" + claims_table(claims, config.windows),
        analysis(config, results),
        "## Every scenario\n\n" + scenario_tables(results),
    ]
    if images:
        base = out.parent if out is not None else Path.cwd()
        links = "\n".join(f"- [{p.name}]({os.path.relpath(p, base)})" for p in images)
        parts.append(
            "## Plots\n\nThe 17 outputs over the test sequence, one panel per output (Table 1 "
            "order, 1 = no fault), M = 1, in the manner of Fig. 7-9 and 12-18: shading marks "
            f"the true state, red ticks the decided one.\n\n{links}"
        )
    return "\n\n".join(parts) + "\n"


def _summary(claims: Sequence[Claim]) -> str:
    def names(verdict: str) -> str:
        picked = [c.claim.split(" (")[0] for c in claims if c.verdict.startswith(verdict)]
        return "; ".join(picked) if picked else "none"

    return (
        "**In short.** Reproduced: "
        + names("reproduced")
        + ". Partly: "
        + names("partly")
        + ". Not reproduced: "
        + names("not reproduced")
        + ". The tables and the analysis below give the figures and the reasons."
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m bench.paper",
        description="Reproduce the paper's Sec. 5.3 and Sec. 6 experiments: fixed vs "
        "adaptive RBF classifiers, tables and plots.",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="reduced run (4 training sets, one test set, 30/60-node networks, no Sec. 6); "
        "prints only, unless --out/--img-dir are given",
    )
    parser.add_argument("--seed", type=int, default=0, help="data noise and k-means seed (0)")
    parser.add_argument(
        "--out", type=Path, default=None, help=f"markdown file to write (full run: {RESULTS})"
    )
    parser.add_argument(
        "--img-dir", type=Path, default=None, help=f"directory of the plots (full run: {IMAGES})"
    )
    parser.add_argument("--no-plots", action="store_true", help="write no plots")
    args = parser.parse_args(argv)
    if args.seed < 0:
        parser.error(f"--seed: {args.seed} must be >= 0")
    config = quick_config(args.seed) if args.quick else paper_config(args.seed)
    out = args.out if args.out is not None or args.quick else RESULTS
    image_dir = None if args.no_plots else args.img_dir
    if image_dir is None and not args.quick and not args.no_plots:
        image_dir = IMAGES
    command = " ".join(["python -m bench.paper", *(sys.argv[1:] if argv is None else argv)])

    started = time.perf_counter()
    with tqdm(total=total_work(config), desc="paper", unit="run", file=sys.stderr) as bar:
        results = run_experiments(config, progress=bar.update)

    images = []
    if image_dir is not None:
        from bench.plots import plot_name, plot_outputs  # matplotlib only when plotting

        for result in plotted(results):
            images.append(plot_outputs(result, image_dir / plot_name(result), config.threshold))
    wall_s = time.perf_counter() - started  # data, training, runs and plots
    text = render(config, results, command, wall_s, images, image_dir, out)
    print(text)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomically(out, text)
        print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
