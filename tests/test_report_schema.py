"""GET /api/v1/sessions/{id}/report is typed in OpenAPI: the `Report` schema names every field, and a real
report (a stored session with known geometry) validates against it."""

from __future__ import annotations

from typing import Any

import jsonschema_rs

from tests.factories import make_synthetic_session


def _validator(openapi: dict[str, Any], name: str) -> Any:
    schema = {"$ref": f"#/components/schemas/{name}", "components": openapi["components"]}
    return jsonschema_rs.Draft202012Validator(schema)


def test_the_report_route_answers_the_typed_report(client) -> None:
    openapi = client.get("/openapi.json").json()
    ok = openapi["paths"]["/api/v1/sessions/{session_id}/report"]["get"]["responses"]["200"]
    assert ok["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/Report"}
    schemas = openapi["components"]["schemas"]
    location = schemas["ReportLocation"]["properties"]
    assert {"delta_y_mean_mm", "delta_y_sum_mm", "overall_error_mm", "views", "calibration"} <= set(location)
    assert not {"dY_mean_mm", "dY_sum_mm", "error_mm"} & set(location)  # one name per quantity
    assert schemas["ReportView"]["properties"]["tvec_mm"]["description"] == "cam_from_board translation, mm"
    added = openapi["paths"]["/api/v1/sessions/{session_id}/locations"]["post"]
    assert added["responses"]["201"]["content"]["application/json"]["schema"] == {
        "$ref": "#/components/schemas/ReportLocation"}
    excluded = openapi["paths"]["/api/v1/sessions/{session_id}/locations/{label}/excluded"]["put"]
    assert excluded["responses"]["202"]["content"]["application/json"]["schema"] == {
        "$ref": "#/components/schemas/ResolveAccepted"}  # a queued re-solve; the report has its result


def test_a_stored_report_validates_against_the_schema(client, db_factory, migrated) -> None:
    truth = make_synthetic_session(db_factory, migrated.data_dir, register=("LOC1",))
    openapi = client.get("/openapi.json").json()
    body = client.get(f"/api/v1/sessions/{truth.session_id}/report").json()
    validator = _validator(openapi, "Report")
    errors = [e.message for e in validator.iter_errors(body)]
    assert errors == []
    loc1 = next(loc for loc in body["locations"] if loc["label"] == "LOC1")
    assert loc1["overall_error_mm"] is not None and loc1["delta_y_mean_mm"] is not None
    # The validation can fail: a report with the old spelling is refused.
    bad = {**body, "locations": [{**{k: v for k, v in loc1.items() if k != "delta_y_mean_mm"}, "dY_mean_mm": 1.0}]}
    assert any("delta_y_mean_mm" in e.message or "dY_mean_mm" in e.message for e in validator.iter_errors(bad))
