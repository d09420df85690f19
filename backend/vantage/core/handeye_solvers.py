"""The closed-form hand-eye solvers: every OpenCV solver on one data set, with its board-centre error.

Frames and units as in `vantage.core.handeye` (the eye-to-hand form; eye-in-hand is solved as its dual):
base_from_flange F_i (robot base frame, mm), cam_from_board C_i (OpenCV camera frame, mm); each solver gives
base_from_cam B and flange_from_board X (4×4, mm), scored by the mean board-centre error (mm, base frame).
`calibrateRobotWorldHandEye` (Shah, Li) and `calibrateHandEye` (Tsai, Park, Horaud, Andreff, Daniilidis; its
flange_from_board then the rotation-averaged X_i = F_i⁻¹·B·C_i). Andreff's, Park's, Horaud's and Daniilidis' are
solved in numpy over every stop pair at once (`andreff`, `handeye_closed_forms`), OpenCV's call deciding where
their systems are ill-conditioned. A solver that raises, returns NaN or an
improper rotation is reported as failed with the reason, one whose error is more than `OUTLIER_FACTOR` × the
best + 1 mm as an outlier.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vantage.core import handeye_closed_forms as closed_forms
from vantage.core.handeye_refine import Mat4, invert, rigid
from vantage.core.rotation import rotation_angle

#: name → (OpenCV function family, method constant)
SOLVERS: dict[str, tuple[str, int]] = {
    "shah": ("robot_world", cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH),
    "li": ("robot_world", cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI),
    "tsai": ("hand_eye", cv2.CALIB_HAND_EYE_TSAI),
    "park": ("hand_eye", cv2.CALIB_HAND_EYE_PARK),
    "horaud": ("hand_eye", cv2.CALIB_HAND_EYE_HORAUD),
    "andreff": ("hand_eye", cv2.CALIB_HAND_EYE_ANDREFF),
    "daniilidis": ("hand_eye", cv2.CALIB_HAND_EYE_DANIILIDIS),
}
OUTLIER_FACTOR = 10.0


def rotation_angle_deg(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """Angle, deg, of the rotation R_a·R_bᵀ (`rotation.rotation_angle`: atan2, exact to round-off for the small
    angles between two estimates of one rotation, where acos of the trace loses about half the digits)."""
    return math.degrees(rotation_angle(np.asarray(R_a) @ np.asarray(R_b).T))


def _is_rotation(R: NDArray[np.float64], tol: float = 1e-6) -> bool:
    return bool(np.all(np.isfinite(R)) and np.allclose(R @ R.T, np.eye(3), atol=tol)
                and abs(np.linalg.det(R) - 1.0) < tol)


def _project_to_rotation(M: NDArray[np.float64]) -> NDArray[np.float64]:
    """Nearest proper rotation (Frobenius) to a 3×3 matrix, e.g. a mean of rotations."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R: NDArray[np.float64] = U @ D @ Vt
    return R


@dataclass(frozen=True)
class SolverResult:
    """One closed-form solver's answer (`ok`), or why it failed (`reason`). Transforms 4×4, mm, of the
    eye-to-hand form (for eye_in_hand: flange_from_cam in `base_from_cam`, base_from_board in
    `flange_from_board`, the dual problem); `overall_mm`: the mean board-centre error its pair leaves."""

    name: str
    ok: bool
    reason: str | None = None
    base_from_cam: Mat4 | None = None
    flange_from_board: Mat4 | None = None
    overall_mm: float | None = None
    outlier: bool = False


def _average_flange_from_board(flange_from_base: NDArray[np.float64], base_from_cam: Mat4,
                               cam_from_board: NDArray[np.float64]) -> Mat4:
    X = flange_from_base @ base_from_cam @ cam_from_board
    return rigid(_project_to_rotation(X[:, :3, :3].sum(axis=0)), X[:, :3, 3].mean(axis=0))


