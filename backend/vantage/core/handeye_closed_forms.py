"""OpenCV's `calibrateHandEye` closed forms of Park, Horaud and Daniilidis in numpy, every stop pair at once.

OpenCV builds each method's system pair by pair (i < j, 435 pairs for 30 stops) with a few small `Mat`s each, so a
call costs 4–6 ms there; here the pairs are arrays and one call costs ≈ 0.6–1.2 ms. Tsai's stays OpenCV's: the
installed OpenCV's answer differs from what its published source computes by ≈ 5e-7 (a transcription of that source
agrees with this module's to 1e-15), so a port could not be held to OpenCV's own figures. Each function is the
method as OpenCV writes it (calib3d/src/calibration_handeye.cpp: the same motions Hg_ij = Hg_j⁻¹·Hg_i, Hc_ij =
Hc_j·Hc_i⁻¹, the same quaternion conventions, branches and normalisations, its least squares `solve(…, DECOMP_SVD)`
as numpy's minimum-norm `lstsq`), so it finds the same answer to rounding (tests: ≤ 1e-12 of OpenCV's on
well-conditioned stops). Where a system is ill-conditioned or not finite it returns None, and the caller asks
OpenCV, whose answer (or error) is then the one reported, as `handeye_solvers.andreff` does.

Inputs as OpenCV's: gripper2base Hg (n, 4, 4) and target2cam Hc (n, 4, 4), mm (the hand-eye module passes
flange_from_base and cam_from_board). Output: (R (3, 3), t (3, 1) mm) of cam2gripper.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vantage.core.handeye_replicates import skew

F64 = NDArray[np.float64]
Solution = tuple[F64, F64]

#: Above this condition number (2-norm) of a least-squares system, or below this relative gap between the
#: eigenvalues or singular values a method picks, OpenCV's own call decides (pure translations, rotations about
#: one axis: where the answer is not determined, its value is OpenCV's to give).
MAX_CONDITION = 1e6


def motions(Hg: F64, Hc: F64) -> tuple[F64, F64, F64, F64]:
    """Every pair i < j in OpenCV's order (i major): (Rg_ij, tg_ij mm, Rc_ij, tc_ij mm) of Hg_ij = Hg_j⁻¹·Hg_i and
    Hc_ij = Hc_j·Hc_i⁻¹ — (K, 3, 3) and (K, 3) — of gripper2base Hg and target2cam Hc (n, 4, 4) mm."""
    i, j = np.triu_indices(len(Hg), 1)
    Rgj_t = np.swapaxes(Hg[j, :3, :3], 1, 2)
    Rg = Rgj_t @ Hg[i, :3, :3]
    tg = np.einsum("pab,pb->pa", Rgj_t, Hg[i, :3, 3] - Hg[j, :3, 3])
    Rc = Hc[j, :3, :3] @ np.swapaxes(Hc[i, :3, :3], 1, 2)
    tc = Hc[j, :3, 3] - np.einsum("pab,pb->pa", Rc, Hc[i, :3, 3])
    return Rg, tg, Rc, tc


def _rot2quat(R: F64) -> F64:
    """(K, 4) unit quaternions (w, x, y, z) of rotations (K, 3, 3): OpenCV's `rot2quat`, its four branches."""
    m = R
    trace = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    q = np.empty((len(R), 4))
    with np.errstate(invalid="ignore", divide="ignore"):  # each branch is computed everywhere, kept where it holds
        S0 = np.sqrt(trace + 1.0) * 2
        S1 = np.sqrt(1.0 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2]) * 2
        S2 = np.sqrt(1.0 + m[:, 1, 1] - m[:, 0, 0] - m[:, 2, 2]) * 2
        S3 = np.sqrt(1.0 + m[:, 2, 2] - m[:, 0, 0] - m[:, 1, 1]) * 2
        d21, d02, d10 = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]
        s01, s02, s12 = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
        branches = [
            (trace > 0, np.stack([0.25 * S0, d21 / S0, d02 / S0, d10 / S0], 1)),
            ((m[:, 0, 0] > m[:, 1, 1]) & (m[:, 0, 0] > m[:, 2, 2]),
             np.stack([d21 / S1, 0.25 * S1, s01 / S1, s02 / S1], 1)),
            (m[:, 1, 1] > m[:, 2, 2], np.stack([d02 / S2, s01 / S2, 0.25 * S2, s12 / S2], 1)),
            (np.ones(len(R), dtype=bool), np.stack([d10 / S3, s02 / S3, s12 / S3, 0.25 * S3], 1)),
        ]
    todo = np.ones(len(R), dtype=bool)
    for cond, value in branches:
        take = todo & cond
        q[take] = value[take]
        todo &= ~cond
    return q


