"""Data-set builds split into tasks (simulator.sweep): the same data in this process, in local
worker processes and on a Dask cluster, and clear errors when no cluster can be had."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from simulator.cli import main
from simulator.datasets import MIN_RUNS_PER_TASK, Dataset, build_datasets
from simulator.sweep import SweepError, open_sweep, split

REPO = Path(__file__).resolve().parents[2]
# sec5's first four sets (68 runs: two tasks on two workers) and ref-3.0 (its own grid)
SELECTION = {"sec5": ([0, 1, 2, 3], None), "ref-3.0": (None, None)}


def _build(sweep: object = None) -> list[Dataset]:
    return build_datasets(
        list(SELECTION), seed=3, period_mean_s=0.5, selection=SELECTION, sweep=sweep
    )


def _bytes(data: Dataset, path: Path) -> bytes:
    """Every array's bytes and the CSV text (meta as JSON, every value as repr)."""
    data.save_csv(path)
    arrays = b"".join(a.tobytes() for a in (data.X, data.state, data.set_id, data.t_s))
    return arrays + path.read_bytes()


def test_split_keeps_order_and_chunk_sizes() -> None:
    items = list(range(70))
    chunks = split(items, 2, at_least=32)
    assert [len(c) for c in chunks] == [35, 35]
    assert [x for c in chunks for x in c] == items
    assert len(split(items, 8, at_least=32)) == 2  # no chunk under 32
    assert split(items[:10], 4, at_least=32) == [items[:10]]
    assert split([], 3) == []


def test_a_build_on_a_dask_cluster_equals_the_local_build(local_cluster, tmp_path) -> None:
    """Byte for byte, with the runs of a grid split over the cluster's two workers."""
    local = _build()
    with open_sweep(scheduler=local_cluster) as sweep:
        assert sweep.workers == 2
        remote = _build(sweep)
    assert 68 // MIN_RUNS_PER_TASK >= 2  # sec5's grid really is two tasks
    for a, b in zip(local, remote, strict=True):
        assert _bytes(a, tmp_path / "a.csv") == _bytes(b, tmp_path / "b.csv")
        assert a.meta == b.meta
    assert [len(d) for d in local] == [4 * 17 * 20, 17 * 60]


def test_the_cli_build_is_the_same_in_two_worker_processes(tmp_path, capsys) -> None:
    outs = []
    for workers in ("1", "2"):
        out = tmp_path / f"w{workers}.csv"
        argv = ["dataset", "sec5", "--sets", "0,1,2,3", "--period-mean", "0.5", "--csv"]
        assert main([*argv, "--quiet", "--workers", workers, "--out", str(out)]) == 0
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]
    assert np.loadtxt(tmp_path / "w2.csv", delimiter=",", skiprows=2).shape == (1360, 7)


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_no_scheduler_at_the_address_is_an_error_naming_it() -> None:
    address = f"tcp://127.0.0.1:{_closed_port()}"
    with (
        pytest.raises(SweepError, match=address),
        open_sweep(scheduler=address, connect_timeout_s=1.0),
    ):
        pass


def test_the_cli_names_a_bad_scheduler_address(tmp_path, capsys) -> None:
    out = tmp_path / "x.npz"
    with pytest.raises(SystemExit) as exc:
        main(["dataset", "sec5", "--sets", "0", "--out", str(out), "--scheduler", "nowhere"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--scheduler" in err and "'nowhere'" in err and "Traceback" not in err
    assert not out.exists()
    with pytest.raises(SystemExit):
        main(["dataset", "sec5", "--out", str(out), "--workers", "0"])
    assert "--workers 0" in capsys.readouterr().err


def test_without_dask_the_scheduler_option_says_how_to_install_it(tmp_path) -> None:
    """Dask made unimportable in a fresh interpreter (a None entry in sys.modules makes
    ``import distributed`` raise ImportError, as when the extra is not installed)."""
    probe = (
        "import sys; sys.modules['distributed'] = None; from simulator.cli import main; "
        f"main(['dataset', 'sec5', '--sets', '0', '--out', {str(tmp_path / 'x.npz')!r}, "
        "'--scheduler', 'tcp://127.0.0.1:8786'])"
    )
    result = subprocess.run(
        [sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 2
    assert "pip install 'airpath-fdi[dask]'" in result.stderr
    assert "Traceback" not in result.stderr


def test_a_cluster_without_workers_is_an_error_naming_it(tmp_path: Path) -> None:
    # A scheduler of its own, in its own process: an in-process LocalCluster(n_workers=0)
    # beside the session's cluster sometimes failed inside distributed's own start-up
    # (LoopRunner's `assert loop is not None`), before any project code ran.
    pytest.importorskip("distributed")
    scheduler_file = tmp_path / "scheduler.json"
    scheduler = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "distributed.cli.dask_scheduler",
            "--no-dashboard",
            "--port",
            "0",
            "--scheduler-file",
            str(scheduler_file),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 60.0
        while not scheduler_file.exists() or not scheduler_file.read_text().strip():
            assert scheduler.poll() is None, "the dask scheduler exited at start-up"
            assert time.monotonic() < deadline, "the dask scheduler did not start in 60 s"
            time.sleep(0.1)
        time.sleep(0.2)  # the file is written whole by then; json.loads checks it
        address = json.loads(scheduler_file.read_text())["address"]
        with (
            pytest.raises(SweepError, match="has no workers"),
            open_sweep(scheduler=address, connect_timeout_s=5.0),
        ):
            pass
    finally:
        scheduler.terminate()
        scheduler.wait(timeout=30)
