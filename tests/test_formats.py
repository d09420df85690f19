"""Camera-model formats: round trips, the real OpenCV file, the conventions of each tool, and errors
that name the field. Where a tool installs here (cv2, Debian's mrcal) it reads what Vantage wrote."""

from __future__ import annotations

import functools
import json
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.conftest import shared_path
from vantage.core.camera_model import CameraModel, DistortionModel, ViewPose
from vantage.core.formats import _yaml, detect_format, differences, kalibr, matlab, opencv, read_model, write_model
from vantage.core.rotation import matrix_from_rvec
from vantage.errors import InvalidInputError

TOL = 1e-12  # relative; the formats write every float exactly (repr or %.17g)


def make_model(dist_model: DistortionModel = "k1k2p1p2k3", n_views: int = 4, skew: float = 0.0,
               seed: int = 7) -> CameraModel:
    """A plausible camera (px) with `n_views` board poses (mm), seeded."""
    rng = np.random.default_rng(seed)
    dist = np.zeros(8 if dist_model == "rational" else 5)
    free = {"k1k2": 2, "k1k2p1p2": 4, "k1k2p1p2k3": 5, "rational": 8}[dist_model]
    dist[:free] = rng.normal(0.0, 0.05, free)
    views = [
        ViewPose(name=f"stop-{i:02d}", rvec=rng.normal(0.0, 0.4, 3),
                 tvec_mm=rng.normal([0.0, 0.0, 800.0], [150.0, 100.0, 200.0]), rms_px=float(rng.uniform(0.1, 0.5)))
        for i in range(n_views)
    ]
    return CameraModel(
        fx=float(rng.uniform(800, 1600)), fy=float(rng.uniform(800, 1600)), cx=float(rng.uniform(600, 680)),
        cy=float(rng.uniform(440, 520)), dist=dist, dist_model=dist_model, image_size=(1280, 960),
        skew=skew, rms_px=float(rng.uniform(0.1, 0.5)), views=views,
    )


def assert_same(a: CameraModel, b: CameraModel, *, views: bool = True, rms: bool = True,
                names: bool = True, label: bool = True) -> None:
    """Same model to TOL relative (px, mm, rad); `views`/`rms`/`names`/`label` where the format has them."""
    for name in ("fx", "fy", "cx", "cy", "skew"):
        assert getattr(b, name) == pytest.approx(getattr(a, name), rel=TOL, abs=TOL), name
    assert b.image_size == a.image_size
    n = min(a.dist.size, b.dist.size)
    np.testing.assert_allclose(b.dist[:n], a.dist[:n], rtol=TOL, atol=TOL)
    assert not np.any(a.dist[n:]) and not np.any(b.dist[n:])
    if label:
        assert b.dist_model == a.dist_model
    if rms:
        assert b.rms_px == pytest.approx(a.rms_px, rel=TOL)
    if views:
        assert len(b.views) == len(a.views)
        for va, vb in zip(a.views, b.views, strict=True):
            np.testing.assert_allclose(vb.rvec, va.rvec, rtol=TOL, atol=TOL)
            np.testing.assert_allclose(vb.tvec_mm, va.tvec_mm, rtol=TOL, atol=TOL)
            if rms:
                assert vb.rms_px == pytest.approx(va.rms_px, rel=TOL)
            if names:
                assert vb.name == va.name


# ---------------------------------------------------------------- round trips

@pytest.mark.parametrize("kind", ["yaml", "xml", "json"])
@pytest.mark.parametrize("dist_model", ["k1k2", "k1k2p1p2", "k1k2p1p2k3", "rational"])
def test_opencv_round_trip(kind: str, dist_model: DistortionModel) -> None:
    model = make_model(dist_model, skew=0.37)
    text = write_model(model, "opencv", kind=kind)
    assert detect_format(text) == "opencv"
    back = read_model(text.encode(), "opencv")
    assert_same(model, back)
    assert differences(model, back) == []


