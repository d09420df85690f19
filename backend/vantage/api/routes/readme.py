"""The README (`/readme`) and docs/*.md (`/help/NAME`) as rendered pages, so the pages can link to their
sections offline (`/readme#import-layout`)."""

from __future__ import annotations

import re
from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse
from fastapi.templating import Jinja2Templates

from vantage import __version__
from vantage.errors import NotFoundError
from vantage.settings import PROJECT_ROOT
from vantage.web.help import Section, sections, slug

__all__ = ["Section", "sections", "slug", "router"]

README = PROJECT_ROOT / "README.md"
DOCS = PROJECT_ROOT / "docs"
BENCH_README = PROJECT_ROOT / "bench" / "README.md"
router = APIRouter(include_in_schema=False)


def _known() -> frozenset[str]:
    return frozenset(p.stem for p in DOCS.glob("*.md")) if DOCS.is_dir() else frozenset()


def _page(request: Request, path: Path, title: str) -> HTMLResponse:
    text = path.read_text(encoding="utf-8")
    templates: Jinja2Templates = request.app.state.templates
    return templates.TemplateResponse(
        request, "readme.html", {"version": __version__, "sections": sections(text, _known()), "title": title})


@router.get("/readme", response_class=HTMLResponse, name="readme_page")
def readme_page(request: Request) -> HTMLResponse:
    if not README.is_file():
        raise NotFoundError(f"this installation has no README ({README} is missing)")
    return _page(request, README, "README")


@router.get("/help/{name}", response_class=HTMLResponse, name="help_page")
def help_page(name: str, request: Request) -> HTMLResponse:
    """docs/NAME.md rendered (`bench` is the benchmarks' README)."""
    if name == "bench" and BENCH_README.is_file():
        return _page(request, BENCH_README, "Benchmarks")
    if not re.fullmatch(r"[a-z0-9-]{1,64}", name) or name not in _known():
        raise NotFoundError(f"no help page {name!r}: the pages are " + ", ".join(sorted(_known())))
    return _page(request, DOCS / f"{name}.md", name.replace("-", " ").capitalize())
