"""The recommendation: one scenario per disagreement in the evidence, each must produce its conflict;
evidence that agrees produces none; the frame processing (filter and N) is the nearest study's."""

from __future__ import annotations

import pytest

from vantage.core.recommendation import FrameChoice, LocationInput, conflicts_of, recommend, with_d_sigma


def _rail(delta_y: list[float], sigma: float = 0.05, errors: list[float] | None = None, err_sigma: float = 0.004,
          step: float = 250.0, **extra: dict) -> list[LocationInput]:
    """Locations every `step` mm with the given ΔY (mm); errors from a tracker where given."""
    out = []
    for i, y in enumerate(delta_y):
        kw = dict(extra.get(f"LOC{i + 1}", {}))
        out.append(LocationInput(
            label=f"LOC{i + 1}", d_mm=i * step, delta_y_mm=y, delta_y_sigma_mm=sigma, is_reference=i == 0,
            error_mm=None if errors is None else errors[i], error_sigma_mm=None if errors is None else err_sigma,
            error_source=None if errors is None else "tracker", **kw))
    return out


AGREEING = [30.0, 15.2, 0.4, -14.8, -30.1]  # a straight ΔY crossing zero near LOC3
AGREEING_ERRORS = [0.090, 0.071, 0.052, 0.069, 0.088]  # least error at the least |ΔY|


def test_agreeing_evidence_gives_no_conflict() -> None:
    r = recommend(_rail(AGREEING, errors=AGREEING_ERRORS))
    assert r is not None and r.conflicts == []
    assert r.basis == "bracket" and r.nearest_location == "LOC3"
    assert r.interval_mm is not None and r.interval_mm[0] < r.d_mm < r.interval_mm[1]
    assert r.from_location == "LOC1" and r.move_mm == r.d_mm
    assert r.summary.startswith(f"Mount the camera {r.d_mm / 10:.1f} cm from LOC1")
    assert set(r.as_dict()) >= {"d_mm", "interval_mm", "confidence", "basis", "nearest_location", "move_mm",
                                "from_location", "averaging", "conflicts", "summary"}


def test_least_error_not_at_least_delta_y_is_a_conflict() -> None:
    errors = [0.090, 0.054, 0.059, 0.069, 0.088]  # LOC2 least, LOC3 least |ΔY|
    r = recommend(_rail(AGREEING, errors=errors, err_sigma=0.006))
    assert r is not None
    [c] = [c for c in r.conflicts if c.startswith("The measured errors")]
    assert "favour LOC2 (0.054 ± 0.006 mm) over the ΔY optimum near LOC3 (0.059 ± 0.006 mm)" in c
    assert "within the noise" in c
    far = recommend(_rail(AGREEING, errors=[0.090, 0.030, 0.059, 0.069, 0.088], err_sigma=0.002))
    assert far is not None and any("larger than the noise" in c for c in far.conflicts)


def test_two_point_and_least_squares_disagree_only_when_their_printed_intervals_do_not_overlap() -> None:
    # ΔY bends: flat near the reference, steep further on; the paper's two-point f extrapolates far out, but its
    # interval (with the curvature it cannot see) is wide enough to hold the line's answer: no contradiction.
    r = recommend(_rail([30.0, 29.0, 20.0, 0.5, -25.0], sigma=0.05))
    assert r is not None
    tp, ls = r.estimates["two_point"], r.estimates["weighted_lsq"]
    assert tp["interval_mm"][0] <= ls["d_mm"] <= tp["interval_mm"][1]
    assert not any(c.startswith("The paper's two-point estimate") for c in r.conflicts), r.conflicts
    # Disjoint intervals are a conflict, and the sentence quotes the very intervals printed with the estimates.
    locs = _rail([30.0, 15.2, 0.4, -14.8, -30.1])
    est = {"two_point": {"d_mm": 1676.0, "interval_mm": [1500.0, 1900.0], "between": ["LOC1", "LOC2"]},
           "weighted_lsq": {"d_mm": 814.0, "interval_mm": [790.0, 840.0]}}
    conflicts = conflicts_of(locs, locs[0], est, "weighted_lsq", 814.0, (790.0, 840.0))
    sentence = next(c for c in conflicts if c.startswith("The paper's two-point estimate"))
    assert "95 % interval 150.0 … 190.0 cm" in sentence and "95 % interval 79.0 … 84.0 cm" in sentence
    assert "do not overlap" in sentence and "combined" not in sentence


