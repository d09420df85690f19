"""Sentences of the report computed from what they speak of, on a synthetic stored session (rows written
directly, no images analysed): the view count said once (by the n_views check, not again as a warning), the
intrinsics caveat only where the location's ΔY rests on the shared model, the evidence message's grammar."""

from __future__ import annotations

import re

import markupsafe
from sqlalchemy import select

from tests.factories import make_synthetic_session
from vantage.core import quality
from vantage.services.report import build_report
from vantage.store.models import CameraLocation

#: A location's stored consistency check, as `services.intrinsics` writes it: its own cy 8σ off the shared one.
FLAGGED = {"label": "LOC2", "own": {"fx": 800.0, "fy": 800.0, "cx": 319.5, "cy": 247.5},
           "shared": {"fx": 800.0, "fy": 800.0, "cx": 319.5, "cy": 239.5}, "z": {"fx": 0.0, "fy": 0.0, "cx": 0.0,
                                                                                  "cy": 8.0},
           "worst": "cy", "worst_z": 8.0, "flagged": True, "limit_sigmas": 3.0,
           "message": "LOC2: own cy = 247.5 px vs shared 239.5 px, 8.0σ — focus or zoom changed here?"}


def _verdict(warnings: list[str], notes: list[str] | None = None) -> dict:
    """A stored calibration verdict (`quality.Verdict.as_dict`'s keys) with one passing check; `notes` (the
    location's own detection notes) are among its warnings, as `services.intrinsics` stores them."""
    return {"notes": notes or [], "ok": True, "coverage_counts": [[1]], "worst_views": [], "warnings": warnings,
            "checks": [{"name": "rms_px", "value": 0.1, "threshold": 0.5, "status": "good", "kind": "limit",
                        "message": "RMS reprojection error 0.100 px (below the 0.5 px limit)", "action": ""}]}


#: A warning of the joint solve, the same in every location's stored verdict.
SHARED_WARNING = ("distortion model k1k2p1p2: 1 coefficient(s) have σ larger than their value (p2 = -0.0006 ± 0.001; "
                  "σ/|k| > 1), so these views do not determine them; try the simpler model k1k2")


def _locations(db, session_id: int) -> list[CameraLocation]:
    return list(db.scalars(select(CameraLocation).where(CameraLocation.session_id == session_id)
                           .order_by(CameraLocation.id)))


def test_a_joint_solve_s_view_count_is_said_once_by_its_check(client, db_factory, migrated) -> None:
    """Under shared intrinsics the n_views check states the joint solve's count against 10–20; the stored
    "N views: more than the 20 recommended" warning is the same fact and is not listed again at each location.
    The joint solve's other warnings are said once, for the session, in the CLI, the document and the page."""
    from vantage.cli.report_table import render_report
    from vantage.services.report_document import build_document

    sid = make_synthetic_session(db_factory, migrated.data_dir, register=()).session_id
    with db_factory() as db, db.begin():
        locs = _locations(db, sid)
        for loc in locs:
            loc.n_views = 9  # the joint solve's count is the sum of the locations' used views
            loc.calibration.verdict = _verdict([SHARED_WARNING, "a warning of its own"], ["a warning of its own"])
            loc.uncertainty = {"intrinsics_mode": "shared"}
        joint = 9 * len(locs)
    assert quality.views_warning(joint) is not None  # the warning's premise: more views than recommended
    with db_factory() as db:
        report = build_report(db, sid)
    for loc in report.locations:
        assert loc.calibration is not None and loc.calibration.checks is not None
        n_check = next(c for c in loc.calibration.checks.checks if c.name == "n_views")
        assert n_check.message.startswith(f"{joint} views") and "joint solve" in n_check.message
        warnings = loc.calibration.checks.warnings
        assert not any("recommended" in w for w in warnings), warnings
        assert "a warning of its own" in warnings  # the location's other warnings stay
        assert SHARED_WARNING not in warnings  # the joint model's: said once, for the session
        assert loc.calibration.verdict.warnings == warnings
    assert report.intrinsics.warnings == [SHARED_WARNING]
    assert render_report(report).count(SHARED_WARNING) == 1
    with db_factory() as db:
        document = build_document(db, sid, "mm").html
    page = client.get(f"/sessions/{sid}", headers={"Accept": "text/html"}).text
    for html in (document, page):
        assert html.count(str(markupsafe.escape(SHARED_WARNING))) == 1


