"""The replay's plot: the four measurements, the classifier's decided state and the DTC events
on one time axis (PNG bytes, matplotlib; the optional ``plot`` dependency). Writing the file
is the command's (service/commands/replay.py)."""

from __future__ import annotations

import io
import math

from service.replay import report as replay_report
from service.replay.report import ReplayReport

__all__ = ["PlotUnavailable", "plot_replay"]

_PANELS = (
    ("throttle angle [deg]", 0, 1.0),
    ("manifold pressure [bar]", 1, 1.0),
    ("manifold temperature [K]", 2, 1.0),
    ("engine speed [rpm]", 3, 1000.0),
)
_STATES = (
    "none",
    "leak",
    "egr",
    "temp-sensor",
    "pressure-sensor",
    replay_report.MAP_THROTTLE_STATE,
    replay_report.NOT_ENABLED,
    replay_report.UNKNOWN,
    replay_report.ENGINE_OFF,
    replay_report.NO_SAMPLE,
)
_EVENT_STYLE = {"pending": ("tab:orange", "--"), "confirmed": ("tab:red", "-")}
_HEALED_STYLE = ("tab:green", ":")


class PlotUnavailable(RuntimeError):
    """matplotlib is not installed."""


def plot_replay(report: ReplayReport, *, title: str | None = None) -> bytes:
    """``report`` drawn as a PNG image."""
    try:
        import matplotlib
    except ImportError:
        raise PlotUnavailable(
            "the plot needs matplotlib: pip install 'airpath-fdi[plot]' (or --no-plot)"
        ) from None
    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(len(_PANELS) + 1, 1, sharex=True, figsize=(11, 10))
    origin = report.time_origin_s
    times = [s.t_s - origin for s in report.samples]
    for axis, (label, index, scale) in zip(axes, _PANELS, strict=False):
        values = [math.nan if s.inputs is None else s.inputs[index] * scale for s in report.samples]
        axis.plot(times, values, lw=1.0, color="tab:blue")
        axis.set_ylabel(label, fontsize=8)
        axis.grid(alpha=0.3)
    state_axis = axes[-1]
    rows = [_STATES.index(s.state) if s.state in _STATES else len(_STATES) for s in report.samples]
    state_axis.step(times, rows, where="post", lw=1.0, color="black")
    state_axis.set_yticks(range(len(_STATES)), _STATES, fontsize=7)
    state_axis.set_ylabel("decided state", fontsize=8)
    state_axis.set_xlabel(
        "time since the log's first frame [s]" if origin else "time of the frames [s]"
    )
    state_axis.grid(alpha=0.3)
    labelled: set[str] = set()
    for event in report.events:
        if event.kind in _EVENT_STYLE:
            colour, style = _EVENT_STYLE[event.kind]
        elif event.kind == "pending-cleared":
            colour, style = _HEALED_STYLE
        else:
            continue
        name = f"{event.code} {'healed' if event.kind == 'pending-cleared' else event.kind}"
        for axis in axes:
            axis.axvline(
                event.t_s - origin,
                color=colour,
                ls=style,
                lw=1.2,
                label=name if axis is axes[0] and name not in labelled else None,
            )
        labelled.add(name)
    if labelled:
        axes[0].legend(fontsize=7, loc="upper right")
    figure.suptitle(title or f"replay of {report.log.get('path', '')}", fontsize=10)
    figure.tight_layout()
    image = io.BytesIO()
    figure.savefig(image, format="png", dpi=110)
    plt.close(figure)
    return image.getvalue()
