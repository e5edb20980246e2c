"""``fdi-service replay`` over a fleet's logs: a report per log and one fleet summary.

The fleet: four drives of a production batch from the batch simulator (a sound engine, an
intake leak, a manifold pressure sensor over and under by a third of the way in), written
as .blf frame by frame as the broadcaster encodes them, one ``engine-sim run --log`` drive
(candump .log), and real bad files: an empty one, a .blf cut in the middle, a .csv of other
columns, a log of another vehicle's DBC (other IDs) and one of the same IDs with another
protection. Each bad file is a row saying what was wrong; the summary's bytes are the same
in this process, on two local workers and on a LocalCluster, and for a resumed run.
"""

from __future__ import annotations

import csv
import json
import random
import shutil
from pathlib import Path

import can
import pytest

from bench.replay_bench import write_fleet_logs
from infra.workers import open_sweep
from service.cli import main as service_main
from service.replay.fleet import PRELOAD, find_logs, plan, quiet_worker, run_fleet
from service.replay.summary import FILES, summarise, vehicle_of, write_summary
from service.settings import load_settings
from simulator.cli import main as sim_main

DURATION_S = 30.0
GOOD = 5
BAD = ("empty.blf", "otherdbc.blf", "other-columns.csv", "otherprotection.blf", "truncated.blf")


def _random_blf(path: Path, ids: tuple[int, ...], count: int) -> None:
    rng = random.Random(path.name)
    writer = can.BLFWriter(path)
    for k in range(count):
        writer.on_message_received(
            can.Message(
                timestamp=k * 0.01,
                arbitration_id=ids[k % len(ids)],
                is_extended_id=False,
                data=bytes(rng.randrange(256) for _ in range(8)),
            )
        )
    writer.stop()


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("fleet")
    logs = write_fleet_logs(folder / "batch", 4, DURATION_S, seed=7)
    drive = folder / "sim" / "1HGCM82633A004352" / "drive.log"  # a VIN in the path
    drive.parent.mkdir(parents=True)
    argv = ["run", "-i", "virtual", "--speed", "max", "--duration", "20"]
    assert sim_main([*argv, "--fault", "leak:0.2@5s", "--log", str(drive)]) == 0
    bad = folder / "bad"
    bad.mkdir()
    (bad / "empty.blf").write_bytes(b"")
    (bad / "truncated.blf").write_bytes(logs[1].read_bytes()[:20_000])
    (bad / "other-columns.csv").write_text("time,a,b\n0.0,1,2\n0.5,1,2\n")
    _random_blf(bad / "otherdbc.blf", (0x300, 0x301, 0x302), 2000)
    _random_blf(bad / "otherprotection.blf", (0x120, 0x121), 2000)
    return folder


def _summary_bytes(folder: Path) -> dict[str, bytes]:
    return {name: (folder / name).read_bytes() for name in FILES.values()}


def _rows(folder: Path, name: str = "fleet-logs.csv") -> list[dict[str, str]]:
    with (folder / name).open() as file:
        return list(csv.DictReader(file))


def _run(fleet: Path, summary: Path, *extra: str) -> int:
    return service_main(["replay", str(fleet), "--summary", str(summary), *extra])


def test_every_log_is_a_row_and_the_bad_ones_say_what_was_wrong(fleet, tmp_path, capsys):
    reports = tmp_path / "reports"
    assert _run(fleet, tmp_path / "s", "--report-dir", str(reports)) == 0
    out = capsys.readouterr().out
    assert f"{GOOD + 3} replayed, 0 up to date, 2 not readable" in out
    rows = {Path(r["log"]).name: r for r in _rows(tmp_path / "s")}
    assert len(rows) == GOOD + len(BAD)
    problem = {name: rows[name]["problem"] for name in BAD}
    assert rows["empty.blf"]["status"] == "error"
    assert problem["empty.blf"] == "empty file (0 bytes)"
    assert rows["other-columns.csv"]["status"] == "error"
    assert "PID log" in problem["other-columns.csv"]
    assert problem["truncated.blf"].startswith("truncated: 20000 of the")
    assert "no frame of this vehicle's signal map among 2000 frames" in problem["otherdbc.blf"]
    assert "sensor frames bad" in problem["otherprotection.blf"]
    assert int(rows["otherprotection.blf"]["bad_frames"]) > 0
    # the drives: the fault of each found, with its time and size, and nothing else wrong
    dtcs = {name: rows[name]["confirmed"] for name in rows if not rows[name]["problem"]}
    assert dtcs == {
        "vehicle-0000.blf": "",
        "vehicle-0001.blf": "P2279",
        "vehicle-0002.blf": "P0106",
        "vehicle-0003.blf": "",
        "drive.log": "P2279",
    }
    assert rows["drive.log"]["vehicle"] == "1HGCM82633A004352"
    assert rows["vehicle-0001.blf"]["vehicle"] == "vehicle-0001.blf"
    for name in dtcs:
        assert float(rows[name]["decided_share"]) > 0.9
        assert rows[name]["readiness_leak"] == "true"
    events = [r for r in _rows(tmp_path / "s", "fleet-dtcs.csv") if r["kind"] == "confirmed"]
    leak = next(r for r in events if r["log"].endswith("vehicle-0001.blf"))
    assert DURATION_S / 3 < float(leak["t_s"]) < DURATION_S
    assert 5.0 < float(leak["size_percent"]) < 15.0  # a leak of 10 %
    # a report per readable log, where --report-dir puts it, with its provenance
    report = json.loads((reports / "batch" / "vehicle-0001.blf.report.json").read_text())
    assert set(report["provenance"]) >= {"log_sha256", "model_sha256", "fingerprint"}
    assert not (reports / "bad" / "empty.blf.report.json").exists()
    html = (tmp_path / "s" / "fleet-overview.html").read_text()
    assert "P2279" in html and "empty file (0 bytes)" in html


