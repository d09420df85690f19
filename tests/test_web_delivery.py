"""How pages and files are delivered: API docs without a CDN, compression, validators (ETag, 304, immutable),
HTML error pages for pages (JSON for the API), the README page, and the extension-zip refusal of a whole session."""

from __future__ import annotations

import io
import json
import re
import zipfile

import brotli
import pytest
import zstandard
from fastapi.testclient import TestClient

from tests.factories import make_synthetic_session
from vantage.api.caching import etag_matches
from vantage.api.routes.docs import ASSET_VERSION, ASSETS

HTML = {"Accept": "text/html,application/xhtml+xml"}


@pytest.fixture
def session_id(db_factory, migrated) -> int:
    return make_synthetic_session(db_factory, migrated.data_dir).session_id


# --- 7: API docs ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("path", ["/docs", "/redoc"])
def test_docs_pages_load_only_same_origin_assets(client: TestClient, path: str) -> None:
    page = client.get(path)
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    urls = re.findall(r'(?:src|href)="([^"]+)"', page.text)
    assert urls and all(u.startswith("/") for u in urls), urls
    assert "cdn." not in page.text and "googleapis" not in page.text and "tiangolo" not in page.text
    csp = page.headers["content-security-policy"]
    assert "https:" not in csp and "cdn.jsdelivr.net" not in csp
    for url in urls:
        asset = client.get(url)
        assert asset.status_code == 200, url
        if "/static/docs/" in url:
            assert asset.headers["cache-control"] == "public, max-age=31536000, immutable"
            assert f"/static/docs/{ASSET_VERSION}/" in url


def test_docs_assets_of_another_version_or_name_are_404(client: TestClient) -> None:
    assert client.get("/static/docs/0.0.1/swagger-ui-bundle.js").status_code == 404
    assert client.get(f"/static/docs/{ASSET_VERSION}/secret.py").status_code == 404
    for name in ASSETS:
        assert client.get(f"/static/docs/{ASSET_VERSION}/{name}").content[:20]


# --- 9: compression and validators ---------------------------------------------------------------------------


def test_pages_json_and_wasm_are_compressed_for_the_encodings_asked(client: TestClient, session_id: int) -> None:
    page = f"/sessions/{session_id}"
    plain = client.get(page, headers={"Accept-Encoding": "identity"})
    assert "content-encoding" not in plain.headers
    for encoding, decode in (("zstd", lambda b: zstandard.ZstdDecompressor().decompressobj().decompress(b)),
                             ("br", brotli.decompress), ("gzip", None)):
        with client.stream("GET", page, headers={"Accept-Encoding": encoding}) as r:
            raw = b"".join(r.iter_raw())
            assert r.headers["content-encoding"] == encoding
        assert len(raw) < len(plain.content) / 2
        if decode is not None:
            assert decode(raw) == plain.content
    report = client.get(f"/api/v1/sessions/{session_id}/report", headers={"Accept-Encoding": "br"})
    assert report.headers["content-encoding"] == "br" and report.json()["session"]["id"] == session_id
    # Already-compressed images are sent as they are.
    sha = report.json()["locations"][0]["views"][0]["image_sha256"]
    image = client.get(f"/images/{sha}", headers={"Accept-Encoding": "zstd, br, gzip"})
    assert "content-encoding" not in image.headers
    assert image.headers["cache-control"] == "public, max-age=31536000, immutable"


def test_etags_give_304_and_change_with_the_content(client: TestClient, session_id: int) -> None:
    for path in (f"/sessions/{session_id}", f"/api/v1/sessions/{session_id}/report", "/static/vantage.css",
                 f"/static/docs/{ASSET_VERSION}/swagger-ui.css"):
        first = client.get(path)
        etag = first.headers["etag"]
        assert etag.startswith('W/"'), (path, etag)
        again = client.get(path, headers={"If-None-Match": etag})
        assert again.status_code == 304 and again.content == b"" and again.headers["etag"] == etag, path
        assert "content-length" not in again.headers or again.headers["content-length"] == "0"
        assert client.get(path, headers={"If-None-Match": 'W/"other"'}).status_code == 200
    # A page that changes gets a new ETag: the sessions list before and after the session is deleted.
    before = client.get("/").headers["etag"]
    assert client.delete(f"/api/v1/sessions/{session_id}").status_code == 204
    assert client.get("/").headers["etag"] != before


