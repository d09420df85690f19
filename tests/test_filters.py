"""The filter study: temporal mean / median and spatial filters on rendered bursts with known truth.

Bursts are the test_averaging renderer's board images, shifted per frame (bilinear warp; shift 0 is the
identity) and with independent Gaussian noise (σ = 8 grey levels). Spikes: a frame after the first jumps
by 1.5 px in a random direction with probability 0.2. Truth: the projected corners of the unshifted pose.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from tests.test_averaging import BOARD, DIST, NOISE_GREY, POSES, K, detect, render
from vantage.core.filters import (
    COST_MODEL,
    DEFAULT_FILTERS,
    FilterSpec,
    cost_ops_per_px,
    cost_reference_ms,
    decode_reference_ms,
    filter_study,
    median_frames,
    parse_filters,
)
from vantage.core.simulate import Scenario, build_scene, ground_truth, with_overrides
from vantage.errors import InvalidInputError
from vantage.services.manifest import parse_manifest

SPIKE_RATE, SPIKE_PX = 0.2, 1.5
MEAN8, MEDIAN8 = parse_filters([{"kind": "mean", "n": 8}, {"kind": "median", "n": 8}])


def _shifted(clean: np.ndarray, w: np.ndarray) -> np.ndarray:
    M = np.float32([[1, 0, w[0]], [0, 1, w[1]]])
    return cv2.warpAffine(clean, M, (clean.shape[1], clean.shape[0]), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)


def spiky_burst(clean: np.ndarray, k: int, seed: int, rate: float) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for j in range(k):
        w = np.zeros(2)
        if j > 0 and rng.random() < rate:
            a = rng.uniform(0, 2 * np.pi)
            w = SPIKE_PX * np.array([np.cos(a), np.sin(a)])
        img = _shifted(clean, w) + rng.normal(0.0, NOISE_GREY, clean.shape)
        out.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    return out


def _truth_corners(rvec: list[float], tvec: list[float]) -> np.ndarray:
    uv, _ = cv2.projectPoints(BOARD.object_points(), np.array(rvec), np.array(tvec), K, DIST)
    return uv.reshape(-1, 2)


def _bursts(rate: float, frames: int = 32) -> tuple[dict[str, list[np.ndarray]], dict[str, np.ndarray]]:
    bursts, centres = {}, {}
    for i, (rvec, tvec) in enumerate(POSES):
        bursts[f"{i:02d}"] = spiky_burst(render(rvec, tvec), frames, seed=100 + i, rate=rate)
        centres[f"{i:02d}"] = cv2.Rodrigues(np.array(rvec))[0] @ BOARD.centre_board() + np.array(tvec)
    return bursts, centres


def _corner_error_px(spec: FilterSpec, bursts: dict[str, list[np.ndarray]]) -> float:
    """RMS 2-D distance of the corners detected in each filtered group from the true corners, px."""
    errs = []
    for i, (rvec, tvec) in enumerate(POSES):
        truth = _truth_corners(rvec, tvec)
        frames = bursts[f"{i:02d}"]
        for g in range(len(frames) // spec.n_frames):
            img = spec.apply(frames[g * spec.n_frames:(g + 1) * spec.n_frames])
            found = detect(np.clip(np.rint(img), 0, 255).astype(np.uint8), img)
            assert found is not None
            errs.append(np.sum((found - truth) ** 2, axis=1))
    return float(np.sqrt(np.mean(np.concatenate(errs))))


def test_median_network_equals_numpy_median_for_every_n() -> None:
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 5, 8, 13, 16, 32):
        frames = [rng.integers(0, 256, (12, 17), dtype=np.uint8) for _ in range(n)]
        expected = np.median(np.stack(frames), axis=0).astype(np.float32)
        assert np.array_equal(median_frames(frames), expected), n


@pytest.mark.parametrize(("raw", "message"), [
    ([{"kind": "blur", "n": 2}], r"analysis.filters\[0\].kind: unknown filter 'blur'"),
    ([{"kind": "mean"}], r"analysis.filters\[0\].n: missing"),
    ([{"kind": "mean", "n": 0}], r"analysis.filters\[0\].n: 0 is out of range"),
    ([{"kind": "mean", "n": 2.5}], r"analysis.filters\[0\].n: expected a whole number"),
    ([{"kind": "gaussian", "n": 4}], r"analysis.filters\[0\].n: unknown field for kind 'gaussian'"),
    ([{"kind": "gaussian", "sigma_px": 0}], r"analysis.filters\[0\].sigma_px: 0 is out of range"),
    ([{"kind": "gaussian", "sigma_px": float("nan")}], r"sigma_px: expected a finite number"),
    ([{"kind": "nlmeans", "search_px": 10}], r"analysis.filters\[0\].search_px: expected an odd number"),
    ([{"kind": "mean+bilateral", "n": 4, "sigma": 3}], r"analysis.filters\[0\].sigma: unknown field"),
    ([{"kind": "mean", "n": 4}, {"kind": "mean", "n": 4}], r"analysis.filters\[1\]: the same filter as"),
    ([], r"analysis.filters: expected 1 to 20 filters"),
])
def test_bad_filter_declarations_are_refused_naming_the_field(raw: list, message: str) -> None:
    doc = {"name": "x", "board": {"cols": 9, "rows": 6, "square_mm": 25}, "camera": {"name": "c"},
           "locations": [{"label": "LOC1", "d_mm": 0}], "analysis": {"filters": raw}}
    with pytest.raises(InvalidInputError, match=message):
        parse_manifest(json.dumps(doc, allow_nan=True))


def test_declared_filters_round_trip_and_defaults_cover_every_kind() -> None:
    m = parse_manifest(json.dumps({
        "name": "x", "board": {"cols": 9, "rows": 6, "square_mm": 25}, "camera": {"name": "c"},
        "locations": [{"label": "LOC1", "d_mm": 0}],
        "analysis": {"filters": [{"kind": "median", "n": 4}, {"kind": "mean+nlmeans", "n": 4, "h_dn": 5}]}}))
    specs = parse_filters(m.analysis.filters)
    assert [s.name for s in specs] == ["median×4", "mean×4 + nlmeans h=5"]
    assert {s.kind for s in DEFAULT_FILTERS} == {"mean", "median", "gaussian", "bilateral", "mean+gaussian"}
    nlm = parse_filters([{"kind": "nlmeans"}])[0]  # opt-in: it runs when declared
    frame = np.full((32, 32), 128, np.uint8)
    assert nlm.apply([frame]).dtype == np.float32 and nlm.name == "nlmeans h=3"


def test_with_spikes_the_median_beats_the_mean_at_equal_n() -> None:
    """Against the true corners, and as the study's choice (tracker = the true board centres)."""
    bursts, centres = _bursts(SPIKE_RATE)
    e_mean, e_median = _corner_error_px(MEAN8, bursts), _corner_error_px(MEDIAN8, bursts)
    assert e_median < 0.7 * e_mean, (e_median, e_mean)
    study = filter_study(bursts, detect, K, DIST, BOARD, [MEAN8, MEDIAN8], p_reference_mm=centres,
                         measure_cost=False)
    by = {r.spec: r for r in study.results}
    assert by[MEDIAN8].pose_scatter_mm < by[MEAN8].pose_scatter_mm
    assert by[MEDIAN8].criterion_value < by[MEAN8].criterion_value
    assert study.leader == MEDIAN8 and study.best == MEDIAN8 and "overall detection error" in study.criterion


