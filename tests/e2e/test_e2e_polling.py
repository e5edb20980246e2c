"""A live car polled, as separate OS processes on one bus (a python-can-remote hub):
``engine-sim run --obd-ecu --no-frames`` is the car's engine ECU (OBD-II answers only, no
broadcast frame), ``fdi-service run --poll`` polls it, and ``obd-scan dtc --json`` (functional
addressing) reads the leak's P2279 from the service on its second ECU address, 0x7E9."""

from __future__ import annotations

from typing import Any

from tests.support import console_script, run_command, start_hub, wait_for


def test_the_service_polls_the_simulated_car_and_sets_p2279(processes, tmp_path):
    bus = start_hub(processes)
    engine = processes.start(
        "engine-sim",
        [console_script("engine-sim"), "run", *bus.args(), "--obd-ecu", "--no-frames"]
        + ["--fault", "leak:0.20@15s", "--noise"],
    )
    service = processes.start(
        "fdi-service",
        [console_script("fdi-service"), "run", *bus.args(), "--poll"]
        + ["--state-dir", str(tmp_path / "state"), "--status-interval-s", "2"],
    )

    def confirmed() -> dict[str, Any] | None:
        engine.assert_alive()
        service.assert_alive()
        done = run_command(
            [console_script("obd-scan"), "dtc", "--json", "--no-details", *bus.args()],
            timeout_s=60,
        )
        if done.returncode != 0:  # exit 3: no ECU answered yet (the service still starting)
            assert "no answer" in done.stderr, done
            return None
        ecus = {ecu["ecu_id"]: ecu for ecu in done.json()["ecus"]}
        ecu = ecus.get("0x7E9")
        codes = [] if ecu is None else [d["code"] for d in ecu["dtcs"]["confirmed"]]
        return ecus if "P2279" in codes else None

    ecus = wait_for("P2279 confirmed from polled PIDs", confirmed, timeout_s=90, every_s=2)
    # the engine ECU (0x7E8) answers no DTC request (silence on functional addressing)
    assert list(ecus) == ["0x7E9"]
    log = service.log()
    assert "OBD-II: requests 0x7DF/0x7E1, answers on 0x7E9" in log
    assert "polling the engine ECU (CAN, engine ECU 0x7E0 -> 0x7E8)" in log
