"""`vantage worker`: take analysis jobs from the task queue (VANTAGE_QUEUE=procrastinate, PostgreSQL)."""

from __future__ import annotations

import logging

import click

from vantage.settings import get_settings


@click.command("worker")
@click.option("--concurrency", type=click.IntRange(1, 64), default=1, show_default=True,
              help="Jobs this process runs at once (each detects on VANTAGE_WORKERS processes).")
def worker(concurrency: int) -> None:
    """Run queued imports, extensions and re-solves until stopped (Ctrl-C / SIGTERM lets running jobs finish).

    Start any number, on any machines that share the PostgreSQL database (VANTAGE_DATABASE_URL) and the
    data folder (VANTAGE_DATA_DIR, a shared file system); see README "Running on several machines".
    Refuses to start when the data folder is missing, not writable or not the server's.
    """
    from vantage.jobs.blas import one_thread_environment

    one_thread_environment()  # before numpy loads (the queue's modules import it): one BLAS thread from the start
    from vantage.errors import ConfigurationError
    from vantage.jobs.contrib import procrastinate as queue
    from vantage.services import detection_pool
    from vantage.store.db import make_engine, make_session_factory

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    settings = get_settings()
    engine = make_engine(settings.resolved_database_url)

    def ready(runtime: queue.WorkerRuntime) -> None:
        click.echo(f"vantage worker {runtime.name}: concurrency {concurrency}, data folder {settings.data_dir}, "
                   f"a job whose worker sends no heartbeat for {settings.worker_stall_s:g} s runs again "
                   f"(at most {settings.job_attempts} runs)", err=True)

    detection_pool.hold()
    try:
        queue.run_worker(settings, make_session_factory(engine), concurrency, on_ready=ready)
    except ConfigurationError as exc:
        raise click.ClickException(str(exc)) from None
    finally:
        detection_pool.release()
        engine.dispose()
