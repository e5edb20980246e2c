"""Regenerate the engine model's figures in docs/img/ (``python -m bench.engine_plots``).

- engine-step.png: the open-loop response to a 22 -> 38 deg throttle step (Table 2's widest);
- engine-fault-<family>.png: each fault family at its four Table 1 sizes, injected at 5 s
  into the engine running at 30 deg, on the four measured signals (noise-free);
- engine-pid.png: the PID following the sinusoidal speed reference of Sec. 6.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dbc.states import STATES, Fault, FaultFamily  # noqa: E402
from simulator import model  # noqa: E402
from simulator.modes import Constant, OperatingMode, Sine, Step  # noqa: E402
from simulator.params import DEFAULT_PARAMETERS  # noqa: E402
from simulator.simulation import EngineSimulation, Measurement  # noqa: E402

LABELS = {
    "throttle_deg": "throttle [deg]",
    "manifold_pressure_bar": "p_i [bar]",
    "manifold_temperature_k": "T_i [K]",
    "engine_speed_krpm": "n [krpm]",
}
STEP_AT_S = 2.0
FAULT_AT_S = 5.0


def _axes(title: str) -> tuple[plt.Figure, np.ndarray]:
    fig, axes = plt.subplots(4, 1, figsize=(7.5, 8.5), sharex=True)
    fig.suptitle(title)
    for ax, column in zip(axes, Measurement.COLUMNS, strict=True):
        ax.set_ylabel(LABELS[column])
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    return fig, axes


def plot_step(out: Path) -> Path:
    sim = EngineSimulation(mode=OperatingMode(throttle=Step(initial=22, final=38, at_s=STEP_AT_S)))
    times = np.arange(0.0, 16.0, 0.02)
    x = sim.sample(times)
    final = model.steady_state(DEFAULT_PARAMETERS, 38.0).state
    start = model.steady_state(DEFAULT_PARAMETERS, 22.0).state
    fig, axes = _axes("Open loop: throttle step 22 -> 38 deg at 2 s (no fault, no noise)")
    for k, ax in enumerate(axes):
        ax.plot(times, x[:, k], color="C0")
    for k, (a, b) in enumerate(
        (
            (start.manifold_pressure_bar, final.manifold_pressure_bar),
            (start.manifold_temperature_k, final.manifold_temperature_k),
            (start.engine_speed_krpm, final.engine_speed_krpm),
        ),
        start=1,
    ):
        band = 0.02 * abs(b - a) if abs(b - a) > 1e-9 else 0.5
        axes[k].axhspan(b - band, b + band, color="C2", alpha=0.15, label="2 % band")
    for ax in axes:
        ax.axvline(STEP_AT_S + 6.0, color="C3", ls="--", lw=0.8, label="step + 6 s")
    axes[3].legend(loc="lower right")
    return _save(fig, out / "engine-step.png")


def plot_fault_family(family: FaultFamily, out: Path) -> Path:
    states = [s for s in STATES if s.family is family]
    fig, axes = _axes(f"{family.value} fault at {FAULT_AT_S:g} s, throttle 30 deg (no noise)")
    times = np.arange(0.0, 20.0, 0.02)
    runs: list[tuple[str, list[Fault]]] = [("no fault", [])]
    runs += [(s.name, [s.fault(FAULT_AT_S)]) for s in states]
    for label, faults in runs:
        sim = EngineSimulation(mode=OperatingMode(throttle=Constant(value=30.0)), faults=faults)
        x = sim.sample(times)
        for k, ax in enumerate(axes):
            ax.plot(times, x[:, k], label=label, lw=1.6 if not faults else 1.0)
    axes[0].legend(loc="upper left", fontsize=7, ncol=2)
    return _save(fig, out / f"engine-fault-{family.value}.png")


def plot_pid(out: Path) -> Path:
    reference = Sine(low=2.5, high=3.5, period_s=30.0)
    sim = EngineSimulation(mode=OperatingMode(speed_reference=reference))
    times = np.arange(0.0, 60.0, 0.05)
    x = sim.sample(times)
    fig, axes = _axes("Closed loop: PID on the throttle, sinusoidal reference 2.5-3.5 krpm")
    for k, ax in enumerate(axes):
        ax.plot(times, x[:, k], color="C0")
    axes[3].plot(times, [reference(t) for t in times], color="C1", ls="--", label="reference")
    axes[3].legend(loc="lower right")
    return _save(fig, out / "engine-pid.png")


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("docs/img"), help="output directory")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    written = [plot_step(args.out), plot_pid(args.out)]
    for family in FaultFamily:
        if family is not FaultFamily.NONE:
            written.append(plot_fault_family(family, args.out))
    for path in written:
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
