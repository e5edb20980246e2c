"""The package layout's rules, checked on the source: the bus contract and the shared
infrastructure at the bottom, no simulator or scan tool in the service outside ``demo`` and
``train``, the service's layers (rooms, the parts that combine them, the assembly, the
programs, the commands) imported only downwards, the settings a data model that imports no
room, no import cycle."""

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
# demo runs the simulator; train and the commissioning (calibrate) build their training data
# with the batch simulator (issue 20: on the calibrated engine) and write its engine file.
MAY_IMPORT_SIMULATOR = {
    "service.commands.demo",
    "service.commands.train",
    "service.commands.calibrate",
    "service.calibration.retraining",
    "service.calibration.training_set",
}
MAY_IMPORT_SCANTOOL = {"service.commands.demo"}
# The service's layers, bottom up; a module imports its own layer and those below (and dbc).
SERVICE_LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    (
        "rooms",
        (
            "service.bus",
            "service.classifier",
            "service.diagnostics",
            "service.features",
            "service.obd",
            "service.settings",
            "service.uds",
        ),
    ),
    (
        "parts",
        (
            "service.engine_monitor",
            "service.pipeline",
            "service.recorder",
            "service.state_store",
            "service.uds.endpoint",  # the UDS server bound to the state directory
        ),
    ),
    ("assembly", ("service.assembly",)),
    ("programs", ("service.runtime", "service.replay", "service.calibration")),
    ("commands", ("service.commands", "service.cli")),
)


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
    """The project modules ``module`` imports anywhere in its body (lazy imports and
    ``TYPE_CHECKING`` ones included)."""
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


def _layer(module: str) -> int:
    """The index of ``module``'s service layer (by its longest matching prefix)."""
    matches = [
        (len(prefix), index)
        for index, (_, prefixes) in enumerate(SERVICE_LAYERS)
        for prefix in prefixes
        if module == prefix or module.startswith(prefix + ".")
    ]
    if not matches:
        raise LookupError(module)
    return max(matches)[1]


def test_every_service_module_has_a_layer() -> None:
    placeless = []
    for module in (m for m in MODULES if _top(m) == "service" and m != "service"):
        try:
            _layer(module)
        except LookupError:
            placeless.append(module)
    assert placeless == [], "add these to SERVICE_LAYERS"


def test_no_service_import_runs_back_up() -> None:
    offenders = []
    for module in (m for m in MODULES if _top(m) == "service" and m != "service"):
        for imported in imports_of(module):
            inside = _top(imported) == "service" and imported != "service"
            if inside and _layer(imported) > _layer(module):
                names = SERVICE_LAYERS[_layer(module)][0], SERVICE_LAYERS[_layer(imported)][0]
                offenders.append(f"{module} ({names[0]}) imports {imported} ({names[1]})")
    assert offenders == []


def test_the_settings_import_no_service_room() -> None:
    """ServiceSettings is a data model; the domain objects it describes are the assembly's."""
    assert {i for i in imports_of("service.settings") if _top(i) == "service"} == set()


def test_the_live_service_and_the_replay_are_siblings() -> None:
    """Both build from service.assembly; neither imports the other."""
    assert not any(i.startswith("service.replay") for i in imports_of("service.runtime"))
    for module in (m for m in MODULES if m.startswith("service.replay")):
        assert "service.runtime" not in imports_of(module), module
    for program in ("service.runtime", "service.replay.run"):
        assert "service.assembly" in imports_of(program), program
    # bench.robustness feeds its own samples: the assembly's recorder, not a copy of it
    bench = ast.parse((REPO / "bench" / "robustness.py").read_text())
    modules = {n.module for n in ast.walk(bench) if isinstance(n, ast.ImportFrom)}
    assert "service.assembly" in modules and "service.diagnostics.live_values" not in modules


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
