"""The filter study's decisions on rendered bursts (the renderer of tests/test_filters.py): the common set of
stops every candidate is scored on, the paired interval of (candidate − leader) that decides "within the
noise", the marks as the rule over those intervals — in the study, in the stored JSON read back by the report
and on its pages — and what a study stored before those fields existed shows.
"""

from __future__ import annotations

import copy
import json
import math
import re
from typing import Any

import numpy as np
import pytest

from tests.test_averaging import BOARD, DIST, POSES, K, detect
from tests.test_filters import PIN, _bursts, _truth_corners
from vantage.core.filters import DEFAULT_FILTERS, filter_study, parse_filters, signed, vs_leader_text

MEAN1, MEAN2 = parse_filters([{"kind": "mean", "n": 1}, {"kind": "mean", "n": 2}])


def _misses(stops: tuple[str, ...]) -> Any:
    """A detector that never finds the board in a two-frame mean (half-integer grey levels) of `stops`, told by
    where the board is (the first corner within 3 px of that stop's true one)."""
    firsts = [_truth_corners(*POSES[int(s)])[0] for s in stops]

    def det(u8: np.ndarray, f32: np.ndarray) -> np.ndarray | None:
        corners = detect(u8, f32)
        two_frame = not np.allclose(f32, np.rint(f32))
        if corners is not None and two_frame and any(np.linalg.norm(corners[0] - f) < 3.0 for f in firsts):
            return None
        return corners
    return det


def test_every_candidate_is_scored_over_the_stops_every_candidate_found() -> None:
    """mean×2 misses the board at stop 00: mean×1 is scored without 00 too (the common set), as a study of the
    other stops alone scores it; the criterion says 4 of 5 stops, and mean×2's note says what it found."""
    bursts, centres = _bursts(0.0, frames=8)
    study = filter_study(bursts, _misses(("00",)), K, DIST, BOARD, [MEAN1, MEAN2], p_reference_mm=centres,
                         resamples=50)
    assert study.common_stops == ("01", "02", "03", "04")
    assert "the 4 of 5 stops where every compared candidate found the board" in study.criterion
    mean1, mean2 = study.results
    rest = {s: b for s, b in bursts.items() if s != "00"}
    alone = filter_study(rest, detect, K, DIST, BOARD, [MEAN1], p_reference_mm=centres, resamples=0)
    assert mean1.criterion_value == pytest.approx(alone.results[0].criterion_value, rel=1e-12)
    assert mean1.detected == 20 and mean2.detected == 16  # its own images are all counted as found or not
    assert mean2.note is not None and "found in 16 of 20 filtered images" in mean2.note
    assert mean1.registration is not None and len(mean1.registration.stops) == 16  # 4 stops × 4 images
    from vantage.services.report_location import filters_view
    from vantage.store.results import filter_study_dict

    stored = filter_study_dict(study)  # the common set is a stored field, and the report names the stop left out
    assert stored["common_stops"] == ["01", "02", "03", "04"] and stored["stops"] == list(bursts)
    shown = filters_view(stored)
    assert shown is not None and shown["stops_note"] == (
        "Every compared candidate is scored on the same 4 of 5 stops; left out, where a compared candidate did "
        "not find the board in all its images: 00")


def test_a_candidate_that_leaves_too_few_common_stops_is_not_compared() -> None:
    """mean×2 misses the board at three of five stops: with it only 2 stops would be common (registration needs
    3), so it is left out of the comparison with its reason, and mean×1 is scored on every stop."""
    bursts, centres = _bursts(0.0, frames=8)
    study = filter_study(bursts, _misses(("00", "01", "02")), K, DIST, BOARD, [MEAN1, MEAN2],
                         p_reference_mm=centres, resamples=50)
    mean1, mean2 = study.results
    assert study.common_stops == tuple(bursts) and study.leader == MEAN1
    assert mean2.criterion_value is None and mean2.criterion_sigma is None and mean2.registration is None
    assert mean2.note is not None and "not compared: it found the board in all its images at 2 of 5 stops" in mean2.note
    assert not study.decisive and "the only candidate that could be scored" in study.basis


