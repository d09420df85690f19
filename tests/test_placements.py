"""Placements: filters return exactly the right rows (checked against a plain-Python filter of the seed)."""

from __future__ import annotations

import csv
import io
import random
from datetime import UTC, datetime, timedelta

import pytest

from tests.conftest import seeded_database
from vantage.services.placements import COLUMNS, SORT_KEYS
from vantage.store.models import BoardSpec, Camera, CameraLocation, Session, SessionStatus

CAMERAS = ["DFK Z12GP031", "Basler acA1300", "FLIR BFS-U3"]
BOARDS = [(11, 8, 15.0), (9, 6, 25.0)]
T0 = datetime(2026, 1, 1, tzinfo=UTC)


@seeded_database
def placements_seed(factory, data_dir):
    """60 sessions × 5 locations = 300 placements with known values (inserted once per run, copied per test)."""
    rng = random.Random(7)
    rows = []
    with factory() as db, db.begin():
        for i in range(60):
            cam = CAMERAS[i % 3]
            cols, rs, sq = BOARDS[i % 2]
            created = T0 + timedelta(days=i * 5, hours=i % 7)
            s = Session(name=f"run {i:02d}" + (" thermal" if i % 10 == 3 else ""), notes="",
                        board_spec=BoardSpec(cols=cols, rows=rs, square_mm=sq), camera=Camera(name=cam),
                        created_at=created, status=SessionStatus.READY)
            for k in range(5):
                dy = rng.uniform(-100, 100)
                err = None if (i + k) % 11 == 0 else rng.uniform(0.2, 4.0)
                best = [None, "mean×8", "median×8", "mean×8 + gaussian σ=0.8 px"][(i + 2 * k) % 4]
                s.locations.append(CameraLocation(label=f"LOC{k + 1}", d_mm=k * 400.0, is_reference=k == 0,
                                                  delta_y_mean_mm=dy, delta_y_sum_mm=dy * 8, n_views=8,
                                                  overall_error_mm=err, rms_px=rng.uniform(0.1, 0.9),
                                                  best_filter=best))
                rows.append({"session": s.name, "camera": cam, "board": (cols, rs, sq), "created": created,
                             "label": f"LOC{k + 1}", "dy": dy, "err": err, "filter": best})
            db.add(s)
    return rows


@pytest.fixture
def seeded(client, placements_seed, db_factory):
    """The 300 placements of `placements_seed`, plus one hidden session still importing: added once the app runs
    (the app's start would clear it as left over from an unclean stop), so every listing must leave it out."""
    with db_factory() as db, db.begin():
        hidden = Session(name="run hidden", notes="", board_spec=BoardSpec(cols=11, rows=8, square_mm=15),
                         camera=Camera(name=CAMERAS[0]), status=SessionStatus.IMPORTING)
        hidden.locations.append(CameraLocation(label="LOC1", d_mm=0, delta_y_mean_mm=1.0, overall_error_mm=0.1))
        db.add(hidden)
    return placements_seed


def _fetch_all(client, **params):
    url = client.app.url_path_for("list_placements")
    out, offset = [], 0
    while True:
        page = client.get(url, params={**params, "offset": offset, "limit": 100})
        assert page.status_code == 200, page.text
        body = page.json()
        out += body["rows"]
        offset += 100
        if offset >= body["total"]:
            return body["total"], out


CASES = [
    ({}, lambda r: True),
    ({"camera": "basler"}, lambda r: "Basler" in r["camera"]),
    ({"board": "9x6"}, lambda r: r["board"][:2] == (9, 6)),
    ({"board": "11x8@15"}, lambda r: r["board"] == (11, 8, 15.0)),
    ({"max_error_mm": 1.0}, lambda r: r["err"] is not None and r["err"] <= 1.0),
    ({"min_abs_delta_y_mm": 20, "max_abs_delta_y_mm": 50}, lambda r: 20 <= abs(r["dy"]) <= 50),
    ({"date_from": "2026-03-01", "date_to": "2026-06-30"},
     lambda r: datetime(2026, 3, 1, tzinfo=UTC) <= r["created"]
     <= datetime(2026, 6, 30, 23, 59, 59, 999999, tzinfo=UTC)),
    ({"q": "thermal"}, lambda r: "thermal" in r["session"]),
    ({"image_filter": "MEAN×8"}, lambda r: r["filter"] is not None and r["filter"].startswith("mean×8")),
    ({"image_filter": "median"}, lambda r: r["filter"] == "median×8"),
    ({"camera": "flir", "max_error_mm": 2.5, "board": "11x8"},
     lambda r: "FLIR" in r["camera"] and r["err"] is not None and r["err"] <= 2.5 and r["board"][:2] == (11, 8)),
]


