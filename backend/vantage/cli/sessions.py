"""`vantage import`, `vantage report`: the same services the web API uses, from the shell."""

from __future__ import annotations

import shutil
import sys
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING

import click

from vantage.cli.choices import FormatChoice
from vantage.errors import VantageError
from vantage.settings import Settings, get_settings

if TYPE_CHECKING:
    from sqlalchemy import Engine
    from sqlalchemy.orm import Session, sessionmaker


def _open_db() -> tuple[Settings, Engine, sessionmaker[Session]]:
    from vantage.store import migrate
    from vantage.store.db import make_engine, make_session_factory

    settings = get_settings()
    settings.ensure_data_dir()
    migrate.upgrade(settings.resolved_database_url)
    engine = make_engine(settings.resolved_database_url)
    return settings, engine, make_session_factory(engine)


def run_import_here(source: Path, *, is_demo: bool = False, rerun_url: str | None = None, quiet: bool = False,
                    into: int | None = None) -> int:
    """Import a session folder or zip in this process, with a progress bar; return the session id.

    With `into`, the folder or zip extends that stored session (new locations, bursts, tracker readings)."""
    from vantage.jobs.runner import JobRunner
    from vantage.services import detection_pool, importer
    from vantage.store.models import Job, JobStatus

    settings, engine, factory = _open_db()
    if rerun_url:
        settings = settings.model_copy(update={"rerun_url": rerun_url})
    if not source.is_dir() and not zipfile.is_zipfile(source):
        raise click.ClickException(f"{source}: not a session folder or a zip file")
    from vantage_viewer.live_factory import live_factory

    runner = JobRunner(factory)
    imports = importer.Imports(factory, settings, runner, live_factory(settings.rerun_url, settings.rerun_timeout_s))
    source = source.resolve()
    detection_pool.hold()  # the workers stop at the end unless the calling process holds them too
    try:
        # Read in place (a folder's files, or the zip's entries): nothing is copied or zipped first.
        ticket = (imports.extend(source, into, owned=False) if into is not None
                  else imports.start(source, is_demo=is_demo, owned=False))
        last = 0.0
        with click.progressbar(length=1000, label=f"importing {source.name}", file=sys.stderr,
                               show_eta=False, item_show_func=lambda s: s) as bar:
            while runner.is_active(ticket.job_id):
                runner.wait_briefly(ticket.job_id, 0.25)
                with factory() as db:
                    job = db.get(Job, ticket.job_id)
                    fraction, step = (job.progress, job.step) if job else (last, "")
                if not quiet:
                    bar.update(int(1000 * (fraction - last)), step[:60])
                last = fraction
            bar.update(1000 - int(1000 * last))
        with factory() as db:
            job = db.get(Job, ticket.job_id)
            assert job is not None
            if job.status != JobStatus.DONE:
                raise click.ClickException(f"import failed: {job.error}")
        return ticket.session_id
    finally:
        runner.shutdown()
        detection_pool.release()
        engine.dispose()


@click.command("import")
@click.argument("source", type=click.Path(exists=True, path_type=Path))
@click.option("--rerun", "rerun_url", default=None, help="Stream poses live to a running Rerun viewer at this URL.")
@click.option("--into", "into", type=int, default=None,
              help="Extend this stored session instead: new locations, bursts and/or tracker.csv.")
@click.option("--json", "as_json", is_flag=True, help="Print the session id and report as JSON.")
def import_cmd(source: Path, rerun_url: str | None, into: int | None, as_json: bool) -> None:
    """Import and analyse a session folder or zip (see README "Import layout")."""
    try:
        session_id = run_import_here(source, rerun_url=rerun_url, into=into)
    except VantageError as exc:
        raise click.ClickException(str(exc)) from None
    if as_json:
        _print_report(session_id, True)
    else:
        click.echo(f"session {session_id} imported; `vantage report {session_id}` prints it")


def _print_report(session_id: int, as_json: bool, d_unit: str | None = None) -> None:
    from vantage.services.report import build_report

    _, engine, factory = _open_db()
    try:
        with factory() as db:
            data = build_report(db, session_id)
    except VantageError as exc:
        raise click.ClickException(str(exc)) from None
    finally:
        engine.dispose()
    if as_json:
        click.echo(data.model_dump_json(indent=2, by_alias=True))
        return
    from vantage.cli.report_table import render_report

    click.echo(render_report(data, d_unit), nl=False)


