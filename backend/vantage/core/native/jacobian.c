/* The rows of the reprojection Jacobian and the residuals that `ReplicateSolver._chunk_blocks` (vantage/core/
   calibration_replicates.py) builds for the jackknife's and the joint LM's normal equations, in one pass over the
   corners instead of ≈ 60 numpy passes: every expression is its numpy reference's, operand for operand and in
   the same order (compiled with -ffp-contract=off, no fast-math), so every value is the same to the bit (tests).

   Frames and units: camera-frame points mm, intrinsics px (fx, fy, cx, cy; OpenCV's distortion order k1 k2
   p1 p2 [k3 [k4 k5 k6]], no skew), image points px.

   `vantage_survey_rows` does the same for the planner's survey (vantage/core/plan_jacobian.py's `Pinhole`,
   `write_jacobian` and `_write_intrinsics`): the corners' pixels and their jacobian columns. */
#include <stdint.h>

/* Bumped with every change of a signature or of what a function computes; the loader (native/__init__.py)
   takes a library of its own version only. */
int64_t vantage_native_abi(void) { return 4; }

/* Under g models theta (g, 4 + m): fx, fy, cx, cy px and m ≤ 8 distortion coefficients, of M corners with
   camera-frame points p (g, M, 3) mm (= R·P + t) and their rotated board points q (g, M, 3) mm (= R·P), detected at
   img (M, 2) px: J (g, M, 2, 10 + m), each corner's rows ∂(u, v)/∂(fx, fy, cx, cy, dist…, δω rad, δt mm) for a pose
   step R ← Rod(δω)·R, t ← t + δt, and res (g, M, 2) px = img − projection. Every array C-contiguous. */
