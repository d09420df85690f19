"""Image synthesis: the true distorted projection of a board texture, blur, illumination and sensor noise.

For every output pixel, on a `supersample`² grid of sub-pixel positions: undistort the pixel to its
normalised camera ray (OpenCV's iterative undistortion at pixel centres, interpolated between
them to ~1e-5 px), map the ray to board
coordinates through the inverse plane homography, and sample the board texture bilinearly (its
texels align with the square edges, so a step is symmetric about the true edge). The sub-samples
are box-averaged (cv2.INTER_AREA), which is the anti-aliasing. Only the board's bounding box is
rendered this way; the rest of the frame is background. Then illumination (r² vignetting and a
linear gradient), Gaussian defocus, shot noise (Gaussian with variance gain·signal, the large-count
limit of Poisson) and read noise, rounding and clipping to uint8.

Pixel coordinates are OpenCV's: the centre of the top-left pixel is (0, 0).
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.camera_model import CameraModel
from vantage.core.simulate.geometry import Mat4, board_outline_board, project
from vantage.core.simulate.scenario import BoardSpec, RenderSpec
from vantage.core.targets import DICTIONARIES, Charuco

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12)


def board_texture(spec: BoardSpec, texels_per_mm: float) -> tuple[NDArray[np.float32], float]:
    """(texture (h, w) float32 reflectance, origin_mm): the board with its white border.

    Texel (i, j) covers board x ∈ [origin + j/ρ, origin + (j+1)/ρ) mm, likewise y with i; the origin
    is the board's top-left edge, (−square − margin) in both axes. The top-left outer square is dark.
    """
    if spec.target == "charuco":
        return _charuco_texture(spec.cols, spec.rows, spec.square_mm, spec.margin_mm, spec.black, spec.white,
                                texels_per_mm, spec.marker_mm, spec.dictionary, spec.legacy_pattern)
    return _texture(spec.cols, spec.rows, spec.square_mm, spec.margin_mm, spec.black, spec.white, texels_per_mm)


@functools.lru_cache(maxsize=4)
def _charuco_texture(cols: int, rows: int, s: float, m: float, black: float, white: float, rho: float,
                     marker_mm: float, dictionary: str, legacy: bool) -> tuple[NDArray[np.float32], float]:
    """The ChArUco board as OpenCV's `CharucoBoard` lays it out: its marker squares white with the marker
    drawn in (`generateImageMarker`, nearest texels), the other squares dark; texels as `_texture`."""
    board = Charuco(cols=cols, rows=rows, square_mm=s, marker_mm=marker_mm, dictionary=dictionary,
                    legacy_pattern=legacy)
    cv_board = board.cv_board()
    tex, origin = _texture(cols, rows, s, m, black, white, rho)
    x = origin + (np.arange(tex.shape[1]) + 0.5) / rho
    y = origin + (np.arange(tex.shape[0]) + 0.5) / rho
    ix = np.floor((x + s) / s).astype(int)  # square index 0..cols along x; −1 or cols+1 in the border
    iy = np.floor((y + s) / s).astype(int)
    marker_square = np.zeros((rows + 1, cols + 1), dtype=bool)
    objs = [np.asarray(c)[:, :2] - s for c in cv_board.getObjPoints()]  # OpenCV's origin: the outer corner
    for c in objs:
        sq = np.floor((c.mean(axis=0) + s) / s).astype(int)
        marker_square[sq[1], sq[0]] = True
    in_x, in_y = (ix >= 0) & (ix <= cols), (iy >= 0) & (iy <= rows)
    inside = in_y[:, None] & in_x[None, :]
    dark = inside & ~marker_square[np.clip(iy, 0, rows)[:, None], np.clip(ix, 0, cols)[None, :]]
    tex = np.where(dark, black, white).astype(np.float32)
    d = cv2.aruco.getPredefinedDictionary(DICTIONARIES[dictionary])
    side = int(round(marker_mm * rho))
    for c, marker_id in zip(objs, np.asarray(cv_board.getIds()).ravel(), strict=True):
        img = cv2.aruco.generateImageMarker(d, int(marker_id), side, borderBits=1)
        j0 = int(round((c[0, 0] - origin) * rho))
        i0 = int(round((c[0, 1] - origin) * rho))
        tex[i0:i0 + side, j0:j0 + side] = np.where(img > 127, white, black).astype(np.float32)
    return tex, origin


@functools.lru_cache(maxsize=4)
def _texture(cols: int, rows: int, s: float, m: float, black: float, white: float,
             rho: float) -> tuple[NDArray[np.float32], float]:
    origin = -s - m
    n_x = int(math.ceil(((cols + 1) * s + 2 * m) * rho))
    n_y = int(math.ceil(((rows + 1) * s + 2 * m) * rho))
    x = origin + (np.arange(n_x) + 0.5) / rho
    y = origin + (np.arange(n_y) + 0.5) / rho
    ix = np.floor((x + s) / s).astype(int)  # square index 0..cols along x; −1 or cols+1 in the border
    iy = np.floor((y + s) / s).astype(int)
    in_x = (ix >= 0) & (ix <= cols)
    in_y = (iy >= 0) & (iy <= rows)
    dark = ((ix[None, :] + iy[:, None]) % 2 == 0) & in_x[None, :] & in_y[:, None]
    tex = np.where(dark, black, white).astype(np.float32)
    return tex, origin


@functools.lru_cache(maxsize=8)
def _illumination(width: int, height: int, cx: float, cy: float, vignetting: float,
                  gx: float, gy: float) -> NDArray[np.float32]:
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    r2_max = max((cx - a) ** 2 + (cy - b) ** 2 for a in (0, width - 1) for b in (0, height - 1))
    r2 = ((u - cx) ** 2 + (v - cy) ** 2) / r2_max
    linear = 1.0 + gx * (u / (width - 1) - 0.5) + gy * (v / (height - 1) - 0.5)
    return ((1.0 - vignetting * r2) * linear).astype(np.float32)


def illumination(model: CameraModel, spec: RenderSpec) -> NDArray[np.float32]:
    """(h, w) relative illumination: 1 − v·r² (r = 1 at the farthest corner) times a linear gradient."""
    w, h = model.image_size
    return _illumination(w, h, model.cx, model.cy, spec.vignetting, spec.gradient[0], spec.gradient[1])


def _ray_map(model: CameraModel) -> NDArray[np.float32]:
    """(h+2, w+2, 2) normalised undistorted ray (x/z, y/z) of every pixel centre, for u, v from −1 to w, h.

    Exact at pixel centres (iterative undistortion); sub-pixel rays interpolate it bilinearly, which
    is good to ~1e-5 px since the distortion is smooth on a 1 px scale.
    """
    key = (model.fx, model.fy, model.cx, model.cy, model.skew, *model.dist.tolist(), *model.image_size)
    cached = _RAY_MAPS.get(key)
    if cached is None:
        w, h = model.image_size
        uu, vv = np.meshgrid(np.arange(-1, w + 1, dtype=np.float64), np.arange(-1, h + 1, dtype=np.float64))
        pix = np.stack([uu, vv], axis=-1).reshape(-1, 1, 2)
        rays = cv2.undistortPoints(pix, model.K, model.dist, criteria=_UNDISTORT_CRITERIA)
        cached = rays.reshape(h + 2, w + 2, 2).astype(np.float32)
        _RAY_MAPS.clear()  # one camera per scene; keep memory bounded
        _RAY_MAPS[key] = cached
    return cached


_RAY_MAPS: dict[tuple[float | int, ...], NDArray[np.float32]] = {}


def _roi(model: CameraModel, cam_from_board: Mat4, board: BoardSpec, pad: int) -> tuple[int, int, int, int] | None:
    uv = project(model, cam_from_board, board_outline_board(board, per_edge=32))
    w, h = model.image_size
    x0 = max(0, int(math.floor(uv[:, 0].min())) - pad)
    y0 = max(0, int(math.floor(uv[:, 1].min())) - pad)
    x1 = min(w, int(math.ceil(uv[:, 0].max())) + pad + 1)
    y1 = min(h, int(math.ceil(uv[:, 1].max())) + pad + 1)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def render_reflectance(model: CameraModel, cam_from_board: Mat4, board: BoardSpec,
                       spec: RenderSpec) -> NDArray[np.float32]:
    """(h, w) float32 scene reflectance seen by each pixel (anti-aliased, before blur and illumination).

    `cam_from_board` is the 4×4 board pose (mm); the board must be in front of the camera.
    """
    w, h = model.image_size
    out = np.full((h, w), spec.background, dtype=np.float32)
    pad = int(math.ceil(3 * spec.blur_sigma_px)) + 3
    roi = _roi(model, cam_from_board, board, pad)
    if roi is None:
        return out
    x0, y0, x1, y1 = roi
    s = spec.supersample
    sub = (np.arange(s) + 0.5) / s - 0.5
    us = (np.arange(x0, x1)[:, None] + sub[None, :]).ravel()
    vs = (np.arange(y0, y1)[:, None] + sub[None, :]).ravel()
    uu, vv = np.meshgrid(us.astype(np.float32) + 1, vs.astype(np.float32) + 1)
    rays = cv2.remap(_ray_map(model), uu, vv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(-1, 1, 2)
    tex, origin = board_texture(board, spec.texels_per_mm)
    rho = spec.texels_per_mm
    # normalised ray ~ [r1 r2 t]·(X, Y, 1); texel = ρ·(X − origin) − 0.5
    H = np.column_stack([cam_from_board[:3, 0], cam_from_board[:3, 1], cam_from_board[:3, 3]])
    texel_from_board = np.array([[rho, 0.0, -rho * origin - 0.5], [0.0, rho, -rho * origin - 0.5], [0.0, 0.0, 1.0]])
    texel_from_ray = texel_from_board @ np.linalg.inv(H)
    maps = cv2.perspectiveTransform(rays, texel_from_ray).astype(np.float32).reshape(len(vs), len(us), 2)
    hi = cv2.remap(tex, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                   borderValue=float(spec.background))
    out[y0:y1, x0:x1] = cv2.resize(hi, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    return out


def expose(reflectance: NDArray[np.float32], model: CameraModel, spec: RenderSpec) -> NDArray[np.float32]:
    """(h, w) float32 noise-free signal, DN: exposure · illumination · reflectance, defocused."""
    signal = reflectance * illumination(model, spec) * np.float32(spec.exposure_dn)
    if spec.blur_sigma_px > 0:
        signal = cv2.GaussianBlur(signal, (0, 0), spec.blur_sigma_px,
                                  borderType=cv2.BORDER_REPLICATE).astype(np.float32, copy=False)
    return signal


def add_noise(signal: NDArray[np.float32], spec: RenderSpec, rng: np.random.Generator) -> NDArray[np.uint8]:
    """8-bit image from a noise-free signal (DN): shot noise var = gain·signal, read noise σ, round, clip."""
    sigma = np.sqrt(np.float32(spec.gain_dn_per_e) * np.maximum(signal, 0) + np.float32(spec.read_noise_dn) ** 2)
    noisy = signal + sigma * rng.standard_normal(signal.shape, dtype=np.float32)
    image: NDArray[np.uint8] = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return image


def noise_sigma_dn(signal_dn: float, spec: RenderSpec) -> float:
    """Per-pixel noise σ, DN, at a signal level (before rounding)."""
    return math.sqrt(spec.gain_dn_per_e * max(signal_dn, 0.0) + spec.read_noise_dn ** 2)


def render_image(model: CameraModel, cam_from_board: Mat4, board: BoardSpec, spec: RenderSpec,
                 rng: np.random.Generator) -> NDArray[np.uint8]:
    """One 8-bit grey camera image (h, w) of the board at `cam_from_board` (4×4, mm), noise from `rng`."""
    return add_noise(expose(render_reflectance(model, cam_from_board, board, spec), model, spec), spec, rng)
