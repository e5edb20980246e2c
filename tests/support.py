"""Test helpers shared by the test folders: the project's parts as separate OS processes on
one CAN bus (the end-to-end tests of tests/e2e/, and the tests of other folders that need a
real process or a python-can-remote hub), and ``wait_for``.

The processes are the installed console scripts (``engine-sim``, ``fdi-service``,
``obd-scan``) of the interpreter that runs the tests, started with the checkout first on
``PYTHONPATH`` so that they run the code under test. The bus is either a python-can-remote
hub on 127.0.0.1 (any machine) or a SocketCAN interface (vcan0 in the VM of scripts/vm/).
Every process writes to its own log file; :class:`ProcessGroup` prints the logs of a failed
test and stops whatever is still running.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, TypeVar

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
T = TypeVar("T")


def console_script(name: str) -> str:
    """Path of an installed console script beside the running interpreter."""
    path = BIN / name
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: install the project (make setup)")
    return str(path)


@dataclass(frozen=True)
class BusConfig:
    """How a process reaches the shared bus, as python-can options."""

    interface: str
    channel: str

    def args(self) -> list[str]:
        return ["--interface", self.interface, "--channel", self.channel]

    def env(self) -> dict[str, str]:
        return {"CAN_INTERFACE": self.interface, "CAN_CHANNEL": self.channel}


def child_env(**extra: str) -> dict[str, str]:
    env = {key: value for key, value in os.environ.items() if not key.startswith("CAN_")}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env.update(extra)
    return env


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def wait_for(what: str, probe: Callable[[], T | None], timeout_s: float, every_s: float = 0.2) -> T:
    """Poll ``probe`` until it returns something other than None (or raise after timeout)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = probe()
        if value is not None:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(every_s)


@dataclass
class Process:
    """One started OS process whose output goes to a log file."""

    name: str
    argv: list[str]
    log_path: Path
    popen: subprocess.Popen[bytes]
    log_file: IO[bytes]
    exit_code: int | None = None

    def log(self) -> str:
        if not self.log_file.closed:
            self.log_file.flush()
        return self.log_path.read_text(encoding="utf-8", errors="replace")

    def alive(self) -> bool:
        return self.popen.poll() is None

    def assert_alive(self) -> None:
        code = self.popen.poll()
        assert code is None, f"{self.name} exited with {code}:\n{self.log()[-3000:]}"

    def stop(self, timeout_s: float = 15.0) -> int:
        """SIGTERM (a clean shutdown), SIGKILL only if it does not end in time."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        self.exit_code = self.popen.returncode
        self.log_file.close()
        return self.exit_code


@dataclass
class ProcessGroup:
    """The processes of one test; logs in ``log_dir``, all stopped at the end."""

    log_dir: Path
    processes: list[Process] = field(default_factory=list)

    def start(self, name: str, argv: Sequence[str], **env: str) -> Process:
        log_path = self.log_dir / f"{name}-{len(self.processes)}.log"
        log_file = log_path.open("wb")
        popen = subprocess.Popen(
            list(argv),
            stdout=log_file,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=child_env(**env),
            cwd=self.log_dir,
        )
        process = Process(name, list(argv), log_path, popen, log_file)
        self.processes.append(process)
        return process

    def stop_all(self) -> None:
        for process in reversed(self.processes):
            if not process.log_file.closed:
                process.stop()

    def dump_logs(self) -> None:
        for process in self.processes:
            print(f"----- {process.name}: {' '.join(process.argv)} (exit {process.exit_code})")
            print(process.log()[-6000:])


def process_group(tmp_path: Path) -> Iterator[ProcessGroup]:
    """Body of the tests' ``processes`` fixture: a group stopped, and its logs printed, at
    the end (pytest shows that output for a failed test only)."""
    group = ProcessGroup(tmp_path)
    try:
        yield group
    finally:
        group.stop_all()
        group.dump_logs()


def start_hub(group: ProcessGroup, port: int | None = None) -> BusConfig:
    """A python-can-remote hub on 127.0.0.1 (a virtual bus shared by its clients)."""
    port = port or free_port()
    hub = group.start(
        "hub",
        [sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "hub"]
        + ["-H", "127.0.0.1", "-p", str(port)],
    )

    def listening() -> bool | None:
        hub.assert_alive()
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            return True if probe.connect_ex(("127.0.0.1", port)) == 0 else None

    wait_for(f"the hub on 127.0.0.1:{port}", listening, timeout_s=20)
    return BusConfig("remote", f"ws://127.0.0.1:{port}/")


@dataclass(frozen=True)
class Completed:
    """A finished one-shot command: exit code, stdout parsed as JSON when it is JSON."""

    argv: list[str]
    returncode: int
    stdout: str
    stderr: str

    def json(self) -> Any:
        try:
            return json.loads(self.stdout)
        except ValueError:
            raise AssertionError(
                f"{' '.join(self.argv)} (exit {self.returncode}) printed no JSON:\n"
                f"{self.stdout}\n{self.stderr}"
            ) from None


def run_command(
    argv: Sequence[str], timeout_s: float = 60.0, input_text: str | None = None, **env: str
) -> Completed:
    done = subprocess.run(
        list(argv),
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env=child_env(**env),
        input=input_text,
        stdin=None if input_text is not None else subprocess.DEVNULL,
        check=False,
    )
    return Completed(list(argv), done.returncode, done.stdout, done.stderr)
