"""Access control, CSRF and security headers (vantage.api.security)."""

from __future__ import annotations

import re
from collections.abc import Iterator

import pytest
from click.testing import CliRunner
from fastapi.testclient import TestClient
from pydantic import SecretStr

from vantage.api import security
from vantage.api.app import create_app
from vantage.cli.main import cli
from vantage.errors import ConfigurationError
from vantage.settings import Settings, get_settings
from vantage.store.models import BoardSpec, Camera, CameraLocation, Session, SessionStatus, View

TOKEN = "s3cret-token-for-the-tests-0123456789"
ORIGIN = "http://testserver"


def _seed(db_factory) -> int:
    with db_factory() as db, db.begin():
        session = Session(name="guarded", notes="", board_spec=BoardSpec(cols=11, rows=8, square_mm=15.0),
                          camera=Camera(name="cam"), status=SessionStatus.READY)
        location = CameraLocation(label="LOC1", d_mm=0.0, is_reference=True, n_views=2)
        location.views.extend([View(stop_id="01", delta_y_mm=1.0), View(stop_id="02", delta_y_mm=2.0)])
        session.locations.append(location)
        db.add(session)
        db.flush()
        return session.id


@pytest.fixture
def guarded(migrated: Settings) -> Iterator[TestClient]:
    """A client of an app with VANTAGE_TOKEN set; it follows no redirects, so they can be checked."""
    with TestClient(create_app(migrated.model_copy(update={"token": SecretStr(TOKEN)})),
                    follow_redirects=False) as c:
        yield c


def _login(client: TestClient) -> None:
    response = client.post("/login", data={"token": TOKEN, "next": "/placements"}, headers={"Origin": ORIGIN})
    assert response.status_code == 303 and response.headers["location"] == "/placements"


# --- binding -------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("host", "loopback"), [
    ("127.0.0.1", True), ("127.8.9.10", True), ("::1", True), ("[::1]", True), ("localhost", True),
    ("LOCALHOST", True), ("0.0.0.0", False), ("::", False), ("192.168.1.20", False), ("10.0.0.1", False),
    ("example.org", False), ("localhost.example.org", False),
])
def test_is_loopback(host: str, loopback: bool) -> None:
    assert security.is_loopback(host) is loopback


def test_check_bind() -> None:
    security.check_bind(Settings(host="127.0.0.1"))
    security.check_bind(Settings(host="0.0.0.0", token=SecretStr(TOKEN)))
    with pytest.raises(ConfigurationError, match="refusing to serve on 0.0.0.0 without VANTAGE_TOKEN"):
        security.check_bind(Settings(host="0.0.0.0"))
    with pytest.raises(ConfigurationError, match="at least 16"):
        security.check_bind(Settings(host="127.0.0.1", token=SecretStr("short")))


