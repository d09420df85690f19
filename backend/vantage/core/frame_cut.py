"""Whether a chessboard is cut by the image border, from the part of it a probe found: a fitted grid, never a
rule of thumb in squares.

Pixel coordinates are OpenCV's (the centre of the top-left pixel is (0, 0)); a grid is a (rows, cols, 2) px
array, its index (j, i) the grid point (i, j) (i along a row, j down the columns). Images are (h, w) grey,
uint8 or float32 on 0…255.

The part is fitted by a plane homography followed by one radial distortion term about the image centre
(`GridModel`): the extrapolation then bends the way the lens bends the rows (barrel distortion pulls the
outer rows inwards, which a homography alone would push out of the image). The part is grown row by row
while the next row predicted by the fit is made of X-junctions; a side ends where the next row, well inside
the image, is clearly not made of corners. A view is cut only when every way of placing the grown part in
the declared board that those ends allow puts a declared corner outside the image or within
`BORDER_PX` of its border.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.junctions import junction_blur_px, sample, square_px

#: A declared corner closer than this to the image border, px, counts as out of frame (the detectors and
#: cornerSubPix need a few pixels round a corner).
BORDER_PX = 3.0
#: A predicted row is made of corners when this share of its points are X-junctions of the grid's parity
#: with at least JUNCTION_CONTRAST of the part's median contrast, and clearly ends when at most END_SHARE are.
JUNCTION_CONTRAST = 0.35
CORNER_SHARE = 0.75
END_SHARE = 0.25

#: The part is a grid when FIT_SHARE of its points lie within FIT_TOLERANCE squares of the fit.
FIT_TOLERANCE = 0.1
FIT_SHARE = 0.9

RowState = Literal["corners", "end", "outside", "unclear"]
SIDES = ("left", "right", "top", "bottom")


@dataclass(frozen=True)
class GridModel:
    """px = centre + (q − centre)·(1 + k·|q − centre|²/scale²), q = H·(i, j, 1): grid indices (i, j) to px.

    `h` (9,) the homography row-major (grid index → undistorted px), `k` the radial term (negative: barrel),
    `centre` (2,) px, `scale` px (half the image diagonal, so that k is dimensionless).
    """

    h: NDArray[np.float64]
    k: float
    centre: NDArray[np.float64]
    scale: float

    def __call__(self, ij: NDArray[np.float64]) -> NDArray[np.float64]:
        """(n, 2) px of grid points `ij` (n, 2); NaN where the radial term folds back (far past the image)."""
        return _project(np.append(self.h[:8], self.k), ij, self.centre, self.scale)


def _project(p: NDArray[np.float64], ij: NDArray[np.float64], centre: NDArray[np.float64],
             scale: float) -> NDArray[np.float64]:
    H = np.append(p[:8], 1.0).reshape(3, 3)
    q = np.column_stack([ij, np.ones(len(ij))]) @ H.T
    q = q[:, :2] / q[:, 2:3]
    d = q - centre
    r2 = np.sum(d * d, axis=1) / scale**2
    out = centre + d * (1.0 + p[8] * r2)[:, None]
    out[1.0 + 3.0 * p[8] * r2 <= 0] = np.nan  # past the fold the model says nothing
    return np.asarray(out, dtype=np.float64)


def _jacobian(p: NDArray[np.float64], ij: NDArray[np.float64], centre: NDArray[np.float64],
              scale: float) -> NDArray[np.float64]:
    """(2n, 9) derivative of `_project`'s px (rows u0, v0, u1, v1, …) by its 9 parameters at grid indices `ij`
    (n, 2); rows of points past the fold (NaN in `_project`, a constant residual) are 0."""
    i, j = ij[:, 0], ij[:, 1]
    a = p[0] * i + p[1] * j + p[2]
    b = p[3] * i + p[4] * j + p[5]
    w = p[6] * i + p[7] * j + 1.0
    q = np.column_stack([a / w, b / w])
    n = len(ij)
    dq = np.zeros((n, 2, 8))  # d(qx, qy) / d(p0 … p7), q the undistorted px
    dq[:, 0, 0], dq[:, 0, 1], dq[:, 0, 2] = i / w, j / w, 1.0 / w
    dq[:, 1, 3], dq[:, 1, 4], dq[:, 1, 5] = i / w, j / w, 1.0 / w
    dq[:, 0, 6], dq[:, 0, 7] = -q[:, 0] * i / w, -q[:, 0] * j / w
    dq[:, 1, 6], dq[:, 1, 7] = -q[:, 1] * i / w, -q[:, 1] * j / w
    d = q - centre
    r2 = np.sum(d * d, axis=1) / scale**2
    k = p[8]
    # out = centre + d·(1 + k·r2): d out / d q = (1 + k·r2)·I + (2k / scale²)·d dᵀ
    m = (1.0 + k * r2)[:, None, None] * np.eye(2) + (2.0 * k / scale**2) * d[:, :, None] * d[:, None, :]
    jac = np.concatenate([m @ dq, (d * r2[:, None])[:, :, None]], axis=2)
    jac[1.0 + 3.0 * k * r2 <= 0] = 0.0
    return np.asarray(jac.reshape(2 * n, 9), dtype=np.float64)


#: The robust loss of the grid fit: soft-L1 with this scale, px (a point a fraction of a square off — seen on
#: renders in the probe's grid — pulls the fit by its square root, not its square).
FIT_LOSS_SCALE_PX = 0.5
#: The fit has converged when its last step moved no fitted point by more than this, px.
FIT_STEP_PX = 1e-4


def _robust_cost(r: NDArray[np.float64]) -> float:
    """Soft-L1 cost of residuals `r` px: Σ 2f²(√(1 + (r/f)²) − 1), f = FIT_LOSS_SCALE_PX."""
    f2 = FIT_LOSS_SCALE_PX**2
    return float(np.sum(2.0 * f2 * (np.sqrt(1.0 + r * r / f2) - 1.0)))


def robust_fit(x0: NDArray[np.float64], ij: NDArray[np.float64], uv: NDArray[np.float64],
               centre: NDArray[np.float64], scale: float, iterations: int = 60) -> NDArray[np.float64]:
    """The 9 `_project` parameters minimising the soft-L1 cost of `_project(p, ij) − uv` (px), from `x0`.

    `ij` (n, 2) grid indices, `uv` (n, 2) px, `centre` (2,) px, `scale` px. Levenberg–Marquardt on the
    iteratively reweighted normal equations (weights 1/√(1 + (r/f)²), the soft-L1 loss's), with the analytic
    Jacobian: the minimum `scipy.optimize.least_squares(loss="soft_l1")` reaches, at a few ms instead of
    tens (its Python overhead per iteration was most of a cut view's fit). A point past the radial fold
    counts as a residual of 1000 px (a constant: it drops out of the Jacobian)."""
    target = uv.ravel()

    def residual(p: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(np.nan_to_num(_project(p, ij, centre, scale).ravel() - target, nan=1e3), dtype=np.float64)

    p = np.asarray(x0, dtype=np.float64).copy()
    r = residual(p)
    cost, lam = _robust_cost(r), 1e-3
    for _ in range(iterations):
        jac = _jacobian(p, ij, centre, scale)
        wgt = 1.0 / np.sqrt(1.0 + r * r / FIT_LOSS_SCALE_PX**2)
        a = jac.T @ (wgt[:, None] * jac)
        g = jac.T @ (wgt * r)
        diag = np.maximum(np.diag(a), 1e-12)
        while True:
            try:
                step = np.linalg.solve(a + lam * np.diag(diag), -g)
            except np.linalg.LinAlgError:
                return p
            trial = p + step
            r_trial = residual(trial)
            c_trial = _robust_cost(r_trial)
            if c_trial <= cost:
                break
            lam *= 4.0
            if lam > 1e10:
                return p
        converged = float(np.abs(jac @ step).max()) <= FIT_STEP_PX  # the step moves no point by more
        p, r, cost, lam = trial, r_trial, c_trial, max(lam / 3.0, 1e-12)
        if converged:
            break
    return p


def fit_grid(grid: NDArray[np.float64], image_size: tuple[int, int]) -> GridModel:
    """Least-squares `GridModel` of a (rows, cols, 2) px grid (≥ 3×3) in an image of `image_size` (w, h) px."""
    rows, cols = grid.shape[:2]
    jj, ii = np.mgrid[0:rows, 0:cols]
    ij = np.column_stack([ii.ravel(), jj.ravel()]).astype(np.float64)
    uv = grid.reshape(-1, 2)
    w, h = image_size
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    scale = 0.5 * float(np.hypot(w, h))
    H0, _ = cv2.findHomography(ij, uv, 0)
    if H0 is None or abs(H0[2, 2]) < 1e-12:
        raise ValueError("degenerate grid")
    x0 = np.append((H0 / H0[2, 2]).ravel()[:8], 0.0)

    p = robust_fit(x0, ij, uv, centre, scale)
    return GridModel(np.append(p[:8], 1.0), float(p[8]), centre, scale)


def _fitted_part(part: NDArray[np.float64], image_size: tuple[int, int]
                 ) -> tuple[NDArray[np.float64], GridModel] | None:
    """(the largest block of a (rows, cols, 2) px part the fit describes, its GridModel), or None.

    SB with LARGER sometimes strings one edge row that is not a row of the board; the edge row or column
    furthest from the fit is dropped until FIT_SHARE of the points lie within FIT_TOLERANCE squares of it.
    """
    while part.shape[0] >= 3 and part.shape[1] >= 3:
        try:
            model = fit_grid(part, image_size)
        except ValueError:
            return None
        rows, cols = part.shape[:2]
        jj, ii = np.mgrid[0:rows, 0:cols]
        ij = np.column_stack([ii.ravel(), jj.ravel()]).astype(np.float64)
        off = np.linalg.norm(np.nan_to_num(model(ij) - part.reshape(-1, 2), nan=1e6), axis=1).reshape(rows, cols)
        if np.mean(off <= FIT_TOLERANCE * square_px(part)) >= FIT_SHARE:
            return part, model
        edges = {"top": off[0].mean(), "bottom": off[-1].mean(), "left": off[:, 0].mean(), "right": off[:, -1].mean()}
        worst = max(edges, key=lambda k: edges[k])
        part = {"top": part[1:], "bottom": part[:-1], "left": part[:, 1:], "right": part[:, :-1]}[worst]
    return None


def _side_points(side: str, n: int, lo: tuple[int, int], hi: tuple[int, int]) -> NDArray[np.float64]:
    """Grid indices (m, 2) of the n-th row past `side` of the grid spanning i ∈ [lo0, hi0], j ∈ [lo1, hi1]."""
    (i0, j0), (i1, j1) = lo, hi
    if side in ("left", "right"):
        along = np.arange(j0, j1 + 1, dtype=np.float64)
        fixed = float(i0 - n if side == "left" else i1 + n)
        return np.column_stack([np.full(along.size, fixed), along])
    along = np.arange(i0, i1 + 1, dtype=np.float64)
    fixed = float(j0 - n if side == "top" else j1 + n)
    return np.column_stack([along, np.full(along.size, fixed)])


def quad_junctions(img: NDArray[np.float32], quads: NDArray[np.float64]
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """`junctions.junctions` — (strength, sign) of the X-junctions whose quadrant centres are `quads` (4, m, 2)
    px — with the four quadrants sampled in one call (the same values: each sample is its own)."""
    m = quads.shape[1]
    q = sample(img, np.ascontiguousarray(quads).reshape(-1, 2)).reshape(4, m)
    strength = np.abs(q - np.roll(q, -1, axis=0)).min(axis=0)
    return strength, np.sign((q[0] + q[2]) - (q[1] + q[3]))


class BlurredRegions:
    """A grey image Gaussian-blurred by `sigma` px only where asked (`cover`): `image`, full size, float32, holds
    the blurred values in every region asked for so far — each blurred with the kernel's reach of the image
    round it, so those of the whole image blurred (`cv2.GaussianBlur`, the same border at the image's edges; to
    float32 rounding: ≤ 3e-5 grey levels seen at the image's right edge) — and 0 elsewhere. A cut view's tests
    look at a few hundred points round the part; blurring the whole 1280×960 image for them (and converting it
    to float32) was ≈ a tenth of a cut view's cost."""

    def __init__(self, image: NDArray[np.generic], sigma: float) -> None:
        self.src, self.sigma = np.asarray(image), float(sigma)
        h, w = self.src.shape[:2]
        self.image = np.zeros((h, w), np.float32)
        self.done: tuple[int, int, int, int] | None = None  # (x0, y0, x1, y1) px blurred so far
        # OpenCV's float kernel: ksize = round(8σ + 1) | 1, i.e. a reach of ≤ 4σ + 1 px
        self.reach = int(np.ceil(4.0 * self.sigma)) + 2

    def cover(self, pts: NDArray[np.float64] | None) -> NDArray[np.float32]:
        """`image`, blurred at least wherever a bilinear sample at `pts` (m, 2) px reads (None: everywhere)."""
        h, w = self.image.shape
        if pts is None or not np.isfinite(pts).all():
            box = (0, 0, w, h)
        else:
            lo, hi = np.floor(pts.min(axis=0)).astype(int) - 1, np.floor(pts.max(axis=0)).astype(int) + 3
            box = (max(0, int(lo[0])), max(0, int(lo[1])), min(w, int(hi[0])), min(h, int(hi[1])))
        if self.done is not None:
            d = self.done
            if box[0] >= d[0] and box[1] >= d[1] and box[2] <= d[2] and box[3] <= d[3]:
                return self.image
            box = (min(box[0], d[0]), min(box[1], d[1]), max(box[2], d[2]), max(box[3], d[3]))
        x0, y0, x1, y1 = box
        if x1 <= x0 or y1 <= y0:
            return self.image
        sx0, sy0 = max(0, x0 - self.reach), max(0, y0 - self.reach)
        sx1, sy1 = min(w, x1 + self.reach), min(h, y1 + self.reach)
        src = self.src[sy0:sy1, sx0:sx1].astype(np.float32)
        out = cv2.GaussianBlur(src, (0, 0), self.sigma)
        self.image[y0:y1, x0:x1] = out[y0 - sy0:y1 - sy0, x0 - sx0:x1 - sx0]
        self.done = box
        return self.image


def _reach_px(model: GridModel, lo: tuple[float, float], hi: tuple[float, float]) -> NDArray[np.float64] | None:
    """px (m, 2) of the boundary of the grid-index box [lo, hi] (i, j) under `model`, whose bounding box holds
    the model's px of every index inside the box; None where it need not (the homography's horizon or the
    radial fold inside the box). The homography maps the box to a convex quadrilateral when its denominator
    keeps its sign at the four corners; the radial term is then one-to-one on it when no corner is past the
    fold (the fold lies outside a disc about the centre), so the inside maps inside the boundary's image."""
    (i0, j0), (i1, j1) = lo, hi
    corners = np.array([(i0, j0), (i1, j0), (i1, j1), (i0, j1)], dtype=np.float64)
    H = model.h.reshape(3, 3)
    wden = np.column_stack([corners, np.ones(4)]) @ H[2]
    if not (np.all(wden > 0) or np.all(wden < 0)):
        return None
    n_i, n_j = max(2, int(np.ceil((i1 - i0) * 4)) + 1), max(2, int(np.ceil((j1 - j0) * 4)) + 1)
    ii, jj = np.linspace(i0, i1, n_i), np.linspace(j0, j1, n_j)
    edge = np.vstack([np.column_stack([ii, np.full(n_i, j0)]), np.column_stack([ii, np.full(n_i, j1)]),
                      np.column_stack([np.full(n_j, i0), jj]), np.column_stack([np.full(n_j, i1), jj])])
    px = model(edge)
    return px if np.isfinite(px).all() and np.isfinite(model(corners)).all() else None


class _Judge:
    """X-junction tests of grid points predicted by a fitted model, against the part's own corners."""

    _OFFS = np.array([(1, 1), (1, -1), (-1, -1), (-1, 1)], dtype=np.float64) * 0.3

    def __init__(self, model: GridModel, blurred: NDArray[np.float32], part_ij: NDArray[np.float64]) -> None:
        self.model, self.img = model, blurred
        h, w = blurred.shape
        self.size = (w, h)
        strength, sign = self._junctions(part_ij)
        self.ref = float(np.median(strength))
        self.sigma = float(np.sign(np.median(sign * self._parity(part_ij))))

    @staticmethod
    def _parity(ij: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.where(np.rint(ij.sum(axis=1)).astype(int) % 2 == 0, 1.0, -1.0)

    def _junctions(self, ij: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        quads = self.model((ij[None] + self._OFFS[:, None]).reshape(-1, 2)).reshape(4, len(ij), 2)  # one projection
        return quad_junctions(self.img, np.nan_to_num(quads, nan=-1e6))

    def inside(self, ij: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(m,) whether the predicted points lie inside the image, at least BORDER_PX from its border."""
        uv = self.model(ij)
        w, h = self.size
        with np.errstate(invalid="ignore"):
            return np.asarray((uv[:, 0] >= BORDER_PX) & (uv[:, 0] <= w - 1 - BORDER_PX)
                    & (uv[:, 1] >= BORDER_PX) & (uv[:, 1] <= h - 1 - BORDER_PX), dtype=bool)

    def corner_share(self, ij: NDArray[np.float64], parity: bool = False) -> float:
        """Share of the points `ij` (m, 2) that are X-junctions (of the part's parity, if `parity`)."""
        strength, sign = self._junctions(ij)
        strong = strength >= JUNCTION_CONTRAST * self.ref
        if parity:
            strong &= sign * self._parity(ij) == self.sigma
        return float(np.mean(strong))

    def state(self, ij: NDArray[np.float64]) -> RowState:
        """"outside" (a point past the border), "corners", "end" (clearly no corners there) or "unclear"."""
        if not self.inside(ij).all():
            return "outside"
        if self.ref <= 0 or self.sigma == 0:
            return "unclear"
        share = self.corner_share(ij, parity=True)
        return "corners" if share >= CORNER_SHARE else "end" if share <= END_SHARE else "unclear"


def _grown(judge: _Judge, cols: int, rows: int, most: int) -> tuple[list[int], list[int]] | None:
    """The (cols, rows) part's lattice extent ([i, j] low, [i, j] high) grown by every row or column the fit
    predicts onto real corners, or None once it is larger than `most` corners either way."""
    lo, hi = [0, 0], [cols - 1, rows - 1]
    grew = True
    while grew:
        grew = False
        for side in SIDES:
            if hi[0] - lo[0] + 1 > most or hi[1] - lo[1] + 1 > most:
                return None
            if judge.state(_side_points(side, 1, (lo[0], lo[1]), (hi[0], hi[1]))) == "corners":
                axis, step = (0, -1) if side == "left" else (0, 1) if side == "right" else \
                    (1, -1) if side == "top" else (1, 1)
                (lo if step < 0 else hi)[axis] += step
                grew = True
    return lo, hi


def cut_edges(part: NDArray[np.float64], image: NDArray[np.generic], pattern: tuple[int, int],
              _dense: bool = True, blurred: NDArray[np.float32] | BlurredRegions | None = None) -> tuple[str, ...]:
    """The image edges that cut the board, from a (rows, cols, 2) px part of it, or () when it is not shown cut.

    `pattern` (cols, rows) inner corners of the declared board; `image` (h, w) grey. () whenever some placement
    of the part in the board that the image allows keeps every declared corner ≥ BORDER_PX inside the image —
    then only a detector can tell — and when the part does not fit the board at all (another board).
    `blurred`: the image already blurred by `junctions.junction_blur_px` of the part (else blurred here), or a
    `BlurredRegions` of it, blurred here only round every point the tests below can look at.
    """
    if part.shape[0] < 3 or part.shape[1] < 3:
        return ()
    h, w = np.shape(image)[:2]
    fitted = _fitted_part(part, (w, h))
    if fitted is None:
        return ()  # not a grid the fit describes: the probe strung points that are not this board's rows
    part, model = fitted
    rows, cols = part.shape[:2]
    jj, ii = np.mgrid[0:rows, 0:cols]
    part_ij = np.column_stack([ii.ravel(), jj.ravel()]).astype(np.float64)
    if blurred is None:
        img = np.asarray(image, dtype=np.float32)
        blurred = np.asarray(cv2.GaussianBlur(img, (0, 0), junction_blur_px(part)), dtype=np.float32)
    most = max(pattern)
    # every index the tests sample: the part, the rows it can grow by (to `most` either way) and one past, ± 0.3
    k_i, k_j = max(most - cols, 0) + 2, max(most - rows, 0) + 2
    judged = blurred if isinstance(blurred, np.ndarray) else blurred.cover(
        _reach_px(model, (-k_i - 0.5, -k_j - 0.5), (cols - 1 + k_i + 0.5, rows - 1 + k_j + 0.5)))
    judge = _Judge(model, judged, part_ij)
    if judge.ref <= 0:
        return ()
    halves = [judge.corner_share(part_ij[part_ij[:, 0] < cols - 1] + (0.5, 0.0)),
              judge.corner_share(part_ij[part_ij[:, 1] < rows - 1] + (0.0, 0.5))]
    if any(END_SHARE < share < CORNER_SHARE for share in halves):
        return ()  # unclear whether the part holds every corner or every other one
    if any(share >= CORNER_SHARE for share in halves):
        # the points half-way between the part's are corners too: SB strung every other row (or column);
        # the fit, evaluated at the half steps, gives the full lattice
        if not _dense:
            return ()
        ii2 = np.arange(0, cols - 0.5, 0.5) if halves[0] >= CORNER_SHARE else np.arange(cols, dtype=np.float64)
        jj2 = np.arange(0, rows - 0.5, 0.5) if halves[1] >= CORNER_SHARE else np.arange(rows, dtype=np.float64)
        gi, gj = np.meshgrid(ii2, jj2)
        dense = model(np.column_stack([gi.ravel(), gj.ravel()])).reshape(len(jj2), len(ii2), 2)
        return cut_edges(dense, image, pattern, _dense=False, blurred=blurred)
    grown = _grown(judge, cols, rows, most)
    if grown is None:
        return ()  # larger than the board either way: not this board's part
    lo, hi = grown
    c_seen, r_seen = hi[0] - lo[0] + 1, hi[1] - lo[1] + 1
    ends = {s: judge.state(_side_points(s, 1, (lo[0], lo[1]), (hi[0], hi[1]))) == "end" for s in SIDES}
    cut: set[str] = set()
    placements = 0
    for cols_b, rows_b in {pattern, pattern[::-1]}:
        need_c, need_r = cols_b - c_seen, rows_b - r_seen
        if need_c < 0 or need_r < 0:
            continue
        for a_left in range(need_c + 1):
            for a_top in range(need_r + 1):
                extra = {"left": a_left, "right": need_c - a_left, "top": a_top, "bottom": need_r - a_top}
                if any(extra[s] and ends[s] for s in SIDES):
                    continue  # the board visibly ends there
                placements += 1
                i = np.arange(lo[0] - a_left, hi[0] + extra["right"] + 1)
                j = np.arange(lo[1] - a_top, hi[1] + extra["bottom"] + 1)
                gi, gj = np.meshgrid(i, j)
                full = np.column_stack([gi.ravel(), gj.ravel()]).astype(np.float64)
                out = ~judge.inside(full)
                if not out.any():
                    return ()  # this placement fits in the image: a detector must decide
                uv = model(full[out])
                with np.errstate(invalid="ignore"):
                    cut.update(name for name, hit in (
                        ("left", np.any(uv[:, 0] < BORDER_PX)), ("right", np.any(uv[:, 0] > w - 1 - BORDER_PX)),
                        ("top", np.any(uv[:, 1] < BORDER_PX)), ("bottom", np.any(uv[:, 1] > h - 1 - BORDER_PX)),
                    ) if hit)
                if np.isnan(uv).any():
                    cut.update(s for s in SIDES if extra[s])
    if not placements:
        return ()
    return tuple(s for s in SIDES if s in cut)
