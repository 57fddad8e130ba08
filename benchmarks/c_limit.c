/* The compiled-C limit of the cart-pendulum benchmarks (benchmarks/c_limit.py builds and loads it).

   The closed-form cart-pendulum (benchmarks/closed_form.py), classical RK4 with one step per sample
   interval and the input at the start, midpoint (0.5 (u_i + u_{i+1})) and end of every interval: the
   arithmetic of jaxlag.simulate_core with a linear jaxlag.Signal. Struct of arrays, the batch innermost
   and contiguous; the batch is cut into blocks of at most BLK lanes whose state stays in L1, and every
   time step runs one `#pragma omp simd` loop over the lanes of a block (one whole RK4 step per lane, so
   the compiler vectorizes across trajectories). Blocks are spread over `nthreads` OpenMP threads.

   Parameters are per trajectory: P is (6, B) with rows m1, m2, k, b, l, g. The input F is shared.

   Functions (all return 0):
     sim_batch      positions of B trajectories                      out (N+1, 2, B)
     residual_one   r = y - q of one trajectory from z (8,)          r (N+1, 2)
     normal_batch   cost, J^T r and J^T J of B residuals, by forward sensitivities of the RK4 scheme
                    (SIMD across the batch; for B = 1 across the 8 tangent directions)
     lm_batch       a Levenberg-Marquardt fit of every element (lock-step per block, converged lanes masked)

   z = (log m1, log m2, log k, log b, x0, theta0, xdot0, thetadot0): the unknowns of the fit benchmark;
   l and g fixed. Residuals r = y - q (x and theta at every sample, the first included), J = dr/dz.
   The sensitivities are the exact derivative of the discrete RK4 step (RK4 applied to the variational
   equations with the Jacobians at the stage states), so J is what jax.jacfwd of the same scheme gives.
*/
#include <math.h>
#include <stddef.h>
#include <string.h>

#define BLK 64
#define NZ 8

#if defined(__GNUC__)
#define INLINE static inline __attribute__((always_inline))
#else
#define INLINE static inline
#endif

/* accelerations of the closed form */
INLINE void accel(double x, double th, double xd, double thd, double F, double m1, double m2, double k, double b,
                  double l, double g, double *ax, double *ath) {
    double s = sin(th), c = cos(th);
    double hl = 0.5 * l;
    double a11 = m1 + m2;
    double a12 = m2 * hl * c;
    double a22 = m2 * l * l / 3.0;
    double f1 = F - b * xd - k * x + m2 * hl * thd * thd * s;
    double f2 = -m2 * g * hl * s;
    double det = a11 * a22 - a12 * a12;
    *ax = (f1 * a22 - a12 * f2) / det;
    *ath = (a11 * f2 - a12 * f1) / det;
}

/* accelerations and their partial derivatives: d[0..3] by (x, theta, xdot, thetadot), d[4..7] by
   (log m1, log m2, log k, log b), i.e. p * d/dp */
INLINE void accel_d(double x, double th, double xd, double thd, double F, double m1, double m2, double k, double b,
                    double l, double g, double *ax, double *ath, double *dax, double *dath, int st) {
    double s = sin(th), c = cos(th);
    double hl = 0.5 * l, l23 = l * l / 3.0;
    double a11 = m1 + m2;
    double a12 = m2 * hl * c;
    double a22 = m2 * l23;
    double f1 = F - b * xd - k * x + m2 * hl * thd * thd * s;
    double f2 = -m2 * g * hl * s;
    double det = a11 * a22 - a12 * a12;
    double idet = 1.0 / det;
    double A = (f1 * a22 - a12 * f2) * idet;
    double T = (a11 * f2 - a12 * f1) * idet;
    *ax = A;
    *ath = T;
    /* d/dx: df1 = -k */
    dax[0 * st] = (-k * a22) * idet;
    dath[0 * st] = (a12 * k) * idet;
    /* d/dtheta: da12, df1, df2, ddet */
    {
        double da12 = -m2 * hl * s;
        double df1 = m2 * hl * thd * thd * c;
        double df2 = -m2 * g * hl * c;
        double ddet = -2.0 * a12 * da12;
        double dn1 = df1 * a22 - da12 * f2 - a12 * df2;
        double dn2 = a11 * df2 - da12 * f1 - a12 * df1;
        dax[1 * st] = (dn1 - A * ddet) * idet;
        dath[1 * st] = (dn2 - T * ddet) * idet;
    }
    /* d/dxdot: df1 = -b */
    dax[2 * st] = (-b * a22) * idet;
    dath[2 * st] = (a12 * b) * idet;
    /* d/dthetadot: df1 = 2 m2 hl thd s */
    {
        double df1 = 2.0 * m2 * hl * thd * s;
        dax[3 * st] = (df1 * a22) * idet;
        dath[3 * st] = (-a12 * df1) * idet;
    }
    /* m1 d/dm1: da11 = 1, ddet = a22 */
    dax[4 * st] = m1 * (-A * a22) * idet;
    dath[4 * st] = m1 * (f2 - T * a22) * idet;
    /* m2 d/dm2 */
    {
        double da12 = hl * c, df1 = hl * thd * thd * s, df2 = -g * hl * s;
        double ddet = a22 + a11 * l23 - 2.0 * a12 * da12;
        double dn1 = df1 * a22 + f1 * l23 - da12 * f2 - a12 * df2;
        double dn2 = f2 + a11 * df2 - da12 * f1 - a12 * df1;
        dax[5 * st] = m2 * (dn1 - A * ddet) * idet;
        dath[5 * st] = m2 * (dn2 - T * ddet) * idet;
    }
    /* k d/dk: df1 = -x */
    dax[6 * st] = k * (-x * a22) * idet;
    dath[6 * st] = k * (a12 * x) * idet;
    /* b d/db: df1 = -xd */
    dax[7 * st] = b * (-xd * a22) * idet;
    dath[7 * st] = b * (a12 * xd) * idet;
}

