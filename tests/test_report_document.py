"""The report to hand over (services/report_document.py): one self-contained HTML document with every section,
the same bytes for the same stored inputs, a hash that follows the inputs, the API's HTML and PDF, and
`vantage report ID --html/--pdf`."""

from __future__ import annotations

import io
import math
import re

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from tests.factories import make_synthetic_session
from vantage.core.rotation import matrix_from_zyx
from vantage.errors import InvalidInputError
from vantage.services import report_document as rd
from vantage.services.report_charts import nice_ticks
from vantage.services.report_location_doc import handeye_html
from vantage.settings import get_settings
from vantage.store.models import Session as SessionRow

SECTIONS = ("doc-answer", "doc-caveats", "doc-locations", "doc-prediction", "doc-evidence", "doc-filters",
            "doc-inputs", "doc-signature", "doc-location-LOC1", "doc-location-LOC2", "doc-location-LOC3")
LOCATION_HEAD = ["Location", "d (cm)", "ΔY mean (mm)", "ΔY Σ (mm)", "Overall error (mm)", "Ex (mm)", "Ey (mm)",
                 "Ez (mm)", "Reprojection RMS (px)", "Views used", "Verdict"]


@pytest.fixture
def synthetic(db_factory, migrated) -> int:
    return make_synthetic_session(db_factory, migrated.data_dir, register=("LOC1", "LOC2")).session_id


def _doc(db_factory, sid: int, d_unit: str = "cm") -> rd.ReportDocument:
    with db_factory() as db:
        return rd.build_document(db, sid, d_unit)


def _locations_table(html: str) -> tuple[list[str], list[list[str]]]:
    table = re.search(r'<table class="data locations">(.*?)</table>', html, re.S).group(1)
    head = re.findall(r"<th>(.*?)</th>", table)
    rows = [re.findall(r"<td>(.*?)</td>", row) for row in re.findall(r"<tr>(.*?)</tr>", table.split("<tbody>")[1])]
    return head, rows


def test_document_has_every_section_and_the_whole_locations_table(db_factory, synthetic) -> None:
    html = _doc(db_factory, synthetic).html
    for sid in SECTIONS:
        assert f'id="{sid}"' in html, sid
    head, rows = _locations_table(html)
    assert head == LOCATION_HEAD
    assert [r[0].split(" ")[0] for r in rows] == ["LOC1", "LOC2", "LOC3"]
    assert all(len(r) == len(head) for r in rows)
    assert rows[1][1] == "30.0"  # LOC2 at 300 mm, shown in cm
    assert rows[0][-1] and rows[0][-2] == "6 / 6"  # the last two columns: views used, verdict
    # charts are inline SVG with titled axes in units; nothing is fetched from elsewhere
    svgs = re.findall(r"<svg .*?</svg>", html, re.S)
    assert len(svgs) >= 1 + 3 + 2  # ΔY, a views chart per location, a registration chart per registered one
    assert "d along the rail (cm)" in html and "ΔY, mean over views (mm)" in html
    assert "RMS reprojection error (px)" in html and "‖e‖ (mm)" in html
    assert "<script" not in html and "http://" not in html.replace("http://www.w3.org/2000/svg", "")
    assert "https://" not in html
    assert "@media print" in html or "@page" in html


def test_same_stored_inputs_give_the_same_bytes_and_no_timestamp(db_factory, synthetic) -> None:
    a, b = _doc(db_factory, synthetic), _doc(db_factory, synthetic)
    assert a.html == b.html and a.inputs_sha256 == b.inputs_sha256
    assert re.fullmatch(r"[0-9a-f]{64}", a.inputs_sha256) and a.inputs_sha256 in a.html
    with db_factory() as db:
        created = db.get(SessionRow, synthetic).created_at
    assert created.isoformat()[:16] not in a.html and created.strftime("%Y-%m-%d") not in a.html


