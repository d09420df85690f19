"""`vantage` entry point: the command group, the commands that run the server and the database, and the
table of every other command.

Start-up is kept to click and this module: each command's module (and with it numpy, OpenCV, SQLAlchemy,
FastAPI or Rerun) is imported only when that command runs or shows its own help, so `vantage --help` and
`vantage --version` answer at once and `calibrate`/`convert` never load the web or database stack.
To add a command, add one line to `COMMANDS` (or `DB_COMMANDS`): name → ("module:attribute", short help).
"""

from __future__ import annotations

import importlib
import os
from typing import Any

import click

from vantage import __version__

#: name → ("module:attribute" of the click command, the one-line help `vantage --help` lists).
COMMANDS: dict[str, tuple[str, str]] = {
    "board": ("vantage.cli.board:board_cmd", "A printable SVG of the board a session.json or target.yaml declares."),
    "calibrate": ("vantage.cli.calibrate:calibrate_cmd", "Zhang calibration with σ, per-view RMS and the verdict."),
    "crossval": ("vantage.cli.calibrate:crossval_cmd", "Cross-validate a calibration: two halves against their σ."),
    "convert": ("vantage.cli.convert:convert", "Convert a camera model between OpenCV, MATLAB, ROS, Kalibr, mrcal."),
    "export": ("vantage.cli.sessions:export_cmd", "Export a session as a zip, or one location's calibration."),
    "handeye": ("vantage.cli.handeye:handeye_cmd", "Hand-eye calibration, eye-to-hand or eye-in-hand."),
    "import": ("vantage.cli.sessions:import_cmd", "Import and analyse a session folder or zip."),
    "plan": ("vantage.cli.plan:plan_cmd", "Predict ΔY and the detection error over candidate camera positions."),
    "predict": ("vantage.cli.predict:predict", "The ΔY predictor (paper eq. 4) and d0 from a table."),
    "register": ("vantage.cli.register:register_cmd", "Fit tracker_from_cam and the detection errors from two CSVs."),
    "report": ("vantage.cli.sessions:report_cmd", "A stored session's report: answer, locations, errors, verdicts."),
    "sessions": ("vantage.cli.listing:sessions_cmd", "List stored sessions (id, name, camera, status, answer)."),
    "simulate": ("vantage.cli.simulate:simulate", "Write a synthetic session with ground truth."),
    "view": ("vantage.cli.view:view", "Show a stored session in Rerun, or save it as .rrd."),
    "worker": ("vantage.cli.worker:worker", "Run queued analysis jobs (VANTAGE_QUEUE=procrastinate, PostgreSQL)."),
}
#: The same for `vantage db ...`.
DB_COMMANDS: dict[str, tuple[str, str]] = {
    "backup": ("vantage.cli.backup:backup_cmd", "Consistent copy of the SQLite database."),
    "gc": ("vantage.cli.gc:gc_cmd", "Delete images nothing uses any more."),
}


class LazyGroup(click.Group):
    """A click group whose commands in `lazy` are imported when first used (their own help included)."""

    def __init__(self, *args: Any, lazy: dict[str, tuple[str, str]], **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.lazy = lazy

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*super().list_commands(ctx), *self.lazy})

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in self.lazy:
            return super().get_command(ctx, cmd_name)
        module_name, _, attr = self.lazy[cmd_name][0].partition(":")
        command = getattr(importlib.import_module(module_name), attr)
        if not isinstance(command, click.Command):
            raise TypeError(f"{self.lazy[cmd_name][0]} is not a click command")
        return command

    def invoke(self, ctx: click.Context) -> Any:
        """Run the command; an error that is not click's own ends it with one line (`one_line`), never a
        traceback (VANTAGE_DEBUG=1 shows it)."""
        try:
            return super().invoke(ctx)
        except (click.exceptions.ClickException, click.exceptions.Abort, click.exceptions.Exit):
            raise
        except Exception as exc:
            if os.environ.get("VANTAGE_DEBUG"):
                raise
            raise click.ClickException(one_line(exc)) from exc

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        """The command list from the table's help lines, so listing them imports none of them."""
        rows = []
        for name in self.list_commands(ctx):
            if name in self.lazy:
                rows.append((name, self.lazy[name][1]))
                continue
            command = super().get_command(ctx, name)
            if command is not None and not command.hidden:
                rows.append((name, command.get_short_help_str(formatter.width - 6 - len(name))))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