static int block_size(int B, int nthreads, int most) {
    int per = (B + nthreads - 1) / (nthreads > 0 ? nthreads : 1);
    per = ((per + 7) / 8) * 8;
    if (per > most) per = most;
    if (per < 1) per = 1;
    return per;
}

/* ------------------------------------------------------------------ simulation */
static void sim_block(int B, int N, const double *F, const double *h, const double *P, const double *Y0, double *out,
                      int j0, int nb) {
    double x[BLK], th[BLK], xd[BLK], thd[BLK];
    double m1[BLK], m2[BLK], kk[BLK], bb[BLK], ll[BLK], gg[BLK];
    for (int j = 0; j < nb; j++) {
        x[j] = Y0[0 * B + j0 + j];
        th[j] = Y0[1 * B + j0 + j];
        xd[j] = Y0[2 * B + j0 + j];
        thd[j] = Y0[3 * B + j0 + j];
        m1[j] = P[0 * B + j0 + j];
        m2[j] = P[1 * B + j0 + j];
        kk[j] = P[2 * B + j0 + j];
        bb[j] = P[3 * B + j0 + j];
        ll[j] = P[4 * B + j0 + j];
        gg[j] = P[5 * B + j0 + j];
        out[0 * B + j0 + j] = x[j];
        out[1 * B + j0 + j] = th[j];
    }
    for (int i = 0; i < N; i++) {
        const double u0 = F[i], u1 = F[i + 1], um = 0.5 * (F[i] + F[i + 1]);
        const double hh = h[i], h2 = 0.5 * h[i], h6 = h[i] / 6.0;
        double *restrict ox = out + (size_t)(i + 1) * 2 * B + j0;
        double *restrict oth = ox + B;
#pragma omp simd
        for (int j = 0; j < nb; j++) {
            double X = x[j], Th = th[j], Xd = xd[j], Thd = thd[j];
            double M1 = m1[j], M2 = m2[j], K = kk[j], Bd = bb[j], L = ll[j], G = gg[j];
            double a1, b1, a2, b2, a3, b3, a4, b4;
            accel(X, Th, Xd, Thd, u0, M1, M2, K, Bd, L, G, &a1, &b1);
            double x2 = X + h2 * Xd, th2 = Th + h2 * Thd, xd2 = Xd + h2 * a1, thd2 = Thd + h2 * b1;
            accel(x2, th2, xd2, thd2, um, M1, M2, K, Bd, L, G, &a2, &b2);
            double x3 = X + h2 * xd2, th3 = Th + h2 * thd2, xd3 = Xd + h2 * a2, thd3 = Thd + h2 * b2;
            accel(x3, th3, xd3, thd3, um, M1, M2, K, Bd, L, G, &a3, &b3);
            double x4 = X + hh * xd3, th4 = Th + hh * thd3, xd4 = Xd + hh * a3, thd4 = Thd + hh * b3;
            accel(x4, th4, xd4, thd4, u1, M1, M2, K, Bd, L, G, &a4, &b4);
            X = X + h6 * (Xd + 2.0 * (xd2 + xd3) + xd4);
            Th = Th + h6 * (Thd + 2.0 * (thd2 + thd3) + thd4);
            Xd = Xd + h6 * (a1 + 2.0 * (a2 + a3) + a4);
            Thd = Thd + h6 * (b1 + 2.0 * (b2 + b3) + b4);
            x[j] = X;
            th[j] = Th;
            xd[j] = Xd;
            thd[j] = Thd;
            ox[j] = X;
            oth[j] = Th;
        }
    }
}