def test_without_spikes_the_mean_is_no_worse_than_the_median_within_noise() -> None:
    bursts, centres = _bursts(0.0)
    e_mean, e_median = _corner_error_px(MEAN8, bursts), _corner_error_px(MEDIAN8, bursts)
    # 5 stops × 4 groups × 54 corners: the RMS has a relative sd of ~2 % per figure; 3 sd of the difference.
    assert e_mean <= e_median * 1.09, (e_mean, e_median)
    study = filter_study(bursts, detect, K, DIST, BOARD, [MEAN8, MEDIAN8], p_reference_mm=centres,
                         measure_cost=False)
    by = {r.spec: r for r in study.results}
    assert by[MEAN8].within_noise_of_leader
    assert not study.decisive or study.leader == MEAN8


def test_a_spatial_filter_bias_on_corners_is_measured_and_reported() -> None:
    """Gaussian σ = 2 px on single frames: its corner bias against the truth (mean over the burst) is
    what the study's `corner_shift_px` reports, to within the noise of the candidate's own mean."""
    bursts, _ = _bursts(0.0, frames=16)
    gauss = parse_filters([{"kind": "gaussian", "sigma_px": 2.0}])[0]
    plain = parse_filters([{"kind": "mean", "n": 1}])[0]
    study = filter_study(bursts, detect, K, DIST, BOARD, [plain, gauss], measure_cost=False, max_groups=16)
    by = {r.spec: r for r in study.results}
    biases = []
    for i, (rvec, tvec) in enumerate(POSES):
        truth = _truth_corners(rvec, tvec)
        found = [detect(np.clip(np.rint(f), 0, 255).astype(np.uint8), f)
                 for f in (gauss.apply([x]) for x in bursts[f"{i:02d}"])]
        biases.append(np.mean(found, axis=0) - truth)
    true_bias = float(np.sqrt(np.mean(np.sum(np.concatenate(biases) ** 2, axis=1))))
    reported = by[gauss].corner_shift_px
    assert reported is not None and by[plain].corner_shift_px is not None
    assert abs(reported - true_bias) < 0.5 * true_bias + 0.01, (reported, true_bias)