def test_optimum_outside_the_measured_rail_is_a_conflict() -> None:
    r = recommend(_rail([40.0, 30.0, 20.0, 10.1]))
    assert r is not None and r.basis == "weighted_lsq"
    assert r.d_mm > 750.0
    assert any("beyond LOC4, outside the measured rail" in c for c in r.conflicts), r.conflicts


def test_fewer_than_three_locations_is_a_conflict() -> None:
    r = recommend(_rail([20.0, -10.0]))
    assert r is not None and r.basis == "bracket"
    assert any(c.startswith("Only 2 location(s) measured") for c in r.conflicts), r.conflicts
    # No third location, no curvature term: the zero is somewhere between the two (ΔY is continuous).
    assert r.interval_mm is not None and r.interval_mm[0] <= 0.0 and r.interval_mm[1] >= 250.0
    # Two locations on one side of the zero: an extrapolation nothing bounds.
    far = recommend(_rail([20.0, 10.0]))
    assert far is not None and far.basis == "two_point" and far.interval_mm is None
    assert any(c.startswith("The data do not bound the optimum") for c in far.conflicts)


def test_degenerate_registration_is_a_conflict() -> None:
    locs = _rail(AGREEING, errors=AGREEING_ERRORS, LOC2={"degenerate_registration": True})
    r = recommend(locs)
    assert r is not None
    assert any(c.startswith("The registration is degenerate at LOC2") for c in r.conflicts), r.conflicts


def test_inconsistent_intrinsics_is_a_conflict() -> None:
    msg = "LOC4: own fx = 1702.3 px vs shared 1652.9 px, 5.2σ — focus or zoom changed here?"
    r = recommend(_rail(AGREEING, errors=AGREEING_ERRORS, LOC4={"intrinsics_message": msg}))
    assert r is not None
    assert any(c.startswith(msg) and "disagree with the shared camera model" in c for c in r.conflicts)


def test_an_unbounded_interval_is_a_conflict() -> None:
    r = recommend(_rail([0.3, -0.1, 0.2], sigma=1.0))
    assert r is not None and r.interval_mm is None
    assert any(c.startswith("The data do not bound the optimum") for c in r.conflicts), r.conflicts


def test_no_reference_or_one_location_gives_no_recommendation() -> None:
    assert recommend(_rail([5.0])) is None
    assert recommend([LocationInput("A", 0.0, 1.0), LocationInput("B", 10.0, -1.0)]) is None


def _choice(name: str, n: int, within: tuple[str, ...] = (), decisive: bool = False,
            leader: str | None = None) -> FrameChoice:
    kind = name.split("×")[0]
    return FrameChoice(filter=name, kind=kind, params=(("n", n),), n_frames=n, within_noise=(name, *within),
                       decisive=decisive, basis=f"{name} is the cheapest within the noise", leader=leader)


def test_the_frame_processing_is_one_filter_and_its_n_for_the_spot() -> None:
    """The nearest study's choice, the filter named with its N; two studies either side that disagree say so."""
    locs = _rail(AGREEING, LOC2={"frames": _choice("mean×8", 8, ("mean×4", "mean×16"))},
                 LOC4={"frames": _choice("median×8", 8)})
    r = recommend(locs)
    assert r is not None and r.averaging is not None
    assert r.averaging["filter"] in ("mean×8", "median×8") and r.averaging["n_frames"] == 8
    assert r.averaging["from_locations"][0] in ("LOC2", "LOC4") and len(r.averaging["from_locations"]) == 2
    assert not r.averaging["decisive"] and "not settled" in r.averaging["basis"]
    assert f"Process the frames with {r.averaging['filter']} (8 frames per image" in r.summary
    assert "Average N" not in r.summary
    agree = recommend(_rail(AGREEING, LOC2={"frames": _choice("mean×8", 8, ("mean×4",))},
                            LOC4={"frames": _choice("mean×8", 8)}))
    assert agree is not None and agree.averaging is not None and agree.averaging["filter"] == "mean×8"
    only = recommend(_rail(AGREEING, LOC5={"frames": _choice("mean×1", 1, decisive=True)}))
    assert only is not None and only.averaging is not None
    assert only.averaging["from_locations"] == ["LOC5"] and only.averaging["decisive"]
    assert "Process the frames with mean×1 (1 frame per image)." in only.summary