def one_line(exc: BaseException) -> str:
    """What a failed command prints: a domain error's message, an infrastructure fault's sentence (a full disk,
    a locked database, a read-only data folder), an input number too large, else the exception named."""
    from vantage.errors import VantageError
    from vantage.faults import fault_of

    fault = fault_of(exc)
    if isinstance(exc, VantageError) or fault is not None:
        return " ".join(str(fault or exc).split())
    if isinstance(exc, ValueError) and "integer string conversion" in str(exc):
        return "a number of the input has more than 4300 digits"
    if isinstance(exc, OverflowError):
        return f"a number of the input is too large ({exc})"
    if isinstance(exc, UnicodeError):
        return f"a text of the input is not valid Unicode ({exc.reason if hasattr(exc, 'reason') else exc})"
    text = " ".join(str(exc).split())[:300]
    return f"internal error: {type(exc).__name__}: {text} (VANTAGE_DEBUG=1 shows the traceback)"


@click.group(cls=LazyGroup, lazy=COMMANDS, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="vantage")
def cli() -> None:
    """Vantage: where to put an eye-to-hand camera, from checkerboard images and tracker readings.

    Lengths are millimetres unless an option says otherwise. Settings come from VANTAGE_* environment
    variables (see .env.example).
    """


@cli.command(short_help="Upgrade the database, then serve the dashboard and the API.")
@click.option("--host", default=None, help="Address to bind (default VANTAGE_HOST, 127.0.0.1).")
@click.option("--port", type=click.IntRange(1, 65535), default=None,
              help="TCP port (default VANTAGE_PORT, 8000).")
def serve(host: str | None, port: int | None) -> None:
    """Upgrade the database to the newest schema, then serve the dashboard and the API."""
    import uvicorn

    from vantage.api.app import create_app
    from vantage.api.security import check_bind
    from vantage.errors import ConfigurationError
    from vantage.jobs.runner import check_queue_config
    from vantage.settings import get_settings
    from vantage.store import migrate

    settings = get_settings()
    settings = settings.model_copy(update={k: v for k, v in {"host": host, "port": port}.items() if v})
    try:
        check_bind(settings)
        check_queue_config(settings)
    except ConfigurationError as exc:
        raise click.ClickException(str(exc)) from None
    from vantage.faults import check_writable

    check_writable(settings.data_dir)  # one sentence, not a traceback from the migration or the first upload
    migrate.upgrade(settings.resolved_database_url)
    access = "token required" if settings.token else "no login (loopback only)"
    click.echo(f"Vantage {__version__} on http://{settings.host}:{settings.port}/ "
               f"(database {settings.resolved_database_url.split('://')[0]}; {access})")
    from vantage.api.serving import uvicorn_options

    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level="info",
                **uvicorn_options(settings))


@cli.command()
@click.option("--host", default=None, help="Address to bind (default VANTAGE_HOST, 127.0.0.1).")
@click.option("--port", type=click.IntRange(1, 65535), default=None,
              help="TCP port (default VANTAGE_PORT, 8000).")
@click.option("--seed", default=4, show_default=True, help="Seed of the simulated demo scene.")
@click.pass_context
def demo(ctx: click.Context, host: str | None, port: int | None, seed: int) -> None:
    """Seed a simulated, fully analysed demo session (once), then serve.

    The scene (6 locations × 8 stops, pick-and-place path, tracker readings, robot poses) is rendered once into
    VANTAGE_DATA_DIR/demo and imported if the database holds no demo session yet.
    """
    from vantage.cli.sessions import seed_demo

    seed_demo(seed)
    ctx.invoke(serve, host=host, port=port)


@cli.group(cls=LazyGroup, lazy=DB_COMMANDS)
def db() -> None:
    """Database maintenance."""


@db.command("upgrade")
@click.option("--revision", default="head", show_default=True, help="Alembic revision to upgrade to.")
def db_upgrade(revision: str) -> None:
    """Apply migrations up to REVISION (default: the newest)."""
    from vantage.settings import get_settings
    from vantage.store import migrate

    settings = get_settings()
    settings.ensure_data_dir()
    migrate.upgrade(settings.resolved_database_url, revision)
    click.echo(f"database at {revision}: {settings.resolved_database_url}")


def main() -> None:
    cli()


if __name__ == "__main__":
    main()