@pytest.mark.parametrize(("params", "keep"), CASES)
def test_filters_return_exactly_the_matching_rows(client, seeded, params, keep) -> None:
    total, rows = _fetch_all(client, **params)
    expected = sorted((r["session"], r["label"]) for r in seeded if keep(r))
    assert total == len(expected)
    assert sorted((r["session"], r["location"]) for r in rows) == expected
    assert all(r["session"] != "run hidden" for r in rows)


def test_sort_and_pagination(client, seeded) -> None:
    url = client.app.url_path_for("list_placements")
    body = client.get(url, params={"sort": "abs_delta_y_mm", "desc": "false", "limit": 25, "offset": 25}).json()
    expected = sorted(abs(r["dy"]) for r in seeded)[25:50]
    assert [abs(r["delta_y_mean_mm"]) for r in body["rows"]] == pytest.approx(expected)
    assert body["total"] == 300


def test_csv_has_every_filtered_row(client, seeded) -> None:
    response = client.get("/api/v1/placements.csv", params={"camera": "DFK"})
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(response.text)))
    assert len(rows) == sum("DFK" in r["camera"] for r in seeded)


@pytest.mark.parametrize(("params", "needle"), [
    ({"board": "eleven"}, "COLSxROWS"), ({"sort": "colour"}, "sort must be one of"),
    ({"date_from": "yesterday"}, "ISO 8601"), ({"date_from": "2026-05-01", "date_to": "2026-01-01"}, "after"),
])
def test_bad_filters_are_4xx_naming_the_problem(client, seeded, params, needle) -> None:
    response = client.get("/api/v1/placements", params=params)
    assert response.status_code == 422
    assert needle in response.json()["detail"]


def test_placements_page_lists_and_filters(client, seeded) -> None:
    page = client.get("/placements", params={"camera": "basler", "max_error_mm": "1"})
    assert page.status_code == 200
    n = sum("Basler" in r["camera"] and r["err"] is not None and r["err"] <= 1 for r in seeded)
    assert f"{n} placement" in page.text


@pytest.mark.parametrize(("params", "keep"), CASES)
def test_total_is_exact_whether_counted_or_read_off_a_short_page(client, seeded, params, keep) -> None:
    """limit=1 makes the service count (the hidden importing session's row matches several of these
    filters and must stay out); limit=1000 ends the page early (total read off it); an offset past the end
    returns no row and must count again."""
    url = client.app.url_path_for("list_placements")
    expected = sum(keep(r) for r in seeded)
    for extra in ({"limit": 1}, {"limit": 1000}, {"offset": 400, "limit": 5}):
        body = client.get(url, params={**params, **extra}).json()
        assert body["total"] == expected, extra
        assert len(body["rows"]) == max(0, min(extra["limit"], expected - extra.get("offset", 0)))


def test_total_counts_every_session_once_no_import_is_running(client, seeded, db_factory) -> None:
    """Without a session still importing the count takes its other path (no id to exclude)."""
    with db_factory() as db, db.begin():
        db.query(Session).filter(Session.status == SessionStatus.IMPORTING).update({"status": SessionStatus.READY})
    url = client.app.url_path_for("list_placements")
    for params, keep in CASES:
        body = client.get(url, params={**params, "limit": 1}).json()
        shown = sum(keep(r) for r in seeded) + keep({"session": "run hidden", "camera": CAMERAS[0],
                                                     "board": (11, 8, 15.0), "created": datetime.now(UTC),
                                                     "label": "LOC1", "dy": 1.0, "err": 0.1, "filter": None})
        if "date_to" not in params:  # the formerly hidden session was created now, after every date_to
            assert body["total"] == shown, params


@pytest.mark.parametrize("needle", ["_%", "%", "_"])
def test_like_wildcards_in_a_filter_match_literally(client, seeded, db_factory, needle) -> None:
    with db_factory() as db, db.begin():
        s = Session(name="odd", notes="", board_spec=BoardSpec(cols=7, rows=5, square_mm=30.0),
                    camera=Camera(name="Cam_%X"), status=SessionStatus.READY)
        s.locations.append(CameraLocation(label="LOC1", d_mm=0.0, delta_y_mean_mm=0.0, overall_error_mm=0.5))
        db.add(s)
    url = client.app.url_path_for("list_placements")
    for params in ({"camera": needle}, {"camera": "CAM" + needle}, {"q": needle}):
        body = client.get(url, params={**params, "limit": 1}).json()
        # as substrings, case-insensitively; no session name, note or label holds % or _
        expected = int("camera" in params and params["camera"].lower() in "cam_%x")
        assert body["total"] == expected, params