@pytest.mark.parametrize("sigma", [None, 0.05])
def test_the_interval_needs_sigma_or_says_where_it_is_missing(sigma: float | None) -> None:
    r = recommend(_rail(AGREEING, sigma=sigma))
    assert r is not None
    missing = [c for c in r.conflicts if c.startswith("No σ(ΔY) is known")]
    assert bool(missing) == (sigma is None)


def test_the_headline_interval_includes_the_stated_uncertainty_of_d() -> None:
    bare = recommend(_rail(AGREEING, errors=AGREEING_ERRORS), d_sigma_mm=0.0)
    r = recommend(_rail(AGREEING, errors=AGREEING_ERRORS), d_sigma_mm=5.0)
    assert bare is not None and r is not None and bare.interval_mm is not None and r.interval_mm is not None
    assert r.d_mm == bare.d_mm and r.d_sigma_mm == 5.0
    assert r.interval_mm == with_d_sigma(bare.d_mm, bare.interval_mm, 5.0, 0.95)
    lo, hi = r.interval_mm
    assert lo < bare.interval_mm[0] and hi > bare.interval_mm[1]
    assert hi - r.d_mm >= 1.959 * 5.0 and r.d_mm - lo >= 1.959 * 5.0  # never narrower than σ_d alone
    assert f"{lo / 10:.1f} … {hi / 10:.1f} cm, with ± 5 mm (1σ) for the measured d" in r.summary


def test_both_sides_choosing_the_same_filter_is_not_called_unsettled() -> None:
    """The nearest study's own indecision (candidates within its noise) is not a disagreement between the sides."""
    r = recommend(_rail(AGREEING, LOC2={"frames": _choice("mean×1", 1, ("mean×2",))},
                        LOC4={"frames": _choice("mean×1", 1, ("mean×4",))}))
    assert r is not None and r.averaging is not None and r.averaging["filter"] == "mean×1"
    assert len(r.averaging["from_locations"]) == 1 and not r.averaging["decisive"]
    assert "not settled" not in r.summary and "not settled" not in r.averaging["basis"]
    assert "on the other side of the spot, recommends the same" in r.averaging["basis"]
    assert "within the leader's noise" in r.summary  # a study stored without its leader's name


def test_the_headline_names_the_leader_the_cheaper_choice_is_within_the_noise_of() -> None:
    """"Within the noise" of what: the leader by name, and never a candidate named twice."""
    cheaper = recommend(_rail(AGREEING, LOC2={"frames": _choice("mean×4", 4, ("median×8", "mean×8"),
                                                                leader="median×8")}))
    assert cheaper is not None
    assert ("Process the frames with mean×4 (4 frames per image; the cheapest within the noise of median×8, the "
            "least error, as mean×8 is)") in cheaper.summary
    assert cheaper.averaging is not None and cheaper.averaging["leader"] == "median×8"
    least = recommend(_rail(AGREEING, LOC2={"frames": _choice("mean×8", 8, ("mean×16",), leader="mean×8")}))
    assert least is not None
    assert "Process the frames with mean×8 (8 frames per image; the least error, mean×16 within its noise)" in \
        least.summary
    alone = recommend(_rail(AGREEING, LOC2={"frames": _choice("mean×8", 8, decisive=True, leader="mean×8")}))
    assert alone is not None and "Process the frames with mean×8 (8 frames per image)." in alone.summary
