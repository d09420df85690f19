"""The FastAPI application factory."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import APIRouter, FastAPI
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates

from vantage import __version__
from vantage.api import errors
from vantage.api.routes import auth, calibrations, health, jobs, pages, placements, plan, sessions, viewer
from vantage.api.security import AccessMiddleware, SecurityHeadersMiddleware, token_of
from vantage.services import detection_pool
from vantage.services.importer import Imports, recover
from vantage.services.jobs import JobRunner
from vantage.settings import Settings, get_settings
from vantage.store.db import make_engine, make_session_factory
from vantage.web import filters

WEB_DIR = Path(__file__).resolve().parents[1] / "web"


def live_factory(rerun_url: str | None):  # type: ignore[no-untyped-def]
    """A maker of Rerun live streams for imports, or None when VANTAGE_RERUN_URL is not set."""
    if not rerun_url:
        return None
    from vantage_viewer.live import LiveStream

    return lambda session_id: LiveStream(rerun_url, session_id=session_id)


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app. The database must already be at the migration head (`vantage db upgrade`)."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        settings.ensure_data_dir()
        engine = make_engine(settings.resolved_database_url)
        app.state.settings = settings
        app.state.engine = engine
        app.state.session_factory = make_session_factory(engine)
        app.state.templates = Jinja2Templates(directory=WEB_DIR / "templates")
        filters.install(app.state.templates)
        recover(app.state.session_factory, settings)
        runner = JobRunner(app.state.session_factory)
        app.state.jobs = runner
        app.state.imports = Imports(app.state.session_factory, settings, runner, live_factory(settings.rerun_url))
        try:
            yield
        finally:
            runner.shutdown(wait=True)
            detection_pool.shutdown_pools()
            engine.dispose()

    app = FastAPI(
        title="Vantage",
        version=__version__,
        summary="Where to put an eye-to-hand camera: calibration, ΔY, tracker registration, averaging.",
        lifespan=lifespan,
    )
    errors.install(app)
    api = APIRouter(prefix="/api/v1")
    api.include_router(health.router)
    api.include_router(sessions.router)
    api.include_router(jobs.router)
    api.include_router(placements.router)
    api.include_router(calibrations.router)
    api.include_router(viewer.api_router)
    api.include_router(plan.router)
    app.include_router(api)
    app.include_router(pages.router)
    app.include_router(plan.pages)
    app.include_router(viewer.router)
    app.include_router(auth.router)
    app.mount("/static", StaticFiles(directory=WEB_DIR / "static"), name="static")
    _document_bearer_auth(app)
    # The last added runs first: headers go on every response, the access check's refusals included.
    app.add_middleware(AccessMiddleware, token=token_of(settings))
    app.add_middleware(SecurityHeadersMiddleware)
    return app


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