/* B trajectories: F (N+1), h (N), P (6, B), Y0 (4, B) -> out (N+1, 2, B) */
int sim_batch(int B, int N, const double *F, const double *h, const double *P, const double *Y0, double *out,
              int nthreads) {
    int bs = block_size(B, nthreads, BLK);
    int nblk = (B + bs - 1) / bs;
    int nt = nthreads < nblk ? nthreads : nblk; /* no idle threads woken for a small batch */
#pragma omp parallel for schedule(static) num_threads(nt)
    for (int ib = 0; ib < nblk; ib++) {
        int j0 = ib * bs, nb = (B - j0 < bs) ? B - j0 : bs;
        sim_block(B, N, F, h, P, Y0, out, j0, nb);
    }
    return 0;
}

/* one trajectory's residual r = y - q (both (N+1, 2), row-major) from z; what scipy's least_squares calls */
int residual_one(int N, const double *F, const double *h, const double *y, double l, double g, const double *z,
                 double *r) {
    double P[6] = {exp(z[0]), exp(z[1]), exp(z[2]), exp(z[3]), l, g};
    double Y0[4] = {z[4], z[5], z[6], z[7]};
    double X = Y0[0], Th = Y0[1], Xd = Y0[2], Thd = Y0[3];
    r[0] = y[0] - X;
    r[1] = y[1] - Th;
    for (int i = 0; i < N; i++) {
        const double u0 = F[i], u1 = F[i + 1], um = 0.5 * (F[i] + F[i + 1]);
        const double hh = h[i], h2 = 0.5 * h[i], h6 = h[i] / 6.0;
        double a1, b1, a2, b2, a3, b3, a4, b4;
        accel(X, Th, Xd, Thd, u0, P[0], P[1], P[2], P[3], P[4], P[5], &a1, &b1);
        double x2 = X + h2 * Xd, th2 = Th + h2 * Thd, xd2 = Xd + h2 * a1, thd2 = Thd + h2 * b1;
        accel(x2, th2, xd2, thd2, um, P[0], P[1], P[2], P[3], P[4], P[5], &a2, &b2);
        double x3 = X + h2 * xd2, th3 = Th + h2 * thd2, xd3 = Xd + h2 * a2, thd3 = Thd + h2 * b2;
        accel(x3, th3, xd3, thd3, um, P[0], P[1], P[2], P[3], P[4], P[5], &a3, &b3);
        double x4 = X + hh * xd3, th4 = Th + hh * thd3, xd4 = Xd + hh * a3, thd4 = Thd + hh * b3;
        accel(x4, th4, xd4, thd4, u1, P[0], P[1], P[2], P[3], P[4], P[5], &a4, &b4);
        X = X + h6 * (Xd + 2.0 * (xd2 + xd3) + xd4);
        Th = Th + h6 * (Thd + 2.0 * (thd2 + thd3) + thd4);
        Xd = Xd + h6 * (a1 + 2.0 * (a2 + a3) + a4);
        Thd = Thd + h6 * (b1 + 2.0 * (b2 + b3) + b4);
        r[2 * (i + 1)] = y[2 * (i + 1)] - X;
        r[2 * (i + 1) + 1] = y[2 * (i + 1) + 1] - Th;
    }
    return 0;
}

/* ------------------------------------------------------------------ residual + Jacobian (normal equations) */
#define NBLK 32 /* lanes per block of the sensitivity kernel: its working set (~40 KB) stays in L1 */