void vantage_jacobian_rows(int64_t g, int64_t M, int64_t m, const double *theta, const double *p,
                           const double *q, const double *img, double *J, double *res)
{
    const int64_t ni = 4 + m, k = ni + 6;
    for (int64_t j = 0; j < g; ++j) {
        const double *th = theta + j * ni;
        const double fx = th[0], fy = th[1], cx = th[2], cy = th[3];
        double kk[8] = {0, 0, 0, 0, 0, 0, 0, 0};
        for (int64_t c = 0; c < m; ++c) kk[c] = th[4 + c];
        const double k1 = kk[0], k2 = kk[1], p1 = kk[2], p2 = kk[3], k3 = kk[4], k4 = kk[5], k5 = kk[6], k6 = kk[7];
        const double nfx = -fx, nfy = -fy;
        const double two_k2 = 2 * k2, three_k3 = 3 * k3, two_k5 = 2 * k5, three_k6 = 3 * k6;
        const double two_p1 = 2 * p1, two_p2 = 2 * p2, six_p1 = 6 * p1, six_p2 = 6 * p2;
        for (int64_t i = 0; i < M; ++i) {
            const double *pp = p + (j * M + i) * 3, *qq = q + (j * M + i) * 3;
            double *ju = J + (j * M + i) * 2 * k, *jv = ju + k;
            const double z = pp[2];
            const double x = pp[0] / z, y = pp[1] / z;
            const double r2 = x * x + y * y;
            const double a = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));
            const double b = 1 + r2 * (k4 + r2 * (k5 + r2 * k6));
            const double radial = a / b;
            /* intrinsics columns (reposing._intrinsics_columns) */
            const double r4 = r2 * r2, r6 = r4 * r2;
            const double xy2 = (2 * x) * y;
            const double xd_i = ((x * radial) + (p1 * xy2)) + (p2 * (r2 + ((2 * x) * x)));
            const double yd_i = ((y * radial) + (p1 * (r2 + ((2 * y) * y)))) + (p2 * xy2);
            ju[0] = xd_i; ju[1] = 0.0; ju[2] = 1.0; ju[3] = 0.0;
            jv[0] = 0.0; jv[1] = yd_i; jv[2] = 0.0; jv[3] = 1.0;
            const double fxx = fx * x, fyy = fy * y;
            const double inv_b = 1.0 / b, minus_radial_b = (-radial) / b;
            for (int64_t c = 0; c < m; ++c) {
                if (c == 2) {
                    ju[6] = fx * xy2;
                    jv[6] = fy * (r2 + ((2 * y) * y));
                } else if (c == 3) {
                    ju[7] = fx * (r2 + ((2 * x) * x));
                    jv[7] = fy * xy2;
                } else {
                    const double pw = (c == 0 || c == 5) ? r2 : (c == 1 || c == 6) ? r4 : r6;
                    const double dr = pw * (c < 5 ? inv_b : minus_radial_b);
                    ju[4 + c] = fxx * dr;
                    jv[4 + c] = fyy * dr;
                }
            }
            /* projection and its Jacobian in the point (reposing.project_with_jacobian) */
            const double d_radial = ((k1 + r2 * (two_k2 + three_k3 * r2)) * b - a * (k4 + r2 * (two_k5 + three_k6 * r2)))
                                    / (b * b);
            const double xd = ((x * radial) + ((two_p1 * x) * y)) + (p2 * (r2 + ((2 * x) * x)));
            const double yd = ((y * radial) + (p1 * (r2 + ((2 * y) * y)))) + ((two_p2 * x) * y);
            const double dxd_dx = ((radial + (((2 * x) * x) * d_radial)) + (two_p1 * y)) + (six_p2 * x);
            const double cross = ((((2 * x) * y) * d_radial) + (two_p1 * x)) + (two_p2 * y);
            const double dyd_dy = ((radial + (((2 * y) * y) * d_radial)) + (six_p1 * y)) + (two_p2 * x);
            const double a00 = (fx * dxd_dx) / z, a01 = (fx * cross) / z;
            const double a02 = (nfx * ((dxd_dx * x) + (cross * y))) / z;
            const double a10 = (fy * cross) / z, a11 = (fy * dyd_dy) / z;
            const double a12 = (nfy * ((cross * x) + (dyd_dy * y))) / z;
            double *rr = res + (j * M + i) * 2;
            rr[0] = img[2 * i] - ((fx * xd) + cx);
            rr[1] = img[2 * i + 1] - ((fy * yd) + cy);
            /* rotation columns: R·P × ∂(u, v)/∂p */
            const double qx = qq[0], qy = qq[1], qz = qq[2];
            ju[ni] = (qy * a02) - (qz * a01);
            ju[ni + 1] = (qz * a00) - (qx * a02);
            ju[ni + 2] = (qx * a01) - (qy * a00);
            jv[ni] = (qy * a12) - (qz * a11);
            jv[ni + 1] = (qz * a10) - (qx * a12);
            jv[ni + 2] = (qx * a11) - (qy * a10);
            ju[ni + 3] = a00; ju[ni + 4] = a01; ju[ni + 5] = a02;
            jv[ni + 3] = a10; jv[ni + 4] = a11; jv[ni + 5] = a12;
        }
    }
}

/* numpy's pairwise sum (`DOUBLE_pairwise_sum`, numpy/_core/src/umath/loops_utils.h.src) of n doubles: the order in
   which `np.add.reduce` adds a contiguous run, so the sum is numpy's to the bit. */
static double pairwise_sum(const double *a, int64_t n)
{
    if (n < 8) {
        double res = 0.;
        for (int64_t i = 0; i < n; ++i) res += a[i];
        return res;
    }
    if (n <= 128) {
        double r[8];
        int64_t i;
        for (int j = 0; j < 8; ++j) r[j] = a[j];
        for (i = 8; i < n - (n % 8); i += 8)
            for (int j = 0; j < 8; ++j) r[j] += a[i + j];
        double res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; ++i) res += a[i];
        return res;
    }
    int64_t n2 = n / 2;
    n2 -= n2 % 8;
    return pairwise_sum(a, n2) + pairwise_sum(a + n2, n - n2);
}