def test_the_criterion_ranked_is_the_printed_one_for_collinear_stops() -> None:
    """On a line the registration fits the line (its rotation about it arbitrary), not Kabsch: the study's
    ranking value must be that fit's mean ‖e‖, the figure its table prints."""
    from vantage.core.filters import _overall
    from vantage.core.registration import register

    rng = np.random.default_rng(5)
    line = np.outer(np.linspace(-200.0, 200.0, 12), [0.6, 0.8, 0.0]) + [10.0, 20.0, 900.0]
    c = line + rng.normal(0.0, 0.05, line.shape)
    p = line @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]).T + rng.normal(0.0, 0.05, line.shape)
    reg = register(c, p, allow_degenerate=True)
    assert reg.degenerate
    assert _overall(c, p) == pytest.approx(reg.overall_mm, rel=1e-12)


def test_a_candidate_worse_than_one_shown_worse_is_never_within_the_noise() -> None:
    """The burst session's LOC3 read mean×1 (0.0538 mm) 'within the noise' of the leader (0.0407) beside mean×2
    (0.0496) outside it: mean×1's own difference from the leader is noisier (fewer frames shared), so its
    interval reached 0. Constructed draws of that case: down the criterion order, the marks stop at the first
    candidate shown worse than the leader."""
    from vantage.core.filter_choice import within_noise as _within_noise

    rng = np.random.default_rng(2)
    lead = rng.normal(0.0407, 0.010, 400)
    near = lead + rng.normal(0.0017, 0.004, 400)  # unsteady: within
    m2 = lead + rng.normal(0.0089, 0.0015, 400)  # steadily worse than the leader: outside
    m1 = lead + rng.normal(0.0131, 0.012, 400)  # worse than mean×2 but unsteady against the leader
    L, N, M1, M2 = parse_filters([{"kind": "median", "n": 8}, {"kind": "mean", "n": 8}, {"kind": "mean", "n": 1},
                                  {"kind": "mean", "n": 2}])
    boot = {L: lead, N: near, M1: m1, M2: m2}
    assert np.quantile(m1 - lead, 0.025) <= 0.0 < np.quantile(m2 - lead, 0.025)  # alone, m1 would read "within"
    ahead = {L: (0.0407, 9.0), N: (0.0424, 9.0), M2: (0.0496, 3.0), M1: (0.0538, 2.0)}
    assert _within_noise([L, N, M1, M2], L, boot, True, 0.95, ahead) == {L: True, N: True, M1: False, M2: False}
    # what the "vs leader" cell of mean×1 then says: its interval reaches 0, but it is ranked below mean×2
    from vantage.core.filter_choice import first_shown_worse, paired_intervals

    intervals = {c: iv for c, (iv, _n) in paired_intervals([L, N, M1, M2], L, boot, True, 0.95).items()}
    order = sorted([L, N, M1, M2], key=lambda c: ahead[c])
    assert first_shown_worse(order, L, intervals) == M2
    lo, hi = intervals[M1] or (math.nan, math.nan)
    assert vs_leader_text(0.0131, intervals[M1], 400, False, M2.name) == (
        f"+0.0131 ({signed(lo)} … {signed(hi)}); below mean×2, shown worse")


def test_the_pin_keeps_its_marks_and_cites_them() -> None:
    """Why the pin was last regenerated: each pinned study's marks are the rule over the intervals it now keeps,
    and a decisive basis quotes its nearest candidate's difference and interval, as the table's cell prints it."""
    pin = json.loads(PIN.read_text(encoding="utf-8"))
    for name, study in pin.items():
        rows = [{"criterion_value": r["criterion_value"], "cost_ops_per_px": r["cost_ops_per_px"],
                 "is_leader": r["spec"] == study["leader"], "within_noise": r["within_noise_of_leader"],
                 "vs_leader_low_mm": (r["vs_leader_interval_mm"] or [None])[0]} for r in study["results"]]
        assert marks_break_the_rule(rows) == [], name
        if study["decisive"]:
            nearest = min((r for r in study["results"] if r["criterion_value"] is not None
                           and r["spec"] != study["leader"]), key=lambda r: r["criterion_value"])
            lo, hi = nearest["vs_leader_interval_mm"]
            assert (f"the nearest: {nearest['spec']} ({signed(nearest['vs_leader_mm'])} mm, interval {signed(lo)} … "
                    f"{signed(hi)} mm)") in study["basis"], name
    assert pin["no_reference"]["stops"] == ["00", "01", "02", "03", "04"]
    assert pin["no_reference"]["common_stops"] == ["01", "02", "03", "04"]  # stop 00 is too short for mean×8