/* one trajectory (nb = 1): the same sums, with the 8 tangent directions as the SIMD axis instead of the batch */
static void normal_one(int N, const double *F, const double *h, double l, double g, const double *y, int By,
                       const double *z, int Bz, int sens, double *cost, double *grad, double *hess) {
    const double m1 = exp(z[0]), m2 = exp(z[Bz]), kk = exp(z[2 * Bz]), bb = exp(z[3 * Bz]);
    double st[4], S[4][NZ], kS[4][NZ], Sa[4][NZ], gr[NZ], H[NZ][NZ];
    for (int q = 0; q < 4; q++) st[q] = z[(4 + q) * Bz];
    for (int r = 0; r < 4; r++)
        for (int q = 0; q < NZ; q++) S[r][q] = kS[r][q] = Sa[r][q] = 0.0;
    for (int q = 0; q < 4; q++) S[q][4 + q] = 1.0;
    double rx = y[0] - st[0], rth = y[By] - st[1];
    double c = 0.5 * (rx * rx + rth * rth);
    for (int p = 0; p < NZ; p++) {
        gr[p] = 0.0;
        for (int q = 0; q < NZ; q++) H[p][q] = 0.0;
    }
    gr[4] = -rx;
    gr[5] = -rth;
    H[4][4] = H[5][5] = 1.0;
    for (int i = 0; i < N; i++) {
        const double u0 = F[i], u1 = F[i + 1], um = 0.5 * (F[i] + F[i + 1]);
        const double hh = h[i], h2 = 0.5 * h[i], h6 = h[i] / 6.0;
        const double *yi = y + (size_t)(i + 1) * 2 * By;
        double ky[4] = {0.0, 0.0, 0.0, 0.0}, ya[4] = {0.0, 0.0, 0.0, 0.0};
        for (int s = 0; s < 4; s++) {
            const double cs = s == 0 ? 0.0 : (s == 3 ? hh : h2);
            const double ws = (s == 0 || s == 3) ? h6 : 2.0 * h6;
            const double u = s == 0 ? u0 : (s == 3 ? u1 : um);
            double X = st[0] + cs * ky[0], Th = st[1] + cs * ky[1], Xd = st[2] + cs * ky[2], Thd = st[3] + cs * ky[3];
            double a, b, da[8], db[8], pa[NZ], pb[NZ];
            if (!sens) {
                accel(X, Th, Xd, Thd, u, m1, m2, kk, bb, l, g, &a, &b);
            } else {
                accel_d(X, Th, Xd, Thd, u, m1, m2, kk, bb, l, g, &a, &b, da, db, 1);
            }
            ky[0] = Xd;
            ky[1] = Thd;
            ky[2] = a;
            ky[3] = b;
            for (int q = 0; q < 4; q++) ya[q] += ws * ky[q];
            if (!sens) continue;
            for (int q = 0; q < NZ; q++) {
                pa[q] = q < 4 ? da[4 + q] : 0.0;
                pb[q] = q < 4 ? db[4 + q] : 0.0;
            }
#pragma omp simd
            for (int q = 0; q < NZ; q++) {
                double tx = S[0][q] + cs * kS[0][q], tth = S[1][q] + cs * kS[1][q];
                double txd = S[2][q] + cs * kS[2][q], tthd = S[3][q] + cs * kS[3][q];
                double ka = da[0] * tx + da[1] * tth + da[2] * txd + da[3] * tthd + pa[q];
                double kb = db[0] * tx + db[1] * tth + db[2] * txd + db[3] * tthd + pb[q];
                kS[0][q] = txd;
                kS[1][q] = tthd;
                kS[2][q] = ka;
                kS[3][q] = kb;
                Sa[0][q] += ws * txd;
                Sa[1][q] += ws * tthd;
                Sa[2][q] += ws * ka;
                Sa[3][q] += ws * kb;
            }
        }
        for (int q = 0; q < 4; q++) st[q] += ya[q];
        rx = yi[0] - st[0];
        rth = yi[By] - st[1];
        c += 0.5 * (rx * rx + rth * rth);
        if (!sens) continue;
        for (int r = 0; r < 4; r++) {
#pragma omp simd
            for (int q = 0; q < NZ; q++) {
                S[r][q] += Sa[r][q];
                Sa[r][q] = 0.0;
            }
        }
#pragma omp simd
        for (int q = 0; q < NZ; q++) gr[q] -= S[0][q] * rx + S[1][q] * rth;
        for (int p = 0; p < NZ; p++) {
#pragma omp simd
            for (int q = 0; q < NZ; q++) H[p][q] += S[0][p] * S[0][q] + S[1][p] * S[1][q];
        }
    }
    cost[0] = c;
    if (!sens) return;
    for (int p = 0; p < NZ; p++) {
        grad[p] = gr[p];
        for (int q = 0; q < NZ; q++) hess[p * NZ + q] = H[p][q];
    }
}

/* cost = 0.5 sum r^2, grad = J^T r (8), hess = J^T J (64, full) of nb <= NBLK lanes: z (8, Bz) and the data
   y (N+1, 2, By) point at the block's first lane (row strides Bz, By); the outputs are the block's own
   (cost[j], grad[j*8 + p], hess[j*64 + p*8 + q]); sens = 0: the cost only.
   Every operation is a loop over the lanes (batch innermost): per RK4 stage one loop evaluates the
   accelerations and their partial derivatives, then one loop per unknown propagates its tangent. */