def test_the_intrinsics_caveat_speaks_only_of_a_delta_y_that_rests_on_the_shared_model(db_factory,
                                                                                       migrated) -> None:
    """A location whose own intrinsics disagree with the shared model: a caveat when its ΔY was computed with
    the shared model, none when the session solved every location with its own (`per_location`)."""
    sid = make_synthetic_session(db_factory, migrated.data_dir, register=()).session_id
    texts = {}
    for mode in ("shared", "per_location"):
        with db_factory() as db, db.begin():
            for loc in _locations(db, sid):
                loc.uncertainty = {"intrinsics_mode": mode, **({"consistency": FLAGGED} if loc.label == "LOC2"
                                                                else {})}
        with db_factory() as db:
            rec = build_report(db, sid).recommendation
        assert rec is not None
        texts[mode] = " ".join(rec.conflicts)
    assert "the intrinsics at LOC2 disagree with the shared camera model" in texts["shared"]
    assert "focus or zoom" not in texts["per_location"] and "shared camera model" not in texts["per_location"]


def test_the_evidence_message_counts_in_good_grammar(db_factory, migrated) -> None:
    sid = make_synthetic_session(db_factory, migrated.data_dir, register=("LOC1",)).session_id
    with db_factory() as db:
        evidence = build_report(db, sid).evidence
    assert evidence is not None and getattr(evidence, "message", "").endswith("3 or more locations, 1 has one")


def test_vantage_report_prints_the_hand_eye_verdict_and_no_size_it_was_not_given(db_factory, migrated) -> None:
    """`vantage report` says what the page says of a hand-eye result: its verdict, why, and what would improve
    it; a camera declared without its size is printed without one (not "None×None px")."""
    from vantage.cli.report_table import render_report
    from vantage.services.report_handeye_model import HandEyeReport, HandEyeVerdict, RobotInfo

    sid = make_synthetic_session(db_factory, migrated.data_dir, register=("LOC1",)).session_id
    with db_factory() as db:
        report = build_report(db, sid)
    poor = HandEyeVerdict(verdict="poor data", reason="the other stops predict stop 08 far worse than any other",
                          action="look at stop 08's image and pose; re-take it or exclude it")
    handeye = HandEyeReport(message="the solve was refused", verdict=poor, tracker_overall_mm=None,
                            robot=RobotInfo(name="KUKA", rotation="matrix", mount=None, n_poses=6))
    locations = [report.locations[0].model_copy(update={"handeye": handeye}), *report.locations[1:]]
    camera = report.camera.model_copy(update={"width_px": None, "height_px": None})
    text = render_report(report.model_copy(update={"locations": locations, "camera": camera}))
    assert ("  hand-eye verdict: poor data — the other stops predict stop 08 far worse than any other; what would "
            "improve it: look at stop 08's image and pose; re-take it or exclude it") in text.splitlines()
    assert "None" not in text.splitlines()[1] and text.splitlines()[1].startswith("camera synthetic 640x480 · board")


def test_every_sentence_gives_d_in_the_reader_s_unit(client, db_factory, migrated) -> None:
    """The headline, its caveats and the evidence's sentence about d0 in the unit of d the reader chose, in the
    page, the report document and `vantage report --unit` alike (the document and the CLI gave the headline in
    cm beside tables in mm; the evidence gave d0 in mm on a page in cm)."""
    from vantage.cli.report_table import render_report
    from vantage.services.report_document import build_document
    from vantage.services.report_html import esc
    from vantage.web.filters import d_prose

    sid = make_synthetic_session(db_factory, migrated.data_dir, register=("LOC1", "LOC2")).session_id
    with db_factory() as db, db.begin():
        _locations(db, sid)[2].overall_error_mm = 0.05  # LOC3's stops have no tracker readings: an error given
    with db_factory() as db:
        report = build_report(db, sid)
        documents = {unit: build_document(db, sid, unit).html for unit in ("mm", "cm")}
    rec, ev = report.recommendation, report.evidence
    assert rec is not None and rec.d_mm is not None and " cm" in rec.summary
    d0_line = next(s for s in getattr(ev, "statements", []) if "predicted optimum" in s)
    assert d0_line.endswith(f"d0 = {rec.d_mm / 10:.1f} cm (nearest location to d0: {ev.nearest_d0_label}).")
    sentences = [rec.summary, *rec.conflicts, d0_line]
    for unit in ("mm", "cm"):
        page = client.get(f"/sessions/{sid}", params={"d_unit": unit}, headers={"Accept": "text/html"}).text
        text = render_report(report, unit)
        for sentence in sentences:
            shown = d_prose(sentence, unit)
            assert shown == sentence if unit == "cm" else not re.search(r"\d cm\b", shown), shown
            assert esc(shown) in documents[unit] and shown in text, (unit, shown)
            assert str(markupsafe.escape(shown)) in page, (unit, shown)


