"""The results of ``bench.experiments`` as markdown: per-scenario tables of every metric and
the paper's claims, each checked against our figures (pure: text in, text out)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from bench.experiments import ExperimentConfig, Learning, Result, Scenario
from bench.metrics import METRIC_COLUMNS, Metrics

__all__ = ["Claim", "check_claims", "results_table", "scenario_tables", "claims_table"]

RATES = {"misclassification", "false_alarm", "missed_detection", "isolation_accuracy"}


def _fmt(name: str, value: float | int, metrics: Metrics) -> str:
    if name == "changes_caught":
        return f"{metrics.changes_caught}/{metrics.changes}"
    if isinstance(value, float) and math.isnan(value):
        return "n/a"
    if name in RATES:
        return f"{100 * value:.1f} %"
    if name == "delay_samples":
        return f"{value:.2f}"
    return f"{value:.2f}"


def results_table(results: Sequence[Result]) -> str:
    """One markdown table: a row per (network, M) of the given results."""
    head = ["network", "M", *(title for _, title in METRIC_COLUMNS), "unknown"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        cells = [r.network.label, str(r.window)]
        cells += [_fmt(name, getattr(r.metrics, name), r.metrics) for name, _ in METRIC_COLUMNS]
        cells.append(str(r.unknown))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def scenario_tables(results: Sequence[Result]) -> str:
    """A heading, the training/test data, the paper's report and the table per scenario."""
    blocks = []
    for scenario in _scenarios(results):
        mine = [r for r in results if r.scenario is scenario]
        sources = "; ".join(f"{n.label}: {n.source}" for n in scenario.networks if n.source)
        blocks.append(
            f"### Sec. {scenario.section}: {scenario.title}\n\n"
            f"Train: {scenario.train.label}. Test: {scenario.test.label} "
            f"({mine[0].metrics.samples} samples of {mine[0].sample_s:g} s). "
            f"Node counts from the paper: {sources or 'none stated'}.\n\n"
            f"Paper ({scenario.figure}): {scenario.paper}\n\n" + results_table(mine)
        )
    return "\n\n".join(blocks)


def _scenarios(results: Sequence[Result]) -> list[Scenario]:
    seen: list[Scenario] = []
    for r in results:
        if r.scenario not in seen:
            seen.append(r.scenario)
    return seen


# ---- the paper's claims -----------------------------------------------------------------------


@dataclass(frozen=True)
class Claim:
    claim: str
    paper: str
    ours: str
    verdict: str  # "reproduced", "not reproduced", "partly", "not run"


Lookup = Callable[[Scenario, Learning, int | None, int], Metrics | None]


def _lookup(results: Sequence[Result]) -> Lookup:
    def get(scenario: Scenario, learning: Learning, n_hidden: int | None, m: int) -> Metrics | None:
        for r in results:
            if (
                r.scenario is scenario
                and r.network.learning is learning
                and (n_hidden is None or r.network.n_hidden == n_hidden)
                and r.window == m
            ):
                return r.metrics
        return None

    return get


def _pct(m: Metrics | None, attr: str = "misclassification") -> str:
    return "-" if m is None else f"{100 * getattr(m, attr):.1f} %"


def _verdict(flags: list[bool]) -> str:
    if not flags:
        return "not run"
    if all(flags):
        return "reproduced"
    if not any(flags):
        return "not reproduced"
    return f"partly ({sum(flags)} of {len(flags)})"