def test_a_study_stored_before_the_paired_differences_still_loads_and_says_what_it_lacks(
        client, db_factory, migrated) -> None:
    """A filter study stored without `common_stops`, `stops` and the rows' `vs_leader_*` (an earlier version):
    the report, the page and report.html still load; its marks are the stored ones, its "vs leader" cells "—"
    (the leader's "leader"), and the sentence under the table says the stops and differences were not stored."""
    from vantage.store.models import CameraLocation

    sid = _session_with_a_study(db_factory, migrated.data_dir)
    new_keys = ("vs_leader_mm", "vs_leader_low_mm", "vs_leader_high_mm", "vs_leader_draws")
    # as stored now: report.html's "vs leader" cells are the report's figures, as `vantage report` prints them
    now = next(loc for loc in client.get(f"/api/v1/sessions/{sid}/report").json()["locations"]
               if loc["label"] == "LOC1")["filters"]
    assert now["common_stops"] and any(row["vs_leader_mm"] not in (None, 0.0) for row in now["rows"])
    assert [c[-2] for c in _table_cells(client.get(client.app.url_path_for(
        "get_report_html", session_id=str(sid))).text, 'class="data filter-study"')] == [vs_leader_text(
            row["vs_leader_mm"], None if row["vs_leader_low_mm"] is None else (row["vs_leader_low_mm"],
                                                                               row["vs_leader_high_mm"]),
            row["vs_leader_draws"], row["is_leader"], row["vs_leader_behind"]) for row in now["rows"]]
    with db_factory() as db, db.begin():
        loc = db.query(CameraLocation).filter_by(session_id=sid, label="LOC1").one()
        old = {k: v for k, v in copy.deepcopy(loc.filter_study).items() if k not in ("common_stops", "stops")}
        old["rows"] = [{k: v for k, v in row.items() if k not in new_keys} for row in old["rows"]]
        loc.filter_study = old
    r = client.get(f"/api/v1/sessions/{sid}/report")
    assert r.status_code == 200, r.text
    fs = next(loc for loc in r.json()["locations"] if loc["label"] == "LOC1")["filters"]
    assert fs["common_stops"] is None and fs["stops"] is None and "were not stored with this study" in fs[
        "stops_note"]
    assert all(row[k] is None for row in fs["rows"] for k in new_keys)
    assert [row["within_noise"] for row in fs["rows"]] == [row["within_noise"] for row in old["rows"]]
    page = client.get(f"/sessions/{sid}").text
    assert "were not stored with this study" in page[page.index('class="data filter-study"'):]
    cells = _table_cells(page, 'class="data filter-study"')
    assert [c[12] for c in cells] == ["leader" if row["is_leader"] else "—" for row in fs["rows"]]
    doc = client.get(client.app.url_path_for("get_report_html", session_id=str(sid)))
    assert doc.status_code == 200 and "were not stored with this study" in doc.text


def _session_with_a_study(db_factory: Any, data_dir: Any) -> int:
    """A synthetic two-location session whose LOC1 stores, as the import stores it, a filter study of the rendered
    bursts without spikes (mean×1, 2, 4, 8; five stops of 8 frames)."""
    from tests.factories import make_synthetic_session
    from vantage.store.models import Session as SessionRow
    from vantage.store.results import apply_filters

    bursts, centres = _bursts(0.0, frames=8)
    study = filter_study(bursts, detect, K, DIST, BOARD, DEFAULT_FILTERS[:4], p_reference_mm=centres, resamples=200)
    truth = make_synthetic_session(db_factory, data_dir, locations=("LOC1", "LOC2"))
    with db_factory() as db, db.begin():
        session = db.get(SessionRow, truth.session_id)
        assert session is not None
        apply_filters(next(x for x in session.locations if x.label == "LOC1"), study)
    return truth.session_id


def _table_cells(page: str, marker: str) -> list[list[str]]:
    """The body rows' cells (their HTML) of the first table whose opening tag holds `marker`."""
    table = page[page.index(marker):]
    table = table[:table.index("</table>")]
    body = table[table.index("<tbody>"):] if "<tbody>" in table else table
    return [re.findall(r"<td[^>]*>(.*?)</td>", row, re.S) for row in re.findall(r"<tr[^>]*>(.*?)</tr>", body, re.S)]


