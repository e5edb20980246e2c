"""The on-line classifier (Fig. 4) with the shipped model on the real engine simulation.

The shipped model is trained on samples as the service forms them (the mean of a 0.5 s
period of 10 ms frames, docs/classifier.md "The shipped model"), so it is fed such samples;
the paper's claim of Sec. 5.3 is checked with the paper's 4:60:17 network and data."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from dbc.states import STATES, FaultFamily, state_by_slug
from service.classifier.model_io import default_model_path, load_model
from service.classifier.online import NonFiniteInputError, OnlineClassifier, size_estimate_percent
from service.classifier.training import train_classifier
from simulator.datasets import build_dataset, period_means
from simulator.modes import Constant, OperatingMode
from simulator.simulation import EngineSimulation

PRESSURE_OVER_20 = state_by_slug("pressure-over-20")


@pytest.fixture
def classifier(shipped: OnlineClassifier) -> OnlineClassifier:
    return copy.deepcopy(shipped)


def _run(state_slug: str, seconds: float, throttle_deg: float = 30.0, noise: float = 0.02):
    """Service samples (0.5 s period means of the frames, each with ``noise``) ending every
    0.3 s, of the engine at a constant throttle with one Table 1 state."""
    state = state_by_slug(state_slug)
    sim = EngineSimulation(
        mode=OperatingMode.open_loop(Constant(value=throttle_deg)),
        faults=[state.fault()] if state.index else [],
        noise_fraction=noise,
        seed=7,
    )
    return period_means(sim, 0.3 * np.arange(1, int(seconds / 0.3) + 1))


def _snapshot(c: OnlineClassifier) -> list[np.ndarray]:
    n = c.network
    return [n.widths_.copy(), n.weights_.copy(), n.covariance_.copy(), c.history.copy()]


def _assert_unchanged(before: list[np.ndarray], c: OnlineClassifier) -> None:
    for old, new in zip(before, _snapshot(c), strict=True):
        np.testing.assert_array_equal(old, new)


def test_adaptive_beats_fixed_on_the_papers_test_sets():
    """Sec. 5.3: same centres (one trained network, the paper's 4:60:17 on sec5 with 2 %
    noise per row), on the two held-out sec5 sets."""
    sec5 = build_dataset("sec5")
    paper = train_classifier(sec5, [5, 14], n_hidden=60)
    data = sec5.subset([5, 14])  # 26 -> 34 and 34 -> 26 deg, noise 2 %
    errors = {}
    for adapt in (False, True):
        online = copy.deepcopy(paper)
        online.adapt = adapt
        errors[adapt] = sum(
            online.step(x).state != s for x, s in zip(data.X, data.state, strict=True)
        )
        if adapt:
            assert not np.array_equal(online.network.weights_, paper.network.weights_)
    assert errors[True] < errors[False]


def test_persistent_fault_keeps_being_reported_and_is_not_learned_as_normal(classifier):
    samples = _run("pressure-over-20", 90.0)  # 300 samples at one operating point
    first = classifier.step(samples[0])
    assert first.fired and first.state == PRESSURE_OVER_20.index

    states = [classifier.step(x).state for x in samples[1:]]
    assert np.mean(np.array(states) == PRESSURE_OVER_20.index) > 0.95
    assert states[-20:] == [PRESSURE_OVER_20.index] * 20
    # the adapted network, fixed now, still calls it that fault and not normal
    probe = copy.deepcopy(classifier)
    probe.adapt = False
    final = probe.step(samples[-1])
    assert final.state == PRESSURE_OVER_20.index
    assert final.outputs[PRESSURE_OVER_20.index] > final.outputs[0]
    assert final.outputs[0] < probe.threshold

    # without target modification (always learning 'no fault') the fault is learned as normal
    naive = load_model(default_model_path())
    no_fault = np.eye(len(STATES))[0]
    for x in samples:
        naive.network.adapt_one(naive.normaliser.normalise(x), no_fault)
    naive.adapt = False
    assert naive.step(samples[-1]).state == 0


def test_healthy_engine_gives_no_fault(classifier):
    decisions = [classifier.step(x) for x in _run("no-fault", 30.0)]
    assert all(d.state == 0 and d.family is FaultFamily.NONE for d in decisions)
    assert all(d.size_percent == 0.0 == d.size_estimate_percent for d in decisions)
    assert not any(d.unknown for d in decisions)


def test_diagnosis_fields(classifier):
    d = classifier.step(_run("pressure-over-20", 0.3)[0])
    assert d.state == PRESSURE_OVER_20.index
    assert d.family is FaultFamily.PRESSURE_SENSOR
    assert d.size_percent == pytest.approx(20.0)
    assert 10.0 <= d.size_estimate_percent <= 20.0
    assert d.outputs.shape == d.residuals.shape == (17,)
    # eq. 10 with M = 1 against the no-fault target
    target = np.eye(17)[0]
    np.testing.assert_allclose(d.residuals, np.abs(target - d.outputs))
    assert d.fired and d.residuals[d.state] >= classifier.threshold


def test_size_estimate_interpolates_within_the_family():
    outputs = np.zeros(17)
    leak10, leak15 = state_by_slug("leak-10").index, state_by_slug("leak-15").index
    outputs[leak10], outputs[leak15] = 0.6, 0.2
    outputs[state_by_slug("temp-over-20").index] = 0.9  # another family takes no part
    assert size_estimate_percent(leak10, outputs) == pytest.approx((0.6 * 10 + 0.2 * 15) / 0.8)
    under = state_by_slug("temp-under-20").index
    outputs[state_by_slug("temp-under-10").index] = 0.5
    outputs[under] = 0.5
    assert size_estimate_percent(under, outputs) == pytest.approx(-15.0)  # not mixed with over
    assert size_estimate_percent(0, outputs) == 0.0


def test_residual_window_averages_the_last_m_samples(shipped):
    samples = _run("temp-over-20", 3.0)
    fixed = copy.deepcopy(shipped)
    fixed.adapt = False
    errors = [np.abs(np.eye(17)[0] - fixed.step(x).outputs) for x in samples]
    windowed = OnlineClassifier(
        copy.deepcopy(shipped.network), shipped.normaliser, residual_window=3, adapt=False
    )
    for k, x in enumerate(samples):
        d = windowed.step(x)
        np.testing.assert_allclose(d.residuals, np.mean(errors[max(0, k - 2) : k + 1], axis=0))


def test_fixed_classifier_does_not_change(classifier):
    classifier.adapt = False
    weights = classifier.network.weights_.copy()
    for x in _run("leak-20", 3.0):
        classifier.step(x)
    np.testing.assert_array_equal(weights, classifier.network.weights_)


def test_non_finite_input_raises_and_changes_nothing(classifier):
    x = _run("no-fault", 0.3)[0]
    classifier.step(x)
    before = _snapshot(classifier)
    seen = classifier.samples_seen
    for bad_value in (np.nan, np.inf):
        bad = x.copy()
        bad[2] = bad_value
        with pytest.raises(NonFiniteInputError, match="manifold_temperature_k"):
            classifier.step(bad)
    with pytest.raises(ValueError, match="expected 4 measurements"):
        classifier.step(x[:3])
    _assert_unchanged(before, classifier)
    assert classifier.samples_seen == seen


def test_input_far_outside_training_is_flagged_and_not_learned(classifier):
    inside = classifier.step(_run("no-fault", 0.3)[0])
    assert not inside.unknown
    before = _snapshot(classifier)[:3]
    # manifold pressure three times its reference: nothing like any trained state
    far = np.array([30.0, 3 * classifier.normaliser.steady_state[1], 330.0, 3.3])
    d = classifier.step(far)
    assert d.unknown
    for old, new in zip(before, _snapshot(classifier)[:3], strict=True):
        np.testing.assert_array_equal(old, new)


def test_covariance_stays_bounded_over_a_long_run_at_one_operating_point(classifier):
    cap = classifier.network.covariance_trace_max
    x = _run("pressure-over-20", 0.3, noise=0.0)[0]  # a detected fault, so it is learned
    for _ in range(800):  # the engine parked at one point: phi never changes
        classifier.step(x)
    trace = float(np.trace(classifier.network.covariance_))
    assert trace <= cap * (1 + 1e-9)
    assert trace > 0.5 * cap  # the cap was reached: without it P would have wound up
    assert np.all(np.isfinite(classifier.network.weights_))
    assert classifier.step(x).state == PRESSURE_OVER_20.index
    healthy = _run("no-fault", 0.3, noise=0.0)[0]
    assert classifier.step(healthy).state == 0


def test_rejects_a_network_without_the_17_states(shipped):
    from service.classifier.rbf import RBFClassifier

    rng = np.random.default_rng(0)
    net = RBFClassifier(n_hidden=5).fit(rng.normal(size=(40, 4)), np.repeat([0, 1], 20))
    with pytest.raises(ValueError, match="not the 17 Table 1 states"):
        OnlineClassifier(net, shipped.normaliser)
