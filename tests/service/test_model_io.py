"""Model files: exact round trip, clear errors, atomic writes, the shipped default model."""

from __future__ import annotations

import argparse
import copy
import json
import zipfile

import numpy as np
import pytest

from dbc.states import STATES
from service.classifier.model_io import (
    FORMAT_VERSION,
    ModelFileError,
    load_model,
    save_model,
)
from service.classifier.online import OnlineClassifier
from service.commands import train as train_cli
from simulator.datasets import TABLE2_STEPS, build_dataset
from simulator.modes import Step
from simulator.simulation import EngineSimulation, OperatingMode

ARRAYS = ("centres_", "widths_", "initial_widths_", "weights_", "covariance_", "classes_")


def _samples(n: int = 30) -> np.ndarray:
    sim = EngineSimulation(
        mode=OperatingMode.open_loop(Step(initial=26.0, final=34.0)),
        faults=[STATES[13].fault()],
        noise_fraction=0.02,
        seed=3,
    )
    return sim.sample(0.3 * np.arange(1, n + 1))


def _assert_same(a: OnlineClassifier, b: OnlineClassifier) -> None:
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(a.network, name), getattr(b.network, name))
    assert a.network.get_params() == b.network.get_params()
    assert a.network.training_radius_ == b.network.training_radius_
    assert a.normaliser == b.normaliser
    assert (a.residual_window, a.threshold, a.adapt, a.novelty_factor) == (
        b.residual_window,
        b.threshold,
        b.adapt,
        b.novelty_factor,
    )
    np.testing.assert_array_equal(a.history, b.history)
    assert a.samples_seen == b.samples_seen


def test_round_trip_is_exact_and_continues_identically(shipped, tmp_path):
    online = copy.deepcopy(shipped)
    online.residual_window = 3
    online.reset()
    samples = _samples()
    for x in samples[:20]:  # adapt, so that widths, weights and P differ from training
        online.step(x)
    path = save_model(online, tmp_path / "adapted.npz")
    again = load_model(path)
    _assert_same(online, again)
    assert again.provenance == shipped.provenance
    for x in samples[20:]:
        d1, d2 = online.step(x), again.step(x)
        assert d1.state == d2.state
        np.testing.assert_array_equal(d1.outputs, d2.outputs)
        np.testing.assert_array_equal(d1.residuals, d2.residuals)
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def test_truncated_file_is_a_clear_error(shipped, tmp_path):
    path = save_model(shipped, tmp_path / "model.npz")
    data = path.read_bytes()
    for cut in (len(data) // 2, 100, 0):
        broken = tmp_path / f"cut{cut}.npz"
        broken.write_bytes(data[:cut])
        with pytest.raises(ModelFileError, match="truncated or corrupt") as info:
            load_model(broken)
        assert str(broken) in str(info.value)


def test_corrupted_bytes_are_a_clear_error(shipped, tmp_path):
    path = save_model(shipped, tmp_path / "model.npz")
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(b ^ 0xFF for b in data[middle : middle + 64])
    path.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match=str(path)) as info:
        load_model(path)
    assert "corrupt" in str(info.value)


def _rewrite_metadata(src, dst, edit) -> None:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            payload = zin.read(item.filename)
            if item.filename == "metadata.npy":
                meta = json.loads(bytes(np.load(src)["metadata"]).decode())
                edit(meta)
                blob = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
                buffer = __import__("io").BytesIO()
                np.save(buffer, blob)
                payload = buffer.getvalue()
            zout.writestr(item.filename, payload)


def test_wrong_version_or_state_table_is_a_clear_error(shipped, tmp_path):
    good = save_model(shipped, tmp_path / "good.npz")

    future = tmp_path / "future.npz"
    _rewrite_metadata(good, future, lambda m: m.update(format_version=FORMAT_VERSION + 1))
    with pytest.raises(ModelFileError, match=r"future\.npz.*format version 2 is not supported"):
        load_model(future)

    def rename_state(meta):
        meta["states"][3]["slug"] = "leak-99"

    other = tmp_path / "other.npz"
    _rewrite_metadata(good, other, rename_state)
    with pytest.raises(ModelFileError, match="state table differs"):
        load_model(other)


def test_other_bad_files_name_the_problem(tmp_path):
    with pytest.raises(ModelFileError, match="no such file"):
        load_model(tmp_path / "missing.npz")
    text = tmp_path / "notes.npz"
    text.write_text("not a model")
    with pytest.raises(ModelFileError, match="truncated or corrupt"):
        load_model(text)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, X=np.zeros(3))
    with pytest.raises(ModelFileError, match="not a classifier model: missing metadata"):
        load_model(foreign)