def test_cache_rules(client: TestClient, session_id: int) -> None:
    page = client.get(f"/sessions/{session_id}")
    plotly_url = re.search(r'<script (?:defer )?src="([^"]*plotly[^"]*)"', page.text)[1]
    import plotly

    assert f"/static/vendor/plotly-{plotly.__version__}.min.js" in plotly_url
    plotly_js = client.get(plotly_url)
    assert plotly_js.headers["cache-control"] == "public, max-age=31536000, immutable"
    assert client.get("/static/session.js").headers["cache-control"] == "no-cache"
    recording = client.get(f"/api/v1/sessions/{session_id}/recording.rrd")
    assert recording.headers["cache-control"] == "no-store" and "etag" not in recording.headers


def test_weak_comparison() -> None:
    assert etag_matches('"a"', 'W/"a"') and etag_matches('W/"b", W/"a"', '"a"') and etag_matches("*", '"x"')
    assert not etag_matches(None, '"a"') and not etag_matches('"b"', '"a"')


# --- 8: errors on pages are pages ------------------------------------------------------------------------------


def test_a_missing_session_page_is_an_html_page_in_the_layout(client: TestClient) -> None:
    page = client.get("/sessions/999", headers=HTML)
    assert page.status_code == 404 and page.headers["content-type"].startswith("text/html")
    assert "session 999 does not exist" in page.text and '<nav>' in page.text and "Not found" in page.text
    api = client.get("/api/v1/sessions/999", headers=HTML)
    assert api.status_code == 404 and api.json()["error"] == "NotFoundError"
    script = client.get("/sessions/999")  # no Accept: text/html: a script, JSON as before
    assert script.status_code == 404 and script.json()["detail"] == "session 999 does not exist"


@pytest.mark.parametrize(("path", "status", "text"), [
    ("/sessions/abc", 422, "session_id: Input should be a valid integer"),
    ("/no-such-page", 404, "there is no page at /no-such-page"),
    ("/images/zz", 422, "64-character lower-case hex SHA-256"),
])
def test_other_page_errors_are_pages(client: TestClient, path: str, status: int, text: str) -> None:
    page = client.get(path, headers=HTML)
    assert page.status_code == status and page.headers["content-type"].startswith("text/html")
    assert text in page.text and 'id="error"' in page.text


@pytest.mark.parametrize(("query", "field", "value", "text"), [
    ("board=11+by+8", "board", "11 by 8", "board filter '11 by 8': expected COLSxROWS inner corners"),
    ("max_error_mm=abc&camera=cam", "max_error_mm", "abc", "max_error_mm: Input should be a valid number"),
    ("date_from=yesterday", "date_from", "yesterday", "date_from: 'yesterday' is not an ISO 8601 date"),
    ("sort=colour", "sort", None, "sort must be one of"),
])
def test_a_bad_placements_filter_redisplays_the_form_with_the_message_beside_the_field(
        client: TestClient, query: str, field: str, value: str | None, text: str) -> None:
    page = client.get(f"/placements?{query}", headers=HTML)
    assert page.status_code == 422 and page.headers["content-type"].startswith("text/html")
    label = re.search(rf'<label>[^\n]*name="{field}"[^\n]*</label>', page.text)
    assert label, page.text
    html = label[0].replace("&#39;", "'")
    assert f'id="error-{field}"' in html and text in html
    if value is not None:
        assert f'value="{value}"' in html
    if "camera=cam" in query:
        assert 'name="camera" value="cam"' in page.text  # the other fields keep their input too
    assert client.get(f"/api/v1/placements?{query}", headers=HTML).headers["content-type"] == "application/json"


# --- 10: the upload page and the README ----------------------------------------------------------------------


def test_upload_page_links_the_readme_and_labels_both_bars(client: TestClient) -> None:
    page = client.get("/upload").text
    assert re.search(r'href="[^"]*/readme#import-layout"', page)
    assert '<label for="upload-progress">Upload</label>' in page
    assert '<label for="job-progress">Analysis</label>' in page
    readme = client.get("/readme")
    assert readme.status_code == 200
    for anchor in ("import-layout", "your-first-real-session", "benchmarks"):
        assert f'id="{anchor}"' in readme.text


def test_a_whole_session_as_an_extension_says_use_upload(client: TestClient, session_id: int, simulated) -> None:
    _, zip_path = simulated(locations=3, stops=6)
    response = client.post(f"/api/v1/sessions/{session_id}/extend", content=zip_path.read_bytes(),
                           headers={"Content-Type": "application/zip"})
    assert response.status_code == 422
    detail = response.json()["detail"]
    assert "this is a full session" in detail and "use Upload" in detail and "unknown field" not in detail
    # An extension's own session.json with only `locations` is still read as one (and its errors as before).
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("session.json", json.dumps({"format": "vantage-session/1", "locations": [], "board": {}}))
    response = client.post(f"/api/v1/sessions/{session_id}/extend", content=buf.getvalue(),
                           headers={"Content-Type": "application/zip"})
    assert response.status_code == 422 and "board: unknown field" in response.json()["detail"]