static void normal_block(int N, const double *F, const double *h, double l, double g, const double *y, int By,
                         const double *z, int Bz, int nb, int sens, double *cost, double *grad, double *hess) {
    if (nb == 1) {
        normal_one(N, F, h, l, g, y, By, z, Bz, sens, cost, grad, hess);
        return;
    }
    double st[4][NBLK], ky[4][NBLK], ya[4][NBLK], S[4 * NZ][NBLK], kS[4 * NZ][NBLK], Sa[4 * NZ][NBLK];
    double da[8][NBLK], db[8][NBLK], m1[NBLK], m2[NBLK], kk[NBLK], bb[NBLK];
    double c[NBLK], gr[NZ][NBLK], H[NZ * (NZ + 1) / 2][NBLK];
    for (int j = 0; j < nb; j++) {
        m1[j] = exp(z[0 * Bz + j]);
        m2[j] = exp(z[1 * Bz + j]);
        kk[j] = exp(z[2 * Bz + j]);
        bb[j] = exp(z[3 * Bz + j]);
        for (int q = 0; q < 4; q++) {
            st[q][j] = z[(4 + q) * Bz + j];
            ky[q][j] = 0.0;
            ya[q][j] = 0.0;
        }
        for (int q = 0; q < 4 * NZ; q++) {
            S[q][j] = 0.0;
            kS[q][j] = 0.0;
            Sa[q][j] = 0.0;
        }
        for (int q = 0; q < 4; q++) S[q * NZ + 4 + q][j] = 1.0; /* d state0 / d z[4 + q] */
        double rx = y[j] - st[0][j], rth = y[By + j] - st[1][j];
        c[j] = 0.5 * (rx * rx + rth * rth);
        for (int q = 0; q < NZ; q++) gr[q][j] = 0.0;
        for (int q = 0; q < NZ * (NZ + 1) / 2; q++) H[q][j] = 0.0;
        gr[4][j] = -rx; /* J row of r_x(0) = -e_4, of r_theta(0) = -e_5 */
        gr[5][j] = -rth;
        H[4 * NZ - 4 * 3 / 2][j] = 1.0; /* (4,4): packed index p*NZ - p(p-1)/2 + (q - p) */
        H[5 * NZ - 5 * 4 / 2][j] = 1.0; /* (5,5) */
    }
    for (int i = 0; i < N; i++) {
        const double u0 = F[i], u1 = F[i + 1], um = 0.5 * (F[i] + F[i + 1]);
        const double hh = h[i], h2 = 0.5 * h[i], h6 = h[i] / 6.0;
        const double *yx = y + (size_t)(i + 1) * 2 * By, *yth = yx + By;
        if (!sens) {
#pragma omp simd
            for (int j = 0; j < nb; j++) {
                double X = st[0][j], Th = st[1][j], Xd = st[2][j], Thd = st[3][j];
                double a1, b1, a2, b2, a3, b3, a4, b4;
                accel(X, Th, Xd, Thd, u0, m1[j], m2[j], kk[j], bb[j], l, g, &a1, &b1);
                double x2 = X + h2 * Xd, th2 = Th + h2 * Thd, xd2 = Xd + h2 * a1, thd2 = Thd + h2 * b1;
                accel(x2, th2, xd2, thd2, um, m1[j], m2[j], kk[j], bb[j], l, g, &a2, &b2);
                double x3 = X + h2 * xd2, th3 = Th + h2 * thd2, xd3 = Xd + h2 * a2, thd3 = Thd + h2 * b2;
                accel(x3, th3, xd3, thd3, um, m1[j], m2[j], kk[j], bb[j], l, g, &a3, &b3);
                double x4 = X + hh * xd3, th4 = Th + hh * thd3, xd4 = Xd + hh * a3, thd4 = Thd + hh * b3;
                accel(x4, th4, xd4, thd4, u1, m1[j], m2[j], kk[j], bb[j], l, g, &a4, &b4);
                X = X + h6 * (Xd + 2.0 * (xd2 + xd3) + xd4);
                Th = Th + h6 * (Thd + 2.0 * (thd2 + thd3) + thd4);
                st[0][j] = X;
                st[1][j] = Th;
                st[2][j] = Xd + h6 * (a1 + 2.0 * (a2 + a3) + a4);
                st[3][j] = Thd + h6 * (b1 + 2.0 * (b2 + b3) + b4);
                double rx = yx[j] - X, rth = yth[j] - Th;
                c[j] += 0.5 * (rx * rx + rth * rth);
            }
            continue;
        }
        for (int s = 0; s < 4; s++) {
            /* stage s: Y_s = y + cs k_{s-1}, T_s = S + cs kS_{s-1}; weight ws in the RK4 sum */
            const double cs = s == 0 ? 0.0 : (s == 3 ? hh : h2);
            const double ws = (s == 0 || s == 3) ? h6 : 2.0 * h6;
            const double u = s == 0 ? u0 : (s == 3 ? u1 : um);
#pragma omp simd
            for (int j = 0; j < nb; j++) {
                double X = st[0][j] + cs * ky[0][j], Th = st[1][j] + cs * ky[1][j];
                double Xd = st[2][j] + cs * ky[2][j], Thd = st[3][j] + cs * ky[3][j];
                double a, b;
                accel_d(X, Th, Xd, Thd, u, m1[j], m2[j], kk[j], bb[j], l, g, &a, &b, &da[0][j], &db[0][j], NBLK);
                ky[0][j] = Xd;
                ky[1][j] = Thd;
                ky[2][j] = a;
                ky[3][j] = b;
                ya[0][j] += ws * Xd;
                ya[1][j] += ws * Thd;
                ya[2][j] += ws * a;
                ya[3][j] += ws * b;
            }
            for (int q = 0; q < NZ; q++) {
                const int pq = q < 4; /* the parameter directions carry the explicit p * d/dp term */
#pragma omp simd
                for (int j = 0; j < nb; j++) {
                    double tx = S[0 * NZ + q][j] + cs * kS[0 * NZ + q][j];
                    double tth = S[1 * NZ + q][j] + cs * kS[1 * NZ + q][j];
                    double txd = S[2 * NZ + q][j] + cs * kS[2 * NZ + q][j];
                    double tthd = S[3 * NZ + q][j] + cs * kS[3 * NZ + q][j];
                    double ka = da[0][j] * tx + da[1][j] * tth + da[2][j] * txd + da[3][j] * tthd;
                    double kb = db[0][j] * tx + db[1][j] * tth + db[2][j] * txd + db[3][j] * tthd;
                    if (pq) {
                        ka += da[4 + q][j];
                        kb += db[4 + q][j];
                    }
                    kS[0 * NZ + q][j] = txd;
                    kS[1 * NZ + q][j] = tthd;
                    kS[2 * NZ + q][j] = ka;
                    kS[3 * NZ + q][j] = kb;
                    Sa[0 * NZ + q][j] += ws * txd;
                    Sa[1 * NZ + q][j] += ws * tthd;
                    Sa[2 * NZ + q][j] += ws * ka;
                    Sa[3 * NZ + q][j] += ws * kb;
                }
            }
        }
        /* y += sum, S += sum; r = y - q; J = dr/dz = -S[0:2, :] */
#pragma omp simd
        for (int j = 0; j < nb; j++) {
            for (int q = 0; q < 4; q++) {
                st[q][j] += ya[q][j];
                ya[q][j] = 0.0;
            }
            double rx = yx[j] - st[0][j], rth = yth[j] - st[1][j];
            c[j] += 0.5 * (rx * rx + rth * rth);
            ky[0][j] = rx; /* ky is free until the next stage 0 (which reads it times cs = 0): the residuals */
            ky[1][j] = rth;
        }
        for (int q = 0; q < 4 * NZ; q++) {
#pragma omp simd
            for (int j = 0; j < nb; j++) {
                S[q][j] += Sa[q][j];
                Sa[q][j] = 0.0;
            }
        }
        int idx = 0;
        for (int p = 0; p < NZ; p++) {
#pragma omp simd
            for (int j = 0; j < nb; j++) gr[p][j] -= S[0 * NZ + p][j] * ky[0][j] + S[1 * NZ + p][j] * ky[1][j];
            for (int q = p; q < NZ; q++, idx++) {
#pragma omp simd
                for (int j = 0; j < nb; j++)
                    H[idx][j] += S[0 * NZ + p][j] * S[0 * NZ + q][j] + S[1 * NZ + p][j] * S[1 * NZ + q][j];
            }
        }
    }
    for (int j = 0; j < nb; j++) {
        cost[j] = c[j];
        if (!sens) continue;
        int idx = 0;
        for (int p = 0; p < NZ; p++) {
            grad[(size_t)j * NZ + p] = gr[p][j];
            for (int q = p; q < NZ; q++, idx++) {
                hess[(size_t)j * NZ * NZ + p * NZ + q] = H[idx][j];
                hess[(size_t)j * NZ * NZ + q * NZ + p] = H[idx][j];
            }
        }
    }
}

