"""Skew γ = K[0, 1]: a corner file written from a render with a known skew, calibrated by `vantage calibrate
--skew`, against an independent Levenberg–Marquardt on the same points (written out here, not shared code)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from scipy.optimize import least_squares

from vantage.cli.main import cli
from vantage.core.calibration import CalibrationOptions, ViewCorrespondence, calibrate
from vantage.core.detection import detect_corners
from vantage.core.projection import intrinsic_vector, project_cam
from vantage.core.simulate import Scenario, build_scene, render_view, with_overrides

TRUE_SKEW_PX = 2.5
SIZE = (640, 480)


@pytest.fixture(scope="module")
def corner_file(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, float]:
    """A `--correspondences` file of 2 locations × 8 stops rendered at 640×480 px, then sheared so the camera
    has skew γ: u' = u + γ·(v − cy)/fy is exactly K[0, 1] = γ applied to the distorted normalised point."""
    scene = build_scene(with_overrides(Scenario(), locations=2, stops=8, image_size=SIZE), seed=3)
    m = scene.model
    shear = np.array([[1.0, TRUE_SKEW_PX / m.fy, -TRUE_SKEW_PX * m.cy / m.fy], [0.0, 1.0, 0.0]])
    views = []
    for k in range(2):
        for i in range(8):
            image = cv2.warpAffine(render_view(scene, k, i), shear, SIZE, flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REPLICATE)
            d = detect_corners(image, scene.board, name=f"L{k + 1}S{i + 1}")
            if d.found:
                views.append({"name": d.name, "image_points": np.asarray(d.corners_px).tolist()})
    assert len(views) >= 8
    b = scene.board
    doc = {"image_size": list(SIZE), "board": {"cols": b.cols, "rows": b.rows, "square_mm": b.square_mm},
           "corner_order": "as_given", "views": views}
    path = tmp_path_factory.mktemp("skew") / "corners.json"
    path.write_text(json.dumps(doc))
    return path, m.fx