def test_failed_save_leaves_the_old_file_intact(shipped, tmp_path):
    path = save_model(shipped, tmp_path / "model.npz")
    before = path.read_bytes()
    broken = copy.deepcopy(shipped)
    del broken.network.weights_  # makes the save fail after the temporary file is open
    with pytest.raises(Exception, match="not fitted"):
        save_model(broken, path)
    assert path.read_bytes() == before
    assert list(tmp_path.iterdir()) == [path]


def test_regenerating_the_raw_model_reproduces_it(shipped, tmp_path):
    """The documented command, `fdi-service train --build sec5 --period-mean 0.5 --hidden 300
    --out ...`, simulates sec5 as the service samples it and reproduces the shipped arrays."""
    held_out = [TABLE2_STEPS.index((26, 34)), TABLE2_STEPS.index((34, 26))]
    assert held_out == shipped.provenance["test_sets"]
    assert shipped.provenance["dataset_period_mean_s"] == 0.5
    assert shipped.provenance["dataset_noise_fraction"] == 0.02
    out = tmp_path / "regenerated.npz"

    parser = argparse.ArgumentParser()
    train_cli.add_parser(parser.add_subparsers(), "train")
    argv = ["train", "--build", "sec5", "--period-mean", "0.5", "--hidden", "300"]
    args = parser.parse_args([*argv, "--no-score", "--quiet", "--out", str(out)])
    assert args.func(args) == 0
    regenerated = load_model(out)
    for name in ARRAYS:
        np.testing.assert_allclose(
            getattr(regenerated.network, name), getattr(shipped.network, name), rtol=1e-9
        )
    assert regenerated.network.get_params() == shipped.network.get_params()
    assert regenerated.normaliser == shipped.normaliser
    assert regenerated.provenance == shipped.provenance


def test_regenerating_the_residual_model_reproduces_it(shipped_residual, tmp_path):
    """The documented command for the service's default model, `fdi-service train --build
    envelope-ambient --period-mean 0.5 --features residual --test-sets none --out ...`."""
    assert shipped_residual.features == "residual"
    assert shipped_residual.provenance["dataset"] == "envelope-ambient"
    out = tmp_path / "regenerated.npz"
    parser = argparse.ArgumentParser()
    train_cli.add_parser(parser.add_subparsers(), "train")
    argv = ["train", "--build", "envelope-ambient", "--period-mean", "0.5"]
    argv += ["--features", "residual", "--test-sets", "none", "--no-score", "--quiet"]
    argv += ["--out", str(out)]
    args = parser.parse_args(argv)
    assert args.func(args) == 0
    regenerated = load_model(out)
    for name in ARRAYS:
        np.testing.assert_allclose(
            getattr(regenerated.network, name),
            getattr(shipped_residual.network, name),
            rtol=1e-9,
        )
    assert regenerated.normaliser == shipped_residual.normaliser
    assert regenerated.provenance == shipped_residual.provenance


def test_train_cli_rejects_bad_options(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="fdi-service")
    train_cli.add_parser(parser.add_subparsers(), "train")

    def run(*argv: str) -> tuple[int | str, str]:
        args = parser.parse_args(["train", *argv])
        try:
            code: int | str = args.func(args)
        except SystemExit as exc:
            code = f"exit {exc.code}"
        return code, capsys.readouterr().err

    code, err = run("--data", str(tmp_path / "nope.npz"), "--out", "m.npz")
    assert code == "exit 2" and "--data" in err and "nope.npz" in err

    data = tmp_path / "one-set.npz"
    build_dataset("sec5", set_ids=[0], noise=0.0).save_npz(data)
    out = str(tmp_path / "m.npz")
    code, err = run("--data", str(data), "--out", out, "--test-sets", "0,7")
    assert code == "exit 2" and "--test-sets: sets [7] are not in" in err
    code, err = run("--data", str(data), "--out", out, "--hidden", "1")
    assert code == "exit 2" and "--hidden 1" in err
    code, err = run("--data", str(data), "--out", str(tmp_path / "no" / "m.npz"))
    assert code == 1 and "--out" in err
    code, _ = run("--data", str(data), "--out", out, "--hidden", "20")
    assert code == 0 and load_model(out).network.n_hidden == 20
    code, err = run("--data", str(data), "--out", out, "--period-mean", "0.5")
    assert code == "exit 2" and "--period-mean applies to --build only" in err
    code, err = run("--data", str(data), "--out", out, "--workers", "2")
    assert code == "exit 2" and "--workers applies to --build only" in err
    code, err = run("--build", "sec5", "--out", out, "--scheduler", "nowhere")
    assert code == "exit 2" and "--scheduler" in err and "'nowhere'" in err
    code, err = run("--build", "sec9", "--out", out)
    assert code == "exit 2" and "--build" in err and "sec9" in err
    code, err = run("--build", "sec5", "--period-mean", "0", "--out", out)
    assert code == "exit 2" and "--period-mean 0.0" in err