def check_claims(config: ExperimentConfig, results: Sequence[Result]) -> list[Claim]:
    """Each claim of Sec. 5.3 and 6 with our figures (M = 1 / M = 3) and a verdict. The
    criteria for words like 'not acceptable' are stated in the claim's text."""
    get = _lookup(results)
    windows = config.windows
    sec5 = [s for s in config.scenarios if s.section == "5.3"]
    sec6 = [s for s in config.scenarios if s.section != "5.3"]
    claims: list[Claim] = []

    def sizes(s: Scenario) -> tuple[int, int]:
        fixed = sorted({n.n_hidden for n in s.networks if n.learning is Learning.FIXED})
        adaptive = next(n.n_hidden for n in s.networks if n.learning is Learning.ADAPTIVE)
        return adaptive, fixed[-1]

    def row(
        claim: str,
        paper: str,
        scenarios: list[Scenario],
        show: Callable[[Scenario, int], str],
        holds: Callable[[Scenario, int], bool | None],
    ) -> None:
        ours, flags = [], []
        for s in scenarios:
            parts = " / ".join(show(s, m) for m in windows)
            ours.append(f"{s.title}: {parts}")
            for m in windows:
                flag = holds(s, m)
                if flag is not None:
                    flags.append(flag)
        claims.append(Claim(claim, paper, "<br>".join(ours), _verdict(flags)))

    def mis(s: Scenario, learning: Learning, n: int | None, m: int) -> float:
        metrics = get(s, learning, n, m)
        return math.nan if metrics is None else metrics.misclassification

    row(
        "Fixed small network not acceptable (we read: misclassification above 10 %)",
        "Fig. 6 (4:60:17)",
        sec5,
        lambda s, m: _pct(get(s, Learning.FIXED, sizes(s)[0], m)),
        lambda s, m: mis(s, Learning.FIXED, sizes(s)[0], m) > 0.10,
    )
    row(
        "Fixed large network better than fixed small (misclassification lower)",
        "Fig. 8 (4:150:17) vs Fig. 6",
        sec5,
        lambda s, m: (
            f"{_pct(get(s, Learning.FIXED, sizes(s)[1], m))} vs "
            f"{_pct(get(s, Learning.FIXED, sizes(s)[0], m))}"
        ),
        lambda s, m: (
            mis(s, Learning.FIXED, sizes(s)[1], m) < mis(s, Learning.FIXED, sizes(s)[0], m)
        ),
    )
    row(
        "Adaptive small network better than fixed large (misclassification lower)",
        "Fig. 7-9 vs Fig. 8",
        sec5,
        lambda s, m: (
            f"{_pct(get(s, Learning.ADAPTIVE, None, m))} vs "
            f"{_pct(get(s, Learning.FIXED, sizes(s)[1], m))}"
        ),
        lambda s, m: mis(s, Learning.ADAPTIVE, None, m) < mis(s, Learning.FIXED, sizes(s)[1], m),
    )
    row(
        "Adaptive small network classifies clearly (we read: misclassification below 10 %)",
        "Fig. 7, 9: 'clearly classifies the faults'",
        sec5,
        lambda s, m: _pct(get(s, Learning.ADAPTIVE, None, m)),
        lambda s, m: mis(s, Learning.ADAPTIVE, None, m) < 0.10,
    )

    def false_alarm(s: Scenario, m: int) -> str:
        return _pct(get(s, Learning.ADAPTIVE, None, m), "false_alarm")

    def zero_false_alarm(s: Scenario, m: int) -> bool | None:
        metrics = get(s, Learning.ADAPTIVE, None, m)
        return None if m < 3 or metrics is None else metrics.false_alarm == 0.0

    row(
        "Adaptive with M >= 3: no false alarms (false alarm rate shown)",
        "Sec. 5.3 text",
        sec5,
        false_alarm,
        zero_false_alarm,
    )
    if sec6:
        row(
            "Sec. 6: adaptive better than fixed (misclassification, adaptive vs fixed as "
            "in the figure)",
            "Fig. 12-18",
            sec6,
            lambda s, m: (
                f"{_pct(get(s, Learning.ADAPTIVE, None, m))} vs "
                f"{_pct(get(s, Learning.FIXED, sizes(s)[1], m))}"
            ),
            lambda s, m: (
                mis(s, Learning.ADAPTIVE, None, m) < mis(s, Learning.FIXED, sizes(s)[1], m)
            ),
        )
        for key, bound, figure in (
            ("sec6-saw-sine", 0.08, "Fig. 14"),
            ("sec6-all", 0.05, "Fig. 18"),
        ):
            picked = [s for s in sec6 if s.key == key]

            def below(s: Scenario, m: int, bound: float = bound) -> bool:
                return mis(s, Learning.ADAPTIVE, None, m) < bound

            row(
                f"Adaptive misclassification below {bound:.0%}",
                figure,
                picked,
                lambda s, m: _pct(get(s, Learning.ADAPTIVE, None, m)),
                below,
            )
    return claims


def claims_table(claims: Sequence[Claim], windows: Sequence[int]) -> str:
    ms = " / ".join(f"M = {m}" for m in windows)
    lines = [
        f"| claim | paper | ours ({ms}) | verdict |",
        "|---|---|---|---|",
    ]
    for c in claims:
        lines.append(f"| {c.claim} | {c.paper} | {c.ours} | **{c.verdict}** |")
    return "\n".join(lines)