def _qmult(s: F64, t: F64) -> F64:
    """(K, 4) quaternion products s·t (w, x, y, z), OpenCV's `qmult`."""
    s0, s1, s2, s3 = s.T
    t0, t1, t2, t3 = t.T
    return np.stack([s0 * t0 - s1 * t1 - s2 * t2 - s3 * t3, s0 * t1 + s1 * t0 + s2 * t3 - s3 * t2,
                     s0 * t2 - s1 * t3 + s2 * t0 + s3 * t1, s0 * t3 + s1 * t2 - s2 * t1 + s3 * t0], 1)


def _quat2rot(q: F64) -> F64:
    """(3, 3) rotation of a unit quaternion (w, x, y, z), OpenCV's `quat2rot`."""
    qw, qx, qy, qz = q
    return np.array([[1 - 2 * qy * qy - 2 * qz * qz, 2 * qx * qy - 2 * qz * qw, 2 * qx * qz + 2 * qy * qw],
                     [2 * qx * qy + 2 * qz * qw, 1 - 2 * qx * qx - 2 * qz * qz, 2 * qy * qz - 2 * qx * qw],
                     [2 * qx * qz - 2 * qy * qw, 2 * qy * qz + 2 * qx * qw, 1 - 2 * qx * qx - 2 * qy * qy]])


def _lstsq(A: F64, b: F64) -> F64 | None:
    """The minimum-norm least-squares solution of A·x = b (OpenCV's `solve(…, DECOMP_SVD)`), or None when A's
    condition number passes `MAX_CONDITION` or anything is not finite."""
    if not (np.isfinite(A).all() and np.isfinite(b).all()):
        return None
    x, _, rank, sv = np.linalg.lstsq(A, b, rcond=None)
    if rank < A.shape[1] or not sv[-1] > sv[0] / MAX_CONDITION:
        return None
    out: F64 = np.asarray(x, dtype=np.float64)
    return out


def _translation(Rg: F64, tg: F64, tc: F64, R: F64) -> F64 | None:
    """t (3, 1) mm of (I − Rg_ij)·t = tg_ij − R·tc_ij over every pair (Park's and Horaud's second step)."""
    t = _lstsq((np.eye(3) - Rg).reshape(-1, 3), (tg - tc @ R.T).reshape(-1))
    return None if t is None else t.reshape(3, 1)


def _finite(Hg: F64, Hc: F64) -> bool:
    return bool(np.isfinite(Hg).all() and np.isfinite(Hc).all()) and len(Hg) >= 3


def _rodrigues(R: F64) -> F64 | None:
    """(K, 3) rotation vectors rad of rotations (K, 3, 3) as `cv2.Rodrigues` computes them (θ = acos of the
    trace's cosine, the axis from the skew part; a turn under 1e-5 rad is no turn), or None where one is within
    that of a half turn (OpenCV's own branch there)."""
    r = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1)
    s = np.sqrt((r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1] + r[:, 2] * r[:, 2]) * 0.25)
    c = np.clip((R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1) * 0.5, -1.0, 1.0)
    tiny = s < 1e-5
    if np.any(tiny & (c <= 0)):
        return None
    theta = np.arccos(c)
    out: F64 = np.where(tiny[:, None], 0.0, r * (theta / (2 * np.where(tiny, 1.0, s)))[:, None])
    return out


def park(Hg: F64, Hc: F64) -> Solution | None:
    """Park and Martin (1994), as OpenCV writes it: R = (MᵀM)^−½·Mᵀ with M = Σ b·aᵀ of the pairs' rotation
    vectors (a the gripper's, b the camera's), then the translation as Horaud's."""
    if not _finite(Hg, Hc):
        return None
    Rg, tg, Rc, tc = motions(Hg, Hc)
    a, b = _rodrigues(Rg), _rodrigues(Rc)
    if a is None or b is None:
        return None
    M = b.T @ a
    ev, vec = np.linalg.eigh(M.T @ M)
    if not ev[0] > ev[-1] / MAX_CONDITION**2:
        return None
    R = vec @ np.diag(1.0 / np.sqrt(ev)) @ vec.T @ M.T
    t = _translation(Rg, tg, tc, R)
    return None if t is None else (R, t)