@pytest.mark.parametrize("unit, factor", [("m", 1e-3), ("cm", 0.1), ("mm", 1.0)])
def test_opencv_length_unit_scales_translations_both_ways(unit: str, factor: float) -> None:
    model = make_model()
    text = write_model(model, "opencv", length_unit=unit)
    raw = read_model(text.encode(), "opencv", length_unit="mm")  # the numbers as stored in the file
    np.testing.assert_allclose(raw.views[0].tvec_mm, model.views[0].tvec_mm * factor, rtol=TOL)
    assert_same(model, read_model(text.encode(), "opencv", length_unit=unit))


@pytest.mark.parametrize("kind", ["json", "csv"])
@pytest.mark.parametrize("field", ["K", "IntrinsicMatrix"])
@pytest.mark.parametrize("dist_model", ["k1k2", "k1k2p1p2", "k1k2p1p2k3"])
def test_matlab_round_trip(kind: str, field: str, dist_model: DistortionModel) -> None:
    model = make_model(dist_model, skew=0.5)
    text = write_model(model, "matlab", kind=kind, intrinsic_field=field)
    assert detect_format(text) == "matlab"
    back = read_model(text.encode(), "matlab")
    # MATLAB's struct has no RMS of its own and no view names; everything else comes back.
    assert_same(model, back, rms=False, names=False)
    assert differences(model, back) == ["overall RMS reprojection error", "view names", "per-view RMS"]


def test_matlab_round_trip_in_metres_states_world_units() -> None:
    model = make_model()
    struct = json.loads(write_model(model, "matlab", length_unit="m"))
    assert struct["WorldUnits"] == "m"
    np.testing.assert_allclose(struct["TranslationVectors"][1], model.views[1].tvec_mm / 1000.0, rtol=TOL)
    assert_same(model, matlab.from_struct(struct), rms=False, names=False)


@pytest.mark.parametrize("dist_model, ros_name", [("k1k2p1p2k3", "plumb_bob"), ("rational", "rational_polynomial")])
def test_ros_round_trip(dist_model: DistortionModel, ros_name: str) -> None:
    model = make_model(dist_model, skew=0.2)
    text = write_model(model, "ros", camera_name="left")
    assert detect_format(text) == "ros"
    info = _yaml.loads(text)
    assert info["distortion_model"] == ros_name and info["camera_name"] == "left"
    assert info["projection_matrix"]["data"][:3] == [model.fx, model.skew, model.cx]
    back = read_model(text.encode(), "ros")
    assert_same(model, back, views=False, rms=False)
    assert back.views == []


def test_kalibr_round_trip() -> None:
    model = make_model("k1k2p1p2")
    text = write_model(model, "kalibr")
    assert detect_format(text) == "kalibr"
    assert_same(model, read_model(text.encode(), "kalibr"), views=False, rms=False)


@pytest.mark.parametrize("dist_model, lensmodel", [("k1k2p1p2", "LENSMODEL_OPENCV4"),
                                                   ("k1k2p1p2k3", "LENSMODEL_OPENCV5"),
                                                   ("rational", "LENSMODEL_OPENCV8")])
def test_mrcal_round_trip(dist_model: DistortionModel, lensmodel: str) -> None:
    model = make_model(dist_model)
    text = write_model(model, "mrcal")
    assert f"'{lensmodel}'" in text and detect_format(text) == "mrcal"
    assert_same(model, read_model(text.encode(), "mrcal"), views=False, rms=False)


def test_formats_without_a_coefficient_read_back_the_full_model_and_say_so() -> None:
    model = make_model("k1k2")
    back = read_model(write_model(model, "ros").encode(), "ros")
    assert_same(model, back, views=False, rms=False, label=False)
    assert "distortion model k1k2 (read back as k1k2p1p2k3)" in differences(model, back)
    assert "4 per-view extrinsics" in differences(model, back)