def test_costs_come_from_the_cost_model_and_the_timing_is_information_only() -> None:
    bursts, _ = _bursts(0.0, frames=8)
    timed = filter_study({"00": bursts["00"]}, detect, K, DIST, BOARD, DEFAULT_FILTERS[:3], measure_cost=True)
    plain = filter_study({"00": bursts["00"]}, detect, K, DIST, BOARD, DEFAULT_FILTERS[:3])
    assert timed.decode_ms == decode_reference_ms() > 0 and timed.cost_model == COST_MODEL
    assert timed.measured_decode_ms is not None and plain.measured_decode_ms is None
    for r, p in zip(timed.results, plain.results, strict=True):
        assert r.cost_ops_per_px == cost_ops_per_px(r.spec) > 0 and r.cost_ms == cost_reference_ms(r.spec)
        assert r.cost_ratio == pytest.approx(r.cost_ms / timed.decode_ms)
        assert r.measured_ms is not None and r.measured_ms > 0 and p.measured_ms is None
        # everything but the timing is the same with and without it
        assert dataclasses.replace(r, measured_ms=None) == p
    assert timed.best == plain.best and timed.basis == plain.basis
    assert timed.resamples == 0 and "no uncertainty" in timed.basis  # one stop: nothing to resample


def test_the_cost_model_counts_operations() -> None:
    mean1, mean8, median8, gauss1, gauss2 = parse_filters([
        {"kind": "mean", "n": 1}, {"kind": "mean", "n": 8}, {"kind": "median", "n": 8},
        {"kind": "gaussian", "sigma_px": 1.0}, {"kind": "gaussian", "sigma_px": 2.0}])
    assert cost_ops_per_px(mean8) == 9 and cost_ops_per_px(mean1) == 2
    assert cost_ops_per_px(median8) == 2 * 19 + 1 + 2  # Batcher's network sorts 8 values in 19 exchanges
    assert cost_ops_per_px(gauss1) == 2 + 4 * 9 and cost_ops_per_px(gauss2) == 2 + 4 * 17
    assert cost_ops_per_px(mean1) < cost_ops_per_px(mean8) < cost_ops_per_px(median8)


def test_simulator_spikes_name_the_median_as_the_true_best_filter() -> None:
    base = with_overrides(Scenario(), locations=2, stops=4, burst=16)
    calm = ground_truth(build_scene(base, seed=1))["bursts"]
    spiky_sc = with_overrides(Scenario(), locations=2, stops=4, burst=16)
    spiky_sc.burst.spike_rate = 0.2
    spiky = ground_truth(build_scene(spiky_sc, seed=1))["bursts"]
    assert calm["best_filter"]["kind"] == "mean"
    assert spiky["best_filter"]["kind"] == "median"
    n = spiky["best_filter"]["n"]
    errors = spiky["expected_filter_error_px"]
    assert errors[f"median×{n}"] < errors[f"mean×{n}"]
    # without spikes the scene's views are unchanged (the spikes draw from their own stream)
    a = build_scene(base, seed=1).views[0][0].burst_shifts_px
    assert np.array_equal(a, build_scene(with_overrides(Scenario(), locations=2, stops=4, burst=16),
                                         seed=1).views[0][0].burst_shifts_px)


