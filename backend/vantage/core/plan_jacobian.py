"""The planner's projection of camera-frame points and its jacobians, batched (numpy arrays of any leading shape).

Frames and units as `vantage.core.planner`: mm, OpenCV camera frame, px. A pose perturbation is (ω, δt) in the
camera frame, X_cam' = X_cam + ω × (R·X_board) + δt. The projection is `cv2.projectPoints`' pinhole with
distortion k1 k2 p1 p2 k3 [k4 k5 k6] (rational) and the skew γ = K[0, 1] of a skewed model, u = fx·x'' + γ·y'' + cx
(`vantage.core.projection`'s model; OpenCV's leaves γ out); `tests/test_planner.py` checks it and its jacobians
against OpenCV, `tests/test_skew_poses.py` against `vantage.core.projection` with γ. The planner frees no γ: a
skewed model's γ is held at its value. `row_products` and `assemble_normal`: where the survey writes each image
row's JᵀJ over its own columns (`row_split_layout`), and their sum in the columns' order, gathered at once.
`Pinhole` and `write_jacobian` are the numpy references of the compiled survey kernel (`vantage.core.native.
survey_rows`), which `plan_propagation.survey` runs where it is built: the same bits.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

from vantage.core.camera_model import DIST_FREE, CameraModel

F64 = NDArray[np.float64]


def distortion(model: CameraModel) -> tuple[F64, bool]:
    """(k1 k2 p1 p2 k3 k4 k5 k6) of `model` padded with zeros, and whether its model is rational."""
    d = np.zeros(8)
    d[: len(model.dist)] = model.dist
    return d, bool(d[5] or d[6] or d[7]) or len(model.dist) > 5


class Pinhole:
    """`cv2.projectPoints`' pinhole with distortion of camera-frame points given by component arrays X0, X1, X2
    (each (...,) mm, depth positive), with the intermediates its jacobians reuse (normalised x, y; r², the
    radial factor and its derivative in r²); `u`, `v` the pixels."""

    def __init__(self, model: CameraModel, X0: F64, X1: F64, X2: F64) -> None:
        (k1, k2, p1, p2, k3, k4, k5, k6), rational = distortion(model)
        self.model, self.p1, self.p2 = model, p1, p2
        self.inv_z = inv_z = 1.0 / X2
        self.x = x = X0 * inv_z
        self.y = y = X1 * inv_z
        self.xx, self.yy = xx, yy = x * x, y * y
        self.xy = x * y
        self._twice_xy: F64 | None = None
        self.r2 = r2 = xx + yy
        a = 1 + r2 * (k1 + r2 * (k2 + r2 * k3)) if k3 else 1 + r2 * (k1 + r2 * k2)  # (k2 + 0 is k2)
        self._radial_k = k1, k2, k3
        self._dradial: F64 | None = None                                # the radial derivative: when first used
        if rational:
            b = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
            self.radial = a / b
            self._dradial = (self._da() * b - a * (k4 + r2 * (2 * k5 + 3 * k6 * r2))) / (b * b)
            self.b: F64 | None = b
        else:
            self.b, self.radial = None, a
        radial = self.radial
        self.xd, self.yd = x * radial, y * radial
        #: r² + 2x², r² + 2y² (the tangential terms, kept for their jacobian columns; None without them)
        self.r2_2xx: F64 | None = None
        self.r2_2yy: F64 | None = None
        if p1 or p2:  # (adding ±0 changes no value); p·(2xy) is (2p)·xy to the bit (×2 is exact)
            two_xy = self.twice_xy()
            self.r2_2xx, self.r2_2yy = r2 + 2 * xx, r2 + 2 * yy
            self.xd += p1 * two_xy
            self.xd += p2 * self.r2_2xx
            self.yd += p1 * self.r2_2yy
            self.yd += p2 * two_xy
        self.u = model.fx * self.xd + model.cx
        self.v = model.fy * self.yd + model.cy
        #: γ/fy: ∂u/∂· = fx·∂x''/∂· + γ·∂y''/∂· is the unskewed one plus γ/fy times ∂v/∂· (0: unskewed, untouched)
        self.skew_ratio = model.skew / model.fy if model.skew else 0.0
        if self.skew_ratio:
            self.u += model.skew * self.yd

    def _da(self) -> F64:
        """d(1 + k1·r² + k2·r⁴ + k3·r⁶)/d(r²)."""
        k1, k2, k3 = self._radial_k
        r2 = self.r2
        out: F64 = k1 + r2 * (2 * k2 + 3 * k3 * r2) if k3 else k1 + r2 * (2 * k2)
        return out

    @property
    def dradial(self) -> F64:
        """The radial factor's derivative in r² (computed when first asked: only the jacobians use it)."""
        if self._dradial is None:
            self._dradial = self._da()
        return self._dradial

    def twice_xy(self) -> F64:
        """2·x·y (normalised, unitless), computed once for the jacobians that use it."""
        if self._twice_xy is None:
            self._twice_xy = 2 * self.xy
        return self._twice_xy

    def d_pixels_d_point(self, out: F64) -> None:
        """∂(u, v)/∂X_cam (px/mm) written into `out` (2, ≥ 3, ..., N): row 0 u, row 1 v, components 0–2 X Y Z
        of the camera frame (the trailing shape is the points'; each entry's points one contiguous run)."""
        m, x, y, p1, p2 = self.model, self.x, self.y, self.p1, self.p2
        dradial = self.dradial
        cross = self.twice_xy() * dradial                              # ∂xd/∂y = ∂yd/∂x
        _add_scaled(cross, 2 * p1, x)
        _add_scaled(cross, 2 * p2, y)
        for row, f, sq, (c_y, c_x) in ((0, m.fx, self.xx, (2 * p1, 6 * p2)), (1, m.fy, self.yy, (6 * p1, 2 * p2))):
            diagonal = self.radial + 2 * sq * dradial
            _add_scaled(diagonal, c_y, y)
            _add_scaled(diagonal, c_x, x)
            scale = f * self.inv_z
            np.multiply(scale, diagonal, out=out[row, row])
            np.multiply(scale, cross, out=out[row, 1 - row])
        # ∂(x, y)/∂X = [[1/Z, 0, −x/Z], [0, 1/Z, −y/Z]], folded in: ∂/∂Z = −(∂/∂X·x + ∂/∂Y·y), both rows at once
        d_dz = out[:, 2]                                               # −(∂/∂X·x) − ∂/∂Y·y, the same bits
        np.multiply(out[:, 0], -x, out=d_dz)
        d_dz -= out[:, 1] * y
        if self.skew_ratio:
            out[0, :3] += self.skew_ratio * out[1, :3]

    def d_pixels_d_intrinsic(self, col: int) -> tuple[F64 | float, F64 | float]:
        """∂(u, v)/∂ of intrinsic `col` (0–3: fx fy cx cy px; 4 + j: distortion j in OpenCV's order), γ left out
        (`_write_intrinsics` adds it)."""
        m, x, y = self.model, self.x, self.y
        if col < 4:
            return ((self.xd, 0.0), (0.0, self.yd), (1.0, 0.0), (0.0, 1.0))[col]
        j = col - 4
        if j == 2:
            dx, dy = 2 * self.xy, self.r2 + 2 * self.yy
        elif j == 3:
            dx, dy = self.r2 + 2 * self.xx, 2 * self.xy
        else:
            power = {0: 1, 1: 2, 4: 3, 5: 1, 6: 2, 7: 3}[j]
            r2 = self.r2
            r2n = r2 if power == 1 else r2 * r2 if power == 2 else r2 * r2 * r2
            if self.b is None:
                f = r2n if j in (0, 1, 4) else np.zeros_like(x)
            else:
                f = r2n / self.b if j in (0, 1, 4) else -self.radial * r2n / self.b
            dx, dy = x * f, y * f
        return m.fx * dx, m.fy * dy


