"""`vantage` entry point: the command group and the commands that run the server and the database."""

from __future__ import annotations

import click

from vantage import __version__
from vantage.settings import get_settings


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="vantage")
def cli() -> None:
    """Vantage: where to put an eye-to-hand camera, from checkerboard images and tracker readings.

    Lengths are millimetres unless an option says otherwise. Settings come from VANTAGE_* environment
    variables (see .env.example).
    """


@cli.command()
@click.option("--host", default=None, help="Address to bind (default VANTAGE_HOST, 127.0.0.1).")
@click.option("--port", type=click.IntRange(1, 65535), default=None,
              help="TCP port (default VANTAGE_PORT, 8000).")
def serve(host: str | None, port: int | None) -> None:
    """Upgrade the database to the newest schema, then serve the dashboard and the API."""
    import uvicorn

    from vantage.api.app import create_app
    from vantage.api.security import check_bind
    from vantage.errors import ConfigurationError
    from vantage.store import migrate

    settings = get_settings()
    settings = settings.model_copy(update={k: v for k, v in {"host": host, "port": port}.items() if v})
    try:
        check_bind(settings)
    except ConfigurationError as exc:
        raise click.ClickException(str(exc)) from None
    settings.ensure_data_dir()
    migrate.upgrade(settings.resolved_database_url)
    access = "token required" if settings.token else "no login (loopback only)"
    click.echo(f"Vantage {__version__} on http://{settings.host}:{settings.port}/ "
               f"(database {settings.resolved_database_url.split('://')[0]}; {access})")
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level="info")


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


@cli.group()
def db() -> None:
    """Database maintenance."""


@db.command("upgrade")
@click.option("--revision", default="head", show_default=True, help="Alembic revision to upgrade to.")
def db_upgrade(revision: str) -> None:
    """Apply migrations up to REVISION (default: the newest)."""
    from vantage.store import migrate

    settings = get_settings()
    settings.ensure_data_dir()
    migrate.upgrade(settings.resolved_database_url, revision)
    click.echo(f"database at {revision}: {settings.resolved_database_url}")


def _register_commands() -> None:
    from vantage.cli.backup import backup_cmd
    from vantage.cli.calibrate import calibrate_cmd
    from vantage.cli.convert import convert
    from vantage.cli.gc import gc_cmd
    from vantage.cli.handeye import handeye_cmd
    from vantage.cli.predict import predict
    from vantage.cli.register import register_cmd
    from vantage.cli.sessions import export_cmd, import_cmd, report_cmd
    from vantage.cli.simulate import simulate
    from vantage.cli.view import view

    for command in (calibrate_cmd, predict, register_cmd, convert, simulate, import_cmd, report_cmd,
                    export_cmd, view, handeye_cmd):
        cli.add_command(command)
    db.add_command(backup_cmd)
    db.add_command(gc_cmd)


_register_commands()


def main() -> None:
    cli()


if __name__ == "__main__":
    main()