def _write_document(session_id: int, html_path: Path | None, pdf_path: Path | None, d_unit: str) -> None:
    """Write the report document (HTML and/or PDF) of a session; nothing is written when it cannot be built."""
    from vantage.services.report_document import build_document, render_pdf

    _, engine, factory = _open_db()
    try:
        with factory() as db:
            doc = build_document(db, session_id, d_unit)
    except VantageError as exc:
        raise click.ClickException(str(exc)) from None
    finally:
        engine.dispose()
    if html_path is not None:
        html_path.write_text(doc.html, encoding="utf-8")
        click.echo(f"wrote {html_path}", err=True)
    if pdf_path is not None:
        pdf_path.write_bytes(render_pdf(doc.html))
        click.echo(f"wrote {pdf_path}", err=True)


@click.command("report")
@click.argument("session_id", type=int)
@click.option("--json", "as_json", is_flag=True, help="The same JSON document as GET /api/v1/sessions/ID/report.")
@click.option("--html", "html_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write the report to hand over as one self-contained HTML file.")
@click.option("--pdf", "pdf_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write the same report as PDF.")
@click.option("--unit", "d_unit", type=click.Choice(["mm", "cm"]), default=None,
              help="Unit of every d along the rail (the document's default: mm).")
def report_cmd(session_id: int, as_json: bool, html_path: Path | None, pdf_path: Path | None,
               d_unit: str | None) -> None:
    """Print a session's report as the page shows it: the answer with its intervals, per location ΔY, the
    errors Ex/Ey/Ez against the tracker, tracker_from_cam, the verdicts and their failing checks, degeneracy
    warnings and the averaging study. `vantage sessions` lists the ids. With --html/--pdf, write the report
    document (every section, charts as vector images, inputs and their SHA-256, a sign-off block) instead."""
    if html_path is not None or pdf_path is not None:
        _write_document(session_id, html_path, pdf_path, d_unit or "mm")
        return
    _print_report(session_id, as_json, d_unit)





@click.command("export")
@click.argument("session_id", type=int)
@click.argument("location", required=False)
@click.option("--format", "fmt", type=FormatChoice(), default="opencv",
              show_default=True, help="With LOCATION: the calibration format (conventions in docs/formats.md).")
@click.option("-o", "--output", type=click.Path(path_type=Path), default=None,
              help="File to write; required for a whole session (a zip). Default for LOCATION: standard output.")
def export_cmd(session_id: int, location: str | None, fmt: str, output: Path | None) -> None:
    """Export a whole session as a zip in the import layout, or one LOCATION's calibration (with its
    per-view extrinsics, mm) for another tool."""
    from vantage.services.calibrations import export_location
    from vantage.services.export import write_session_zip

    if location is None and output is None:
        raise click.UsageError("exporting a whole session needs -o FILE.zip")
    settings, engine, factory = _open_db()
    try:
        with factory() as db:
            if location is None:
                assert output is not None
                write_session_zip(db, settings.data_dir, session_id, output)
                click.echo(f"wrote {output}", err=True)
                return
            text, _, _ = export_location(db, session_id, location, fmt)
    except VantageError as exc:
        if output is not None and location is None:
            output.unlink(missing_ok=True)
        raise click.ClickException(str(exc)) from None
    finally:
        engine.dispose()
    if output is None:
        click.echo(text, nl=False)
    else:
        output.write_text(text)
        click.echo(f"wrote {output}", err=True)


def seed_demo(seed: int = 4) -> int | None:
    """Render the demo scene into the data dir (once) and import it unless a demo session exists."""
    from sqlalchemy import select

    from vantage.core.simulate import Scenario, simulate_session, with_overrides
    from vantage.store.models import Session as SessionRow
    from vantage.store.models import SessionStatus

    settings, engine, factory = _open_db()
    try:
        with factory() as db:
            existing = db.scalar(select(SessionRow.id).where(SessionRow.is_demo.is_(True),
                                                            SessionRow.status == SessionStatus.READY))
    finally:
        engine.dispose()
    if existing is not None:
        click.echo(f"demo session {existing} is already imported")
        return existing
    scene = settings.data_dir / "demo" / f"scene-seed{seed}-robot"
    if not (scene / "ground_truth.json").exists():
        shutil.rmtree(scene, ignore_errors=True)
        click.echo(f"rendering the demo scene into {scene} …")
        scenario = with_overrides(Scenario(), path="pickplace", robot=True)
        scenario.notes = ("Simulated: 6 camera locations on a rail, a 12×9-square board carried to 8 stops on a "
                          "pick-and-place path, tracker readings with σ 0.02 mm, the robot's flange poses with "
                          "σ 0.01 mm / 0.002° repeatability. ground_truth.json beside the images holds the truth.")
        simulate_session(scenario, scene, seed)
    session_id = run_import_here(scene, is_demo=True)
    click.echo(f"demo session {session_id} imported")
    return session_id