def _independent_lm(doc: dict) -> np.ndarray:
    """α β γ u0 v0 k1 k2 by a dense Levenberg–Marquardt (MINPACK) over every corner, seeded by OpenCV (γ = 0).

    Projection written out: OpenCV's projectPoints with K = I gives the distorted normalised point (x'', y'')
    and its derivatives; then u = α·x'' + γ·y'' + u0, v = β·y'' + v0, and the Jacobian follows by the chain
    rule (finite differences leave a gradient error that moves the weakly determined k2 in its 6th digit)."""
    cols, rows, s = doc["board"]["cols"], doc["board"]["rows"], doc["board"]["square_mm"]
    obj = np.array([[c * s, r * s, 0.0] for r in range(rows) for c in range(cols)])
    img = [np.array(v["image_points"]) for v in doc["views"]]
    flags = cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    _, K, dist, rvecs, tvecs = cv2.calibrateCamera([obj.astype(np.float32)] * len(img),
                                                   [p.astype(np.float32) for p in img], tuple(doc["image_size"]),
                                                   np.eye(3), np.zeros(5), flags=flags)
    x0 = [K[0, 0], K[1, 1], 0.0, K[0, 2], K[1, 2], dist.ravel()[0], dist.ravel()[1]]
    for r, t in zip(rvecs, tvecs, strict=True):
        x0 += [*np.ravel(r), *np.ravel(t)]

    def residuals_and_jacobian(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a, b, g, u0, v0, k1, k2 = x[:7]
        r, J = [], np.zeros((2 * len(obj) * len(img), x.size))
        for i, p in enumerate(img):
            rv, tv = x[7 + 6 * i: 10 + 6 * i], x[10 + 6 * i: 13 + 6 * i]
            n, dn = cv2.projectPoints(obj, rv, tv, np.eye(3), np.array([k1, k2, 0.0, 0.0, 0.0]))
            n = n.reshape(-1, 2)
            r.append(np.stack([a * n[:, 0] + g * n[:, 1] + u0, b * n[:, 1] + v0], axis=1) - p)
            dx, dy = dn[0::2], dn[1::2]  # d(x'', y'')/d(rvec 3, tvec 3, f 2, c 2, k1 k2 p1 p2 k3)
            ru, rv_ = slice(2 * len(obj) * i, 2 * len(obj) * (i + 1), 2), slice(2 * len(obj) * i + 1,
                                                                                2 * len(obj) * (i + 1), 2)
            J[ru, 0], J[ru, 2], J[ru, 3] = n[:, 0], n[:, 1], 1.0
            J[rv_, 1], J[rv_, 4] = n[:, 1], 1.0
            for col, src in ((5, 10), (6, 11)):
                J[ru, col] = a * dx[:, src] + g * dy[:, src]
                J[rv_, col] = b * dy[:, src]
            for j in range(6):
                J[ru, 7 + 6 * i + j] = a * dx[:, j] + g * dy[:, j]
                J[rv_, 7 + 6 * i + j] = b * dy[:, j]
        return np.concatenate(r).ravel(), J

    sol = least_squares(lambda x: residuals_and_jacobian(x)[0], np.array(x0),
                        jac=lambda x: residuals_and_jacobian(x)[1], method="lm", xtol=1e-15, ftol=1e-15,
                        gtol=1e-15, max_nfev=2000)
    assert sol.status > 0
    x = sol.x
    return x[:7]


def test_skew_calibration_equals_an_independent_levenberg_marquardt(corner_file: tuple[Path, float]) -> None:
    path, _ = corner_file
    res = CliRunner().invoke(cli, ["calibrate", "--correspondences", str(path), "--model", "k1k2", "--skew",
                                   "--resample", "0", "--json"])
    assert res.exit_code == 0, res.output
    got = json.loads(res.output)
    mine = np.array([got["fx"], got["fy"], got["skew"], got["cx"], got["cy"], got["dist"][0], got["dist"][1]])
    ref = _independent_lm(json.loads(path.read_text()))
    for name, a, b in zip(("α", "β", "γ", "u0", "v0", "k1", "k2"), mine, ref, strict=True):
        assert abs(a - b) <= 5e-7 * abs(b), f"{name}: {a!r} vs the independent LM's {b!r}"
    # The render's skew is found within 3σ, and γ has a σ of its own.
    assert got["std"]["skew"] > 0
    assert abs(got["skew"] - TRUE_SKEW_PX) < 3 * got["std"]["skew"]


def test_without_skew_flag_gamma_stays_zero(corner_file: tuple[Path, float]) -> None:
    path, _ = corner_file
    res = CliRunner().invoke(cli, ["calibrate", "--correspondences", str(path), "--model", "k1k2",
                                   "--resample", "0", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["skew"] == 0.0 and "skew" not in doc["std"]


def test_projection_matches_opencv_without_skew_and_shears_with_it() -> None:
    rng = np.random.default_rng(1)
    p_cam = rng.uniform(-1, 1, (50, 3)) * [300, 200, 50] + [0, 0, 900]
    dist = np.array([-0.2, 0.08, 1e-3, -5e-4, 0.01])
    K = np.array([[800.0, 0.0, 321.0], [0.0, 790.0, 239.0], [0.0, 0.0, 1.0]])
    cv = cv2.projectPoints(p_cam, np.zeros(3), np.zeros(3), K, dist)[0].reshape(-1, 2)
    plain = project_cam(p_cam, intrinsic_vector(800.0, 790.0, 321.0, 239.0, 0.0, dist))
    assert np.max(np.abs(plain - cv)) < 1e-9
    sheared = project_cam(p_cam, intrinsic_vector(800.0, 790.0, 321.0, 239.0, 3.0, dist))
    assert np.allclose(sheared[:, 0] - plain[:, 0], 3.0 * (plain[:, 1] - 239.0) / 790.0, atol=1e-9)
    assert np.array_equal(sheared[:, 1], plain[:, 1])


def test_skew_refinement_on_noise_free_projections_recovers_truth() -> None:
    rng = np.random.default_rng(7)
    obj = np.array([[c * 20.0, r * 20.0, 0.0] for r in range(7) for c in range(10)])
    truth = intrinsic_vector(900.0, 880.0, 330.0, 235.0, 4.0, np.array([-0.15, 0.1, 0.0, 0.0, 0.0]))
    views = []
    for i in range(10):
        rvec = rng.uniform(-0.5, 0.5, 3)
        R = cv2.Rodrigues(rvec)[0]
        t = np.array([-90.0, -60.0, 700.0]) + rng.uniform(-50, 50, 3)
        views.append(ViewCorrespondence(f"{i:02d}", project_cam(obj @ R.T + t, truth), obj))
    r = calibrate(views, SIZE, CalibrationOptions(dist_model="k1k2", skew=True))
    got = np.array([r.fx, r.fy, r.cx, r.cy, r.skew, *r.dist[:2]])
    assert np.allclose(got, [*truth[:5], *truth[5:7]], rtol=0, atol=1e-6)
    assert r.rms_px < 1e-8
