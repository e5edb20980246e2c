"""The three programs' subcommand registry (infra.cli): only the subcommand asked for is
imported, and one whose optional dependency is missing fails alone, naming the extra."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from infra.cli import EXTRAS, MissingExtra, Subcommand, missing_extra

REPO = Path(__file__).resolve().parents[2]

PROGRAMS = {
    "engine-sim": "simulator.cli",
    "fdi-service": "service.cli",
    "obd-scan": "scantool.cli",
}


def _python(script: str, cwd: Path = REPO) -> subprocess.CompletedProcess[str]:
    """``script`` in a fresh interpreter with the checkout on its path."""
    return subprocess.run(
        [sys.executable, "-c", f"import sys; sys.path.insert(0, {str(REPO)!r})\n{script}"],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


def _commands_loaded(cli: str, argv: list[str]) -> tuple[int, list[str], str]:
    """(exit status, the registry's command modules loaded, stdout) of ``cli.main(argv)``."""
    probe = textwrap.dedent(
        f"""
        import contextlib, io, json, importlib
        cli = importlib.import_module({cli!r})
        out = io.StringIO()
        try:
            with contextlib.redirect_stdout(out):
                status = cli.main({argv!r})
        except SystemExit as exit:
            status = exit.code
        modules = {{c.target.partition(":")[0] for c in cli.COMMANDS.values()}}
        print(json.dumps([status, sorted(modules & set(sys.modules)), out.getvalue()]))
        """
    )
    result = _python(probe)
    assert result.returncode == 0, result.stderr
    status, loaded, out = json.loads(result.stdout.splitlines()[-1])
    return status, loaded, out


@pytest.mark.parametrize("program", sorted(PROGRAMS))
def test_help_lists_every_subcommand_and_loads_none(program: str) -> None:
    status, loaded, out = _commands_loaded(PROGRAMS[program], ["--help"])
    assert status == 0
    assert loaded == []
    cli = __import__(PROGRAMS[program], fromlist=["COMMANDS"])
    for name, command in cli.COMMANDS.items():
        assert name in out and command.summary.split()[0] in out


@pytest.mark.parametrize(
    ("program", "command"),
    [("engine-sim", "engines"), ("fdi-service", "run"), ("obd-scan", "dtc")],
)
def test_the_registry_loads_only_the_subcommand_asked_for(program: str, command: str) -> None:
    status, loaded, out = _commands_loaded(PROGRAMS[program], [command, "--help"])
    assert status == 0
    assert f"usage: {program} {command}" in out
    cli = __import__(PROGRAMS[program], fromlist=["COMMANDS"])
    assert loaded == [cli.COMMANDS[command].target.partition(":")[0]]


def test_every_registered_target_is_an_add_parser_function() -> None:
    for module in PROGRAMS.values():
        cli = __import__(module, fromlist=["COMMANDS"])
        for command in cli.COMMANDS.values():
            assert callable(command.load()), command.target


def test_a_missing_optional_package_is_named_with_its_extra() -> None:
    exc = ModuleNotFoundError("No module named 'matplotlib.pyplot'", name="matplotlib.pyplot")
    missing = missing_extra(exc)
    assert isinstance(missing, MissingExtra) and missing.extra == "plot"
    assert "pip install 'airpath-fdi[plot]'" in str(missing)
    assert missing_extra(ModuleNotFoundError("x", name="numpy")) is None
    assert set(EXTRAS.values()) == {"plot", "mf4", "remote", "dask", "uds"}


def test_a_module_that_is_not_optional_still_fails_loudly(tmp_path: Path) -> None:
    (tmp_path / "broken_command.py").write_text("import no_such_package_here\n")
    sys.path.insert(0, str(tmp_path))
    try:
        with pytest.raises(ModuleNotFoundError, match="no_such_package_here"):
            Subcommand("broken_command:add_parser", "broken").load()
    finally:
        sys.path.remove(str(tmp_path))


# A subcommand module that needs matplotlib when imported, and one that needs it when run.
_PLOT_COMMAND = """
import matplotlib

def add_parser(sub, summary):
    parser = sub.add_parser("plot", help=summary)
    parser.set_defaults(func=lambda args: 0)
    return parser
"""
_LAZY_PLOT_COMMAND = """
def add_parser(sub, summary):
    parser = sub.add_parser("lazy-plot", help=summary)
    parser.set_defaults(func=run)
    return parser

def run(args):
    import matplotlib.pyplot
    return 0
"""


@pytest.mark.parametrize("program", sorted(PROGRAMS))
def test_a_subcommand_without_its_extra_fails_alone(program: str, tmp_path: Path) -> None:
    """matplotlib blocked (``sys.modules['matplotlib'] = None``, as if not installed) in a
    fresh interpreter; two subcommands that need it are added to the program's registry."""
    (tmp_path / "plot_command.py").write_text(_PLOT_COMMAND)
    (tmp_path / "lazy_plot_command.py").write_text(_LAZY_PLOT_COMMAND)
    cli = PROGRAMS[program]
    other = next(iter(__import__(cli, fromlist=["COMMANDS"]).COMMANDS))
    probe = textwrap.dedent(
        f"""
        import contextlib, io, json, importlib
        sys.path.insert(0, {str(tmp_path)!r})
        sys.modules["matplotlib"] = None  # not installed
        from infra.cli import Subcommand
        cli = importlib.import_module({cli!r})
        cli.COMMANDS["plot"] = Subcommand("plot_command:add_parser", "draw it")
        cli.COMMANDS["lazy-plot"] = Subcommand("lazy_plot_command:add_parser", "draw later")
        results = {{}}
        for argv in (["plot"], ["lazy-plot"], ["--help"], [{other!r}, "--help"]):
            out, err = io.StringIO(), io.StringIO()
            try:
                with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                    status = cli.main(argv)
            except SystemExit as exit:
                status = exit.code
            results[" ".join(argv)] = [status, out.getvalue(), err.getvalue()]
        print(json.dumps(results))
        """
    )
    result = _python(probe, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    results = json.loads(result.stdout.splitlines()[-1])
    install = "pip install 'airpath-fdi[plot]'"
    for command in ("plot", "lazy-plot"):
        status, _, err = results[command]
        assert status == 1
        assert err == f"{program} {command}: needs matplotlib, which is not installed: {install}\n"
    status, out, _ = results["--help"]
    assert status == 0 and "draw it" in out and "draw later" in out
    status, out, _ = results[f"{other} --help"]
    assert status == 0 and f"usage: {program} {other}" in out