def test_the_parquet_summary_holds_the_csv_rows(fleet, tmp_path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    assert _run(fleet, tmp_path / "s", "--report-dir", str(tmp_path / "r"), "--no-progress") == 0
    table = pq.read_table(tmp_path / "s" / "fleet-logs.parquet")
    rows = _rows(tmp_path / "s")
    assert table.num_rows == len(rows)
    assert table.column("log").to_pylist() == [r["log"] for r in rows]
    assert table.schema.field("decided_share").type == "double"
    assert table.column("readiness_leak").to_pylist()[-1] is True


def _summary_with(fleet: Path, out: Path, sweep_args: dict[str, object]) -> dict[str, bytes]:
    settings = load_settings(state_dir=Path("."))
    tasks = plan(find_logs([fleet]), settings, report_dir=out / "reports")
    with open_sweep(setup=quiet_worker, preload=PRELOAD, **sweep_args) as sweep:  # type: ignore[arg-type]
        outcomes = list(run_fleet(tasks, sweep.map))
    assert not any(o.reused for o in outcomes)
    write_summary(summarise(outcomes), out / "summary")
    return _summary_bytes(out / "summary")


def test_the_summary_is_the_same_whatever_the_workers(fleet, tmp_path, local_cluster) -> None:
    """Byte for byte: in this process, on two local worker processes, on a LocalCluster."""
    here = _summary_with(fleet, tmp_path / "here", {"workers": 1})
    assert _summary_with(fleet, tmp_path / "two", {"workers": 2}) == here
    assert _summary_with(fleet, tmp_path / "dask", {"scheduler": local_cluster}) == here


def test_a_resumed_run_replays_only_what_changed(fleet, tmp_path, capsys) -> None:
    logs = tmp_path / "logs"
    shutil.copytree(fleet / "batch", logs)
    assert _run(logs, tmp_path / "a") == 0
    assert "4 replayed, 0 up to date" in capsys.readouterr().out
    assert _run(logs, tmp_path / "b") == 0
    assert "0 replayed, 4 up to date" in capsys.readouterr().out
    assert _summary_bytes(tmp_path / "a") == _summary_bytes(tmp_path / "b")
    # another log's content: that log only; other settings: all of them
    shutil.copyfile(fleet / "batch" / "vehicle-0002.blf", logs / "vehicle-0000.blf")
    assert _run(logs, tmp_path / "c") == 0
    assert "1 replayed, 3 up to date" in capsys.readouterr().out
    assert _run(logs, tmp_path / "d", "--residual-threshold", "0.5") == 0
    assert "4 replayed, 0 up to date" in capsys.readouterr().out
    assert _run(logs, tmp_path / "e", "--residual-threshold", "0.5", "--force") == 0
    assert "4 replayed, 0 up to date" in capsys.readouterr().out


def test_find_logs_takes_files_folders_and_globs(fleet) -> None:
    batch = sorted((fleet / "batch").glob("*.blf"))
    assert find_logs([fleet / "batch"]) == batch
    assert find_logs([str(fleet / "batch" / "vehicle-000[01].blf")]) == batch[:2]
    assert find_logs([str(fleet / "**" / "*.log")]) == [
        fleet / "sim" / "1HGCM82633A004352" / "drive.log"
    ]
    assert find_logs([batch[0], fleet / "batch"]) == batch  # each once
    assert find_logs([fleet / "missing.blf"]) == [fleet / "missing.blf"]  # a row saying so
    assert vehicle_of("/x/WVWZZZ1JZXW000001-2024.blf") == "WVWZZZ1JZXW000001"


def test_one_log_still_writes_its_report_and_plot(fleet, tmp_path) -> None:
    log = tmp_path / "one.blf"
    shutil.copyfile(fleet / "batch" / "vehicle-0001.blf", log)
    assert service_main(["replay", str(log), "--no-plot"]) == 0
    assert json.loads((tmp_path / "one.blf.report.json").read_text())["dtcs"]["confirmed"] == [
        "P2279"
    ]
    assert not (tmp_path / "fleet-summary").exists()


def test_a_missing_log_is_a_row_too(fleet, tmp_path) -> None:
    missing = tmp_path / "gone.blf"
    log = fleet / "batch" / "vehicle-0000.blf"
    argv = ["replay", str(missing), str(log), "--summary", str(tmp_path / "s")]
    assert service_main([*argv, "--report-dir", str(tmp_path / "r"), "--no-progress"]) == 0
    rows = _rows(tmp_path / "s")
    assert [(r["log"], r["status"], r["problem"]) for r in rows] == [
        (str(log), "ok", ""),
        (str(missing), "error", "no such file"),
    ]
