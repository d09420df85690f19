"""Swagger UI at /docs and ReDoc at /redoc, with their JavaScript and CSS served by Vantage itself.

The assets are the copies the installed `fastapi-offline` package ships, served same-origin under a URL that
names that package's version (so they are cached as immutable and a new version gets new URLs): the docs
work offline and under the pages' Content-Security-Policy (no CDN). Like every page, they need the token
when one is set; the assets, under /static/, hold no data and are open.
"""

from __future__ import annotations

from importlib.metadata import version
from pathlib import Path

import fastapi_offline
from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse

from vantage.errors import NotFoundError

ASSET_DIR = Path(fastapi_offline.__file__).resolve().parent / "static"
ASSET_VERSION = version("fastapi-offline")
ASSETS = {"swagger-ui-bundle.js": "text/javascript", "swagger-ui.css": "text/css",
          "redoc.standalone.js": "text/javascript"}
IMMUTABLE = "public, max-age=31536000, immutable"

router = APIRouter(include_in_schema=False)


@router.get("/static/docs/{asset_version}/{name}", name="docs_asset")
def docs_asset(asset_version: str, name: str) -> FileResponse:
    if asset_version != ASSET_VERSION or name not in ASSETS:
        raise NotFoundError(f"no API-docs asset {asset_version}/{name} (this server has {ASSET_VERSION}/"
                            f"{', '.join(ASSETS)})")
    return FileResponse(ASSET_DIR / name, media_type=ASSETS[name], headers={"Cache-Control": IMMUTABLE})


def _asset_url(request: Request, name: str) -> str:
    return str(request.app.url_path_for("docs_asset", asset_version=ASSET_VERSION, name=name))


def _favicon(request: Request) -> str:
    return str(request.app.url_path_for("static", path="favicon.svg"))


@router.get("/docs", name="swagger_ui")
def swagger_ui(request: Request) -> HTMLResponse:
    """Swagger UI; "Authorize" takes the bearer token (the schema declares it)."""
    return get_swagger_ui_html(
        openapi_url=request.app.openapi_url, title=f"{request.app.title} API · Swagger UI",
        swagger_js_url=_asset_url(request, "swagger-ui-bundle.js"),
        swagger_css_url=_asset_url(request, "swagger-ui.css"), swagger_favicon_url=_favicon(request),
        swagger_ui_parameters=request.app.swagger_ui_parameters,
    )


@router.get("/redoc", name="redoc")
def redoc(request: Request) -> HTMLResponse:
    return get_redoc_html(
        openapi_url=request.app.openapi_url, title=f"{request.app.title} API · ReDoc",
        redoc_js_url=_asset_url(request, "redoc.standalone.js"), redoc_favicon_url=_favicon(request),
        with_google_fonts=False,
    )