def project(model: CameraModel, X: F64) -> F64:
    """Pixels (..., 2) of camera-frame points X (..., 3) mm (depth must be positive)."""
    p = Pinhole(model, X[..., 0], X[..., 1], X[..., 2])
    return np.stack([p.u, p.v], axis=-1)


def _add_scaled(acc: F64, coef: float, arr: F64) -> None:
    """acc += coef·arr in place, skipped when coef is 0 (adding ±0 changes no value)."""
    if coef:
        acc += coef * arr


def _constant_columns(cols: list[int], tie_fy: bool) -> list[tuple[int, int, float]]:
    """(column, row, value) of the intrinsics' jacobian entries that are the same for every corner: ∂v/∂fx
    (0 unless fy is tied to fx), ∂u/∂fy, and ∂(u, v)/∂(cx, cy)."""
    fixed = {(0, 1): 0.0, (1, 0): 0.0, (2, 0): 1.0, (2, 1): 0.0, (3, 0): 0.0, (3, 1): 1.0}
    if tie_fy:
        del fixed[(0, 1)]
    return [(6 + k, row, value) for k, col in enumerate(cols) for (c, row), value in fixed.items() if c == col]


def fill_constant_columns(J: F64, position: list[int], cols: list[int], tie_fy: bool) -> None:
    """Write the constant entries (`_constant_columns`) of a jacobian buffer J (2, K, ..., N) laid out in the
    column order `position` (`row_split_layout`), once: `write_jacobian` then leaves them."""
    for column, row, value in _constant_columns(cols, tie_fy):
        J[row, position[column]] = value