class _SolverInput:
    """What every solver reads of one data set, prepared once: flange_from_base_i = base_from_flange_i⁻¹ and
    board_from_cam_i = cam_from_board_i⁻¹ (n, 4, 4) mm, and the rotation and translation lists OpenCV takes."""

    def __init__(self, base_from_flange: NDArray[np.float64], cam_from_board: NDArray[np.float64]) -> None:
        self.cam_from_board = cam_from_board
        self.flange_from_base = invert(base_from_flange)
        self.board_from_cam = invert(cam_from_board)
        self.flange_lists = list(self.flange_from_base[:, :3, :3]), list(self.flange_from_base[:, :3, 3:])
        self.cam_lists = list(cam_from_board[:, :3, :3]), list(cam_from_board[:, :3, 3:])
        self.board_lists = list(self.board_from_cam[:, :3, :3]), list(self.board_from_cam[:, :3, 3:])


def _run_solver(name: str, base_from_flange: NDArray[np.float64], cam_from_board: NDArray[np.float64],
                given: _SolverInput | None = None) -> tuple[Mat4, Mat4]:
    """(base_from_cam, flange_from_board) of one OpenCV solver; raises on failure (any exception). `given`: the
    inputs prepared once for every solver (`_SolverInput` of the same poses)."""
    family, method = SOLVERS[name]
    inp = given if given is not None else _SolverInput(base_from_flange, cam_from_board)
    if family == "robot_world":
        R_cb, t_cb, R_bf, t_bf = cv2.calibrateRobotWorldHandEye(*inp.board_lists, *inp.flange_lists, method=method)
        cam_from_base = rigid(R_cb, t_cb)
        board_from_flange = rigid(R_bf, t_bf)
        base_from_cam, flange_from_board = invert(cam_from_base), invert(board_from_flange)
    else:
        numpy_form = andreff if name == "andreff" else closed_forms.METHODS.get(name)
        found = numpy_form(inp.flange_from_base, cam_from_board) if numpy_form is not None else None
        R, t = found if found is not None else cv2.calibrateHandEye(*inp.flange_lists, *inp.cam_lists, method=method)
        base_from_cam = rigid(R, t)
        flange_from_board = _average_flange_from_board(inp.flange_from_base, base_from_cam, cam_from_board)
    for label, T in (("base_from_cam", base_from_cam), ("flange_from_board", flange_from_board)):
        if not np.all(np.isfinite(T)):
            raise ValueError(f"{label} is not finite")
        if not _is_rotation(T[:3, :3], 1e-4):
            raise ValueError(f"{label} has no proper rotation (det {np.linalg.det(T[:3, :3]):.3g})")
    return base_from_cam, flange_from_board


#: `andreff` solves its least squares itself only below this condition number of the system (2-norm); above
#: it (pure translations, rotations about one axis) OpenCV's own solve decides, failures and messages included.
ANDREFF_MAX_CONDITION = 1e6