def test_the_hash_follows_the_inputs_not_the_name(db_factory, synthetic) -> None:
    before = _doc(db_factory, synthetic).inputs_sha256
    with db_factory() as db, db.begin():
        db.get(SessionRow, synthetic).name = "renamed"
    assert _doc(db_factory, synthetic).inputs_sha256 == before
    with db_factory() as db, db.begin():
        reading = db.get(SessionRow, synthetic).tracker_readings[0]
        reading.x_mm += 0.001
    moved = _doc(db_factory, synthetic).inputs_sha256
    assert moved != before
    with db_factory() as db, db.begin():
        db.get(SessionRow, synthetic).locations[1].views[0].excluded = True
    assert _doc(db_factory, synthetic).inputs_sha256 not in (before, moved)


def test_d_unit_mm_is_in_every_header_and_a_bad_unit_is_refused(db_factory, synthetic, client) -> None:
    html = _doc(db_factory, synthetic, "mm").html
    head, rows = _locations_table(html)
    assert head[1] == "d (mm)" and rows[1][1] == "300"
    assert "(cm)" not in html
    with pytest.raises(InvalidInputError, match="got 'inch'"):
        _doc(db_factory, synthetic, "inch")
    r = client.get(client.app.url_path_for("get_report_html", session_id=str(synthetic)), params={"d_unit": "inch"})
    assert r.status_code == 422 and "inch" in r.json()["detail"]