/* cost (B), grad (B, 8), hess (B, 8, 8) at z (8, B); data y (N+1, 2, B) */
int normal_batch(int B, int N, const double *F, const double *h, const double *y, double l, double g,
                 const double *z, int sens, double *cost, double *grad, double *hess, int nthreads) {
    int bs = block_size(B, nthreads, NBLK);
    int nblk = (B + bs - 1) / bs;
    int nt = nthreads < nblk ? nthreads : nblk; /* no idle threads woken for a small batch */
#pragma omp parallel for schedule(static) num_threads(nt)
    for (int ib = 0; ib < nblk; ib++) {
        int j0 = ib * bs, nb = (B - j0 < bs) ? B - j0 : bs;
        normal_block(N, F, h, l, g, y + j0, B, z + j0, B, nb, sens, cost + j0, sens ? grad + (size_t)j0 * NZ : NULL,
                     sens ? hess + (size_t)j0 * NZ * NZ : NULL);
    }
    return 0;
}

/* ------------------------------------------------------------------ Levenberg-Marquardt */
/* solve (H + lam D) d = -g by Cholesky (D: the Marquardt scaling); 0 on success */
static int lm_solve(const double *H, const double *gv, double lam, const double *D, double *d) {
    double A[NZ][NZ], y[NZ];
    for (int p = 0; p < NZ; p++)
        for (int q = 0; q < NZ; q++) A[p][q] = H[p * NZ + q] + (p == q ? lam * D[p] : 0.0);
    for (int p = 0; p < NZ; p++) {
        double s = A[p][p];
        for (int k = 0; k < p; k++) s -= A[p][k] * A[p][k];
        if (!(s > 0.0)) return 1;
        A[p][p] = sqrt(s);
        for (int q = p + 1; q < NZ; q++) {
            double t = A[q][p];
            for (int k = 0; k < p; k++) t -= A[q][k] * A[p][k];
            A[q][p] = t / A[p][p];
        }
    }
    for (int p = 0; p < NZ; p++) {
        double t = -gv[p];
        for (int k = 0; k < p; k++) t -= A[p][k] * y[k];
        y[p] = t / A[p][p];
    }
    for (int p = NZ - 1; p >= 0; p--) {
        double t = y[p];
        for (int k = p + 1; k < NZ; k++) t -= A[k][p] * d[k];
        d[p] = t / A[p][p];
    }
    return 0;
}