def andreff(gripper2base: NDArray[np.float64], target2cam: NDArray[np.float64]) -> tuple[Mat4, Mat4] | None:
    """OpenCV's ``calibrateHandEye`` with ``CALIB_HAND_EYE_ANDREFF`` (Andreff, Horaud, Espiau 1999, as OpenCV
    writes it): (R (3, 3), t (3, 1) mm) of cam2gripper from the (n, 4, 4) gripper2base and target2cam poses, mm
    — the same linear system over every stop pair i < j (Hg_ij = Hg_j⁻¹·Hg_i, Hc_ij = Hc_j·Hc_i⁻¹: rows
    I₉ − Rg_ij ⊗ Rc_ij, and I₃ ⊗ tc_ijᵀ, I₃ − Rg_ij against tg_ij) and the same normalisation of its rotation
    (the cube root of |det|, then the nearest rotation by SVD, a reflection flipped). Its least-squares minimum
    is found by a Householder QR of the (12·n(n−1)/2, 12) system instead of OpenCV's SVD pseudo-inverse
    (the same minimum: ≈ 1 ms where OpenCV takes ≈ 12 ms on 30 stops, its 435 pairs; the two agree to ≈ 1e-13
    relative). None — for OpenCV's own call — when the system's condition number exceeds
    `ANDREFF_MAX_CONDITION` or its rotation's determinant is under float32's ε (OpenCV's "determinant(R) is
    null"): there OpenCV's answer, or its error, is the one reported."""
    Rg, tg, Rc, tc = closed_forms.motions(gripper2base, target2cam)
    k = len(Rg)
    A = np.zeros((k, 12, 12))
    A[:, :9, :9] = np.eye(9) - np.einsum("pac,pbd->pabcd", Rg, Rc).reshape(k, 9, 9)  # kron(Rg, Rc)
    for row in range(3):
        A[:, 9 + row, 3 * row:3 * row + 3] = tc  # kron(I₃, tcᵀ)
    A[:, 9:, 9:] = np.eye(3) - Rg
    B = np.zeros((k, 12))
    B[:, 9:] = tg
    if not (np.isfinite(A).all() and np.isfinite(B).all()):
        return None
    Q, R_qr = np.linalg.qr(A.reshape(-1, 12))
    sv = np.linalg.svd(R_qr, compute_uv=False)
    if not sv[-1] > sv[0] / ANDREFF_MAX_CONDITION:
        return None
    X = np.linalg.solve(R_qr, Q.T @ B.reshape(-1))
    R = X[:9].reshape(3, 3)
    det = float(np.linalg.det(R))
    if not abs(det) >= float(np.finfo(np.float32).eps):
        return None
    R = math.copysign(abs(1.0 / det) ** (1.0 / 3.0), det) * R
    u, _, vt = np.linalg.svd(R)
    rot = u @ vt
    if np.linalg.det(rot) < 0:
        rot = u @ np.diag([1.0, 1.0, -1.0]) @ vt
    return rot, X[9:12].reshape(3, 1)


def centre_errors(base_from_cam: Mat4, flange_from_board: Mat4, base_from_flange: NDArray[np.float64],
                  cam_from_board: NDArray[np.float64], centre_board_mm: ArrayLike) -> NDArray[np.float64]:
    """(n, 3) base-frame error per stop, mm: base_from_cam·cam_from_board_i·c − base_from_flange_i·flange_from_board·c.

    `base_from_flange`, `cam_from_board` (n, 4, 4) mm; `centre_board_mm` (3,) the board point c (board frame)."""
    c = np.append(np.asarray(centre_board_mm, dtype=np.float64).reshape(3), 1.0)
    seen = np.einsum("ij,njk,k->ni", base_from_cam, cam_from_board, c)
    robot = np.einsum("nij,jk,k->ni", base_from_flange, flange_from_board, c)
    errors: NDArray[np.float64] = (seen - robot)[:, :3]
    return errors


def closed_form(base_from_flange: NDArray[np.float64], cam_from_board: NDArray[np.float64],
                centre_board_mm: ArrayLike, solvers: tuple[str, ...] = tuple(SOLVERS)) -> dict[str, SolverResult]:
    """Every solver's (base_from_cam, flange_from_board) with its mean board-centre error, or its failure."""
    out: dict[str, SolverResult] = {}
    with np.errstate(all="ignore"):
        given = _SolverInput(base_from_flange, cam_from_board)
    for name in solvers:
        try:
            with np.errstate(all="ignore"):
                B, X = _run_solver(name, base_from_flange, cam_from_board, given)
            err = centre_errors(B, X, base_from_flange, cam_from_board, centre_board_mm)
            overall = float(np.mean(np.linalg.norm(err, axis=1)))
            if not math.isfinite(overall):
                raise ValueError("the board-centre error is not finite")
            out[name] = SolverResult(name, True, None, B, X, overall)
        except (cv2.error, ValueError, np.linalg.LinAlgError) as exc:
            msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
            out[name] = SolverResult(name, False, f"{type(exc).__name__}: {msg}"[:300])
    healthy = [s for s in out.values() if s.ok]
    if healthy:
        best = min(s.overall_mm for s in healthy if s.overall_mm is not None)
        for name, s in list(out.items()):
            if s.ok and s.overall_mm is not None and s.overall_mm > OUTLIER_FACTOR * best + 1.0:
                out[name] = SolverResult(name, True, f"implausible: board-centre error {s.overall_mm:.4g} mm, the "
                                         f"best solver's {best:.4g} mm", s.base_from_cam, s.flange_from_board,
                                         s.overall_mm, outlier=True)
    return out
