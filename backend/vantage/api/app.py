"""The FastAPI application factory.

What does not depend on the settings is built once per process and shared by every app `create_app` makes: the
routes (FastAPI resolves each route's parameters and response models when a router is included, ≈ 0.1 CPU-s for
this app's ≈ 100 routes), and the page templates (Jinja compiles each template once per environment). Not the
OpenAPI document: each app builds its own when first asked, since it lists what is registered then (file
formats). A process that builds many apps (the tests, one per test) pays for them once; a server, once anyway.
"""

from __future__ import annotations

import functools
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import anyio
from fastapi import APIRouter, FastAPI
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates
from starlette.routing import BaseRoute
from starlette_compress import CompressMiddleware

from vantage import __version__
from vantage.api import error_pages, errors
from vantage.api.caching import ValidatorsMiddleware
from vantage.api.finite_json import FiniteJSONResponse
from vantage.api.response_memo import ResponseMemo
from vantage.api.routes import auth, calibrations, docs, health, jobs, pages, placements, plan, readme, sessions, viewer
from vantage.api.security import AccessMiddleware, SecurityHeadersMiddleware, allowed_hosts_of, token_of
from vantage.api.upload import BodyLimitMiddleware
from vantage.jobs.queue import JobQueue
from vantage.jobs.runner import JobRunner, check_queue_config, queue_enabled
from vantage.services import detection_pool
from vantage.services.cleanup import recover
from vantage.services.importer import Imports
from vantage.services.resolve import Resolves
from vantage.settings import Settings, get_settings
from vantage.store.data_version import DataVersion
from vantage.store.db import make_engine, make_session_factory
from vantage.store.driver_select import BoundedReads
from vantage.web import filters
from vantage_viewer.live_factory import live_factory

WEB_DIR = Path(__file__).resolve().parents[1] / "web"


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app. The database must already be at the migration head (`vantage db upgrade`)."""
    settings = settings or get_settings()
    check_queue_config(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        settings.ensure_data_dir()
        engine = make_engine(settings.resolved_database_url)
        app.state.settings = settings
        app.state.engine = engine
        app.state.session_factory = make_session_factory(engine)
        app.state.placement_pages = ResponseMemo(DataVersion(engine))
        app.state.bounded_reads = BoundedReads(engine)
        app.state.plan_limiter = anyio.CapacityLimiter(settings.plan_concurrency)
        app.state.templates = page_templates()
        recover(app.state.session_factory, settings)
        runner = JobRunner(app.state.session_factory, max_workers=settings.jobs, stop_wait_s=settings.job_stop_wait_s)
        app.state.jobs = runner
        jobs: JobQueue = runner
        if queue_enabled(settings):  # jobs go to `vantage worker`s; this process runs none
            from vantage.jobs.contrib import procrastinate

            procrastinate.claim_store(app.state.session_factory, settings.data_dir)
            jobs = procrastinate.ProcrastinateQueue()
        app.state.queue = jobs
        live = live_factory(settings.rerun_url, settings.rerun_timeout_s)
        app.state.imports = Imports(app.state.session_factory, settings, jobs, live)
        app.state.resolves = Resolves(app.state.session_factory, settings, jobs)
        detection_pool.hold()  # released last: a process running apps in a row (tests) keeps its workers
        try:
            yield
        finally:
            runner.shutdown(wait=True)
            detection_pool.release()
            app.state.placement_pages.close()
            app.state.bounded_reads.close()
            engine.dispose()

    app = FastAPI(
        title="Vantage",
        version=__version__,
        summary="Where to put an eye-to-hand camera: calibration, ΔY, tracker registration, averaging.",
        lifespan=lifespan,
        default_response_class=FiniteJSONResponse,
        docs_url=None,  # served by routes.docs from installed assets (no CDN)
        redoc_url=None,
    )
    errors.install(app)
    error_pages.install(app)  # pages answer errors as pages, the API keeps JSON
    app.router.routes.extend(_routes())
    _document_bearer_auth(app)
    # The last added runs first: headers go on every response, the access check's refusals included.
    app.add_middleware(BodyLimitMiddleware)
    app.state.allowed_hosts = allowed_hosts_of(settings)
    app.add_middleware(AccessMiddleware, token=token_of(settings), allowed_hosts=app.state.allowed_hosts,
                       drain_bytes=settings.max_upload_bytes)
    app.add_middleware(SecurityHeadersMiddleware)
    # Outside the headers (which hash vendor pages' inline scripts in the identity body): ETags and 304s, then
    # zstd/br/gzip of text, JSON and WebAssembly (the Rerun viewer's 43 MB wasm goes out as ≈ 12 MB).
    app.add_middleware(ValidatorsMiddleware)
    app.add_middleware(CompressMiddleware, minimum_size=1024)
    return app


@functools.cache
def page_templates() -> Jinja2Templates:
    """The page templates with the house's filters, one environment per process (templates compiled once each;
    Jinja still reloads a template whose file changed)."""
    templates = Jinja2Templates(directory=WEB_DIR / "templates")
    filters.install(templates)
    return templates


@functools.cache
def _routes() -> tuple[BaseRoute, ...]:
    """Every route of the app (API under /api/v1, pages, viewer, docs, /static), included once per process into
    a router configured as FastAPI configures an app's own (`default_response_class`), whose entries each app
    then shares: FastAPI keeps a route's resolved parameters and response models on the included entry.

    Shared entries carry no app, so `app.dependency_overrides` is not consulted by these routes (nothing in the
    product or its tests overrides a dependency)."""
    root = APIRouter(default_response_class=FiniteJSONResponse)
    api = APIRouter(prefix="/api/v1")
    api.include_router(health.router)
    api.include_router(sessions.router)
    api.include_router(jobs.router)
    api.include_router(placements.router)
    api.include_router(calibrations.router)
    api.include_router(viewer.api_router)
    api.include_router(plan.router)
    root.include_router(api)
    root.include_router(pages.router)
    root.include_router(plan.pages)
    root.include_router(viewer.router)
    root.include_router(auth.router)
    root.include_router(docs.router)
    root.include_router(readme.router)
    root.mount("/static", StaticFiles(directory=WEB_DIR / "static"), name="static")
    return tuple(root.routes)


def _document_bearer_auth(app: FastAPI) -> None:
    """Declare the bearer token in the OpenAPI schema, so Swagger UI's "Authorize" sends it (a bearer request
    needs no CSRF header, which Swagger UI's own requests lack). Optional: `{}` is the no-token case."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = build()
            schema.setdefault("components", {})["securitySchemes"] = {"bearer": {
                "type": "http", "scheme": "bearer",
                "description": "VANTAGE_TOKEN; needed only when the server has one (README, Access and security)"}}
            schema["security"] = [{"bearer": []}, {}]
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
