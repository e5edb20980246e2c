"""The results of ``bench.experiments`` as markdown: per-scenario tables of every metric and
the paper's claims, each checked against our figures (pure: text in, text out)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from bench.experiments import ExperimentConfig, Learning, Result, Scenario
from bench.metrics import METRIC_COLUMNS, Metrics
from dbc.states import STATES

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
    head = ["network", "M", *(title for _, title in METRIC_COLUMNS), "unknown", "argmax misclass."]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        cells = [r.network.label, str(r.window)]
        cells += [_fmt(name, getattr(r.metrics, name), r.metrics) for name, _ in METRIC_COLUMNS]
        cells.append(str(r.unknown))
        cells.append(f"{100 * r.largest_output_misclassification:.1f} %")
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
    sec6 = [s for s in config.scenarios if s.section[0] == "6"]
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
        "Adaptive with M >= 3: no false alarms (false alarm rate shown; read it with the "
        "missed detection rate of the tables)",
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


# ---- the analysis: figures drawn from the results ---------------------------------------------


def _result(
    results: Sequence[Result], scenario: Scenario, learning: Learning, m: int
) -> Result | None:
    """The run of ``learning`` with M = ``m`` on ``scenario`` (for fixed: the smallest)."""
    picked = [
        r
        for r in results
        if r.scenario is scenario and r.network.learning is learning and r.window == m
    ]
    return min(picked, key=lambda r: r.network.n_hidden) if picked else None


def self_confirmation_example(results: Sequence[Result]) -> str | None:
    """A state block of a Sec. 5.3 test where the fixed network reached the true state and
    the adaptive one (same size, M = 1) never did: the adaptation's self-confirmation."""
    for scenario in _scenarios(results):
        if scenario.section != "5.3":
            continue
        fixed = _result(results, scenario, Learning.FIXED, 1)
        adaptive = _result(results, scenario, Learning.ADAPTIVE, 1)
        if fixed is None or adaptive is None:
            continue
        for state in range(1, len(STATES)):
            rows = np.flatnonzero(fixed.true_states == state)
            right = np.flatnonzero(fixed.decided[rows] == state)
            if right.size and not np.any(adaptive.decided[rows] == state):
                return (
                    f"In the test '{scenario.title}', block '{STATES[state].name}': the "
                    f"fixed network's output {state + 1} reaches r_t at the block's sample "
                    f"{int(right[0]) + 1} and peaks at {fixed.outputs[rows, state].max():.2f}; "
                    f"the adaptive network, taught 'no fault' by the block's first samples, "
                    f"peaks at {adaptive.outputs[rows, state].max():.2f} and never decides it."
                )
    return None


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return float(np.mean(finite)) if finite else math.nan