def _write_intrinsics(p: Pinhole, cols: list[int], tie_fy: bool, J: F64, position: list[int]) -> None:
    """The varying entries of ∂(u, v)/∂ intrinsics `cols` (px per px of fx, fy; px per unit of distortion
    in OpenCV's order) into J (2, K, ..., N), column `6 + k` at `position[6 + k]`; both rows of a column that
    both use are written by one operation."""
    m = p.model
    scaled: F64 | None = None     # (fx·x, fy·y), (2, ..., N): the radial terms' common factor
    r4: F64 | None = None
    for k, col in enumerate(cols):
        c = position[6 + k]
        if col == 0:
            J[0, c] = p.xd
            if tie_fy:  # fy = fx · (fy/fx): the fx column carries both
                np.multiply(p.yd, m.fy / m.fx, out=J[1, c])
        elif col == 1:
            J[1, c] = p.yd
        elif col >= 4 and p.b is None and col - 4 in (0, 1, 4):  # radial: (fx·x, fy·y)·r²ⁿ
            if scaled is None:
                scaled = np.empty((2,) + p.x.shape)
                np.multiply(m.fx, p.x, out=scaled[0])
                np.multiply(m.fy, p.y, out=scaled[1])
            if col == 4:
                r2n = p.r2
            else:
                r4 = p.r2 * p.r2 if r4 is None else r4
                r2n = r4 if col == 5 else r4 * p.r2  # r⁶ = r²·r²·r², rounded as (r²·r²)·r²
            np.multiply(scaled, r2n, out=J[:, c])
        elif col in (6, 7):  # tangential p1, p2: (fx·2xy, fy·(r² + 2y²)) and (fx·(r² + 2x²), fy·2xy)
            two_xy = p.twice_xy()
            r2_2xx = p.r2 + 2 * p.xx if p.r2_2xx is None else p.r2_2xx
            r2_2yy = p.r2 + 2 * p.yy if p.r2_2yy is None else p.r2_2yy
            u_term, v_term = (two_xy, r2_2yy) if col == 6 else (r2_2xx, two_xy)
            np.multiply(m.fx, u_term, out=J[0, c])
            np.multiply(m.fy, v_term, out=J[1, c])
        elif col >= 4:
            J[0, c], J[1, c] = p.d_pixels_d_intrinsic(col)
        if col >= 4 and p.skew_ratio:  # distortion moves y'', and u through γ·y''
            J[0, c] += p.skew_ratio * J[1, c]


def write_jacobian(p: Pinhole, v: F64, cols: list[int], tie_fy: bool, J: F64, position: list[int]) -> None:
    """Fill a jacobian J (2, K, ..., N): ∂(u, v) of each corner (px; row 0 u, row 1 v) by the pose perturbation
    (ω rad, δt mm) and the intrinsics `cols`, column c of `write_jacobian`'s numbering (0–2 ω, 3–5 δt, 6 + k
    intrinsic k) at `position[c]` (`row_split_layout`), its constant entries left as `fill_constant_columns`
    wrote them. Rows and columns lead, so each entry's corners are one contiguous run (`p`'s arrays' shape
    (..., N)); one stop's J_u is then a (K, N) matrix with a long row stride. `v` (≥ 3, ..., N): R·X_board,
    mm, camera frame (components x y z first). The δt columns are ∂(u, v)/∂X_cam, written in place by
    `Pinhole.d_pixels_d_point`; the ω columns are (R·X_b) × (row of ∂(u, v)/∂X_cam), −J_X·[R·X_b]×,
    ω_k = v[k+1]·j[k+2] − v[k+2]·j[k+1], each one product of both rows at once and one subtraction, straight
    into J (no copy of the components)."""
    a = pose_columns(position)
    d = J[:, a + 3:a + 6]
    p.d_pixels_d_point(d)                                              # the δt columns: ∂(u, v)/∂X_cam
    for k in range(3):
        k1, k2 = (k + 1) % 3, (k + 2) % 3
        omega = J[:, a + k]
        np.multiply(v[k1], d[:, k2], out=omega)
        omega -= v[k2] * d[:, k1]
    _write_intrinsics(p, cols, tie_fy, J, position)