/* Each view's cost px² under g models from the residuals res (g, M, 2) px of its corners [starts[i], starts[i + 1])
   (the last to M): `np.add.reduceat(np.sum(res * res, axis=2), starts, axis=1)` to the bit (the first square of a
   run, then the pairwise sum of the rest added to it; an empty run takes its first square, as reduceat does).
   scratch: M doubles. cost (g, n), C-contiguous. */
void vantage_view_costs(int64_t g, int64_t M, int64_t n, const double *res, const int64_t *starts, double *scratch,
                        double *cost)
{
    for (int64_t j = 0; j < g; ++j) {
        const double *rr = res + j * M * 2;
        for (int64_t i = 0; i < M; ++i) scratch[i] = rr[2 * i] * rr[2 * i] + rr[2 * i + 1] * rr[2 * i + 1];
        for (int64_t v = 0; v < n; ++v) {
            const int64_t lo = starts[v], hi = v + 1 < n ? starts[v + 1] : M;
            cost[j * n + v] = hi > lo + 1 ? scratch[lo] + pairwise_sum(scratch + lo + 1, hi - lo - 1) : scratch[lo];
        }
    }
}

/* One stop-replicate-corner of `handeye_replicates._normal_equations`: the camera-frame point, its projection and
   ∂(u, v)/∂p (`_project`: the rational terms' branch taken as `radial_only` says), written as that numpy code
   writes them. Returns r² (finite or not) for the caller's check. */
static double handeye_point(const double *R, const double *t, const double *Pc, int64_t planar, const double *K,
                            const double *k, int64_t radial_only, double *uv, double du[3], double dv[3],
                            double xyz[3])
{
    double c[3];
    for (int i = 0; i < 3; ++i) {
        double s = R[3 * i] * Pc[0];
        s += R[3 * i + 1] * Pc[1];
        if (!planar) s += R[3 * i + 2] * Pc[2];
        s += t[i];
        c[i] = s;
    }
    const double X = c[0], Y = c[1], Z = c[2];
    const double k1 = k[0], k2 = k[1], p1 = k[2], p2 = k[3], k3 = k[4], k4 = k[5], k5 = k[6], k6 = k[7];
    const double iz = 1.0 / Z;
    const double x = X * iz, y = Y * iz;
    const double x2 = x * x, y2 = y * y, xy = x * y;
    const double r2 = x2 + y2;
    const double num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    double radial, d_radial;
    if (radial_only) {
        radial = num;
        d_radial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
    } else {
        const double den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6));
        radial = num / den;
        const double d_num = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
        d_radial = (d_num * den - num * (k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2))) / (den * den);
    }
    const double xd = ((x * radial) + ((2.0 * p1) * xy)) + (p2 * (r2 + (2.0 * x2)));
    const double yd = ((y * radial) + (p1 * (r2 + (2.0 * y2)))) + ((2.0 * p2) * xy);
    const double cross = (((2.0 * xy) * d_radial) + ((2.0 * p1) * x)) + ((2.0 * p2) * y);
    const double dxx = ((radial + ((2.0 * x2) * d_radial)) + ((2.0 * p1) * y)) + ((6.0 * p2) * x);
    const double dyy = ((radial + ((2.0 * y2) * d_radial)) + ((6.0 * p1) * y)) + ((2.0 * p2) * x);
    const double fx = K[0], s = K[1], cx = K[2], fy = K[4], cy = K[5];
    const double du_dx = ((fx * dxx) + (s * cross)) * iz, du_dy = ((fx * cross) + (s * dyy)) * iz;
    const double dv_dx = (fy * cross) * iz, dv_dy = (fy * dyy) * iz;
    uv[0] = ((fx * xd) + (s * yd)) + cx;
    uv[1] = (fy * yd) + cy;
    du[0] = du_dx; du[1] = du_dy; du[2] = -((du_dx * x) + (du_dy * y));
    dv[0] = dv_dx; dv[1] = dv_dy; dv[2] = -((dv_dx * x) + (dv_dy * y));
    xyz[0] = X; xyz[1] = Y; xyz[2] = Z;
    return r2;
}

