"""The README as a page (`/readme`), so the pages can link to its sections offline (`/readme#import-layout`)."""

from __future__ import annotations

import re
from dataclasses import dataclass

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse

from vantage import __version__
from vantage.errors import NotFoundError
from vantage.settings import PROJECT_ROOT

README = PROJECT_ROOT / "README.md"
router = APIRouter(include_in_schema=False)


@dataclass(frozen=True)
class Section:
    id: str  # GitHub's anchor of the heading: lower case, spaces to '-', punctuation dropped
    title: str
    level: int
    body: str  # Markdown source, shown as preformatted text


def slug(title: str) -> str:
    return re.sub(r"[^\w\- ]", "", title.strip().lower()).replace(" ", "-")


def sections(text: str) -> list[Section]:
    """The README cut at its `#`/`##`/`###` headings (outside code blocks)."""
    out: list[Section] = []
    title, level, fenced = "", 1, False
    lines: list[str] = []
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        heading = None if fenced else re.match(r"(#{1,3}) (.+)", line)
        if heading:
            if title or any(x.strip() for x in lines):
                out.append(Section(slug(title), title, level, "\n".join(lines).strip("\n")))
            level, title, lines = len(heading[1]), heading[2].strip(), []
        else:
            lines.append(line)
    out.append(Section(slug(title), title, level, "\n".join(lines).strip("\n")))
    return out


@router.get("/readme", response_class=HTMLResponse, name="readme_page")
def readme_page(request: Request) -> HTMLResponse:
    if not README.is_file():
        raise NotFoundError(f"this installation has no README ({README} is missing)")
    return request.app.state.templates.TemplateResponse(
        request, "readme.html", {"version": __version__, "sections": sections(README.read_text(encoding="utf-8"))})