def pose_columns(position: list[int]) -> int:
    """Where the six pose columns (ω, δt) start in the layout `position` (`row_split_layout`); a `ValueError` if
    they are not contiguous there, as `write_jacobian` and the compiled survey kernel need."""
    a = position[0]
    if position[:6] != list(range(a, a + 6)):
        raise ValueError(f"the pose columns must be contiguous in the layout, got positions {position[:6]}")
    return a


def row_split_layout(cols: list[int], tie_fy: bool) -> tuple[list[int], tuple[int, int], tuple[int, int]]:
    """A column order of the jacobian in which the columns the u rows use and those the v rows use are each
    one contiguous range, so that JᵀJ = J_uᵀJ_u + J_vᵀJ_v is two products without the other row's zeros.

    Returns (`position`: the layout index of each column, in `write_jacobian`'s numbering; the u range; the v
    range). Order: cx and (untied) fx, which only u uses; ω, δt, a tied fx and the distortion, which both use;
    fy and cy, which only v uses."""
    intr = {col: 6 + k for k, col in enumerate(cols)}
    u_only = [intr[c] for c in ((2, 0) if not tie_fy else (2,)) if c in intr]
    v_only = [intr[c] for c in (1, 3) if c in intr]
    both = [c for c in range(6 + len(cols)) if c not in u_only and c not in v_only]
    order = u_only + both + v_only
    position = [order.index(c) for c in range(len(order))]
    return position, (0, len(u_only) + len(both)), (len(u_only), len(order))


def residual_jacobian(model: CameraModel, X_cam: F64, v: F64, cols: list[int], tie_fy: bool) -> tuple[F64, F64]:
    """Pixels (..., N, 2) of camera-frame corners X_cam (..., N, 3) mm and the jacobian (..., 6 + len(cols), 2, N)
    of each corner's (u, v) px by the pose perturbation (ω rad, δt mm: X_cam' = X_cam + ω × v + δt, with
    v = R·X_board (..., N, 3) mm) and by the intrinsics `cols` (`free_intrinsics`)."""
    p = Pinhole(model, X_cam[..., 0], X_cam[..., 1], X_cam[..., 2])
    lead, N, K = X_cam.shape[:-2], X_cam.shape[-2], 6 + len(cols)
    position = list(range(K))
    J = np.empty((2, K) + lead + (N,))
    fill_constant_columns(J, position, cols, tie_fy)
    write_jacobian(p, np.moveaxis(v, -1, 0), cols, tie_fy, J, position)
    return np.stack([p.u, p.v], axis=-1), np.moveaxis(J, (0, 1), (-2, -3))


def free_intrinsics(model: CameraModel, dist_model: str, fix_aspect_ratio: bool) -> tuple[list[int], bool]:
    """(columns of `project`'s intrinsics jacobian a per-location calibration frees, whether fy is tied to fx)."""
    cols = [0, 1, 2, 3] + [4 + i for i in DIST_FREE[dist_model] if i < len(model.dist)]
    if fix_aspect_ratio:
        cols.remove(1)
    return cols, fix_aspect_ratio


def unit_columns(cols: list[int], tie_fy: bool) -> tuple[bool, bool]:
    """Whether the u rows' range of `row_split_layout` starts with cx and the v rows' ends with cy: columns whose
    entries are 1 for every corner of their row, so that their products are sums (`row_products`)."""
    position, (u0, _), (_, v1) = row_split_layout(cols, tie_fy)
    at = {col: position[6 + k] for k, col in enumerate(cols)}
    return at.get(2) == u0, at.get(3) == v1 - 1