/* Fit every element of the batch: z (8, B) in (the starting point) and out (the estimate); per element the
   iterations, the status (1: relative cost decrease and predicted decrease <= ftol, 2: step <= xtol,
   3: gradient cosine <= gtol, 4: the cost fell
   below 1e-24 of the first, 0: max_iter reached, -1: damping blew up) and the final cost.
   The rules of identification's Levenberg-Marquardt (identification/optimizers.py): Marquardt scaling
   D = running max of diag(J^T J) (as MINPACK), initial damping 1, gain ratio rho = actual / predicted
   decrease, accept when rho > 1e-4, Nielsen's update (lam *= max(1/3, 1 - (2 rho - 1)^3) on success,
   lam *= nu, nu *= 2 on failure). Per block, lock-step: one residual + Jacobian evaluation and one trial
   cost evaluation of every lane per iteration; a stopped lane keeps its estimate (masked) and the block
   ends when all its lanes have stopped. */
static void lm_block(int B, int N, const double *F, const double *h, const double *y, double l, double g, double *z,
                     int j0, int nb, int max_iter, double ftol, double xtol, double gtol, int *iters, int *status,
                     double *cost_out) {
    double zb[NZ * NBLK], zt[NZ * NBLK], c[NBLK], ct[NBLK], gv[NBLK * NZ], H[NBLK * NZ * NZ], lam[NBLK], nu[NBLK];
    double D[NBLK * NZ], pred[NBLK], gcos[NBLK], c0[NBLK];
    int done[NBLK], it[NBLK];
    for (int j = 0; j < nb; j++) {
        for (int q = 0; q < NZ; q++) {
            zb[q * nb + j] = z[q * B + j0 + j];
            D[j * NZ + q] = 0.0;
        }
        lam[j] = 1.0;
        nu[j] = 2.0;
        done[j] = 0;
        it[j] = 0;
        status[j0 + j] = 0;
    }
    /* the block's estimates are a private (8, nb) batch; the data are read in place (row stride B) */
    for (int iter = 0; iter < max_iter; iter++) {
        int active = 0;
        for (int j = 0; j < nb; j++) active += !done[j];
        if (!active) break;
        /* J^T r, J^T J at the current points (a lane whose last trial was rejected gets the same again) */
        normal_block(N, F, h, l, g, y + j0, B, zb, nb, nb, 1, c, gv, H);
        for (int j = 0; j < nb; j++) {
            double d[NZ];
            for (int q = 0; q < NZ; q++) zt[q * nb + j] = zb[q * nb + j];
            if (done[j]) continue;
            const double *Hj = H + (size_t)j * NZ * NZ, *gj = gv + (size_t)j * NZ;
            double gmax = 0.0;
            for (int q = 0; q < NZ; q++) {
                D[j * NZ + q] = fmax(D[j * NZ + q], Hj[q * NZ + q]);
                gmax = fmax(gmax, fabs(gj[q]) / fmax(sqrt(Hj[q * NZ + q] * 2.0 * c[j]), 1e-300));
            }
            gcos[j] = gmax;
            if (iter == 0) c0[j] = c[j];
            if (c[j] <= 1e-24 * c0[j]) { /* a zero-residual problem: the residual fell to roundoff */
                done[j] = 1;
                status[j0 + j] = 4;
                continue;
            }
            if (gmax <= gtol) {
                done[j] = 1;
                status[j0 + j] = 3;
                continue;
            }
            while (lm_solve(Hj, gj, lam[j], D + (size_t)j * NZ, d)) lam[j] = lam[j] * 10.0 + 1e-12;
            double p = 0.0;
            for (int q = 0; q < NZ; q++) {
                double Hd = 0.0;
                for (int k = 0; k < NZ; k++) Hd += Hj[q * NZ + k] * d[k];
                p -= gj[q] * d[q] + 0.5 * d[q] * Hd;
                zt[q * nb + j] = zb[q * nb + j] + d[q];
            }
            pred[j] = p;
        }
        normal_block(N, F, h, l, g, y + j0, B, zt, nb, nb, 0, ct, NULL, NULL);
        for (int j = 0; j < nb; j++) {
            if (done[j]) continue;
            it[j]++;
            double dn = 0.0, zn = 0.0;
            for (int q = 0; q < NZ; q++) {
                double dq = zt[q * nb + j] - zb[q * nb + j];
                dn += dq * dq;
                zn += zb[q * nb + j] * zb[q * nb + j];
            }
            double actual = c[j] - ct[j];
            double rho = (isfinite(ct[j]) && pred[j] > 0.0) ? actual / pred[j] : -1.0;
            double tiny = 4.0 * sqrt(2.0 * (N + 1)) * 2.220446049250313e-16 * c[j];
            int accept = isfinite(ct[j]) && (rho > 1e-4 || (pred[j] <= tiny && ct[j] <= c[j] + tiny));
            double frel = fabs(actual) / fmax(c[j], 1e-300), prel = pred[j] / fmax(c[j], 1e-300);
            if (accept) {
                for (int q = 0; q < NZ; q++) zb[q * nb + j] = zt[q * nb + j];
                double f = 1.0 - pow(2.0 * rho - 1.0, 3);
                lam[j] *= fmax(1.0 / 3.0, f);
                nu[j] = 2.0;
                c[j] = ct[j];
            } else {
                lam[j] *= nu[j];
                nu[j] *= 2.0;
            }
            /* as identification: the ftol and xtol tests (which also apply to a rejected trial) ask for a
               near-stationary point (gradient cosine <= 1e-4), since growing damping shrinks steps anywhere */
            int near = gcos[j] <= 1e-4;
            if (near && frel <= ftol && prel <= ftol) {
                done[j] = 1;
                status[j0 + j] = 1;
            } else if (near && sqrt(dn) <= xtol * (sqrt(zn) + xtol)) {
                done[j] = 1;
                status[j0 + j] = 2;
            } else if (lam[j] > 1e16) {
                done[j] = 1;
                status[j0 + j] = -1;
            }
        }
    }
    for (int j = 0; j < nb; j++) {
        for (int q = 0; q < NZ; q++) z[q * B + j0 + j] = zb[q * nb + j];
        iters[j0 + j] = it[j];
        cost_out[j0 + j] = c[j];
    }
}

