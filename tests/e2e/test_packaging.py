"""A non-editable install (as in the Docker image) carries the DBC and the shipped model.

Builds the wheel from the checkout, installs it into a scratch directory, and imports the
packages from there with the checkout off the path, so package data that only an editable
install would find fails here.
"""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--quiet",
            "--no-deps",
            "--wheel-dir",
            str(out),
            str(ROOT),
        ],
        check=True,
        timeout=240,
    )
    (built,) = out.glob("airpath_fdi-*.whl")
    return built


def test_wheel_holds_the_package_data_and_console_scripts(wheel: Path) -> None:
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        entry_points = next(n for n in names if n.endswith("entry_points.txt"))
        scripts = archive.read(entry_points).decode()
    assert "dbc/engine.dbc" in names
    assert "infra/reopening_bus.py" in names  # the shared infrastructure, not in dbc/
    assert "service/classifier/data/raw_model.npz" in names
    assert "service/classifier/data/residual_model.npz" in names
    for script in ("engine-sim", "fdi-service", "obd-scan"):
        assert f"{script} =" in scripts
    # the subcommand registry and the modules it names by string
    assert {"infra/cli.py", "simulator/commands/run.py", "scantool/commands/info.py"} <= names


def test_installed_wheel_finds_its_data_outside_the_checkout(wheel: Path, tmp_path: Path) -> None:
    site = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--quiet",
            "--no-deps",
            "--target",
            str(site),
            str(wheel),
        ],
        check=True,
        timeout=240,
    )
    probe = (
        "import dbc, service.classifier.model_io as a, pathlib;"
        "db = dbc.load_engine_database();"
        "assert 'site' in str(dbc.engine_dbc_path()), dbc.engine_dbc_path();"
        "clf = a.load_model(a.default_model_path());"
        "print(len(db.messages), a.default_model_path())"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    result = subprocess.run(
        [sys.executable, "-c", probe],
        cwd=tmp_path,  # not the checkout: its packages must not be importable
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    count, model_path = result.stdout.split()
    assert int(count) == 4  # the DBC's messages: 0x120, 0x121, 0x122 and 0x3D0
    assert model_path.startswith(str(site))
