"""Accuracy of AprilGrid detectors against rendered truth: the `aprilgrid` package (PyPI, pure Python) and
OpenCV's own AprilTag reader, on Kalibr's grid rendered by Vantage's image model (distortion, blur, noise).

Run with the package on the path (it is not a dependency): ``PYTHONPATH=DIR python -m bench.aprilgrid_eval``
where DIR holds ``pip install --target DIR --no-deps aprilgrid``. Prints, per detector, the tags read, the
tag-corner RMS error against the truth (px) and the time per image. Frames as everywhere: pixels OpenCV's,
the grid's points in Kalibr's target frame (mm; `vantage.core.targets.AprilGrid`).
"""

from __future__ import annotations

import sys
import time
import xml.etree.ElementTree as ET

import cv2
import numpy as np

from vantage.core.simulate import build_scene, render, scenario_from_dict
from vantage.core.simulate.geometry import project
from vantage.core.targets import AprilGrid
from vantage.core.targets.svg import target_svg

NS = "{http://www.w3.org/2000/svg}"


def texture(grid: AprilGrid, rho: float, origin_mm: float, size: tuple[int, int]) -> np.ndarray:
    """(h, w) float32 reflectance of the grid's SVG pattern, texel (i, j) at origin + (j, i)/ρ mm."""
    root = ET.fromstring(target_svg(grid))
    group = root.find(f"{NS}g[@id='pattern']")
    assert group is not None
    tex = np.full((size[1], size[0]), 0.85, np.float32)
    for el in group:
        x, y, w, h = (float(el.get(a, "0")) for a in ("x", "y", "width", "height"))
        j0, i0 = int(round((x - origin_mm) * rho)), int(round((y - origin_mm) * rho))
        tex[i0:int(round((y + h - origin_mm) * rho)), j0:int(round((x + w - origin_mm) * rho))] = 0.06
    return tex


def main(n_views: int = 8) -> None:
    grid = AprilGrid.of(4, 4, 35.0, 0.3)  # 35 mm tags: 4·35 + 3·10.5 = 171.5 mm, about the default chessboard
    margin, square = 12.0, 25.0
    # the simulator's board spec only sets the rendered area (its outline) and the pose geometry
    cols = int(np.ceil(grid.width_mm / square))
    sc = scenario_from_dict({"board": {"cols": cols, "rows": cols, "square_mm": square, "margin_mm": margin},
                             "rail": {"locations": 1}, "path": {"stops": n_views, "kind": "pickplace"},
                             "camera": {"dist": [-0.1, 0.05, 0, 0, 0]}})
    scene = build_scene(sc, 3)
    rho = sc.render.texels_per_mm
    origin = -square - margin
    n = int(np.ceil(((cols + 1) * square + 2 * margin) * rho))
    tex = texture(grid, rho, origin, (n, n))
    render._texture.cache_clear()
    real = render.board_texture
    render.board_texture = lambda spec, r: (tex, origin)  # type: ignore[assignment]
    # Kalibr's frame has y up: page y = H − y_kalibr
    pts = grid.object_points()
    page = np.column_stack([pts[:, 0], grid.height_mm - pts[:, 1], np.zeros(len(pts))])
    try:
        import aprilgrid  # noqa: PLC0415  (optional, on PYTHONPATH only for this evaluation)
    except ImportError:
        aprilgrid = None
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.markerBorderBits = 2
    cv_det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36H11), params)
    names = ("aprilgrid", "opencv", "opencv+subpix")
    stats: dict[str, list[float]] = {n: [] for n in names}
    tags: dict[str, int] = dict.fromkeys(names, 0)
    secs: dict[str, float] = dict.fromkeys(names, 0.0)
    raw_params = cv2.aruco.DetectorParameters()
    raw_params.markerBorderBits = 2
    raw_det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36H11), raw_params)
    for v in scene.views[0]:
        img = render.render_image(scene.model, v.cam_from_board, sc.board, sc.render, np.random.default_rng(v.i))
        truth = project(scene.model, v.cam_from_board, page)
        outs: dict[str, list[tuple[int, np.ndarray]]] = {}
        if aprilgrid is not None:
            t0 = time.perf_counter()
            dets = aprilgrid.Detector("t36h11").detect(img)
            secs["aprilgrid"] += time.perf_counter() - t0
            outs["aprilgrid"] = [(d.tag_id, np.asarray(d.corners).reshape(4, 2)) for d in dets]
        t0 = time.perf_counter()
        corners, ids, _ = cv_det.detectMarkers(img)
        secs["opencv"] += time.perf_counter() - t0
        outs["opencv"] = [] if ids is None else [(int(i), c.reshape(4, 2))
                                                 for c, i in zip(corners, ids.ravel(), strict=True)]
        # OpenCV's quads, each tag corner then refined as the X-junction it is with the gap square beside it
        t0 = time.perf_counter()
        corners, ids, _ = raw_det.detectMarkers(img)
        refined = []
        for c, i in zip(corners, [] if ids is None else ids.ravel(), strict=True):
            q = c.reshape(4, 2)
            gap_px = grid.spacing * float(np.linalg.norm(q - np.roll(q, 1, axis=0), axis=1).mean())
            hw = int(max(2, np.floor(0.7 * gap_px)))
            crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 40, 1e-3)
            refined.append((int(i), cv2.cornerSubPix(img, q.reshape(-1, 1, 2).astype(np.float32), (hw, hw), (-1, -1),
                                                     crit).reshape(4, 2)))
        secs["opencv+subpix"] += time.perf_counter() - t0
        outs["opencv+subpix"] = refined
        for name, found in outs.items():
            for tag_id, quad in found:
                if not 0 <= tag_id < grid.tag_cols * grid.tag_rows:
                    continue
                r, c = divmod(tag_id, grid.tag_cols)
                idx = [(2 * r + dr) * grid.cols + 2 * c + dc for dr in (0, 1) for dc in (0, 1)]
                d = np.linalg.norm(quad[:, None] - truth[idx][None], axis=2).min(axis=1)
                stats[name].extend(d.tolist())
                tags[name] += 1
    render.board_texture = real  # type: ignore[assignment]
    total = len(scene.views[0]) * grid.tag_cols * grid.tag_rows
    for name in stats:
        e = np.asarray(stats[name])
        if not len(e):
            print(f"{name}: not run")
            continue
        print(f"{name}: {tags[name]}/{total} tags, corner RMS {np.sqrt(np.mean(e ** 2)):.3f} px, "
              f"median {np.median(e):.3f} px, max {e.max():.2f} px, {1000 * secs[name] / len(scene.views[0]):.0f} "
              "ms/image")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 8)