def _rail(missing: dict[str, str]):
    """A transient session of 5 locations on a rail (d mm), ΔY = geometric model + a stop effect per stop (mm);
    the stops in `missing` (label → stop) left out of that location's views and its stored mean."""
    import numpy as np

    from vantage.core import delta_y_model
    from vantage.store.models import Session as SessionRow
    from vantage.store.models import View

    stop_effect = {"01": 6.0, "02": -2.0, "03": 1.5, "04": -4.0, "05": -1.5}
    d = np.array([0.0, 250.0, 500.0, 750.0, 1000.0])
    location_dy = -60.0 * (d - 620.0) / np.sqrt((d - 620.0) ** 2 + 500.0**2) + np.array([0.3, -0.2, 0.1, -0.3, 0.2])
    session = SessionRow(name="rail")
    for i, (d_mm, dy) in enumerate(zip(d, location_dy, strict=True)):
        label = f"LOC{i + 1}"
        views = [View(stop_id=s, detected=True, excluded=False, delta_y_mm=float(dy + e))
                 for s, e in stop_effect.items() if missing.get(label) != s]
        session.locations.append(CameraLocation(
            label=label, d_mm=float(d_mm), is_reference=i == 0, views=views,
            delta_y_mean_mm=float(np.mean([v.delta_y_mm for v in views]))))
    assert delta_y_model.FORMULA  # the model the report fits
    return session


def test_the_geometric_model_fits_the_delta_y_the_line_uses_when_a_stop_is_missing() -> None:
    """With a view missing at one location, the line and the headline compare every location's ΔY over one stop
    set; the geometric model fitted the stored means instead (one of them over fewer stops), so its d0 moved by
    the missing stop's effect. Now its rows are the stop set's ΔY and its d0 stays where the full data put it."""
    from vantage.services.report import geometric_of, prediction_dict

    full = geometric_of(_rail({}))["fit"]
    session = _rail({"LOC2": "01"})
    geo, pred = geometric_of(session), prediction_dict(session)
    compared = pred["stop_set"].delta_y_mm
    assert pred["stop_set"].missing == {"LOC2": ["01"]}
    assert {r["location"]: r["measured_delta_y_mm"] for r in geo["fit"]["rows"]} == compared
    assert "compared over the same stops" in geo["delta_y_basis"]
    stored = next(loc.delta_y_mean_mm for loc in session.locations if loc.label == "LOC2")
    assert abs(stored - compared["LOC2"]) > 1.0  # the stored mean lacks stop 01's +6 mm effect
    assert abs(geo["fit"]["d0_mm"] - full["d0_mm"]) < full["d0_se_mm"]


