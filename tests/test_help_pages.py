"""The README and docs/ as rendered pages: Markdown rendered (no raw pipes, asterisks or link syntax), every
section's anchor, links between the files pointed at their pages, raw HTML escaped; the README short."""

from __future__ import annotations

import re

from tests.conftest import REPO_ROOT
from vantage.web.help import render_markdown, sections


def test_readme_is_short_and_starts_with_what_it_is_and_the_two_commands() -> None:
    lines = (REPO_ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 250
    first_screen = "\n".join(lines[:12])
    assert "where to mount an eye-to-hand camera" in first_screen
    assert "make demo" in first_screen and "make test" in first_screen


def test_every_docs_link_of_the_readme_exists_or_is_announced() -> None:
    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    others = {"docs/limits.md", "docs/architecture.md"}  # written alongside, by other changes
    for target in re.findall(r"\]\(((?:docs|bench)/[^)#]+)\)", text):
        assert (REPO_ROOT / target).exists() or target in others, target


def test_readme_page_renders_markdown_with_anchors(client) -> None:
    page = client.get(client.app.url_path_for("readme_page")).text
    for anchor in ("import-layout", "your-first-real-session", "conventions", "access-and-security", "benchmarks"):
        assert f'id="{anchor}"' in page
    assert "<table>" in page and "<strong>where to mount an eye-to-hand camera</strong>" in page
    assert "| what | convention |" not in page and "**where" not in page
    assert 'href="/help/capture-guide"' in page and "](docs/" not in page


def test_a_docs_page_renders_and_an_unknown_one_is_404(client) -> None:
    r = client.get(client.app.url_path_for("help_page", name="import-layout"))
    assert r.status_code == 200 and 'id="import-layout"' in r.text and "<pre><code" in r.text
    assert 'href="/readme"' in r.text
    missing = client.get(client.app.url_path_for("help_page", name="nope"), headers={"Accept": "text/html"})
    assert missing.status_code == 404
    assert client.get("/help/..%2Fpyproject").status_code == 404


def test_raw_html_is_escaped_and_headings_get_ids() -> None:
    html = render_markdown("#### A sub heading\n\n<script>alert(1)</script> [x](docs/plan.md#top)", frozenset({"plan"}))
    assert '<h4 id="a-sub-heading">' in html
    assert "<script>" not in html and "&lt;script&gt;" in html
    assert 'href="/help/plan#top"' in html
    assert [s.id for s in sections("# T\n\n## One two\n\ntext\n\n### Three!\n")] == ["t", "one-two", "three"]


def test_the_readmes_screenshots_exist_small_and_are_served_to_the_help_page(client) -> None:
    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    shots = re.findall(r"!\[[^\]]+\]\((docs/img/[a-z0-9-]+\.png)\)", text)
    assert {"docs/img/upload.png", "docs/img/session.png", "docs/img/report.png"} <= set(shots)
    page = client.get(client.app.url_path_for("readme_page")).text
    for shot in shots:
        data = (REPO_ROOT / shot).read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) <= 150 * 1024, (shot, len(data))
        url = "/help/img/" + shot.rsplit("/", 1)[1]
        assert f'src="{url}"' in page
        served = client.get(url)
        assert served.status_code == 200 and served.content == data
    assert client.get("/help/img/..%2Fpyproject.toml").status_code == 404
    assert client.get("/help/img/missing.png").status_code == 404
