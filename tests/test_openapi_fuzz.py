"""Fuzz the HTTP API from its own OpenAPI schema (schemathesis, in-process on the ASGI app).

Every operation under /api/v1 gets generated requests, valid and invalid; each response must not be a
5xx, must use a documented status code and content type, and must match the documented response schema.
The database is migrated and holds one analysed session, so ids 1 and "LOC1" hit real rows sometimes.
The upload operation's body is not fuzzed (a generated multipart body is never a session zip; the import
pipeline's bad-input cases have their own tests): only its content negotiation is checked.
"""

from __future__ import annotations

from collections.abc import Iterator

import hypothesis
import pytest
import schemathesis
from fastapi import FastAPI
from fastapi.testclient import TestClient
from schemathesis.checks import not_a_server_error
from schemathesis.python import asgi
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from tests.conftest import SCRIPT_HEADERS
from vantage.api.app import create_app
from vantage.settings import Settings
from vantage.store.models import BoardSpec, Camera, CameraLocation, Session, SessionStatus, View

CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]
UPLOAD = "/api/v1/sessions/import"


def _seed(db_factory) -> None:
    with db_factory() as db, db.begin():
        session = Session(name="fuzz", notes="", board_spec=BoardSpec(cols=11, rows=8, square_mm=15.0),
                          camera=Camera(name="cam"), status=SessionStatus.READY)
        location = CameraLocation(label="LOC1", d_mm=0.0, is_reference=True, delta_y_mean_mm=1.5,
                                  delta_y_sum_mm=12.0, n_views=8, overall_error_mm=0.4, rms_px=0.2)
        location.views.extend(View(stop_id=f"{i:02d}", delta_y_mm=0.1 * i) for i in range(1, 9))
        session.locations.append(location)
        db.add(session)


@pytest.fixture
def api_app(migrated: Settings, db_factory) -> Iterator[FastAPI]:
    """The app on a migrated database with one seeded session; its lifespan runs while the test does."""
    _seed(db_factory)
    app = create_app(migrated)
    try:
        yield app
    finally:
        # schemathesis keeps a started lifespan for the rest of the process; end it with the test's database.
        asgi.shutdown_lifespans()


# The schema is generated without serving anything (no lifespan, no database); requests go to `api_app`.
schema = schemathesis.openapi.from_dict(create_app(Settings()).openapi())


@schema.exclude(path=UPLOAD).parametrize()
@hypothesis.settings(max_examples=25, deadline=None, derandomize=True,
                     suppress_health_check=list(hypothesis.HealthCheck))
def test_api_conforms_to_its_schema(case: schemathesis.Case, api_app: FastAPI) -> None:
    case.call_and_validate(app=api_app, checks=CHECKS, headers=dict(SCRIPT_HEADERS))


@schema.include(path=UPLOAD).parametrize()
@hypothesis.settings(max_examples=5, deadline=None, derandomize=True,
                     suppress_health_check=list(hypothesis.HealthCheck))
def test_upload_rejects_what_is_not_a_zip_without_5xx(case: schemathesis.Case, api_app: FastAPI) -> None:
    case.call_and_validate(app=api_app, checks=CHECKS, headers=dict(SCRIPT_HEADERS))


@pytest.mark.parametrize("url", [
    "/api/v1/placements?camera=a%00b", "/api/v1/placements?q=%00", "/api/v1/jobs/a%00b",
    "/api/v1/sessions/1/locations/LOC%001/calibration", "/placements?q=%00",
])
def test_nul_bytes_are_a_4xx_not_a_server_error(client, db_factory, url: str) -> None:
    """PostgreSQL refuses NUL in text; the fuzzer rarely sends one, so each text parameter is tried here."""
    _seed(db_factory)
    response = client.get(url)
    assert response.status_code in (404, 422), response.text
    assert response.json()["detail"]


def test_an_upload_over_the_limit_is_413(migrated: Settings) -> None:
    small = migrated.model_copy(update={"max_upload_mb": 1 / 1024})
    with TestClient(create_app(small), headers=dict(SCRIPT_HEADERS)) as client:
        response = client.post(client.app.url_path_for("import_session"), content=b"PK" + b"\0" * 4096,
                               headers={"Content-Type": "application/zip"})
    assert response.status_code == 413, response.text
    assert "VANTAGE_MAX_UPLOAD_MB" in response.json()["detail"]