def test_api_serves_the_html_as_a_download(client, db_factory, synthetic) -> None:
    r = client.get(client.app.url_path_for("get_report_html", session_id=str(synthetic)), params={"d_unit": "cm"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert f'filename="vantage-session-{synthetic}-report.html"' in r.headers["content-disposition"]
    assert r.text == _doc(db_factory, synthetic, "cm").html
    assert client.get(client.app.url_path_for("get_report_html", session_id="4242")).status_code == 404


def test_the_session_page_links_both_downloads(client, synthetic) -> None:
    page = client.get(f"/sessions/{synthetic}").text
    for name in ("get_report_html", "get_report_pdf"):
        assert client.app.url_path_for(name, session_id=str(synthetic)) in page


def test_handeye_block_gives_the_matrix_rpy_and_a_unit_quaternion() -> None:
    yaw, pitch, roll = 30.0, -20.0, 10.0
    R = matrix_from_zyx(*(math.radians(a) for a in (yaw, pitch, roll)))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, (100.0, -50.0, 800.0)
    loc = {"label": "LOC1", "handeye": {"base_from_cam": T.tolist(), "base_from_cam_sd": {
        "translation_mm": [0.1, 0.2, 0.3], "rotation_deg": 0.01}, "per_stop": [], "warnings": [],
        "overall_mm": 0.5, "n_stops": 8, "method": "park", "start": "tsai"}}
    html = handeye_html(loc)
    assert "roll γ, pitch β, yaw α" in html and "10.0000, -20.0000, 30.0000" in html
    w, x, y, z = (float(v) for v in re.search(r"<td>quaternion \(w, x, y, z\)</td><td>(.*?)</td>", html)
                  .group(1).split(", "))
    qx, qy, qz, qw = Rotation.from_matrix(R).as_quat()
    assert np.allclose([w, x, y, z], np.sign(qw) * np.array([qw, qx, qy, qz]), atol=1e-6) and w >= 0
    assert "800.000" in html and "0.100, 0.200, 0.300" in html


def test_nice_ticks_span_the_range_in_round_steps() -> None:
    ticks = nice_ticks(-23.4, 11.7)
    steps = {round(b - a, 9) for a, b in zip(ticks, ticks[1:], strict=False)}
    assert steps == {10.0}
    assert ticks[0] <= -23.4 < ticks[0] + 10 and ticks[-1] <= 11.7 < ticks[-1] + 10
    assert nice_ticks(0.0, 0.55) == [0.0, 0.2, 0.4]  # 0.11 per step asked: the next round step


@pytest.mark.slow
def test_pdf_has_every_section_and_the_last_column_and_is_reproducible(client, synthetic) -> None:
    pypdf = pytest.importorskip("pypdf")
    url = client.app.url_path_for("get_report_pdf", session_id=str(synthetic))
    r = client.get(url, params={"d_unit": "cm"})
    assert r.status_code == 200 and r.headers["content-type"] == "application/pdf"
    assert r.content.startswith(b"%PDF") and client.get(url, params={"d_unit": "cm"}).content == r.content
    text = "\n".join(page.extract_text() for page in pypdf.PdfReader(io.BytesIO(r.content)).pages)
    flat = " ".join(text.split())
    for title in ("Recommendation", "Caveats", "Locations", "ΔY along the rail", "Image filter study",
                  "Location LOC3", "Registration to the tracker", "Inputs", "Sign-off", "Verdict", "Views used",
                  "SHA-256 of the stored inputs"):
        assert title in flat, title


def test_cli_writes_the_same_html_as_the_api(client, synthetic, migrated, tmp_path, monkeypatch) -> None:
    from vantage.cli.main import cli

    monkeypatch.setenv("VANTAGE_DATA_DIR", str(migrated.data_dir))
    if migrated.database_url:
        monkeypatch.setenv("VANTAGE_DATABASE_URL", migrated.database_url)
    else:
        monkeypatch.delenv("VANTAGE_DATABASE_URL", raising=False)
    get_settings.cache_clear()
    try:
        out = tmp_path / "report.html"
        result = CliRunner().invoke(cli, ["report", str(synthetic), "--html", str(out), "--unit", "cm"],
                                    catch_exceptions=False)
        assert result.exit_code == 0, result.output
        api = client.get(client.app.url_path_for("get_report_html", session_id=str(synthetic)),
                         params={"d_unit": "cm"})
        assert out.read_text(encoding="utf-8") == api.text
        missing = CliRunner().invoke(cli, ["report", "4242", "--html", str(tmp_path / "no.html")])
        assert missing.exit_code != 0 and "4242" in missing.output and not (tmp_path / "no.html").exists()
    finally:
        get_settings.cache_clear()


def test_cli_report_says_the_averaging_in_a_sentence_not_a_repr() -> None:
    from vantage.cli.report_table import _recommendation

    lines = _recommendation({"summary": "s", "d_mm": None, "averaging": {
        "n_frames": 4, "from": ["LOC2", "LOC3"], "weights": [0.0805, 0.9195],
        "basis": "interpolated between the studies at LOC2 and LOC3 with weights 0.08 / 0.92."}})
    text = "\n".join(lines)
    assert "averaging: N = 4 frames per stop (interpolated between the studies at LOC2 and LOC3" in text
    assert "[" not in text and "{" not in text


@pytest.mark.parametrize("unit", ["mm", "cm"])
def test_cli_report_text_in_one_unit_of_d(db_factory, synthetic, unit) -> None:
    from vantage.cli.report_table import render_report
    from vantage.services.report import build_report

    with db_factory() as db:
        report = build_report(db, synthetic)
    text = render_report(report, unit)
    other = "cm" if unit == "mm" else "mm"
    answer = text[:text.index("Locations")]
    d_lines = [line for line in answer.splitlines() if "d0 =" in line or line.strip().startswith(("d =", "move"))]
    assert d_lines and all(f" {unit}" in line for line in d_lines), d_lines
    assert not [line for line in d_lines if re.search(rf"\d {other}(?![/\w])", line)], d_lines
    head = next(line for line in text.splitlines() if line.strip().startswith("location"))
    assert f"d {unit}" in head
    row = next(line for line in text.splitlines() if line.strip().startswith("LOC2"))
    assert row.split()[1] == ("300" if unit == "mm" else "30.0")