/* The elementwise part of `handeye_replicates._normal_equations` (the hand-eye refinement's robust Gauss–Newton,
   soft-L1 loss of scale f px) for m replicates × n stops × N board points: cam_from_board Rc (m, n, 3, 3) and tc
   (m, n, 3) mm, board points P (N, 3) mm (`planar`: every P_z exactly 0, that term left out as there), the model K
   (3, 3) px with γ = K[0][1] and OpenCV's coefficients k (8,), detected corners observed (·, n, N, 2) px
   (`observed_stride` doubles from one replicate's to the next: 0 when all share them) and seen (m, n, N) as 0/1.
   Out, C-contiguous: J (m, n, 6, 2N) the rows ∂(u, v)/∂(φ, τ) of a camera-frame turn and shift, Jw = J·(w/z),
   wr = w·r (m, n, 2N) and root = √z (m, n, 2N), with r = projected − detected, z = 1 + (r/f)², w = seen/√z: the
   same bits as numpy's passes. Returns 1 when some r² was not finite and the rational terms are zero: then numpy
   takes its other branch for every point, and the caller calls again with `radial_only` 0. */
int64_t vantage_handeye_rows(int64_t m, int64_t n, int64_t N, const double *Rc, const double *tc, const double *P,
                             int64_t planar, const double *K, const double *k, int64_t radial_only,
                             const double *observed, int64_t observed_stride, const uint8_t *seen, double f,
                             double *J, double *Jw, double *wr, double *root)
{
    int64_t nonfinite = 0;
    for (int64_t a = 0; a < m; ++a) {
        for (int64_t s = 0; s < n; ++s) {
            const int64_t as = a * n + s;
            const double *R = Rc + as * 9, *t = tc + as * 3;
            const double *obs = observed + a * observed_stride + s * N * 2;
            const uint8_t *sn = seen + as * N;
            double *Jas = J + as * 12 * N, *Jwas = Jw + as * 12 * N, *wras = wr + as * 2 * N, *ras = root + as * 2 * N;
            for (int64_t c = 0; c < N; ++c) {
                double uv[2], du[3], dv[3], p[3];
                const double r2 = handeye_point(R, t, P + 3 * c, planar, K, k, radial_only, uv, du, dv, p);
                if (!(r2 - r2 == 0.0)) nonfinite = 1;  /* inf or NaN */
                const double X = p[0], Y = p[1], Z = p[2];
                const double *rows[2] = {du, dv};
                for (int row = 0; row < 2; ++row) {
                    const double *q = rows[row];
                    const double r = uv[row] - obs[2 * c + row];
                    const double rf = r / f;
                    const double z = 1.0 + rf * rf;
                    const double sq = __builtin_sqrt(z);
                    const double w = (sn[c] ? 1.0 : 0.0) / sq;
                    const double wz = w / z;
                    const int64_t at = row * N + c;
                    ras[at] = sq;
                    wras[at] = w * r;
                    const double col[6] = {(Y * q[2]) - (Z * q[1]), (Z * q[0]) - (X * q[2]), (X * q[1]) - (Y * q[0]),
                                           q[0], q[1], q[2]};
                    for (int e = 0; e < 6; ++e) {
                        Jas[e * 2 * N + at] = col[e];
                        Jwas[e * 2 * N + at] = col[e] * wz;
                    }
                }
            }
        }
    }
    return nonfinite && radial_only;
}