#: The figures of `pinned_studies` as the study gave them before `filter_study` was split into its stages
#: (written by `write_pin` from that code; regenerate only for an intended change of the study's figures:
#: `uv run --frozen python -c "from tests.test_filters import write_pin; write_pin()"`). Last regenerated when
#: every result gained its paired difference from the leader (`vs_leader_mm`, `vs_leader_interval_mm`,
#: `vs_leader_draws`) and the study its `stops`, and the decisive basis sentences began to quote the nearest
#: candidate's interval: every figure and mark before it unchanged (test_filter_choice.py's
#: `test_the_pin_keeps_its_marks_and_cites_them`).
PIN = Path(__file__).parent / "data" / "filter_study_pin.json"


def _jsonable(x: Any) -> Any:
    """A study's value as JSON: dataclasses field by field, arrays as lists, filters by name."""
    if isinstance(x, FilterSpec):
        return x.name
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    return x.item() if isinstance(x, np.generic) else x


def pinned_studies() -> dict[str, Any]:
    """Three studies that reach every branch of `filter_study`: with reference points (spiky bursts, five
    candidates); without (a stop too short for some candidates, three groups a stop); and a detector that
    misses the board in some images, with the simplex registration on two worker threads."""
    spiky, centres = _bursts(SPIKE_RATE, frames=16)
    calm, _ = _bursts(0.0, frames=8)
    short = {**calm, "00": calm["00"][:3]}

    def flaky(u8: np.ndarray, f32: np.ndarray) -> np.ndarray | None:  # misses by image content, not by call order
        return None if int(u8[::37, ::41].sum()) % 5 == 0 else detect(u8, f32)

    return {
        "reference": filter_study(spiky, detect, K, DIST, BOARD, [MEAN8, MEDIAN8, *DEFAULT_FILTERS[:3]],
                                  p_reference_mm=centres, resamples=200),
        "no_reference": filter_study(short, detect, K, DIST, BOARD, DEFAULT_FILTERS[:5], max_groups=3,
                                     resamples=100, seed=3),
        "missed_boards": filter_study(calm, flaky, K, DIST, BOARD, DEFAULT_FILTERS[:4], p_reference_mm=centres,
                                      resamples=80, method="simplex", workers=2),
    }


def write_pin() -> None:
    PIN.write_text(json.dumps(_jsonable(pinned_studies()), indent=1, sort_keys=True) + "\n", encoding="utf-8")