def _sort_value(key: str, row: dict):
    """The value of an API row that sort `key` orders by."""
    if key == "abs_delta_y_mm":
        return None if row["delta_y_mean_mm"] is None else abs(row["delta_y_mean_mm"])
    return row[{"date": "created_at"}.get(key, key)]


@pytest.mark.parametrize("key", SORT_KEYS)
@pytest.mark.parametrize("desc", [False, True])
def test_every_sort_key_orders_every_row_with_nulls_last(client, seeded, key, desc) -> None:
    total, rows = _fetch_all(client, sort=key, desc=str(desc).lower())
    assert total == len(rows) == 300
    values = [_sort_value(key, r) for r in rows]
    present = [v for v in values if v is not None]
    assert values == present + [None] * (len(values) - len(present)), "NULLs come last"
    assert present == sorted(present, reverse=desc)
    if key == "overall_error_mm":
        assert len(present) < len(values)  # the seed has locations without an error


def test_the_column_table_is_the_schema_the_csv_and_the_page(client, seeded) -> None:
    names = [c.name for c in COLUMNS]
    schema = client.get("/openapi.json").json()["components"]["schemas"]["PlacementOut"]
    assert list(schema["properties"]) == names
    assert set(schema["required"]) == set(names)
    header = client.get("/api/v1/placements.csv").text.splitlines()[0]
    assert header.split(",") == names
    assert list(client.get("/api/v1/placements", params={"limit": 1}).json()["rows"][0]) == names
    page = client.get("/placements").text
    headings = [c.heading for c in COLUMNS if c.heading]
    assert "".join(f"<th>{h}</th>" for h in headings) in page
    first = page[page.index("<tbody>"):page.index("</tr>", page.index("<tbody>"))]
    assert first.count("<td") == len(headings)


# --- the location's copy of its board (the count of a board filter reads it) ----------------------------------


def _calibration_zip(name: str, board: tuple[int, int, float], errors: int = 2) -> bytes:
    """A session of calibration files only (OpenCV, with per-view extrinsics): no detection, a quick import."""
    import json
    import zipfile

    import numpy as np

    from vantage.core.board import Board
    from vantage.core.camera_model import CameraModel, ViewPose
    from vantage.core.formats import write_model

    cols, rows, square = board
    manifest = {"format": "vantage-session/1", "name": name, "analysis": {"intrinsics": "per_location"},
                "board": {"cols": cols, "rows": rows, "square_mm": square},
                "camera": {"name": f"cam of {name}", "width_px": 1280, "height_px": 960},
                "locations": [{"label": f"LOC{k + 1}", "d_mm": 400.0 * k, "reference": k == 0}
                              for k in range(errors)]}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("session.json", json.dumps(manifest))
        for k in range(errors):
            views = [ViewPose(f"0{i}", np.array([0.1 * i, -0.2, 0.05]),
                              np.array([-80.0 - 400 * k, -60.0, 500.0 + 20 * i])) for i in range(1, 5)]
            model = CameraModel(fx=1400.0, fy=1400.0, cx=639.5, cy=479.5, dist=np.zeros(5),
                                dist_model="k1k2p1p2k3", image_size=(1280, 960), views=views)
            z.writestr(f"LOC{k + 1}/calibration.yml", write_model(model, "opencv", board=Board(cols, rows, square)))
    return buf.getvalue()


def _import(client, data: bytes) -> int:
    from tests.sessions_support import wait_for_job

    response = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", data, "application/zip")})
    assert response.status_code == 202, response.text
    assert wait_for_job(client, response.json()["job_url"])["status"] == "done"
    return int(response.json()["session_id"])


BOARD_FILTERS = [{"board": "11x8"}, {"board": "11x8@15"}, {"board": "9x6"}, {"board": "10x6"},
                 {"board": "11x8", "max_error_mm": 1.0}, {"board": "9x6", "camera": "cam of b"},
                 {"board": "11x8", "min_abs_delta_y_mm": 0.0, "max_abs_delta_y_mm": 1e9}]