def marks_break_the_rule(rows: list[dict[str, Any]]) -> list[str]:
    """Where the "within the noise" marks of a filter study's `rows` (as the report's JSON gives them: criterion_value,
    cost_ops_per_px, is_leader, within_noise, vs_leader_low_mm) are not the rule over their printed intervals: down
    the criterion (then cost), a row is within ⇔ its interval's lower end and that of every row before it is ≤ 0
    (the leader within; a row without an interval lies above); a row outside whose own interval reaches 0 names the
    first that lies above (`vs_leader_behind`, where the rows carry it). Empty when they all agree."""
    scored = sorted((r for r in rows if r["criterion_value"] is not None),
                    key=lambda r: (r["criterion_value"], r["cost_ops_per_px"]))
    wrong, above, first = [], False, None
    for i, r in enumerate(scored):
        if not r["is_leader"]:
            lies_above = r["vs_leader_low_mm"] is None or r["vs_leader_low_mm"] > 0.0
            first = first if above or not lies_above else r.get("filter")
            above = above or lies_above
        if r["within_noise"] != (r["is_leader"] or not above):
            wrong.append(f"row {i} (criterion {r['criterion_value']}): within {r['within_noise']}, rule {not above}")
        # a row outside whose own interval reaches 0 names the row above it that is shown worse
        behind = first if above and r.get("filter") != first and r["vs_leader_low_mm"] is not None and r[
            "vs_leader_low_mm"] <= 0.0 else None
        if r.get("vs_leader_behind", behind) != behind:
            wrong.append(f"row {i}: behind {r.get('vs_leader_behind')!r}, rule {behind!r}")
    wrong += [f"unscored row within: {r}" for r in rows if r["criterion_value"] is None and r["within_noise"]]
    return wrong


def test_every_within_noise_mark_is_the_rule_over_the_printed_paired_intervals() -> None:
    """Rendered bursts without spikes (five stops, 8 frames): each row's Δ is its printed criterion − the
    leader's, each mark is the rule over the printed intervals — in the study and in the report read back from
    the stored JSON, even when the stored marks were altered — and the basis names every candidate within the
    noise with the Δ and interval its row prints, and the recommended filter the ★ row."""
    from vantage.services.report_location import filters_view
    from vantage.store.results import filter_study_dict

    bursts, centres = _bursts(0.0, frames=8)
    candidates = [*DEFAULT_FILTERS[:4], *DEFAULT_FILTERS[6:9]]  # mean×1…8, median×8, gaussian, bilateral
    study = filter_study(bursts, detect, K, DIST, BOARD, candidates, p_reference_mm=centres, resamples=200)
    lead = next(r for r in study.results if r.spec == study.leader)
    assert study.common_stops == study.stops == tuple(bursts)
    for r in study.results:
        assert r.vs_leader_mm == pytest.approx(r.criterion_value - lead.criterion_value, abs=1e-15)
        assert (r.vs_leader_interval_mm is None) == (r is lead)
    within = [r for r in study.results if r.within_noise_of_leader and r is not lead]
    outside = [r for r in study.results if not r.within_noise_of_leader]
    assert within and outside  # the case reaches both sides of the rule
    assert all(r.vs_leader_interval_mm is not None and r.vs_leader_interval_mm[0] <= 0.0 for r in within)

    stored = filter_study_dict(study)
    shown = filters_view(stored)
    assert shown is not None and shown["basis"] == study.basis and shown["common_stops"] == list(bursts)
    assert shown["stops_note"] == "Every compared candidate is scored on all 5 stops"
    assert marks_break_the_rule(shown["rows"]) == []
    assert [row["within_noise"] for row in shown["rows"]] == [r.within_noise_of_leader for r in study.results]
    tampered = copy.deepcopy(stored)
    for row in tampered["rows"]:
        row["within_noise"] = not row["within_noise"]
    again = filters_view(tampered)
    assert again is not None and again["rows"] == shown["rows"] and again["basis"] == study.basis
    for r in within:
        lo, hi = r.vs_leader_interval_mm or (math.nan, math.nan)
        assert f"{r.spec.name} ({signed(r.vs_leader_mm or 0.0)} mm, interval {signed(lo)} … {signed(hi)} mm)" in (
            study.basis)
        assert vs_leader_text(r.vs_leader_mm, r.vs_leader_interval_mm, r.vs_leader_draws, False) == (
            f"{signed(r.vs_leader_mm or 0.0)} ({signed(lo)} … {signed(hi)})")
    best = [row["filter"] for row in shown["rows"] if row["is_best"]]
    assert best == [shown["best"]["filter"]] and best[0] in shown["within_noise"]
    assert f"recommending the cheapest of those, {best[0]} " in study.basis or (
        best[0] == study.leader.name and "is also the cheapest of them" in study.basis)
    assert all(r.spec.name not in study.basis for r in outside)  # only the leader and those within are named
