"""GET /api/v1/sessions/{id}/report is typed in OpenAPI: the `Report` schema names every field, and a real
report (a stored session with known geometry) validates against it."""

from __future__ import annotations

import re
from typing import Any

import jsonschema_rs
import pytest
from pydantic import ValidationError

from tests.factories import make_synthetic_session
from vantage.services.manifest import AnalysisIn
from vantage.services.report_model import Estimate, HandEyeReport, SessionAnalysis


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


#: Report fields served as free JSON objects: none (a field typed `dict[str, Any]` would show up here).
STILL_FREE: set[str] = set()
_SHAPES = ("string", "number", "integer", "boolean", "null")


def _free_fields(schema: dict[str, Any], components: dict[str, Any], path: str, seen: frozenset[str]) -> list[str]:
    """Paths under `schema` whose value is an object without declared properties (or of any type at all)."""
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[-1]
        return [] if name in seen else _free_fields(components[name], components, path, seen | {name})
    out: list[str] = []
    alternatives = [s for key in ("anyOf", "oneOf", "allOf") for s in schema.get(key, [])]
    for s in alternatives:
        out += _free_fields(s, components, path, seen)
    kind = schema.get("type")
    if kind == "array":
        out += _free_fields(schema.get("items", {}), components, path + "[]", seen)
    elif kind == "object" or "properties" in schema:
        props, extra = schema.get("properties") or {}, schema.get("additionalProperties")
        for key, sub in props.items():
            out += _free_fields(sub, components, f"{path}.{key}", seen)
        if isinstance(extra, dict) and extra:
            out += _free_fields(extra, components, path + "{}", seen)
        elif not props and extra is not False and "properties" not in schema:
            out.append(path)  # an object of anything
    elif kind not in _SHAPES and not alternatives and "const" not in schema and "enum" not in schema:
        out.append(path)  # a value of any type
    return out


def test_every_report_field_is_typed_in_openapi(client) -> None:
    components = client.get("/openapi.json").json()["components"]["schemas"]
    free = _free_fields({"$ref": "#/components/schemas/Report"}, components, "Report", frozenset())
    assert sorted(set(free)) == sorted(STILL_FREE)
    # the walk can fail: a free object and an untyped value anywhere below the report are both found
    components = {**components, "Evidence": {"type": "object", "additionalProperties": True},
                  "StopSet": {**components["StopSet"],
                              "properties": {**components["StopSet"]["properties"], "extra": {}}}}
    found = set(_free_fields({"$ref": "#/components/schemas/Report"}, components, "Report", frozenset()))
    assert {"Report.evidence", "Report.prediction.stop_set.extra",
            "Report.recommendation.stops_left_out.extra"} <= found


def test_the_reports_analysis_options_are_session_jsons() -> None:
    # the report's copy of the stored options forbids unknown keys: an option added to session.json's schema
    # without its field here would fail every report of a session that names it
    assert list(SessionAnalysis.model_fields) == list(AnalysisIn.model_fields)
    stored = AnalysisIn().model_dump()
    assert SessionAnalysis.model_validate(stored).model_dump() == stored


def test_a_key_a_document_lacks_stays_absent_and_an_unknown_key_is_refused() -> None:
    refused = {"stops_without_robot_pose": ["07"], "message": "hand-eye calibration needs at least 3 stops with "
               "both a board pose and a robot pose, 2 have both", "tracker_overall_mm": None,
               "robot": {"name": None, "rotation": "axis_angle_rad", "mount": None, "n_poses": 2}}
    assert HandEyeReport.model_validate(refused).model_dump(mode="json") == refused  # no null figures added
    weighted = {"d_mm": 412.0, "interval_mm": [380.5, 450.25], "weighted": True, "f_mm_per_mm": -0.02,
                "chi2": 1.5, "dof": 2, "scale": 1.1}
    assert list(Estimate.model_validate(weighted).model_dump(mode="json")) == list(weighted)
    with pytest.raises(ValidationError, match="overal_mm"):
        HandEyeReport.model_validate({**refused, "overal_mm": 1.0})


#: ΔY spelled any other way than `delta_y` (a `dy`/`delta_y`/`DY` word between underscores, or `delta_Y`).
_OLD_DELTA_Y = re.compile(r"(?:^|_)d[yY](?:_|$)|delta_Y|[a-z]DY")


def _old_spellings(openapi: dict[str, Any]) -> list[str]:
    """Every property of every schema and every parameter of every operation that spells ΔY the old way."""
    names = [f"{schema}.{prop}" for schema, body in openapi["components"]["schemas"].items()
             for prop in body.get("properties") or {}]
    names += [f"{path}?{p['name']}" for path, ops in openapi["paths"].items() for op in ops.values()
              for p in op.get("parameters", [])]
    return [n for n in names if _OLD_DELTA_Y.search(n.rsplit(".", 1)[-1].rsplit("?", 1)[-1])]


def test_delta_y_is_spelled_one_way_in_the_api(client) -> None:
    openapi = client.get("/openapi.json").json()
    assert _old_spellings(openapi) == []
    # the check can fail: a planted property and a planted query parameter are both found
    planted = {**openapi, "components": {"schemas": {**openapi["components"]["schemas"],
                                                     "Planted": {"properties": {"least_dY_planted": {}}}}},
               "paths": {"/x": {"get": {"parameters": [{"name": "abs_dy_planted"}]}}}}
    assert sorted(_old_spellings(planted)) == ["/x?abs_dy_planted", "Planted.least_dY_planted"]