@functools.lru_cache(maxsize=16)
def _gather_index(position: tuple[int, ...], u: tuple[int, int], v: tuple[int, int], cx: bool, cy: bool
                  ) -> NDArray[np.intp]:
    """(K·K,) where each entry of JᵀJ in the columns' order is found in `assemble_normal`'s per-stop buffer
    (`row_products`' layout)."""
    pu, pv = (u[0] + cx, u[1]), (v[0], v[1] - cy)
    ku, kv = pu[1] - pu[0], pv[1] - pv[0]
    sums_u, sums_v = ku * ku + kv * kv, ku * ku + kv * kv + ku
    count, zero = sums_v + kv, sums_v + kv + 1

    def entry(pi: int, pj: int) -> int:
        if cx and u[0] in (pi, pj):                                    # cx: the u rows' sums, N on the diagonal
            other = pj if pi == u[0] else pi
            return count if other == u[0] else sums_u + other - pu[0] if pu[0] <= other < pu[1] else zero
        if cy and v[1] - 1 in (pi, pj):                                # cy: the v rows' sums
            other = pj if pi == v[1] - 1 else pi
            return count if other == v[1] - 1 else sums_v + other - pv[0] if pv[0] <= other < pv[1] else zero
        if pu[0] <= pi < pu[1] and pu[0] <= pj < pu[1]:
            return (pi - pu[0]) * ku + pj - pu[0]
        if pv[0] <= pi < pv[1] and pv[0] <= pj < pv[1]:
            return ku * ku + (pi - pv[0]) * kv + pj - pv[0]
        return zero                                                    # u only × v only: no row uses both

    return np.array([entry(pi, pj) for pi in position for pj in position], dtype=np.intp)


def row_products(C: int, M: int, N: int, u: tuple[int, int], v: tuple[int, int], cx: bool, cy: bool
                 ) -> tuple[F64, F64, F64, F64, F64, tuple[int, int], tuple[int, int]]:
    """Where `survey` writes each image row's products over its own columns (`row_split_layout`'s ranges `u`,
    `v`) less a unit column (`unit_columns`: cx first in `u`, cy last in `v`, whose products with the others are
    the row's sums): (buffer (C, M, K_u² + K_v² + K_u + K_v + 2), its views J_uᵀJ_u (C, M, K_u, K_u), J_vᵀJ_v
    (C, M, K_v, K_v), the u rows' sums (C, M, K_u), the v rows' (C, M, K_v), and the product ranges). Each stop's
    buffer ends with N (the unit column's own product, N corners) and a zero."""
    pu, pv = (u[0] + cx, u[1]), (v[0], v[1] - cy)
    ku, kv = pu[1] - pu[0], pv[1] - pv[0]
    n = ku * ku + kv * kv
    buffer = np.empty((C, M, n + ku + kv + 2))
    buffer[..., -2] = float(N)
    buffer[..., -1] = 0.0
    return (buffer, buffer[..., :ku * ku].reshape(C, M, ku, ku), buffer[..., ku * ku:n].reshape(C, M, kv, kv),
            buffer[..., n:n + ku], buffer[..., n + ku:n + ku + kv], pu, pv)


def assemble_normal(normal: F64, buffer: F64, Gu: F64, Gv: F64, position: list[int], u: tuple[int, int],
                    v: tuple[int, int], cx: bool, cy: bool) -> None:
    """Write JᵀJ = J_uᵀJ_u + J_vᵀJ_v (px⁻²) into `normal` (C, M, K, K), C-ordered, in the columns' order, from
    `row_products`' buffer and views (`u`, `v` the layout's ranges, `cx`, `cy` their unit columns): the v rows'
    products added over the columns both rows use (u ∩ v), then one gather."""
    pu, pv = (u[0] + cx, u[1]), (v[0], v[1] - cy)
    both = slice(pv[0] - pu[0], pu[1] - pu[0]), slice(0, pu[1] - pv[0])
    Gu[..., both[0], both[0]] += Gv[..., both[1], both[1]]
    C, M, K = normal.shape[0], normal.shape[1], normal.shape[2]
    index = _gather_index(tuple(position), u, v, cx, cy)
    # mode "clip" (every index is in range, so the same entries): numpy's default "raise" with `out` gathers into
    # a temporary copy first, so that `out` is untouched should an index fail — ≈ 1.6 × the time
    np.take(buffer.reshape(C * M, -1), index, axis=1, out=normal.reshape(C * M, K * K), mode="clip")
