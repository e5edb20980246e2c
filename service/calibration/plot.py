"""The calibration report drawn as a PNG (matplotlib, the ``plot`` extra)."""

from __future__ import annotations

import io

import numpy as np

from service.calibration.report import CalibrationReport
from service.replay.plot import PlotUnavailable

__all__ = ["plot_calibration"]


def plot_calibration(report: CalibrationReport) -> bytes:
    """Range covered (throttle x speed, coloured by pressure residual), the residual against
    speed and pressure, and its spread by region."""
    try:
        import matplotlib
    except ImportError:
        raise PlotUnavailable(
            "the plot needs matplotlib: pip install 'airpath-fdi[plot]' (or --no-plot)"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = {k: np.asarray(v) for k, v in report.residuals.items()}
    r = 100.0 * data["pressure"]
    figure, axes = plt.subplots(2, 2, figsize=(11, 8))
    points = axes[0, 0].scatter(
        data["engine_speed_krpm"],
        data["throttle_deg"],
        c=r,
        s=6,
        cmap="coolwarm",
        vmin=-10,
        vmax=10,
    )
    figure.colorbar(points, ax=axes[0, 0], label="pressure residual %")
    axes[0, 0].set(xlabel="engine speed krpm", ylabel="throttle signal deg", title="range covered")
    axes[0, 1].scatter(data["manifold_pressure_bar"], r, s=4, alpha=0.5)
    axes[0, 1].set(xlabel="manifold pressure bar", ylabel="pressure residual %")
    axes[1, 0].scatter(data["engine_speed_krpm"], r, s=4, alpha=0.5)
    axes[1, 0].set(xlabel="engine speed krpm", ylabel="pressure residual %")
    names = [n for n, g in report.regions.items() if g["pressure"]["samples"]]
    for k, name in enumerate(names):
        s = report.regions[name]["pressure"]
        axes[1, 1].plot([k, k], [s["p5_percent"], s["p95_percent"]], lw=6, color="tab:blue")
        axes[1, 1].plot(k, s["median_percent"], "k_", ms=14)
    axes[1, 1].set_xticks(range(len(names)), names, fontsize=8)
    axes[1, 1].set(ylabel="pressure residual % (p5-p95, median)", title="by region")
    for axis in axes.ravel():
        axis.grid(alpha=0.3)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=90)
    plt.close(figure)
    return buffer.getvalue()