def test_write_model_to_a_path_picks_the_variant_from_the_suffix(tmp_path: Path) -> None:
    model = make_model()
    write_model(model, "opencv", tmp_path / "m.xml")
    write_model(model, "matlab", tmp_path / "m.csv")
    assert (tmp_path / "m.xml").read_text().startswith("<?xml")
    assert (tmp_path / "m.csv").read_text().startswith("field,")
    assert_same(model, read_model(tmp_path / "m.xml"))
    assert_same(model, read_model(str(tmp_path / "m.csv")), rms=False, names=False)


# ---------------------------------------------------------------- real data and real tools

def _reference() -> dict:
    return json.loads((shared_path("datasets", "opencv-left") / "reference.json").read_text())


def test_reads_opencvs_published_left_intrinsics_in_metres() -> None:
    path = shared_path("datasets", "opencv-left", "left_intrinsics.yml")
    ref = _reference()["reference"]
    model = read_model(path, length_unit="m")
    assert detect_format(path.read_bytes()) == "opencv"
    assert (model.fx, model.fy, model.cx, model.cy) == (ref["fx"], ref["fy"], ref["cx"], ref["cy"])
    np.testing.assert_array_equal(model.dist, ref["dist_opencv_k1_k2_p1_p2_k3"])
    assert model.dist_model == "k1k2p1p2k3"  # flags 2 = CALIB_FIX_ASPECT_RATIO only: all five free
    assert model.image_size == (640, 480) and model.rms_px == ref["rms_reprojection_error_px"]
    images = sorted(ref["extrinsics_per_view"])
    assert len(model.views) == len(images) == 13
    for view, image in zip(model.views, images, strict=True):
        np.testing.assert_array_equal(view.rvec, ref["extrinsics_per_view"][image]["rvec"])
        np.testing.assert_allclose(view.tvec_mm, np.multiply(ref["extrinsics_per_view"][image]["tvec"], 1000.0),
                                   rtol=TOL)
        assert view.rms_px == pytest.approx(ref["per_view_rms_px"][image], rel=1e-7)  # stored as float32
    board = opencv.read_board(path.read_text(), length_unit="m")
    assert board is not None and (board.cols, board.rows) == (9, 6)
    assert board.square_mm == pytest.approx(25.0, rel=1e-7)


def test_the_default_length_unit_is_mm_and_is_not_guessed() -> None:
    """Without --length-unit the numbers stay as stored (0.4 'mm'): the caller must say metres."""
    path = shared_path("datasets", "opencv-left", "left_intrinsics.yml")
    model = read_model(path)
    assert model.views[0].tvec_mm[2] == pytest.approx(0.3997020694990727, rel=TOL)


def test_published_extrinsics_reproject_the_detected_corners() -> None:
    """The convention check on real images: rvec|tvec (m → mm) with a 25 mm board reproject the
    corners OpenCV finds in left01/left03 to about the published per-view RMS."""
    folder = shared_path("datasets", "opencv-left")
    model = read_model(folder / "left_intrinsics.yml", length_unit="m")
    obj = np.zeros((54, 3))
    obj[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 25.0  # board x along the 9 corners, mm
    for index, image in ((0, "left01.jpg"), (2, "left03.jpg")):
        gray = cv2.imread(str(folder / image), cv2.IMREAD_GRAYSCALE)
        found, corners = cv2.findChessboardCorners(gray, (9, 6))
        assert found, image
        corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 1e-4))
        view = model.views[index]
        projected, _ = cv2.projectPoints(obj, view.rvec, view.tvec_mm, model.K, model.dist)
        residual = projected.reshape(-1, 2) - corners.reshape(-1, 2)  # OpenCV 5 returns corners as (N, 2)
        rms = float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))
        assert abs(rms - view.rms_px) < 0.05, (image, rms, view.rms_px)  # measured here: 2e-4 px apart