def horaud(Hg: F64, Hc: F64) -> Solution | None:
    """Horaud and Dornaika (1995), as OpenCV writes it: the rotation's quaternion is the eigenvector of the least
    eigenvalue of Σ (Q(qg) − W(qc))ᵀ(Q(qg) − W(qc)), then the translation by least squares."""
    if not _finite(Hg, Hc):
        return None
    Rg, tg, Rc, tc = motions(Hg, Hc)
    qg, qc = _rot2quat(Rg), _rot2quat(Rc)
    r0, rx, ry, rz = qg.T
    Q = np.stack([np.stack([r0, -rx, -ry, -rz], 1), np.stack([rx, r0, -rz, ry], 1),
                  np.stack([ry, rz, r0, -rx], 1), np.stack([rz, -ry, rx, r0], 1)], 1)
    r0, rx, ry, rz = qc.T
    W = np.stack([np.stack([r0, -rx, -ry, -rz], 1), np.stack([rx, r0, rz, -ry], 1),
                  np.stack([ry, -rz, r0, rx], 1), np.stack([rz, ry, -rx, r0], 1)], 1)
    D = Q - W
    A = np.einsum("kba,kbc->ac", D, D)
    ev, vec = np.linalg.eigh(A)  # ascending: the least first
    if not ev[1] - ev[0] > ev[-1] / MAX_CONDITION:
        return None
    R = _quat2rot(vec[:, 0])
    t = _translation(Rg, tg, tc, R)
    return None if t is None else (R, t)


def daniilidis(Hg: F64, Hc: F64) -> Solution | None:
    """Daniilidis (1999), as OpenCV writes it: the dual quaternion in the span of the two least right singular
    vectors of the (6K, 8) system of every pair, scaled to unit norm by the root of its quadratic."""
    if not _finite(Hg, Hc):
        return None
    Rg, tg, Rc, tc = motions(Hg, Hc)
    qa, qb = _rot2quat(Rg), _rot2quat(Rc)
    zero = np.zeros((len(qa), 1))
    qa_p = 0.5 * _qmult(np.hstack([zero, tg]), qa)
    qb_p = 0.5 * _qmult(np.hstack([zero, tc]), qb)
    a, b, ap, bp = qa[:, 1:], qb[:, 1:], qa_p[:, 1:], qb_p[:, 1:]
    T = np.zeros((len(qa), 6, 8))
    T[:, :3, 0], T[:, :3, 1:4] = a - b, skew(a + b)
    T[:, 3:, 0], T[:, 3:, 1:4] = ap - bp, skew(ap + bp)
    T[:, 3:, 4], T[:, 3:, 5:8] = a - b, skew(a + b)
    _, sv, vt = np.linalg.svd(T.reshape(-1, 8), full_matrices=False)
    if not sv[5] > sv[0] / MAX_CONDITION:  # a null space wider than two: the motions do not determine it
        return None
    v = vt.T
    u1, v1, u2, v2 = v[:4, 6], v[4:, 6], v[:4, 7], v[4:, 7]
    qa_, qb_, qc_ = float(u1 @ v1), float(u1 @ v2 + u2 @ v1), float(u2 @ v2)
    disc = qb_ * qb_ - 4 * qa_ * qc_
    if qa_ == 0.0 or not disc >= 0.0:
        return None
    s1, s2 = (-qb_ + np.sqrt(disc)) / (2 * qa_), (-qb_ - np.sqrt(disc)) / (2 * qa_)
    uu, uv, vv = float(u1 @ u1), float(u1 @ u2), float(u2 @ u2)
    sol1, sol2 = s1 * s1 * uu + 2 * s1 * uv + vv, s2 * s2 * uu + 2 * s2 * uv + vv
    s, val = (s1, sol1) if sol1 > sol2 else (s2, sol2)
    if not val > 0.0:
        return None
    lambda2 = np.sqrt(1.0 / val)
    dualq = s * lambda2 * v[:, 6] + lambda2 * v[:, 7]
    q, q_p = dualq[:4], dualq[4:]
    R = _quat2rot(q)
    t = 2 * _qmult(q_p[None], (q * np.array([1.0, -1.0, -1.0, -1.0]))[None])[0, 1:]
    return (R, t.reshape(3, 1)) if np.isfinite(R).all() and np.isfinite(t).all() else None


#: The solver's name (`handeye_solvers.SOLVERS`) → its numpy form.
METHODS = {"park": park, "horaud": horaud, "daniilidis": daniilidis}
