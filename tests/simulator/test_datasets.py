"""The paper's data sets: registry, shapes, labels, determinism, files and the CLI."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dbc.states import STATES, state_by_slug
from simulator import model
from simulator.cli import main
from simulator.datasets import (
    DATASETS,
    TABLE2_STEPS,
    Dataset,
    _run_seed,
    build_dataset,
    build_datasets,
    get_spec,
    load_dataset,
)
from simulator.params import DEFAULT_PARAMETERS
from simulator.simulation import EngineSimulation

SEC6 = [
    "ref-2.5",
    "ref-3.0",
    "ref-3.5",
    "ref-sine",
    "ref-sawtooth",
    "load-sawtooth",
    "load-sine",
    "aged",
    "combined",
]


@pytest.fixture(scope="module")
def sec5_set0() -> Dataset:
    """Set 0 of sec5 (22 -> 26 deg), all 17 states, noise-free."""
    return build_dataset("sec5", seed=1, noise=0.0, set_ids=[0])


def test_registry_names_the_papers_sets():
    assert list(DATASETS) == ["sec5", *SEC6, "envelope", "envelope-ambient"]
    sec5 = get_spec("sec5")
    assert len(sec5.sets) == 20 and sec5.sample_s == 0.3
    assert [s.mode.throttle.start_value for s in sec5.sets] == [a for a, _ in TABLE2_STEPS]
    assert all(len(s.sample_times_s) == 20 for s in sec5.sets)
    assert sec5.runs() == 20 * 17
    for name in SEC6:
        spec = get_spec(name)
        assert spec.sample_s == 0.5 and spec.sets[0].mode.closed_loop
    assert get_spec("aged").sets[0].aged and get_spec("combined").sets[0].aged
    assert not get_spec("ref-3.0").sets[0].aged
    with pytest.raises(ValueError, match="unknown data set 'sec7'"):
        get_spec("sec7")


def test_table2_has_four_sets_per_start_angle_and_no_empty_step():
    starts = [a for a, _ in TABLE2_STEPS]
    assert sorted(set(starts)) == [22, 26, 30, 34, 38]
    assert all(starts.count(a) == 4 for a in set(starts))
    assert all(a != b and 22 <= b <= 38 for a, b in TABLE2_STEPS)


def test_sec5_set_shape_labels_and_times(sec5_set0):
    d = sec5_set0
    assert d.X.shape == (340, 4)
    np.testing.assert_array_equal(d.state, np.repeat(np.arange(17), 20))
    assert set(d.set_id.tolist()) == {0}
    np.testing.assert_allclose(d.t_s[:20], 0.3 * np.arange(1, 21))
    assert np.all(d.X[:, 0] == 26.0)  # the throttle after the step
    # the no-fault block runs from the 22 deg steady state towards the 26 deg one
    start = model.steady_state(DEFAULT_PARAMETERS, 22.0).state
    final = model.steady_state(DEFAULT_PARAMETERS, 26.0).state
    speed = d.X[:20, 3]
    assert start.engine_speed_krpm < speed[0] < speed[-1]
    assert speed[-1] == pytest.approx(final.engine_speed_krpm, rel=0.01)
    assert d.meta["sets"][0]["description"] == "throttle step 22 -> 26 deg"


def test_sensor_fault_blocks_are_the_healthy_block_times_the_factor(sec5_set0):
    d = sec5_set0
    healthy = d.X[d.state == 0]
    for slug, column in (("temp-over-20", 2), ("pressure-under-10", 1), ("pressure-over-20", 1)):
        state = state_by_slug(slug)
        block = d.X[d.state == state.index]
        expected = healthy.copy()
        expected[:, column] *= state.magnitude
        np.testing.assert_allclose(block, expected, rtol=1e-12)


def test_component_fault_blocks_differ_from_healthy(sec5_set0):
    d = sec5_set0
    healthy = d.X[d.state == 0]
    leak = d.X[d.state == state_by_slug("leak-20").index]
    egr = d.X[d.state == state_by_slug("egr-100-closed").index]
    assert np.all(leak[:, 1] < healthy[:, 1])
    assert np.all(egr[:, 2] < healthy[:, 2] - 10.0)


def test_build_is_deterministic_for_a_seed_and_noise_differs_between_seeds():
    a = build_dataset("sec5", seed=3, set_ids=[7], states=[0, 4, 16])
    b = build_dataset("sec5", seed=3, set_ids=[7], states=[0, 4, 16])
    c = build_dataset("sec5", seed=4, set_ids=[7], states=[0, 4, 16])
    np.testing.assert_array_equal(a.X, b.X)
    assert a.meta == b.meta
    assert not np.array_equal(a.X[:, 1:], c.X[:, 1:])
    np.testing.assert_array_equal(a.X[:, 0], c.X[:, 0])  # no noise on the throttle input
    np.testing.assert_array_equal(a.state, np.repeat([0, 4, 16], 20))
    assert a.meta["noise_fraction"] == 0.02 and a.meta["seed"] == 3


def test_sec6_fixed_reference_holds_the_speed_and_the_throttle_tells_the_leak():
    d = build_dataset("ref-3.5", noise=0.0, states=[0, 3])
    assert d.X.shape == (120, 4)
    np.testing.assert_allclose(d.t_s[:60], 0.5 * np.arange(1, 61))
    assert d.X[:, 3] == pytest.approx(3.5, abs=1e-3)
    healthy, leak = d.X[:60], d.X[60:]
    assert np.all(leak[:, 0] > healthy[:, 0] + 1.0)


def test_aged_set_uses_the_larger_displacement_and_the_nominal_reference():
    aged = build_dataset("aged", noise=0.0, states=[0])
    nominal = build_dataset("ref-3.0", noise=0.0, states=[0])
    assert aged.meta["aged_displacement_l"] == pytest.approx(
        1.01 * DEFAULT_PARAMETERS.displacement_l
    )
    assert aged.meta["reference"] == nominal.meta["reference"]
    assert not np.allclose(aged.X[:, 0], nominal.X[:, 0], rtol=1e-6)


def test_subset_bad_selection_and_normalisation(sec5_set0):
    assert len(sec5_set0.subset([0])) == 340
    assert len(sec5_set0.subset([5])) == 0
    with pytest.raises(ValueError, match="has no set"):
        build_dataset("sec5", set_ids=[20])
    with pytest.raises(ValueError, match="not a Table 1 state"):
        build_dataset("sec5", set_ids=[0], states=[17])
    ref = sec5_set0.reference
    assert ref[0] == 30.0
    np.testing.assert_allclose(sec5_set0.normalised(), (sec5_set0.X - ref) / ref)


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_files_round_trip(sec5_set0, tmp_path, suffix):
    path = tmp_path / f"set{suffix}"
    if suffix == ".csv":
        sec5_set0.save_csv(path)
    else:
        sec5_set0.save_npz(path)
    back = load_dataset(path)
    np.testing.assert_array_equal(back.X, sec5_set0.X)
    np.testing.assert_array_equal(back.state, sec5_set0.state)
    np.testing.assert_array_equal(back.set_id, sec5_set0.set_id)
    np.testing.assert_array_equal(back.t_s, sec5_set0.t_s)
    assert back.meta == sec5_set0.meta
    assert back.meta["sample_s"] == 0.3 and "displacement_l" in back.meta["parameters"]
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def test_bad_files_name_themselves(tmp_path):
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="garbage.npz"):
        load_dataset(garbage)
    headless = tmp_path / "headless.csv"
    headless.write_text("1,2,3\n")
    with pytest.raises(ValueError, match="headless.csv"):
        load_dataset(headless)
    with pytest.raises(ValueError, match="absent.npz"):
        load_dataset(tmp_path / "absent.npz")


def test_cli_lists_and_writes(tmp_path, capsys):
    assert main(["dataset", "--list"]) == 0
    listing = capsys.readouterr().out
    assert all(name in listing for name in DATASETS)
    out = tmp_path / "sec5.csv"
    assert main(["dataset", "sec5", "--out", str(out), "--csv", "--sets", "19", "--quiet"]) == 0
    d = load_dataset(out)
    assert len(d) == 340 and set(d.set_id.tolist()) == {19}
    assert d.meta["states"] == [s.slug for s in STATES]
    np.testing.assert_array_equal(d.X[:, 0], 22.0)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["dataset", "sec9", "--out", "x.npz"], "NAME"),
        (["dataset", "sec5"], "--out"),
        (["dataset", "sec5", "--out", "x.npz", "--sets", "a"], "--sets"),
        (["dataset", "sec5", "--out", "x.npz", "--noise", "2"], "--noise"),
    ],
)
def test_cli_bad_options_name_the_option(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_period_mean_rows_are_what_the_service_samples():
    """Each row the mean of a 0.5 s period of 10 ms frames, each frame with its own 2 % noise:
    speed from 50 values (2 % / sqrt(50)), pressure and temperature from 25 (2 % / sqrt(25))."""
    plain = build_dataset("ref-3.0", noise=0.0, states=[0])
    clean = build_dataset("ref-3.0", noise=0.0, states=[0], period_mean_s=0.5)
    # steady engine, no noise: the period mean is the value itself
    np.testing.assert_allclose(clean.X[1:], plain.X[1:], rtol=1e-9)
    noisy = build_dataset("ref-3.0", states=[0], period_mean_s=0.5)
    assert noisy.meta["period_mean_s"] == 0.5
    assert noisy.meta["frame_cycles_ms"] == {
        "throttle_deg": 10,
        "manifold_pressure_bar": 20,
        "manifold_temperature_k": 20,
        "engine_speed_krpm": 10,
    }
    reference = noisy.reference
    spread = np.std(noisy.X - plain.X, axis=0) / reference
    for column, frames in ((1, 25), (2, 25), (3, 50)):
        assert 0.7 < spread[column] / (0.02 / np.sqrt(frames)) < 1.35  # 60 rows: a loose band
    with pytest.raises(ValueError, match="period"):
        build_dataset("sec5", set_ids=[0], states=[0], period_mean_s=0.005)


@pytest.mark.parametrize(
    ("name", "set_id", "slug"), [("sec5", 3, "leak-10"), ("combined", 0, "egr-50-closed")]
)
def test_batch_built_rows_are_a_single_engine_run(name, set_id, slug):
    """The builder integrates all runs as one batch; each block is still the run of one
    engine (EngineSimulation, same seed) to rounding."""
    state = state_by_slug(slug)
    built = build_dataset(name, seed=5, set_ids=[set_id], states=[state.index])
    set_spec = get_spec(name)._pick_sets([set_id])[0]
    engine = DEFAULT_PARAMETERS.aged() if set_spec.aged else DEFAULT_PARAMETERS
    sim = EngineSimulation(
        engine,
        mode=set_spec.mode,
        faults=[state.fault(0.0)],
        noise_fraction=0.02,
        seed=_run_seed(5, name, set_id, state.index),
    )
    np.testing.assert_allclose(built.X, sim.sample(set_spec.sample_times_s), rtol=1e-9)


def test_several_data_sets_at_once_are_each_the_single_build():
    together = build_datasets(["ref-3.0", "aged", "sec5"], seed=2, selection={"sec5": ([1], None)})
    alone = [
        build_dataset("ref-3.0", seed=2),
        build_dataset("aged", seed=2),
        build_dataset("sec5", seed=2, set_ids=[1]),
    ]
    for a, b in zip(together, alone, strict=True):
        np.testing.assert_array_equal(a.X, b.X)
        assert a.meta == b.meta


def test_envelope_ambient_runs_the_envelope_and_its_modes_at_other_ambients():
    from service.classifier.training import residual_rows
    from service.features.nominal_engine import NominalEngine

    envelope, spec = get_spec("envelope"), get_spec("envelope-ambient")
    assert [s.mode for s in spec.sets[:22]] == [s.mode for s in envelope.sets]
    assert all(s.ambient_meta() == {} for s in spec.sets[:22])
    high = next(s for s in spec.sets if s.ambient_pressure_bar == 0.73)
    assert high.description.startswith("throttle 25 deg") and high.ambient_temperature_k is None
    data = build_dataset("envelope-ambient", seed=1, set_ids=[high.set_id], states=[0])
    assert data.meta["sets"][0]["ambient_pressure_bar"] == 0.73
    # the engine ran at 0.73 bar (its manifold below it) ...
    assert data.X[:, 1].max() < 0.73
    # ... and the residual rows are the front end's at the set's ambient: a healthy engine's
    # residuals stay near zero, where the sea-level front end's would not
    rows, states, _ = residual_rows(data, NominalEngine(), 8.0)
    assert set(states.tolist()) == {0} and len(rows) > 0
    assert np.abs(np.median(rows, axis=0)).max() < 0.01
    sea_level = {**data.meta, "sets": [{"set_id": high.set_id}]}
    plain, _, _ = residual_rows(replace(data, meta=sea_level), NominalEngine(), 8.0)
    assert np.abs(np.median(plain, axis=0)).max() > 0.05