def _same(a: Any, b: Any, where: str = "") -> list[str]:
    """Where `a` and `b` differ: numbers to 1e-9 relative (the last bits of OpenCV's corner refinement may
    differ between CPUs), everything else exactly."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{where}: keys {sorted(a)} != {sorted(b)}"]
        return [d for k in a for d in _same(a[k], b[k], f"{where}.{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: {len(a)} items != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in _same(x, y, f"{where}[{i}]")]
    if isinstance(a, float) and isinstance(b, float) and not isinstance(a, bool):
        ok = (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
        return [] if ok else [f"{where}: {a!r} != {b!r}"]
    return [] if a == b and type(a) is type(b) else [f"{where}: {a!r} != {b!r}"]


def test_the_study_gives_the_figures_it_gave_before_its_split() -> None:
    now = json.loads(json.dumps(_jsonable(pinned_studies())))
    assert _same(now, json.loads(PIN.read_text(encoding="utf-8"))) == []
    assert now["reference"]["results"][0]["registration"] is not None  # the pin reaches the registration
    assert any("left out at stops" in (r["note"] or "") for r in now["no_reference"]["results"])
    assert any("was found in" in (r["note"] or "") for r in now["missed_boards"]["results"])


@pytest.mark.slow
def test_import_with_bursts_stores_the_study_and_shows_it_everywhere(client, simulated, migrated, db_factory,
                                                                      tmp_path) -> None:
    """A simulated session with 8-frame bursts and a tracker: the report carries each location's filter study
    (six default candidates, one recommended, bootstrap σ), the filter for the predicted spot, the page its
    table, the placements the chosen filter, and the Rerun scene the raw and filtered image of one stop."""
    from tests.sessions_support import wait_for_job
    from tests.test_filter_choice import marks_break_the_rule
    from tests.test_viewer import Rrd
    from vantage_viewer.reader import read_session
    from vantage_viewer.recording import recording_bytes

    _, zip_path = simulated(locations=3, stops=5, burst=8)
    r = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", zip_path.read_bytes(), "application/zip")})
    assert r.status_code == 202, r.text
    assert wait_for_job(client, r.json()["job_url"])["status"] == "done"
    sid = r.json()["session_id"]
    report = client.get(f"/api/v1/sessions/{sid}/report").json()
    for loc in report["locations"]:
        fs = loc["filters"]
        assert fs["reference"] == "tracker" and fs["resamples"] > 0
        assert [row["filter"] for row in fs["rows"]] == [s.name for s in DEFAULT_FILTERS]
        best = [row for row in fs["rows"] if row["is_best"]]
        assert len(best) == 1 and best[0]["filter"] == fs["best"]["filter"] == loc["best_filter"]
        # 8-frame bursts: mean×16 and mean×32 have no group (left out with a note), every other row has its σ
        ran = [row for row in fs["rows"] if row["groups"] > 0]
        assert {row["filter"] for row in fs["rows"]} - {row["filter"] for row in ran} == {"mean×16", "mean×32"}
        assert all(row["note"] for row in fs["rows"] if row not in ran)
        assert all(row["criterion_sigma"] is not None and row["criterion_sigma"] > 0 for row in ran)
        assert all(row["cost_ops_per_px"] > 0 and row["cost_ms"] > 0 for row in fs["rows"]) and fs["basis"]
        # the averaging table is the mean×N family of this study: the same rows, each with its σ
        family = [row for row in fs["rows"] if row["kind"] == "mean"]
        assert [t["n_frames"] for t in loc["averaging"]] == [row["n_frames"] for row in family] == [1, 2, 4, 8, 16, 32]
        for t, row in zip(loc["averaging"], family, strict=True):
            assert (t["criterion_value"], t["criterion_sigma"], t["is_best"]) == (
                row["criterion_value"], row["criterion_sigma"], row["is_best"])
        assert fs["best"]["filter"] in fs["within_noise"] and fs["best"]["n_frames"] >= 1
        # the stops scored on are stored, those left out named under the table; each mark is the rule over the
        # paired intervals the rows print
        left = [s for s in fs["stops"] if s not in fs["common_stops"]]
        assert len(fs["stops"]) == 5 and len(fs["common_stops"]) >= 3 and set(fs["common_stops"]) <= set(fs["stops"])
        assert fs["stops_note"].endswith(f"all its images: {', '.join(left)}") if left else "all 5" in fs["stops_note"]
        assert marks_break_the_rule(fs["rows"]) == []
    spot = report["filter_recommendation"]
    assert spot is not None and spot["filter"] in {loc["best_filter"] for loc in report["locations"]}
    # one answer: the recommendation names the same filter and its N, and nothing else names another N
    rec = report["recommendation"]
    assert rec["averaging"] == spot and f"Process the frames with {spot['filter']} ({spot['n_frames']} frame" in rec[
        "summary"] and "Average N" not in rec["summary"]
    page = client.get(f"/sessions/{sid}")
    assert page.status_code == 200 and "Image filter" in page.text and 'id="filter-chart"' in page.text
    rows = client.get("/api/v1/placements", params={"q": report["session"]["name"]}).json()["rows"]
    assert {row["location"]: row["best_filter"] for row in rows if row["session_id"] == sid} == {
        loc["label"]: loc["best_filter"] for loc in report["locations"]}
    with db_factory() as db:
        session = read_session(db, sid, migrated.data_dir)
    path = tmp_path / "s.rrd"
    path.write_bytes(recording_bytes(session))
    rrd = Rrd(path)
    label = report["locations"][0]["label"]
    assert rrd.static(f"/filters/{label}/raw", "EncodedImage:media_type") == ["image/png"]
    assert rrd.static(f"/filters/{label}/filtered", "EncodedImage:media_type") == ["image/png"]
    assert report["locations"][0]["best_filter"] in rrd.static(f"/filters/{label}/about", "TextDocument:text")[0]