/* The planner survey's elementwise part for P = S·N corners of S stops (N corners each), as `plan_propagation.survey`
   computes it with numpy, to the bit: X_cam = v + t (a stop of `hide` moved to (0, 0, 1000) mm), `Pinhole`'s
   projection, each stop's smallest projected square side square (S,) px (`_smallest_square_px` of the stop's
   corners, row-major, `board_cols` a row: the least of the squared sides along the rows and across them, then its
   root; a NaN side makes it NaN, as numpy's minimum does), and the varying entries of the jacobian J (2, K, ·)
   (`write_jacobian`: the pose columns ω rad, δt mm, and the intrinsics `cols` (ncols,) in `_write_intrinsics`'
   numbering, column c of row r at J[(r·K + position[c])·stride + i]), the constant entries left as they are.

   v (3, P) mm: R·X_board, camera frame, components first; t (S, 3) mm; hide (S,) 0/1; m: fx, fy, cx, cy, γ px and
   k1 k2 p1 p2 k3 k4 k5 k6 (13); flags: 1 rational (`plan_jacobian.distortion`'s test), 2 fy tied to fx, 4 the
   squares only (J untouched); scratch: 2N doubles. Each branch numpy's code skips (a zero coefficient, no skew) is
   skipped here too, so the bits stay the same where ±0 would not.

   The corners go in blocks of at most SURVEY_BLOCK of one stop: the intermediates of a block in small arrays, then
   each output column written by one loop over the block (contiguous stores, as numpy's passes, but in the cache). */
#define SURVEY_BLOCK 128

/* `plan_propagation._smallest_square_px` of one stop: √ of the least squared side (du² + dv², px²) between
   neighbouring corners u, v (n,) px, row-major with `cols` a row (a row's next corner; the corner `cols` on). */
static double smallest_side(const double *u, const double *v, int64_t n, int64_t cols)
{
    double least = __builtin_inf();
    int nan = 0;
    const int64_t lags[2] = {1, cols};
    for (int pass = 0; pass < 2; ++pass) {
        const int64_t lag = lags[pass];
        for (int64_t i = 0; i + lag < n; ++i) {
            if (lag == 1 && i % cols == cols - 1) continue;  /* a row's end: no side (numpy's mask, both passes) */
            double sq = u[i + lag] - u[i];
            double dv = v[i + lag] - v[i];
            sq = sq * sq;
            dv *= dv;
            sq += dv;
            if (sq != sq) nan = 1;
            else if (sq < least) least = sq;
        }
    }
    return nan ? __builtin_nan("") : __builtin_sqrt(least);
}

