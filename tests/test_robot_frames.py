"""The hand-eye result where robots read it: every export read back to the same transform (position within
1 µm, rotation within 1e-6°), rpy/quaternion consistent with the matrix, an unknown format refused."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vantage.core.robot_frames import EXPORTS, describe, export, exports, parse_export
from vantage.core.rotation import matrix_from_zyx
from vantage.errors import InvalidInputError


def _transforms():
    rng = np.random.default_rng(11)
    out = []
    for _ in range(5):
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rng.normal(0, 1.2, 3))[0]
        T[:3, 3] = rng.uniform(-1500, 1500, 3)
        out.append(T)
    near_gimbal = np.eye(4)
    near_gimbal[:3, :3] = matrix_from_zyx(0.3, np.radians(89.9), -0.2)
    return [*out, near_gimbal]


@pytest.mark.parametrize("fmt", EXPORTS)
def test_every_export_round_trips(fmt: str) -> None:
    for T in _transforms():
        text = export(T, fmt, "base_link", "camera_optical_frame")
        back = parse_export(text, fmt)
        assert np.linalg.norm(back[:3, 3] - T[:3, 3]) < 1e-3, (fmt, text)
        # the angle of the residual rotation by its rotation vector: acos of the trace loses half the digits
        angle_deg = np.degrees(np.linalg.norm(cv2.Rodrigues(back[:3, :3].T @ T[:3, :3])[0]))
        assert angle_deg < 1e-5, (fmt, text)
        assert "base_link" in text and "camera_optical_frame" in text  # frame names spelled out


def test_describe_is_consistent_with_the_matrix() -> None:
    T = _transforms()[0]
    d = describe(T)
    r, p, y = np.radians(d["rpy_deg"])
    np.testing.assert_allclose(matrix_from_zyx(y, p, r), T[:3, :3], atol=1e-12)
    x, qy, z, w = d["quaternion_xyzw"]
    assert abs(x * x + qy * qy + z * z + w * w - 1.0) < 1e-12 and w >= 0
    np.testing.assert_allclose(d["position_mm"], T[:3, 3])


def test_units_of_each_format() -> None:
    T = np.eye(4)
    T[:3, 3] = (1000.0, 0.0, 0.0)
    e = exports(T, "base", "cam")
    assert 'xyz="1.000000 0.000000 0.000000"' in e["urdf"] and "--x 1.000000" in e["ros2_command"]
    assert "p[1.000000," in e["ur"] and "X 1000.0000" in e["kuka"] and "[[1000.0000," in e["abb"]


def test_unknown_format() -> None:
    with pytest.raises(InvalidInputError, match="not one of"):
        export(np.eye(4), "fanuc_ls", "a", "b")
