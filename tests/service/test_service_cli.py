"""``fdi-service run`` and ``fdi-service demo`` as a user starts them."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from service.cli import main
from service.runtime import ADAPTED_MODEL_FILE
from service.state_store import DTC_MEMORY_FILE

REPO = Path(__file__).resolve().parents[2]


def test_run_stops_cleanly_on_sigterm_and_saves_its_state(tmp_path):
    state_dir = tmp_path / "new" / "state"  # created if missing
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    env["FDI_STATUS_INTERVAL_S"] = "0.2"  # from the environment, as a deployment would
    process = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "run", "-i", "virtual", "-c", "fdi-cli-test"]
        + ["--state-dir", str(state_dir), "--log-json"],
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    lines: list[str] = []
    try:
        assert process.stderr is not None
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            line = process.stderr.readline()
            if not line:
                break
            lines.append(line)
            if '"status frames=' in line:
                break
        process.send_signal(signal.SIGTERM)
        _, rest = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    lines += rest.splitlines()
    assert process.returncode == 0, lines
    records = [json.loads(line) for line in lines if line.strip()]
    messages = [r["message"] for r in records]
    assert any(m.startswith("starting: model=") for m in messages)
    assert any(m.startswith("status frames=0 bad_frames=0") for m in messages)
    assert any(m.startswith("SIGTERM received") for m in messages)
    assert any(m.startswith("stopped: ") for m in messages)
    assert (state_dir / DTC_MEMORY_FILE).is_file()
    assert (state_dir / ADAPTED_MODEL_FILE).is_file()


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["--sample-period-s", "0"], "sample_period_s (--sample-period-s, FDI_SAMPLE_PERIOD_S)"),
        (["--model", "/nonexistent/model.npz"], "model file /nonexistent/model.npz does not"),
        (["--vin", "TOO-SHORT"], "vin"),
        (["--pending-after-samples", "5", "--confirmed-after-samples", "2"], "confirmed_after"),
    ],
)
def test_run_refuses_bad_settings_naming_them(tmp_path, capsys, argv, expected):
    code = main(["run", "-i", "virtual", "--state-dir", str(tmp_path), *argv])
    assert code == 2
    assert expected in capsys.readouterr().err


def test_run_names_a_bad_settings_file(tmp_path, capsys):
    config = tmp_path / "fdi.toml"
    config.write_text("stale_timeout_s = 'soon'\n")
    assert main(["run", "-i", "virtual", "--config", str(config)]) == 2
    err = capsys.readouterr().err
    assert str(config) in err and "stale_timeout_s" in err


def test_demo_shows_verdict_pending_confirmed_and_the_scan_reading(capsys):
    code = main(["demo", "--fault", "pressure-sensor:1.2@5", "--duration", "15", "--speed", "max"])
    out = capsys.readouterr().out
    assert code == 0
    assert "Pressure sensor 20% over reading" in out
    assert out.index("DTC P0106 pending") < out.index("DTC P0106 confirmed, MIL on")
    assert "mode 03 confirmed DTCs: P0106" in out
    assert "scan  7E0 03     -> 7E8 43 01 01 06" in out
    assert "fault size test: +" in out
    assert "result: pressure-sensor fault confirmed as P0106" in out


def test_demo_without_a_fault_sets_no_dtc(capsys):
    assert main(["demo", "--fault", "none", "--duration", "8", "--speed", "max"]) == 0
    out = capsys.readouterr().out
    assert "result: no DTC, as expected for a fault-free run" in out
    assert ">>>" not in out  # no DTC status change at all
    assert "mode 03 confirmed DTCs: none" in out


def test_demo_refuses_a_bad_fault(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["demo", "--fault", "leak:5"])
    assert exit_info.value.code == 2
    assert "leak fault magnitude 5.0 outside" in capsys.readouterr().err
