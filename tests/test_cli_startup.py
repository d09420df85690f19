"""CLI start-up: the entry point imports a command's module only when that command runs (cli/main.py's table),
so `--help`, `--version` and the file-only commands never load the web, database or Rerun stack.

Checked by what a fresh interpreter has in `sys.modules` at exit, never by wall-clock time (that is the
benchmark's job: bench/run.py, "CLI start-up")."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from tests.conftest import shared_path
from vantage.cli.main import COMMANDS, DB_COMMANDS, cli

#: Top-level packages of the web, database and 3D stacks.
HEAVY = ("sqlalchemy", "fastapi", "starlette", "uvicorn", "alembic", "rerun", "vantage_viewer", "psycopg", "plotly")
PROBE = """
import atexit, json, sys
atexit.register(lambda: print("MODULES=" + json.dumps(sorted({m.split(".")[0] for m in sys.modules})), file=sys.stderr))
sys.argv = ["vantage", *sys.argv[1:]]
from vantage.cli.main import main
main()
"""


def loaded_packages(*args: str | Path, cwd: Path | None = None) -> tuple[set[str], subprocess.CompletedProcess]:
    """The top-level packages imported by a fresh `vantage ARGS...` process, and the process."""
    done = subprocess.run([sys.executable, "-c", PROBE, *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env={**os.environ, "PYTHONWARNINGS": "error"}, timeout=300)
    line = next(x for x in done.stderr.splitlines() if x.startswith("MODULES="))
    return set(json.loads(line.removeprefix("MODULES="))), done


@pytest.mark.parametrize("args", [["--help"], ["--version"], ["db", "--help"], ["calibrate", "--help"],
                                  ["convert", "--help"], ["predict", "--help"], ["register", "--help"],
                                  ["simulate", "--help"], ["sessions", "--help"]])
def test_help_and_version_load_no_web_database_or_rerun(args: list[str]) -> None:
    loaded, done = loaded_packages(*args)
    assert done.returncode == 0, done.stderr
    assert not loaded & set(HEAVY), f"vantage {' '.join(args)} imported {sorted(loaded & set(HEAVY))}"


def test_top_level_help_imports_no_command_module() -> None:
    loaded, done = loaded_packages("--help")
    assert done.returncode == 0
    assert not loaded & {"numpy", "cv2", "scipy", "pydantic", "pydantic_settings"}, sorted(loaded)
    for name, (_, short_help) in COMMANDS.items():
        assert name in done.stdout and short_help.split()[0] in done.stdout


def test_convert_runs_without_the_web_or_database_stack(tmp_path: Path) -> None:
    src = shared_path("datasets", "opencv-left", "left_intrinsics.yml")
    loaded, done = loaded_packages("convert", src, tmp_path / "left.yaml", "--to", "ros", "--length-unit", "m")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "left.yaml").exists()
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))


def test_every_table_entry_is_the_command_of_that_name() -> None:
    """A typo in the table would only show when that command is run: load each entry once here."""
    for group, table in ((cli, COMMANDS), (cli.commands["db"], DB_COMMANDS)):
        ctx = click.Context(group)
        for name in table:
            command = group.get_command(ctx, name)
            assert isinstance(command, click.Command) and command.name == name, (name, command)
        assert set(table) <= set(group.list_commands(ctx))


def test_an_unknown_command_is_a_usage_error() -> None:
    result = CliRunner().invoke(cli, ["frobnicate"])
    assert result.exit_code == 2 and "No such command 'frobnicate'" in result.output
