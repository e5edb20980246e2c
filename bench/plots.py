"""Plots in the manner of the paper's Fig. 7-9 and 12-18: the 17 network outputs over the
test sequence, one panel per output, with the samples where that state is the true one
shaded and the samples where the classifier decided it marked."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bench.experiments import Result  # noqa: E402
from dbc.states import STATES  # noqa: E402
from infra.atomic_file import atomic_path  # noqa: E402

__all__ = ["plot_outputs", "plot_name"]


def plot_name(result: Result) -> str:
    learning = result.network.learning.name.lower()
    return f"paper-{result.scenario.key}-{learning}-{result.network.n_hidden}.png"


def plot_outputs(result: Result, path: Path, threshold: float = 0.5) -> Path:
    """Write the 17-panel figure of ``result`` to ``path`` (PNG, atomically)."""
    outputs = result.outputs
    n = len(outputs)
    t = np.arange(1, n + 1)
    fig, axes = plt.subplots(len(STATES), 1, figsize=(8.0, 13.0), sharex=True)
    for j, ax in enumerate(axes):
        true_here = result.true_states == j
        ax.fill_between(
            t, -0.5, 1.5, where=true_here, step="mid", color="tab:green", alpha=0.18, lw=0
        )
        ax.plot(t, outputs[:, j], color="tab:blue", lw=0.8)
        ax.axhline(threshold, color="grey", lw=0.5, ls="--")
        decided_here = np.flatnonzero(result.decided == j) + 1
        ax.plot(decided_here, np.full(len(decided_here), 1.25), "|", color="tab:red", ms=4)
        ax.set_ylim(-0.5, 1.5)
        ax.set_yticks([0, 1])
        ax.tick_params(labelsize=6)
        ax.set_ylabel(f"{j + 1}", rotation=0, fontsize=7, labelpad=8, va="center")
    axes[-1].set_xlabel("test sample (17 states x block, in Table 1 order)", fontsize=8)
    m = result.metrics
    fig.suptitle(
        f"Sec. {result.scenario.section}: {result.scenario.title}\n"
        f"{result.network.label}, M = {result.window}, r_t = {threshold:g}: "
        f"misclassification {m.misclassification:.0%}\n"
        "blue: output; green: true state; red ticks: decided state; dashed: r_t",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.96), h_pad=0.1)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with atomic_path(path) as temporary:
            fig.savefig(temporary, dpi=72, format="png")
    finally:
        plt.close(fig)
    return path