def analysis(config: ExperimentConfig, results: Sequence[Result]) -> str:
    """Why the claims do (not) reproduce, with the figures of this run."""

    def avg(section: Callable[[Scenario], bool], learning: Learning, attr: str, m: int = 1) -> str:
        values = []
        for s in config.scenarios:
            if section(s):
                r = _result(results, s, learning, m)
                if r is not None:
                    source = r.metrics if hasattr(r.metrics, attr) else r
                    values.append(getattr(source, attr))
        value = _mean(values)
        return "n/a" if math.isnan(value) else f"{100 * value:.0f} %"

    def sec5(s: Scenario) -> bool:
        return s.section == "5.3"

    def sec6(s: Scenario) -> bool:
        return s.section[0] == "6"

    items = [
        "## Analysis: why the adaptive claims do not reproduce here\n\n"
        "The verdicts above are computed from the tables below. Averages quoted here are over "
        "the Sec. 5.3 tests in Table 1 order (3 test sets x 2 noise levels) at M = 1.",
        "1. **The paper's adaptation learns its own decisions.** In Fig. 4 the on-line target "
        "is the state the classifier has just decided. A sample decided wrongly is learnt "
        "under the wrong label, which makes the same decision likelier for the next sample "
        "of that state: the adaptation can sharpen what the network already decides, it "
        "cannot correct it. Our fixed networks report most fault samples as 'no fault' "
        f"(missed detection: fixed small {avg(sec5, Learning.FIXED, 'missed_detection')}), "
        "so the adaptive network is taught, sample after sample, that the faulty engine is "
        "healthy (its missed detection: "
        f"{avg(sec5, Learning.ADAPTIVE, 'missed_detection')}; misclassification "
        f"{avg(sec5, Learning.ADAPTIVE, 'misclassification')} against the fixed network's "
        f"{avg(sec5, Learning.FIXED, 'misclassification')}). "
        + (self_confirmation_example(results) or ""),
        "2. **The paper's figures look like adaptation toward the true state.** Fig. 7, 9 and "
        "13-18 show the adaptive network right nearly everywhere, with errors only as peaks "
        "at the state changes. That is what a network adapted toward the *true* state "
        "would show; the text's 'changed to the target vector corresponding to the occurred "
        "fault' allows that reading, and in a simulation the occurred fault is known (on an "
        "engine it is not). Our diagnostic run with the true target does better than the "
        "fixed network (Sec. 5.3 misclassification "
        f"{avg(sec5, Learning.ORACLE, 'misclassification')}, Sec. 6 "
        f"{avg(sec6, Learning.ORACLE, 'misclassification')} against fixed "
        f"{avg(sec6, Learning.FIXED, 'misclassification')}), but still not as well as the "
        "paper's figures: with the classifier's default on-line settings (listed above) the "
        "outputs need many samples of a block to cross r_t (see its delays), and a "
        "20-sample block of Sec. 5.3 often ends first. We did not tune them to match.",
        "3. **The fixed networks' claims hold.** The small fixed network misclassifies most "
        "samples; the large one fewer; neither is usable. The residual rule of eq. 10-11 "
        "costs them too: a fault is reported only when its output reaches 0.5, which "
        "least-squares outputs on one-hot targets seldom do between trained points, so many "
        "samples whose largest output is the right fault are still reported as 'no fault' "
        "(fixed small network: misclassification "
        f"{avg(sec5, Learning.FIXED, 'misclassification')} by eq. 10-11, "
        f"{avg(sec5, Learning.FIXED, 'largest_output_misclassification')} had the largest "
        "output decided, column 'argmax misclass.'). "
        "With 2 % noise the fixed small network misclassifies "
        f"{avg(lambda s: sec5(s) and s.test.noise > 0, Learning.FIXED, 'misclassification')}"
        " of the samples against "
        f"{avg(lambda s: sec5(s) and s.test.noise == 0, Learning.FIXED, 'misclassification')}"
        " without (the paper: 'similar classification results'). M = 3 removes "
        "isolated peaks (the few false alarms at M = 1 go) but delays each decision by up "
        "to two samples and, for the paper's adaptive scheme, prolongs the self-teaching.",
        "4. **An RBF network cannot adapt where no node is excited.** Ref1 -> Ref3 moves the "
        "engine speed (and throttle) by a third of the normalisation value, far outside the "
        "trained region: every Gaussian output is close to 0, every state is reported as "
        "'no fault', and neither width descent nor RLS has a regressor to work with (both "
        "scale with the hidden outputs), so not even the true-state target helps. The "
        "service's novelty gate flags "
        + _unknown_share(results, "sec6-ref1-ref3")
        + " of those test samples as unknown. The paper's success there implies test data "
        "that overlapped its training data far more than ours do.",
        "5. **The order of the test sequence matters for the adaptive network.** With the "
        "state blocks reversed (faults first, 'no fault' last) the adaptive network's "
        "misclassification changes: " + _order_effect(results) + ". The fixed network "
        "is affected only through the residual window at the block boundaries.",
        "6. **The service's gates** (learn only from confident decisions near the trained "
        "region) keep the adaptive network from teaching itself 'no fault': it stays close "
        "to the fixed network, sometimes slightly better "
        f"(Sec. 5.3 {avg(sec5, Learning.GATED, 'misclassification')}, Sec. 6 "
        f"{avg(sec6, Learning.GATED, 'misclassification')}), but it does not deliver the "
        "paper's gains either.",
    ]
    return "\n\n".join(items)


def _unknown_share(results: Sequence[Result], key: str) -> str:
    for r in results:
        if r.scenario.key == key and r.network.learning is Learning.GATED:
            return f"{r.unknown} of {r.metrics.samples}"
    return "n/a"


def _order_effect(results: Sequence[Result]) -> str:
    parts = []
    for r in results:
        if r.scenario.order is None or r.network.learning is not Learning.ADAPTIVE:
            continue
        if r.window != 1:
            continue
        base_key = r.scenario.key.removesuffix("-reversed")
        base = [
            b
            for b in results
            if b.scenario.key == base_key
            and b.network.learning is Learning.ADAPTIVE
            and b.window == 1
        ]
        if base:
            parts.append(
                f"{base[0].scenario.title}: {100 * base[0].metrics.misclassification:.0f} % "
                f"in Table 1 order, {100 * r.metrics.misclassification:.0f} % reversed"
            )
    return "; ".join(parts) if parts else "not run"