def test_matlab_fields_follow_matlabs_projection_equation() -> None:
    """MATLAB's documented model, s·[x y 1] = [X Y Z 1]·[R; t]·IntrinsicMatrix with
    R = rotationVectorToMatrix(v) = Rodrigues(v)ᵀ and a (1, 1) pixel origin, applied to the fields
    Vantage writes, lands 1 px right and down of OpenCV's projection of the same model."""
    model = make_model("k1k2", skew=0.8)
    model.dist[:] = 0.0  # the equation is MATLAB's undistorted pinhole
    struct = matlab.to_struct(model, intrinsic_field="IntrinsicMatrix")
    rng = np.random.default_rng(3)
    points = np.column_stack([rng.uniform(0, 200, (20, 2)), np.zeros(20)])  # board plane, mm
    for i, view in enumerate(model.views):
        R_matlab = matrix_from_rvec(struct["RotationVectors"][i]).T
        rt = np.vstack([R_matlab, struct["TranslationVectors"][i]])
        homogeneous = np.column_stack([points, np.ones(len(points))]) @ rt @ np.array(struct["IntrinsicMatrix"])
        matlab_px = homogeneous[:, :2] / homogeneous[:, 2:]
        # Vantage's pinhole K·(R·X + t), by hand: cv2.projectPoints ignores the skew term of K.
        uvw = (model.K @ (matrix_from_rvec(view.rvec) @ points.T + view.tvec_mm[:, None])).T
        np.testing.assert_allclose(matlab_px, uvw[:, :2] / uvw[:, 2:] + 1.0, atol=1e-9)


def test_matlab_reprojection_errors_give_opencvs_rms() -> None:
    model = make_model(n_views=2)
    struct = matlab.to_struct(model)
    errors = np.random.default_rng(5).normal(0.0, 0.3, (54, 2, 2))  # M×2×P px
    struct["ReprojectionErrors"] = errors.tolist()
    back = matlab.from_struct(json.loads(json.dumps(struct)))
    assert back.rms_px == pytest.approx(np.sqrt(np.mean(np.sum(errors**2, axis=1))), rel=TOL)
    assert back.views[1].rms_px == pytest.approx(np.sqrt(np.mean(np.sum(errors[:, :, 1] ** 2, axis=1))), rel=TOL)


def test_matlab_single_view_as_jsonencode_writes_it() -> None:
    """jsonencode writes a 1×3 matrix as a flat list and the scalar flags as bare values."""
    text = json.dumps({
        "IntrinsicMatrix": [[900.0, 0, 0], [0, 910.0, 0], [641.0, 481.0, 1]], "RadialDistortion": [-0.1, 0.02],
        "TangentialDistortion": [0, 0], "ImageSize": [960, 1280], "RotationVectors": [0.1, -0.2, 0.3],
        "TranslationVectors": [10.0, 20.0, 500.0], "WorldUnits": "millimeters", "EstimateSkew": False,
        "NumRadialDistortionCoefficients": 2, "EstimateTangentialDistortion": False,
        "Version": {"Name": "Computer Vision Toolbox", "Version": "10.2"},
    })
    model = read_model(text.encode())
    assert (model.cx, model.cy, model.image_size, model.dist_model) == (640.0, 480.0, (1280, 960), "k1k2")
    np.testing.assert_array_equal(model.views[0].tvec_mm, [10.0, 20.0, 500.0])


@functools.cache
def _mrcal_probe() -> tuple[str | None, str]:
    """(/usr/bin/python3, "") when it imports mrcal, else (None, why not); probed once."""
    python = shutil.which("python3", path="/usr/bin")
    if python is None:
        return None, "/usr/bin/python3 is absent, so Debian's python3-mrcal cannot be used"
    probe = subprocess.run([python, "-c", "import mrcal"], capture_output=True, text=True, timeout=60)
    if probe.returncode != 0:
        return None, ("/usr/bin/python3 cannot import mrcal (apt-get install python3-mrcal): "
                      + (probe.stderr.strip().splitlines() or ["no message"])[-1])
    return python, ""


def _system_mrcal() -> str:
    python, why = _mrcal_probe()
    if python is None:
        pytest.skip(why)
    return python


