"""The README and docs/*.md as pages: Markdown (CommonMark and tables, raw HTML escaped) rendered with
markdown-it-py, cut into sections at the `#`/`##`/`###` headings so each has GitHub's anchor
(`/readme#import-layout`), and links between the files pointed at their pages (`docs/plan.md` → `/help/plan`)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from markdown_it import MarkdownIt

_MD = MarkdownIt("commonmark", {"html": False}).enable("table")
#: Links to these files, relative to the README or to docs/, open their pages.
_LINK = re.compile(r"^(?:\.\./)?(?:docs/)?(?P<name>[a-z0-9-]+)\.md(?P<anchor>#[\w-]*)?$")


@dataclass(frozen=True)
class Section:
    id: str  # GitHub's anchor of the heading: lower case, spaces to '-', punctuation dropped
    title: str
    level: int
    body: str  # Markdown source
    html: str  # the body rendered


def slug(title: str) -> str:
    return re.sub(r"[^\w\- ]", "", title.strip().lower()).replace(" ", "-")


def page_href(href: str, known: frozenset[str]) -> str:
    """Where a link of the Markdown goes on the server: another README/docs file → its page, else unchanged."""
    if href in ("README.md", "../README.md"):
        return "/readme"
    if href in ("bench/README.md", "../bench/README.md"):
        return "/help/bench"
    m = _LINK.match(href)
    if m and m["name"] in known:
        return f"/help/{m['name']}{m['anchor'] or ''}"
    return href


def render_markdown(text: str, known: frozenset[str] = frozenset()) -> str:
    """HTML of Markdown `text`: headings get their anchors as ids, links to known docs point at their pages."""
    tokens = _MD.parse(text)
    for i, tok in enumerate(tokens):
        if tok.type == "heading_open" and i + 1 < len(tokens):
            tok.attrSet("id", slug(tokens[i + 1].content))
        for child in tok.children or []:
            if child.type == "link_open":
                href = str(child.attrGet("href") or "")
                child.attrSet("href", page_href(href, known))
            elif child.type == "image" and str(child.attrGet("src") or "").startswith(("docs/img/", "img/")):
                child.attrSet("src", "/help/img/" + str(child.attrGet("src")).rsplit("/", 1)[1])  # pages.help_image
    options: Any = _MD.options
    return str(_MD.renderer.render(tokens, options, {}))


def sections(text: str, known: frozenset[str] = frozenset()) -> list[Section]:
    """The Markdown `text` cut at its `#`/`##`/`###` headings (outside code blocks), each body rendered."""
    out: list[Section] = []
    title, level, fenced = "", 1, False
    lines: list[str] = []

    def close() -> None:
        body = "\n".join(lines).strip("\n")
        out.append(Section(slug(title), title, level, body, render_markdown(body, known)))

    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        heading = None if fenced else re.match(r"(#{1,3}) (.+)", line)
        if heading:
            if title or any(x.strip() for x in lines):
                close()
            level, title, lines = len(heading[1]), heading[2].strip(), []
        else:
            lines.append(line)
    close()
    return out