@pytest.fixture
def serve_env(monkeypatch: pytest.MonkeyPatch, tmp_path) -> list[dict]:
    """`vantage serve` with a temporary data dir and uvicorn.run replaced by a recorder (nothing binds)."""
    import uvicorn

    calls: list[dict] = []
    monkeypatch.setattr(uvicorn, "run", lambda app, **kw: calls.append(kw))
    for name in ("VANTAGE_TOKEN", "VANTAGE_HOST", "VANTAGE_PORT", "VANTAGE_DATABASE_URL"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("VANTAGE_DATA_DIR", str(tmp_path / "data"))
    get_settings.cache_clear()
    yield calls
    get_settings.cache_clear()


def test_serve_on_all_interfaces_without_a_token_refuses(serve_env: list[dict]) -> None:
    result = CliRunner().invoke(cli, ["serve", "--host", "0.0.0.0"])
    assert result.exit_code != 0
    assert serve_env == []
    message = result.output.strip()
    assert "\n" not in message and "VANTAGE_TOKEN" in message and "0.0.0.0" in message


def test_serve_on_loopback_needs_no_token(serve_env: list[dict]) -> None:
    result = CliRunner().invoke(cli, ["serve", "--host", "127.0.0.1", "--port", "18123"])
    assert result.exit_code == 0, result.output
    assert [{k: call[k] for k in ("host", "port", "log_level")} for call in serve_env] == [
        {"host": "127.0.0.1", "port": 18123, "log_level": "info"}]


def test_serve_on_all_interfaces_with_a_token_starts(serve_env: list[dict], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VANTAGE_TOKEN", TOKEN)
    get_settings.cache_clear()
    result = CliRunner().invoke(cli, ["serve", "--host", "0.0.0.0"])
    assert result.exit_code == 0, result.output
    assert serve_env[0]["host"] == "0.0.0.0" and "token required" in result.output


# --- without a token -----------------------------------------------------------------------------------


def test_without_a_token_everything_is_open(client: TestClient, db_factory) -> None:
    sid = _seed(db_factory)
    assert client.get("/").status_code == 200
    assert client.get(client.app.url_path_for("list_sessions")).status_code == 200
    response = client.put(client.app.url_path_for("set_excluded", session_id=str(sid), label="LOC1"),
                          json={"stops": []})
    assert response.status_code != 401 and response.status_code != 403
    assert client.get("/login", follow_redirects=False).headers["location"] == "/"


# --- with a token --------------------------------------------------------------------------------------


def test_no_token_gives_401_json_for_the_api_and_a_redirect_for_pages(guarded: TestClient) -> None:
    api = guarded.get("/api/v1/sessions")
    assert api.status_code == 401
    assert api.json()["error"] == "Unauthorized" and "Bearer" in api.json()["detail"]
    assert api.headers["www-authenticate"].startswith("Bearer")
    assert guarded.get("/openapi.json").status_code == 401
    page = guarded.get("/placements?camera=basler")
    assert page.status_code == 303
    assert page.headers["location"] == "/login?next=%2Fplacements%3Fcamera%3Dbasler"


def test_health_login_and_static_stay_open(guarded: TestClient) -> None:
    assert guarded.get("/api/v1/health").status_code == 200
    login = guarded.get("/login")
    assert login.status_code == 200 and 'name="token"' in login.text
    assert guarded.get("/static/vantage.css").status_code == 200


def test_wrong_bearer_token_is_401(guarded: TestClient) -> None:
    for value in (f"Bearer {TOKEN}x", "Bearer ", f"Basic {TOKEN}", TOKEN):
        response = guarded.get("/api/v1/sessions", headers={"Authorization": value})
        assert response.status_code == 401, value
        assert "wrong token" in response.json()["detail"]


def test_right_bearer_token_is_200_and_needs_no_csrf_header(guarded: TestClient, db_factory) -> None:
    sid = _seed(db_factory)
    auth = {"Authorization": f"Bearer {TOKEN}"}
    response = guarded.get("/api/v1/sessions", headers=auth)
    assert response.status_code == 200 and response.json()[0]["name"] == "guarded"
    assert guarded.get("/", headers=auth).status_code == 200
    put = guarded.put(guarded.app.url_path_for("set_excluded", session_id=str(sid), label="LOC1"),
                      json={"stops": ["01"]}, headers=auth)
    assert put.status_code not in (401, 403), put.text


def test_a_wrong_token_at_the_login_form_is_refused(guarded: TestClient) -> None:
    response = guarded.post("/login", data={"token": "nope", "next": "/"}, headers={"Origin": ORIGIN})
    assert response.status_code == 401 and 'id="login-error"' in response.text
    assert security.COOKIE_NAME not in response.cookies
    assert guarded.get("/").status_code == 303


def test_login_sets_a_strict_httponly_cookie_and_pages_work(guarded: TestClient, db_factory) -> None:
    _seed(db_factory)
    response = guarded.post("/login", data={"token": TOKEN, "next": "/"}, headers={"Origin": ORIGIN})
    assert response.status_code == 303
    set_cookie = response.headers["set-cookie"]
    assert set_cookie.startswith(f"{security.COOKIE_NAME}=")
    assert "HttpOnly" in set_cookie and "SameSite=strict" in set_cookie.replace("Strict", "strict")
    assert TOKEN not in set_cookie
    page = guarded.get("/")
    assert page.status_code == 200 and "guarded" in page.text and "Log out" in page.text
    assert guarded.get("/api/v1/sessions").status_code == 200
    logout = guarded.post("/logout", headers={"Origin": ORIGIN})
    assert logout.status_code == 303
    assert guarded.get("/").status_code == 303


def test_login_redirects_only_to_local_paths(guarded: TestClient) -> None:
    for target in ("https://evil.example/", "//evil.example/x", "/\\evil.example"):
        response = guarded.post("/login", data={"token": TOKEN, "next": target}, headers={"Origin": ORIGIN})
        assert response.headers["location"] == "/", target


def test_login_from_another_origin_is_refused(guarded: TestClient) -> None:
    response = guarded.post("/login", data={"token": TOKEN}, headers={"Origin": "http://evil.example"})
    assert response.status_code == 403 and security.COOKIE_NAME not in response.cookies


def test_cookie_put_without_the_csrf_header_is_403(guarded: TestClient, db_factory) -> None:
    sid = _seed(db_factory)
    _login(guarded)
    url = guarded.app.url_path_for("set_excluded", session_id=str(sid), label="LOC1")
    response = guarded.put(url, json={"stops": ["01"]}, headers={"Origin": ORIGIN})
    assert response.status_code == 403 and "X-Requested-With" in response.json()["detail"]
    upload = guarded.post(guarded.app.url_path_for("import_session"), content=b"PK",
                          headers={"Origin": ORIGIN, "Content-Type": "application/zip"})
    assert upload.status_code == 403


@pytest.mark.parametrize("headers", [
    {"Origin": "http://evil.example"}, {"Origin": "http://testserver:8080"}, {"Origin": "null"},
    {"Referer": "http://evil.example/page"}, {},
])
def test_cookie_put_from_another_origin_is_403(guarded: TestClient, db_factory, headers: dict) -> None:
    sid = _seed(db_factory)
    _login(guarded)
    url = guarded.app.url_path_for("set_excluded", session_id=str(sid), label="LOC1")
    response = guarded.put(url, json={"stops": ["01"]}, headers={"X-Requested-With": "vantage", **headers})
    assert response.status_code == 403 and "origin" in response.json()["detail"].lower()


@pytest.mark.parametrize("headers", [{"Origin": ORIGIN}, {"Referer": f"{ORIGIN}/sessions/1"}])
def test_cookie_put_with_the_header_from_this_origin_is_allowed(guarded: TestClient, db_factory, headers: dict) -> None:
    sid = _seed(db_factory)
    _login(guarded)
    url = guarded.app.url_path_for("set_excluded", session_id=str(sid), label="LOC1")
    response = guarded.put(url, json={"stops": ["01"]}, headers={"X-Requested-With": "vantage", **headers})
    # It reaches the route: the same answer as with the bearer token (the seeded location has no
    # calibration from images, so the route itself refuses with a 422 naming why).
    bearer = guarded.put(url, json={"stops": ["01"]}, headers={"Authorization": f"Bearer {TOKEN}"})
    assert response.status_code == bearer.status_code == 422, response.text
    assert response.json() == bearer.json() and "calibration made from images" in response.json()["detail"]


def test_a_forged_or_stale_cookie_is_refused(guarded: TestClient) -> None:
    now = 1_800_000_000
    good = security.make_session_cookie(TOKEN, now=now)
    assert security.session_cookie_valid(good, TOKEN, now=now + 60)
    assert not security.session_cookie_valid(good, TOKEN + "x", now=now + 60)  # the token changed
    assert not security.session_cookie_valid(good, TOKEN, now=now + security.SESSION_MAX_AGE_S + 1)
    issued, _, sig = good.partition(".")
    assert not security.session_cookie_valid(f"{int(issued) + 1}.{sig}", TOKEN, now=now + 60)
    for junk in ("", ".", "abc.def", f"{issued}.", "9" * 40 + ".x"):
        assert not security.session_cookie_valid(junk, TOKEN, now=now)
    guarded.cookies.set(security.COOKIE_NAME, f"{int(issued)}.{'0' * 64}")
    assert guarded.get("/api/v1/sessions").status_code == 401


def test_same_origin() -> None:
    from starlette.datastructures import Headers

    def check(host: str, **h: str) -> bool:
        return security.same_origin(Headers({"host": host, **h}), "http")

    assert check("vantage.lab:8000", origin="http://vantage.lab:8000")
    assert check("vantage.lab", origin="https://vantage.lab")  # TLS-terminating proxy
    assert check("vantage.lab", origin="https://vantage.lab:443")
    assert not check("vantage.lab:8000", origin="http://vantage.lab:8001")
    assert not check("vantage.lab", origin="http://vantage.lab.evil.example")
    assert not check("vantage.lab", referer="javascript:alert(1)")


# --- headers -------------------------------------------------------------------------------------------


def _directives(policy: str) -> dict[str, list[str]]:
    return {d.split()[0]: d.split()[1:] for d in (p.strip() for p in policy.split(";")) if d}


@pytest.mark.parametrize("path", ["/", "/placements", "/upload", "/api/v1/health", "/api/v1/sessions",
                                  "/static/session.js", "/api/v1/sessions/999", "/no/such/page"])
def test_security_headers_on_every_response(client: TestClient, path: str) -> None:
    response = client.get(path)
    assert response.headers["x-content-type-options"] == "nosniff"
    assert response.headers["referrer-policy"] == "same-origin"
    assert response.headers["x-frame-options"] == "SAMEORIGIN"
    csp = _directives(response.headers["content-security-policy"])
    assert csp["default-src"] == ["'self'"]
    assert csp["script-src"] == ["'self'", "'wasm-unsafe-eval'"]
    assert csp["frame-ancestors"] == ["'self'"] and csp["object-src"] == ["'none'"]
    assert csp["connect-src"] == ["'self'"] and "blob:" in csp["worker-src"]
    assert "'unsafe-inline'" in csp["style-src"] and "'unsafe-eval'" not in csp["script-src"]


def test_security_headers_also_on_refusals(guarded: TestClient) -> None:
    for response in (guarded.get("/api/v1/sessions"), guarded.get("/")):
        assert response.status_code in (401, 303)
        assert response.headers["x-frame-options"] == "SAMEORIGIN"
        assert "default-src 'self'" in response.headers["content-security-policy"]


def test_vendor_html_gets_the_hashes_of_its_own_inline_scripts_only(client: TestClient) -> None:
    docs = client.get("/docs")
    csp = _directives(docs.headers["content-security-policy"])
    hashes = [s for s in csp["script-src"] if s.startswith("'sha256-")]
    inline = re.findall(r"<script>(.*?)</script>", docs.text, re.S)
    assert inline and hashes == security.inline_script_hashes(docs.content)
    assert len(hashes) == len(set(inline))
    # Our own pages never get hashes: an injected inline script could not run there.
    page = _directives(client.get("/").headers["content-security-policy"])
    assert not any(s.startswith("'sha256-") for s in page["script-src"])


def test_inline_script_hashes() -> None:
    html = b'<script src="a.js"></script><script>alert(1)</script><SCRIPT type="x">alert(1)</SCRIPT>'
    # sha256("alert(1)") in base64, as a browser computes it for CSP
    assert security.inline_script_hashes(html) == ["'sha256-bhHHL3z2vDgxUt0W3dWQOrprscmda2Y5pLsLg4GF+pI='"]


def test_nul_in_the_url_is_422(client: TestClient) -> None:
    response = client.get("/api/v1/placements?q=a%00")
    assert response.status_code == 422 and "NUL" in response.json()["detail"]


def test_logout_from_another_origin_is_refused(guarded: TestClient) -> None:
    _login(guarded)
    assert guarded.post("/logout", headers={"Origin": "http://evil.example"}).status_code == 403
    assert guarded.get("/").status_code == 200


def test_every_route_needs_the_token(guarded: TestClient) -> None:
    """Every API operation of the schema (also any added later) and every page, called without credentials,
    is refused: 401 for the API, a redirect to the login form for pages."""
    spec = guarded.get("/openapi.json", headers={"Authorization": f"Bearer {TOKEN}"}).json()
    operations = [(method.upper(), re.sub(r"\{[^}]+\}", "1", path))
                  for path, item in spec["paths"].items() for method in item]
    assert len(operations) >= 12
    for method, path in operations:
        response = guarded.request(method, path)
        expected = 200 if path in security.OPEN_PATHS else 401
        assert response.status_code == expected, (method, path, response.status_code)
    pages = [guarded.app.url_path_for(name, **params) for name, params in [
        ("sessions_page", {}), ("upload_page", {}), ("placements_page", {}), ("session_page", {"session_id": "1"}),
        ("image_file", {"sha256": "0" * 64})]] + ["/docs", "/redoc", "/viewer/", "/sessions/1/viewer"]
    for path in pages:
        response = guarded.get(path)
        assert response.status_code == 303 and response.headers["location"].startswith("/login?next="), path