void vantage_survey_rows(int64_t P, int64_t N, int64_t board_cols, const double *v, const double *t,
                         const uint8_t *hide, const double *m, int64_t flags, int64_t ncols, const int64_t *cols,
                         const int64_t *position, int64_t K, int64_t stride, double *J, double *scratch,
                         double *square)
{
    const double fx = m[0], fy = m[1], cx = m[2], cy = m[3], skew = m[4];
    const double k1 = m[5], k2 = m[6], p1 = m[7], p2 = m[8], k3 = m[9], k4 = m[10], k5 = m[11], k6 = m[12];
    const int rational = (flags & 1) != 0, tie_fy = (flags & 2) != 0, pixels_only = (flags & 4) != 0;
    const int tangential = p1 != 0 || p2 != 0, with_k3 = k3 != 0;
    const double skew_ratio = skew != 0 ? skew / fy : 0.0;
    const double two_k2 = 2 * k2, three_k3 = 3 * k3, two_k5 = 2 * k5, three_k6 = 3 * k6;
    const double two_p1 = 2 * p1, two_p2 = 2 * p2, six_p1 = 6 * p1, six_p2 = 6 * p2;
    const double fy_over_fx = fy / fx;
    const int64_t a = pixels_only ? 0 : position[0];
    double *Ju = J, *Jv = J + K * stride;
    double x[SURVEY_BLOCK], y[SURVEY_BLOCK], inv_z[SURVEY_BLOCK], r2[SURVEY_BLOCK], radial[SURVEY_BLOCK];
    double dradial[SURVEY_BLOCK], b[SURVEY_BLOCK], xd[SURVEY_BLOCK], yd[SURVEY_BLOCK], xx[SURVEY_BLOCK];
    double yy[SURVEY_BLOCK], two_xy[SURVEY_BLOCK], d[6][SURVEY_BLOCK];
    const int64_t S = N > 0 ? P / N : 0;
    for (int64_t s = 0; s < S; ++s) {
        const double t0 = t[3 * s], t1 = t[3 * s + 1], t2 = t[3 * s + 2];
        double *u_out = scratch, *v_out = scratch + N;  /* the stop's pixels, corner lo + j at [lo + j − s·N] */
        const int64_t first = s * N;
        for (int64_t lo = s * N; lo < (s + 1) * N; lo += SURVEY_BLOCK) {
            const int64_t n = (s + 1) * N - lo < SURVEY_BLOCK ? (s + 1) * N - lo : SURVEY_BLOCK;
            const double *v0 = v + lo, *v1 = v + P + lo, *v2 = v + 2 * P + lo;
            /* Pinhole */
            for (int64_t j = 0; j < n; ++j) {
                double X0 = v0[j] + t0, X1 = v1[j] + t1, X2 = v2[j] + t2;
                if (hide[s]) { X0 = 0.0; X1 = 0.0; X2 = 1000.0; }
                inv_z[j] = 1.0 / X2;
                x[j] = X0 * inv_z[j];
                y[j] = X1 * inv_z[j];
                xx[j] = x[j] * x[j];
                yy[j] = y[j] * y[j];
                two_xy[j] = 2 * (x[j] * y[j]);
                r2[j] = xx[j] + yy[j];
            }
            for (int64_t j = 0; j < n; ++j) {
                const double q = r2[j];
                const double ra = with_k3 ? 1 + q * (k1 + q * (k2 + q * k3)) : 1 + q * (k1 + q * k2);
                const double da = with_k3 ? k1 + q * (two_k2 + three_k3 * q) : k1 + q * two_k2;
                if (rational) {
                    b[j] = 1 + q * (k4 + q * (k5 + q * k6));
                    radial[j] = ra / b[j];
                    dradial[j] = (da * b[j] - ra * (k4 + q * (two_k5 + three_k6 * q))) / (b[j] * b[j]);
                } else {
                    radial[j] = ra;
                    dradial[j] = da;
                }
                xd[j] = x[j] * radial[j];
                yd[j] = y[j] * radial[j];
            }
            if (tangential)
                for (int64_t j = 0; j < n; ++j) {
                    xd[j] += p1 * two_xy[j];
                    xd[j] += p2 * (r2[j] + 2 * xx[j]);
                    yd[j] += p1 * (r2[j] + 2 * yy[j]);
                    yd[j] += p2 * two_xy[j];
                }
            for (int64_t j = 0; j < n; ++j) {
                double u = fx * xd[j] + cx;
                if (skew_ratio != 0) u += skew * yd[j];
                u_out[lo - first + j] = u;
                v_out[lo - first + j] = fy * yd[j] + cy;
            }
            if (pixels_only) continue;
            /* Pinhole.d_pixels_d_point: d[3·row + component] */
            for (int64_t j = 0; j < n; ++j) {
                double cross = two_xy[j] * dradial[j];
                if (two_p1 != 0) cross += two_p1 * x[j];
                if (two_p2 != 0) cross += two_p2 * y[j];
                double diagonal = radial[j] + (2 * xx[j]) * dradial[j];
                if (two_p1 != 0) diagonal += two_p1 * y[j];
                if (six_p2 != 0) diagonal += six_p2 * x[j];
                double scale = fx * inv_z[j];
                d[0][j] = scale * diagonal;
                d[1][j] = scale * cross;
                diagonal = radial[j] + (2 * yy[j]) * dradial[j];
                if (six_p1 != 0) diagonal += six_p1 * y[j];
                if (two_p2 != 0) diagonal += two_p2 * x[j];
                scale = fy * inv_z[j];
                d[4][j] = scale * diagonal;
                d[3][j] = scale * cross;
                d[2][j] = d[0][j] * (-x[j]);
                d[2][j] -= d[1][j] * y[j];
                d[5][j] = d[3][j] * (-x[j]);
                d[5][j] -= d[4][j] * y[j];
                if (skew_ratio != 0) {
                    d[0][j] += skew_ratio * d[3][j];
                    d[1][j] += skew_ratio * d[4][j];
                    d[2][j] += skew_ratio * d[5][j];
                }
            }
            /* write_jacobian: the δt columns, then ω_k = v[k+1]·d[k+2] − v[k+2]·d[k+1] */
            const double *vk[3] = {v0, v1, v2};
            for (int r = 0; r < 2; ++r) {
                double *row = r == 0 ? Ju : Jv;
                for (int c = 0; c < 3; ++c) {
                    double *out = row + (a + 3 + c) * stride + lo;
                    const double *dc = d[3 * r + c];
                    for (int64_t j = 0; j < n; ++j) out[j] = dc[j];
                }
                for (int k = 0; k < 3; ++k) {
                    const double *va = vk[(k + 1) % 3], *vb = vk[(k + 2) % 3];
                    const double *da = d[3 * r + (k + 2) % 3], *db = d[3 * r + (k + 1) % 3];
                    double *out = row + (a + k) * stride + lo;
                    for (int64_t j = 0; j < n; ++j) {
                        double w = va[j] * da[j];
                        w -= vb[j] * db[j];
                        out[j] = w;
                    }
                }
            }
            /* _write_intrinsics */
            for (int64_t k = 0; k < ncols; ++k) {
                const int64_t col = cols[k];
                double *ou = Ju + position[6 + k] * stride + lo, *ov = Jv + position[6 + k] * stride + lo;
                if (col == 0) {
                    for (int64_t j = 0; j < n; ++j) ou[j] = xd[j];
                    if (tie_fy)
                        for (int64_t j = 0; j < n; ++j) ov[j] = yd[j] * fy_over_fx;
                    continue;
                }
                if (col == 1) {
                    for (int64_t j = 0; j < n; ++j) ov[j] = yd[j];
                    continue;
                }
                if (col < 4) continue;  /* cx, cy: constant entries */
                const int64_t e = col - 4;
                if (!rational && (e == 0 || e == 1 || e == 4)) {  /* (fx·x, fy·y)·r²ⁿ */
                    for (int64_t j = 0; j < n; ++j) {
                        const double r4 = r2[j] * r2[j];
                        const double r2n = e == 0 ? r2[j] : e == 1 ? r4 : r4 * r2[j];
                        ou[j] = (fx * x[j]) * r2n;
                        ov[j] = (fy * y[j]) * r2n;
                    }
                } else if (e == 2) {
                    for (int64_t j = 0; j < n; ++j) {
                        ou[j] = fx * two_xy[j];
                        ov[j] = fy * (r2[j] + 2 * yy[j]);
                    }
                } else if (e == 3) {
                    for (int64_t j = 0; j < n; ++j) {
                        ou[j] = fx * (r2[j] + 2 * xx[j]);
                        ov[j] = fy * two_xy[j];
                    }
                } else {  /* Pinhole.d_pixels_d_intrinsic */
                    const int power = (e == 0 || e == 5) ? 1 : (e == 1 || e == 6) ? 2 : 3;
                    for (int64_t j = 0; j < n; ++j) {
                        const double q = r2[j];
                        const double r2n = power == 1 ? q : power == 2 ? q * q : (q * q) * q;
                        double f;
                        if (!rational) f = 0.0;  /* k4–k6 of a model that is not rational (e 0, 1, 4 above) */
                        else if (e == 0 || e == 1 || e == 4) f = r2n / b[j];
                        else f = ((-radial[j]) * r2n) / b[j];
                        ou[j] = fx * (x[j] * f);
                        ov[j] = fy * (y[j] * f);
                    }
                }
                if (skew_ratio != 0)
                    for (int64_t j = 0; j < n; ++j) ou[j] += skew_ratio * ov[j];
            }
        }
        square[s] = smallest_side(scratch, scratch + N, N, board_cols);
    }
}