def _check_copies_and_counts(client, db_factory) -> None:
    """Every location's copy equals its session's board row, and each board filter's counted total equals the
    rows the page query (which joins board_spec) returns."""
    from sqlalchemy import select

    with db_factory() as db:
        pairs = db.execute(select(CameraLocation.board_cols, CameraLocation.board_rows, CameraLocation.board_square_mm,
                                  BoardSpec.cols, BoardSpec.rows, BoardSpec.square_mm)
                           .join(Session, Session.id == CameraLocation.session_id)
                           .join(BoardSpec, BoardSpec.id == Session.board_spec_id)).all()
    assert pairs and all(tuple(p[:3]) == tuple(p[3:]) for p in pairs), pairs
    url = client.app.url_path_for("list_placements")
    for params in BOARD_FILTERS:
        counted = client.get(url, params={**params, "limit": 1}).json()["total"]  # a full page of 1: counted
        rows = client.get(url, params={**params, "limit": 1000}).json()["rows"]  # a short page: no count
        assert counted == len(rows), params


def test_board_counts_stay_exact_through_imports_additions_deletes_reimports_and_edits(
        client, db_factory) -> None:
    url = client.app.url_path_for("list_placements")
    a_zip = _calibration_zip("a", (11, 8, 15.0), 3)
    a = _import(client, a_zip)
    b = _import(client, _calibration_zip("b", (9, 6, 25.0)))
    _check_copies_and_counts(client, db_factory)
    assert client.get(url, params={"board": "11x8", "limit": 1}).json()["total"] == 3

    # A location added from a calibration file (POST …/locations) gets the copy too.
    exported = client.get(f"/api/v1/sessions/{a}/locations/LOC2/calibration", params={"format": "opencv"})
    added = client.post(f"/api/v1/sessions/{a}/locations", data={"label": "LOC9", "d_mm": "900"},
                        files={"file": ("c.yml", exported.content)})
    assert added.status_code == 201, added.text
    _check_copies_and_counts(client, db_factory)
    assert client.get(url, params={"board": "11x8", "limit": 1}).json()["total"] == 4

    # Deleted, then imported again.
    assert client.delete(f"/api/v1/sessions/{a}").status_code == 204
    _check_copies_and_counts(client, db_factory)
    assert client.get(url, params={"board": "11x8", "limit": 1}).json()["total"] == 0
    _import(client, a_zip)
    _check_copies_and_counts(client, db_factory)

    # A re-solve writes the location's error in place (an exclusion): the error range follows it.
    with db_factory() as db, db.begin():
        loc = db.query(CameraLocation).filter(CameraLocation.board_cols == 11).order_by(CameraLocation.id).first()
        assert loc is not None
        loc.overall_error_mm = 0.25
    assert client.get(url, params={"board": "11x8", "max_error_mm": 0.3, "limit": 1}).json()["total"] == 1
    _check_copies_and_counts(client, db_factory)

    # A board row edited in place, and a session given another board row: the copies follow.
    with db_factory() as db, db.begin():
        session_b = db.get(Session, b)
        assert session_b is not None
        session_b.board_spec.cols = 10
    _check_copies_and_counts(client, db_factory)
    assert client.get(url, params={"board": "10x6", "limit": 1}).json()["total"] == 2
    with db_factory() as db, db.begin():
        session_b = db.get(Session, b)
        assert session_b is not None
        session_b.board_spec = BoardSpec(cols=11, rows=8, square_mm=15.0)
    _check_copies_and_counts(client, db_factory)
    assert client.get(url, params={"board": "11x8@15", "limit": 1}).json()["total"] == 3 + 2


@pytest.mark.slow
def test_board_counts_stay_exact_through_a_real_exclusion(client, imported_session, db_factory) -> None:
    """An imported session of images: excluding a view re-solves the location and rewrites its error."""
    from tests.sessions_support import exclude_views

    sid = imported_session.session_id
    _import(client, _calibration_zip("other", (9, 6, 25.0)))
    report = client.get(f"/api/v1/sessions/{sid}/report").json()
    board = "{cols}x{rows}".format(**report["board"])
    loc = report["locations"][1]
    url = client.app.url_path_for("list_placements")
    before = loc["overall_error_mm"]
    cut = {"board": board, "max_error_mm": before}
    n_before = client.get(url, params={**cut, "limit": 1}).json()["total"]
    stops = [v["stop"] for v in loc["views"] if v["detected"]]
    job, resolved = exclude_views(client, sid, loc["label"], stops[:1])
    assert job["status"] == "done", job
    after = resolved["overall_error_mm"]
    assert after != before
    _check_copies_and_counts(client, db_factory)
    rows = client.get(url, params={"board": board, "limit": 1000}).json()["rows"]
    expected = sum(r["overall_error_mm"] is not None and r["overall_error_mm"] <= before for r in rows)
    assert client.get(url, params={**cut, "limit": 1}).json()["total"] == expected
    assert expected == n_before - (after > before)
