"""The paper-reproduction pipeline (bench.paper) on a reduced run: real engine simulation,
real classifier, real on-line runs; and the metrics on sequences scored by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.experiments import Learning, quick_config, run_experiments
from bench.metrics import METRIC_COLUMNS, score
from bench.paper import render
from bench.plots import plot_name, plot_outputs
from bench.report import check_claims, scenario_tables
from dbc.states import state_by_slug

LEAK_5 = state_by_slug("leak-5").index
LEAK_10 = state_by_slug("leak-10").index
EGR_25 = state_by_slug("egr-25-closed").index


def test_metrics_of_a_sequence_scored_by_hand():
    truth = [0, 0, LEAK_5, LEAK_5, LEAK_5, EGR_25, EGR_25]
    decided = [0, LEAK_5, 0, LEAK_10, LEAK_5, EGR_25, 0]
    sizes = [0.0, 5.0, 0.0, 10.0, 6.0, 25.0, 0.0]
    m = score(truth, decided, sizes, sample_s=0.5)
    assert m.misclassification == pytest.approx(4 / 7)
    assert m.false_alarm == pytest.approx(1 / 2)  # one of the two no-fault samples
    assert m.missed_detection == pytest.approx(2 / 5)  # samples 2 and 6
    # detected fault samples 3, 4, 5: all of the right family (leak 10 is still a leak)
    assert m.isolation_accuracy == pytest.approx(1.0)
    assert m.size_error_pp == pytest.approx((5.0 + 1.0 + 0.0) / 3)
    # change to leak 5 at sample 2: first right at sample 4 (2 samples); to EGR at 5: at once
    assert (m.changes, m.changes_caught) == (2, 2)
    assert m.delay_samples == pytest.approx(1.0)
    assert m.delay_s == pytest.approx(0.5)


def test_a_change_never_caught_is_left_out_of_the_delay_and_counted():
    m = score([0, LEAK_5, LEAK_5, EGR_25], [0, 0, LEAK_5, 0], [0.0] * 4, sample_s=0.3)
    assert (m.changes, m.changes_caught) == (2, 1)
    assert m.delay_samples == pytest.approx(1.0)
    assert math.isnan(score([LEAK_5], [LEAK_5], [5.0], 0.3).false_alarm)  # no no-fault sample


@pytest.fixture(scope="module")
def reduced():
    config = quick_config(seed=0, n_hidden=20, large=30, train_steps=((22, 30), (38, 30)))
    return config, run_experiments(config)


def test_reduced_run_scores_every_network_with_every_metric(reduced):
    config, results = reduced
    (scenario,) = config.scenarios
    assert len(results) == len(scenario.networks) * len(config.windows)
    for r in results:
        assert r.metrics.samples == 17 * 20
        assert r.outputs.shape == (340, 17)
        assert 0.0 <= r.metrics.misclassification <= 1.0
        assert r.metrics.changes == 16
    header = scenario_tables(results).splitlines()
    table_head = next(line for line in header if line.startswith("| network"))
    for _, title in METRIC_COLUMNS:
        assert title in table_head
    rows = [line for line in header if line.startswith("| ") and "4:" in line]
    assert len(rows) == len(results)


def test_on_the_reduced_run_adaptation_is_no_worse_than_the_fixed_network(reduced):
    config, results = reduced

    def misclassification(learning: Learning, m: int) -> float:
        (r,) = [
            r
            for r in results
            if r.network.learning is learning and r.window == m and r.network.n_hidden == 20
        ]
        return r.metrics.misclassification

    for m in config.windows:
        fixed = misclassification(Learning.FIXED, m)
        assert misclassification(Learning.GATED, m) <= fixed
        assert misclassification(Learning.ORACLE, m) <= fixed


def test_report_has_the_claims_and_a_plot_is_written(reduced, tmp_path):
    config, results = reduced
    claims = check_claims(config, results)
    assert {c.verdict.split(" ")[0] for c in claims} <= {"reproduced", "not", "partly"}
    image = plot_outputs(results[0], tmp_path / plot_name(results[0]))
    assert image.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = render(config, results, "python -m bench.paper --quick", 1.0, [image], tmp_path, None)
    assert "## The paper's claims and ours" in text
    assert f"seed {config.seed}" in text
    assert image.name in text
    assert np.isfinite(results[0].outputs).all()