def test_the_averaging_table_marks_the_recommendation_not_a_best_and_gives_each_sigma(db_factory,
                                                                                      migrated) -> None:
    """The mean×N rows carry the filter study's recommendation (the cheapest within the noise, here N = 1 with
    the largest error): `vantage report` and the document call it "recommended", as the filter table does, never
    "best", and print each row's criterion ± σ, its difference from the leader with its paired interval, and
    whether it is within the noise."""
    from vantage.cli.report_table import render_report
    from vantage.services.report_document import render_html
    from vantage.services.report_model import AveragingTrial
    from vantage.store.models import Session as SessionRow

    sid = make_synthetic_session(db_factory, migrated.data_dir, register=("LOC1",)).session_id
    trials = [AveragingTrial(n_frames=n, ex_mm=0.1, ey_mm=0.2, ez_mm=0.1, overall_mm=e, corner_scatter_px=0.03,
                             pose_scatter_mm=0.1, rms_px=0.08, criterion="least overall detection error",
                             is_best=n == 1, criterion_value=e, criterion_sigma=s, within_noise=True, images=6,
                             filter=f"mean×{n}", is_leader=n == 8, vs_leader_mm=e - 0.2959,
                             vs_leader_low_mm=None if n == 8 else -0.0100, vs_leader_high_mm=None if n == 8 else hi,
                             vs_leader_draws=None if n == 8 else 500)
              for n, e, s, hi in ((1, 0.3311, 0.0796, 0.0800), (2, 0.3079, 0.0851, 0.0400),
                                  (8, 0.2959, 0.1010, None))]
    with db_factory() as db:
        report = build_report(db, sid)
        report = report.model_copy(update={"locations": [report.locations[0].model_copy(
            update={"averaging": trials}), *report.locations[1:]]})
        html, _ = render_html(report.model_dump(mode="json", by_alias=True), db.get(SessionRow, sid), "mm")
    text = render_report(report)
    rows = {line.split()[0]: line for line in text.splitlines() if re.match(r"^\s+[128]\s+0\.\d{3}\s", line)}
    assert re.search(r"0\.3311  0\.0796        0\.030      0\.100   0\.080  \+0\.0352 \(-0\.0100 … \+0\.0800\) +"
                     r"recommended$", rows["1"]), rows["1"]  # with the difference from the leader that placed it
    assert re.search(r"0\.080  leader +within noise$", rows["8"]), rows["8"]
    assert rows["2"].endswith("within noise") and rows["8"].endswith("within noise")
    assert not re.search(r"\bbest$", text, re.M)
    assert "1 ★ recommended" in html and "★ best" not in html
    assert "0.3311 ± 0.0796" in html and "0.2959 ± 0.1010" in html
    assert "<td>+0.0352 (-0.0100 … +0.0800)</td><td>yes</td>" in html and "<td>leader</td><td>yes</td>" in html


def test_vantage_sessions_gives_the_home_page_s_recommended_position(client, db_factory, migrated,
                                                                     monkeypatch) -> None:
    """`vantage sessions` printed the bare sentence ("Move the camera … cm") where the home page gives the
    position with its interval ("… 95 % interval unbounded" when the data do not bound it): now both."""
    import html

    from vantage.cli.listing import session_rows
    from vantage.settings import get_settings

    sid = make_synthetic_session(db_factory, migrated.data_dir, register=("LOC1",)).session_id
    monkeypatch.setenv("VANTAGE_DATA_DIR", str(migrated.data_dir))
    monkeypatch.setenv("VANTAGE_DATABASE_URL", migrated.resolved_database_url)
    get_settings.cache_clear()
    try:
        row = next(r for r in session_rows() if r["id"] == sid)
    finally:
        get_settings.cache_clear()
    home = client.get("/", params={"d_unit": "cm"}, headers={"Accept": "text/html"}).text
    cell = re.search(rf'<tr data-session-id="{sid}">.*?<td class="position">(.*?)</td>', home, re.S)
    assert cell is not None and row["position"] is not None
    assert row["position"] == " ".join(html.unescape(cell.group(1)).split())


def test_the_prediction_table_says_its_measured_delta_y_is_the_stop_set_s(client, db_factory, migrated) -> None:
    """Locations that lack stops: the prediction table's "Measured ΔY" is the stop set's, the Locations table's
    the location's own mean; the page and the document give both figures of each such location."""
    from vantage.services.report_document import build_document

    sid = make_synthetic_session(db_factory, migrated.data_dir, register=("LOC1",)).session_id
    with db_factory() as db:
        report = build_report(db, sid)
        document = build_document(db, sid, "cm").html
    ss = report.prediction.stop_set
    assert ss is not None and ss.missing  # the factory's locations saw different stops
    page = html_text(client.get(f"/sessions/{sid}", headers={"Accept": "text/html"}).text)
    for loc in report.locations:
        if loc.label in ss.missing:
            pair = f"{loc.label} {ss.delta_y_mm[loc.label]:.3f} mm here against {loc.delta_y_mean_mm:.3f} mm"
            assert pair in page and pair in html_text(document), pair
    assert f"Measured ΔY below is the {report.prediction.delta_y_basis}" in page


def html_text(page: str) -> str:
    """A page's text: tags dropped, entities read, white space collapsed."""
    import html

    return " ".join(html.unescape(re.sub(r"<[^>]+>", " ", page)).split())