/* y (N+1, 2, B), z (8, B) in/out, iters (B), status (B), cost (B) */
int lm_batch(int B, int N, const double *F, const double *h, const double *y, double l, double g, double *z,
             int max_iter, double ftol, double xtol, double gtol, int *iters, int *status, double *cost, int nthreads) {
    int bs = block_size(B, nthreads, NBLK);
    int nblk = (B + bs - 1) / bs;
    int nt = nthreads < nblk ? nthreads : nblk;
#pragma omp parallel for schedule(dynamic, 1) num_threads(nt)
    for (int ib = 0; ib < nblk; ib++) {
        int j0 = ib * bs, nb = (B - j0 < bs) ? B - j0 : bs;
        lm_block(B, N, F, h, y, l, g, z, j0, nb, max_iter, ftol, xtol, gtol, iters, status, cost);
    }
    return 0;
}

/* the vector width the compiler targeted (bytes of the widest SIMD register enabled) */
int simd_bytes(void) {
#if defined(__AVX512F__)
    return 64;
#elif defined(__AVX__)
    return 32;
#elif defined(__SSE2__)
    return 16;
#else
    return 8;
#endif
}

int fast_math(void) {
#if defined(__FAST_MATH__)
    return 1;
#else
    return 0;
#endif
}

int openmp(void) {
#if defined(_OPENMP)
    return _OPENMP;
#else
    return 0;
#endif
}
