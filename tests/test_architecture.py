"""The package layout's rules, checked on the source: the bus contract and the shared
infrastructure at the bottom, no simulator or scan tool in the service outside ``demo`` and
``train``, no import cycle."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("dbc", "infra", "simulator", "service", "scantool")
# The only service modules that may import the simulator or the scan tool: the demo runs all
# three programs in one process, training builds the simulator's data sets.
MAY_IMPORT_SIMULATOR = {"service.commands.demo", "service.commands.train"}
MAY_IMPORT_SCANTOOL = {"service.commands.demo"}


def _module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {
        _module_name(path): path
        for package in PACKAGES
        for path in sorted((REPO / package).rglob("*.py"))
    }


MODULES = _modules()


def imports_of(module: str) -> set[str]:
    """The project modules ``module`` imports anywhere in its body (lazy imports included)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(MODULES[module].read_text(), str(MODULES[module]))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            # ``from package import submodule`` imports the submodule (the package's
            # __init__ is already loading when a sibling does that: not a cycle)
            submodules = {
                f"{node.module}.{alias.name}"
                for alias in node.names
                if f"{node.module}.{alias.name}" in MODULES
            }
            found.update(submodules)
            if len(submodules) < len(node.names):
                found.add(node.module)
    return {name for name in found if name in MODULES}


def _top(name: str) -> str:
    return name.partition(".")[0]


def test_the_scan_finds_the_imports_it_checks() -> None:
    # Guards the checks below against passing on an empty scan.
    assert "service.runtime" in MODULES and "dbc.states" in MODULES
    assert {"simulator.broadcast", "scantool.client"} <= imports_of("service.commands.demo")
    assert "dbc.states" in imports_of("service.diagnostics.memory")
    assert "infra.reopening_bus" in imports_of("service.commands.run")


def test_the_bus_contract_imports_nothing_but_itself() -> None:
    for module in (m for m in MODULES if _top(m) == "dbc"):
        assert {_top(i) for i in imports_of(module)} <= {"dbc"}, module


def test_the_shared_infrastructure_imports_none_of_the_programs() -> None:
    # Nor the bus contract: infra/ stands beside dbc/, below the three programs.
    assert "infra.cli" in MODULES
    for module in (m for m in MODULES if _top(m) == "infra"):
        assert {_top(i) for i in imports_of(module)} <= {"infra"}, module


@pytest.mark.parametrize("program", ["simulator", "scantool"])
def test_simulator_and_scantool_do_not_import_each_other_or_the_service(program: str) -> None:
    for module in (m for m in MODULES if _top(m) == program):
        assert {_top(i) for i in imports_of(module)} <= {"dbc", "infra", program}, module


def test_only_demo_and_train_import_simulator_or_scantool_in_the_service() -> None:
    offenders = []
    for module in (m for m in MODULES if _top(m) == "service"):
        tops = {_top(i) for i in imports_of(module)}
        if "simulator" in tops and module not in MAY_IMPORT_SIMULATOR:
            offenders.append(f"{module} imports simulator")
        if "scantool" in tops and module not in MAY_IMPORT_SCANTOOL:
            offenders.append(f"{module} imports scantool")
    assert offenders == []


def test_no_import_cycle() -> None:
    graph = {module: imports_of(module) for module in MODULES}
    done: set[str] = set()

    def visit(module: str, path: list[str]) -> None:
        if module in path:
            cycle = path[path.index(module) :] + [module]
            pytest.fail("import cycle: " + " -> ".join(cycle))
        if module in done:
            return
        for imported in sorted(graph[module]):
            visit(imported, [*path, module])
        done.add(module)

    for module in sorted(graph):
        visit(module, [])


def _modules_loaded(statement: str, roots: tuple[str, ...]) -> list[str]:
    """The modules under ``roots`` that a fresh interpreter has loaded after ``statement``."""
    probe = (
        f"import json, sys; {statement}; "
        "print(json.dumps(sorted(m for m in sys.modules "
        f"if m.split('.')[0] in {roots!r})))"
    )
    result = subprocess.run(
        [sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    loaded: list[str] = json.loads(result.stdout)
    return loaded


@pytest.mark.parametrize(
    "statement",
    [
        "import service.commands.run",
        "import service.cli; service.cli.build_parser(['run', '--help'])",
    ],
)
def test_running_the_service_loads_no_simulator_and_no_scantool(statement: str) -> None:
    assert _modules_loaded(statement, ("simulator", "scantool")) == []
    # The probe can see such modules: the demo command loads both.
    loaded = _modules_loaded("import service.commands.demo", ("simulator", "scantool"))
    assert {"simulator.broadcast", "scantool.client"} <= set(loaded)


def test_running_the_service_loads_no_dask() -> None:
    """Dask is the sweeps' optional extra: the service's run command never imports it (the
    train command may, only when given --scheduler)."""
    statement = (
        "import service.cli; service.cli.build_parser(['run', '--help']); "
        "import service.commands.run, service.commands.train"
    )
    assert _modules_loaded(statement, ("dask", "distributed")) == []