def _run_mrcal(python: str, script: str) -> dict:
    out = subprocess.run([python, "-c", script], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.mark.parametrize("dist_model", ["k1k2p1p2", "k1k2p1p2k3", "rational"])
def test_mrcal_reads_what_vantage_wrote_and_projects_like_opencv(tmp_path: Path, dist_model: DistortionModel) -> None:
    python = _system_mrcal()
    model = make_model(dist_model)
    path = tmp_path / "vantage.cameramodel"
    write_model(model, "mrcal", path)
    p_cam = np.array([[0.0, 0.0, 1000.0], [-300.0, 200.0, 900.0], [250.0, -180.0, 700.0]])  # camera frame, mm
    got = _run_mrcal(python, f"""
import json, numpy as np, mrcal
m = mrcal.cameramodel({str(path)!r})
lensmodel, intrinsics = m.intrinsics()
px = mrcal.project(np.array({p_cam.tolist()!r}), lensmodel, intrinsics)
print(json.dumps({{"lensmodel": lensmodel, "intrinsics": intrinsics.tolist(),
                  "imagersize": [int(v) for v in m.imagersize()], "px": px.tolist()}}))
""")
    assert got["lensmodel"] == mrcal_lensmodel(model)
    np.testing.assert_array_equal(got["intrinsics"], [model.fx, model.fy, model.cx, model.cy,
                                                      *model.dist[: len(got["intrinsics"]) - 4]])
    assert got["imagersize"] == list(model.image_size)
    expected, _ = cv2.projectPoints(p_cam, np.zeros(3), np.zeros(3), model.K, model.dist)
    np.testing.assert_allclose(got["px"], expected.reshape(-1, 2), atol=1e-6)  # px


def mrcal_lensmodel(model: CameraModel) -> str:
    from vantage.core.formats import mrcal as mrcal_format

    return mrcal_format.lensmodel_for(model)


def test_vantage_reads_a_model_mrcal_wrote(tmp_path: Path) -> None:
    python = _system_mrcal()
    path = tmp_path / "mrcal.cameramodel"
    intrinsics = [1234.5678901234, 1230.987654321, 640.123456789, 479.87654321,
                  -0.123456789, 0.0456789, 0.00123, -0.000456, 0.0123, 0.01, -0.002, 0.0003]
    got = _run_mrcal(python, f"""
import json, numpy as np, mrcal
m = mrcal.cameramodel(intrinsics=('LENSMODEL_OPENCV8', np.array({intrinsics!r})), imagersize=(1280, 960),
                      extrinsics_rt_fromref=np.array([0.1, -0.2, 0.05, 100.0, 20.0, -5.0]))
m.write({str(path)!r})
again = mrcal.cameramodel({str(path)!r})
print(json.dumps({{"intrinsics": again.intrinsics()[1].tolist()}}))
""")
    model = read_model(path)
    assert model.dist_model == "rational" and model.image_size == (1280, 960)
    np.testing.assert_array_equal([model.fx, model.fy, model.cx, model.cy, *model.dist], got["intrinsics"])
    np.testing.assert_allclose(got["intrinsics"], intrinsics, rtol=1e-8)  # mrcal writes ~10 digits


# ---------------------------------------------------------------- errors name the field

def _opencv_text(**replace: str | None) -> str:
    fields = {
        "image_width": "640", "image_height": "480",
        "camera_matrix": _matrix(3, 3, [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]),
        "distortion_coefficients": _matrix(5, 1, [0.1, 0.01, 0.0, 0.0, 0.0]),
    }
    for key, value in replace.items():
        if value is None:
            fields.pop(key)
        else:
            fields[key] = value
    return "%YAML:1.0\n---\n" + "".join(f"{k}: {v}\n" for k, v in fields.items())


def _matrix(rows: int, cols: int, values: list[float]) -> str:
    return f"!!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: {values}"


@pytest.mark.parametrize("replace, message", [
    ({"camera_matrix": None}, "'camera_matrix' is missing"),
    ({"image_width": None}, "'image_width' is missing"),
    ({"distortion_coefficients": None}, "'distortion_coefficients' is missing"),
    ({"distortion_coefficients": _matrix(14, 1, [0.0] * 14)}, "'distortion_coefficients' has 14 coefficients"),
    ({"flags": str(cv2.CALIB_THIN_PRISM_MODEL)}, "CALIB_THIN_PRISM_MODEL"),
    ({"camera_matrix": _matrix(3, 4, [0.0] * 12)}, "'camera_matrix' must be 3×3"),
    ({"extrinsic_parameters": _matrix(2, 5, [0.0] * 10)}, "'extrinsic_parameters' must be nframes×6"),
    ({"nframes": "3", "extrinsic_parameters": _matrix(2, 6, [0.1] * 12)}, "'nframes' is 3"),
    ({"extrinsic_parameters": _matrix(2, 6, [0.1] * 12),
      "per_view_reprojection_errors": _matrix(3, 1, [0.1] * 3)}, "'per_view_reprojection_errors' has 3"),
])
def test_opencv_errors_name_the_field(replace: dict, message: str) -> None:
    assert read_model(_opencv_text().encode(), "opencv").fx == 500.0  # the base file is fine
    with pytest.raises(InvalidInputError, match=message):
        read_model(_opencv_text(**replace).encode(), "opencv")


def test_opencv_unparseable_file_is_an_error() -> None:
    with pytest.raises(InvalidInputError, match="cv2.FileStorage"):
        read_model(b"%YAML:1.0\n---\ncamera_matrix: [ 1, 2", "opencv")


def _matlab_struct() -> dict:
    return json.loads(write_model(make_model("k1k2p1p2"), "matlab"))


@pytest.mark.parametrize("change, message", [
    (lambda s: s.pop("ImageSize"), "'ImageSize' is missing"),
    (lambda s: s.pop("K"), "'K' \\(or 'IntrinsicMatrix'"),
    (lambda s: s.pop("TangentialDistortion"), "'TangentialDistortion' is missing"),
    (lambda s: s.update(RadialDistortion=[0.1, 0.2, 0.3, 0.4]), "'RadialDistortion' has 4 values, expected 2 or 3"),
    (lambda s: s.pop("TranslationVectors"), "'TranslationVectors' is missing"),
    (lambda s: s.update(WorldUnits="furlongs"), "'WorldUnits' is 'furlongs'"),
    (lambda s: s.update(IntrinsicMatrix=[[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1]]), "'K' and 'IntrinsicMatrix' disagree"),
    (lambda s: s.update(K=[[900.0, 0, 600], [0, 900.0, 400], [0, 1, 1]]), "'K' is not an intrinsic matrix"),
    (lambda s: s.update(RotationVectors=s["RotationVectors"][:2]), "'RotationVectors' has 2 rows"),
    (lambda s: s.update(ReprojectionErrors=[[[0.1] * 3] * 2] * 5), "'ReprojectionErrors' has shape"),
])
def test_matlab_errors_name_the_field(change, message: str) -> None:
    struct = _matlab_struct()
    matlab.from_struct(struct)  # the base struct is fine
    change(struct)
    with pytest.raises(InvalidInputError, match=message):
        matlab.from_struct(struct)


def test_matlab_world_units_and_a_different_length_unit_conflict() -> None:
    text = write_model(make_model(), "matlab", length_unit="mm")
    with pytest.raises(InvalidInputError, match="'WorldUnits' says 'mm' but the length unit given is 'm'"):
        read_model(text.encode(), "matlab", length_unit="m")


def test_matlab_cannot_carry_the_rational_model() -> None:
    with pytest.raises(InvalidInputError, match="k4=.*k5=.*k6="):
        write_model(make_model("rational"), "matlab")


_ROS = """image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.1, -0.2, 0.001, 0.002, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [500.0, 0, 320.0, 0, 0, 500.0, 240.0, 0, 0, 0, 1, 0]
"""


@pytest.mark.parametrize("old, new, message", [
    ("distortion_model: plumb_bob", "distortion_model: equidistant", "'distortion_model' is 'equidistant'"),
    ("image_width: 640\n", "", "'image_width' is missing"),
    ("  cols: 5\n  data: [0.1, -0.2, 0.001, 0.002, 0.0]", "  cols: 4\n  data: [0.1, -0.2, 0.001, 0.002]",
     "'distortion_coefficients' is 1×4, expected 1×5"),
    ("  data: [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]", "  data: [500.0, 0.0, 320.0]",
     "'camera_matrix.data' has 3 values, expected 9"),
    ("camera_matrix:\n", "camera_matrix: !!opencv-matrix\n", "constructor for the tag"),
])
def test_ros_errors_name_the_field(old: str, new: str, message: str) -> None:
    assert read_model(_ROS.encode()).dist[1] == -0.2  # detected as ROS, and the base file is fine
    assert old in _ROS
    with pytest.raises(InvalidInputError, match=message):
        read_model(_ROS.replace(old, new).encode(), "ros")


# Kalibr's camchain for EuRoC's cam0 (Kalibr wiki layout), with a second camera.
_KALIBR = """cam0:
  T_cam_imu:
  - [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975]
  - [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768]
  - [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949]
  - [0.0, 0.0, 0.0, 1.0]
  cam_overlaps: [1]
  camera_model: pinhole
  distortion_coeffs: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
  distortion_model: radtan
  intrinsics: [458.654, 457.296, 367.215, 248.375]
  resolution: [752, 480]
  rostopic: /cam0/image_raw
cam1:
  camera_model: pinhole
  distortion_coeffs: [-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05]
  distortion_model: radtan
  intrinsics: [457.587, 456.134, 379.999, 255.238]
  resolution: [752, 480]
"""


def test_kalibr_reads_the_camera_named_and_needs_a_name_for_several() -> None:
    cam1 = read_model(_KALIBR.encode(), camera="cam1")
    assert (cam1.fx, cam1.cy, cam1.image_size) == (457.587, 255.238, (752, 480))
    np.testing.assert_array_equal(cam1.dist[:4], [-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05])
    with pytest.raises(InvalidInputError, match=r"holds cameras \['cam0', 'cam1'\]"):
        read_model(_KALIBR.encode(), "kalibr")
    with pytest.raises(InvalidInputError, match="camera 'cam7' is not in the file"):
        read_model(_KALIBR.encode(), "kalibr", camera="cam7")


@pytest.mark.parametrize("old, new, message", [
    ("distortion_model: radtan\n  intrinsics: [458", "distortion_model: equidistant\n  intrinsics: [458",
     "cam0: field 'distortion_model' is 'equidistant'"),
    ("camera_model: pinhole\n  distortion_coeffs: [-0.28340811",
     "camera_model: omni\n  distortion_coeffs: [-0.28340811", "cam0: field 'camera_model' is 'omni'"),
    ("  intrinsics: [458.654, 457.296, 367.215, 248.375]\n", "", "cam0: required field 'intrinsics' is missing"),
    ("resolution: [752, 480]\n  rostopic", "resolution: [752]\n  rostopic", "'resolution' has 1 values, expected 2"),
    ("-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05", "-0.28, 0.07, 0.0001", "'distortion_coeffs' has 3 values"),
])
def test_kalibr_errors_name_the_field(old: str, new: str, message: str) -> None:
    assert old in _KALIBR
    with pytest.raises(InvalidInputError, match=message):
        read_model(_KALIBR.replace(old, new).encode(), "kalibr", camera="cam0")


@pytest.mark.parametrize("model, message", [
    (make_model("k1k2p1p2k3"), "Kalibr radtan cannot carry distortion coefficient\\(s\\) k3="),
    (make_model("k1k2p1p2", skew=0.3), "Kalibr pinhole has no skew"),
])
def test_kalibr_writer_refuses_what_it_cannot_carry(model: CameraModel, message: str) -> None:
    with pytest.raises(InvalidInputError, match=message):
        kalibr.write(model)


_MRCAL = """# generated with mrcal-calibrate-cameras
{
    'lensmodel':  'LENSMODEL_OPENCV4',

    # intrinsics are fx,fy,cx,cy,distortion0,distortion1,....
    'intrinsics': [ 1761.2, 1761.3, 1965.7, 1087.4, -0.01, 0.02, 0.001, -0.002,],

    # extrinsics are rt_fromref
    'extrinsics': [ 0, 0, 0, 0, 0, 0,],

    'imagersize': [ 4000, 2200,],
}
"""


@pytest.mark.parametrize("old, new, message", [
    ("'LENSMODEL_OPENCV4'", "'LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=16_Ny=12_fov_x_deg=100'",
     "'lensmodel' is 'LENSMODEL_SPLINED"),
    ("'LENSMODEL_OPENCV4'", "'LENSMODEL_OPENCV12'", "'lensmodel' is 'LENSMODEL_OPENCV12'"),
    ("    'imagersize': [ 4000, 2200,],\n", "", "'imagersize' is missing"),
    (" -0.002,]", "]", "'intrinsics' has 7 values, expected 8"),
    ("'extrinsics': [ 0, 0, 0, 0, 0, 0,]", "'extrinsics': [ 0, 0, 0]", "'extrinsics' has 3 values"),
    ("'imagersize': [ 4000, 2200,]", "'imagersize': __import__('os').getcwd()", "not a Python-literal dict"),
])
def test_mrcal_errors_name_the_field(old: str, new: str, message: str) -> None:
    assert read_model(_MRCAL.encode()).image_size == (4000, 2200)
    assert old in _MRCAL
    with pytest.raises(InvalidInputError, match=message):
        read_model(_MRCAL.replace(old, new).encode(), "mrcal")


def test_mrcal_writer_refuses_skew() -> None:
    with pytest.raises(InvalidInputError, match="mrcal LENSMODEL_OPENCV\\* has no skew"):
        write_model(make_model(skew=0.1), "mrcal")


def test_a_ros_file_with_a_yaml_directive_is_still_ros() -> None:
    assert detect_format(("%YAML:1.0\n" + _ROS).encode()) == "ros"
    assert read_model(("%YAML:1.0\n" + _ROS).encode()).fx == 500.0


def test_undetectable_content_names_the_file() -> None:
    with pytest.raises(InvalidInputError, match="notes.txt: could not tell its camera-model format"):
        detect_format(b"just some notes\n", "notes.txt")


def test_differences_can_fail() -> None:
    model = make_model()
    other = make_model()
    other.cx += 1e-6
    other.views[2].tvec_mm = other.views[2].tvec_mm + 1e-6
    assert differences(model, other) == [f"cx {model.cx!r} (read back as {other.cx!r})", "per-view extrinsics values"]


# ---------------------------------------------------------------- YAML through PyYAML

@pytest.mark.parametrize("text, message", [
    ("a: [1, 2\nb: 3\n", "line"),
    ("a: 1\na: 2\n", "key 'a' appears twice"),
    ("a:\n\tb: 1\n", "line 2"),
    ("a: 1\n  b: 2\n", "line 2"),
    ("a: 1\n---\nb: 2\n", "not valid YAML"),
])
def test_yaml_errors_name_the_line(text: str, message: str) -> None:
    with pytest.raises(InvalidInputError, match=message):
        _yaml.loads(text)


def test_yaml_round_trips_and_writes_floats_as_numbers() -> None:
    data = {"x": [1e-05, -2.5e20, 0.1, 3], "name": "true", "nested": {"k": "a: b", "rows": [[1.0, 2.0]]}}
    text = _yaml.dumps(data)
    assert "1.0e-05" in text and "-2.5e+20" in text
    assert _yaml.loads(text) == data
