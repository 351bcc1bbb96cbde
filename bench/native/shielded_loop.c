/* A plain compiled loop doing the arithmetic of the project's shielded physics step, for the
 * paper's scenario (Neo-Hookean tube, one material barrier in the correct HOCBF form, no input
 * bounds, sampled-data check of the next state): the reference the benchmark compares the
 * numba kernels against. Built by bench/native.py with the system C compiler (-O2).
 *
 * p: packed parameters (see soft_tube_gym.physics.kernels.P_*), w_safe, a1, a2: barrier.
 * u_nom: n nominal pressures (Pa). Writes the n applied pressures to u_out and the n+1 states
 * to traj (row-major, 4 per state). Returns the number of sampled-data corrections.
 */
#include <math.h>

/* The packed layout: kind, the material's coefficients (P_C0 = mu here), then the tube from
 * P_AT, which bench/native.py passes from soft_tube_gym.physics.kernels.P_AT. */
#ifndef P_AT_INDEX
#error "compile with -DP_AT_INDEX=<soft_tube_gym.physics.kernels.P_AT> (bench/native.py does)"
#endif
enum { P_KIND, P_C0, P_AT = P_AT_INDEX, P_AZ, P_MT, P_MZ, P_ETA, P_RI, P_Z };

static void accel(const double *p, double lt, double lz, double dlt, double dlz, double u,
                  double *at, double *az) {
    double mu = p[P_C0];
    double iab2 = 1.0 / (lt * lt * lz * lz);
    double gt = mu * (lt - iab2 / lt);
    double gz = mu * (lz - iab2 / lz);
    double fxt = 2.0 * M_PI * p[P_RI] * p[P_Z] * lt * lz;
    double fxz = M_PI * p[P_RI] * p[P_RI] * lt * lt;
    *at = (fxt * u - p[P_ETA] * p[P_AT] * dlt - p[P_AT] * lt * gt) / p[P_MT];
    *az = (fxz * u - p[P_ETA] * p[P_AZ] * dlz - p[P_AZ] * lz * gz) / p[P_MZ];
}

static void rk4(const double *p, const double *s, double u, double dt, double *o) {
    double a1t, a1z, a2t, a2z, a3t, a3z, a4t, a4z, h = 0.5 * dt;
    accel(p, s[0], s[1], s[2], s[3], u, &a1t, &a1z);
    double v2t = s[2] + h * a1t, v2z = s[3] + h * a1z;
    accel(p, s[0] + h * s[2], s[1] + h * s[3], v2t, v2z, u, &a2t, &a2z);
    double v3t = s[2] + h * a2t, v3z = s[3] + h * a2z;
    accel(p, s[0] + h * v2t, s[1] + h * v2z, v3t, v3z, u, &a3t, &a3z);
    double v4t = s[2] + dt * a3t, v4z = s[3] + dt * a3z;
    accel(p, s[0] + dt * v3t, s[1] + dt * v3z, v4t, v4z, u, &a4t, &a4z);
    double c = dt / 6.0;
    o[0] = s[0] + c * (s[2] + 2.0 * v2t + 2.0 * v3t + v4t);
    o[1] = s[1] + c * (s[3] + 2.0 * v2z + 2.0 * v3z + v4z);
    o[2] = s[2] + c * (a1t + 2.0 * a2t + 2.0 * a3t + a4t);
    o[3] = s[3] + c * (a1z + 2.0 * a2z + 2.0 * a3z + a4z);
}

/* h, h', and the row a u <= b of the material barrier (correct form) at state s. */
static void barrier(const double *p, double w_safe, double a1, double a2, const double *s,
                    double *h, double *hd, double *a, double *b) {
    double lt = s[0], lz = s[1], dlt = s[2], dlz = s[3], mu = p[P_C0];
    double ia2 = 1.0 / (lt * lt), ib2 = 1.0 / (lz * lz), iab2 = ia2 * ib2;
    double w = 0.5 * mu * (lt * lt + lz * lz + iab2 - 3.0);
    double gt = mu * (lt - iab2 / lt), gz = mu * (lz - iab2 / lz);
    double htt = mu * (1.0 + 3.0 * iab2 * ia2), htz = mu * 2.0 * iab2 / (lt * lz);
    double hzz = mu * (1.0 + 3.0 * iab2 * ib2);
    double fxt = 2.0 * M_PI * p[P_RI] * p[P_Z] * lt * lz / p[P_MT];
    double fxz = M_PI * p[P_RI] * p[P_RI] * lt * lt / p[P_MZ];
    double ft = -(p[P_ETA] * p[P_AT] * dlt + p[P_AT] * lt * gt) / p[P_MT];
    double fz = -(p[P_ETA] * p[P_AZ] * dlz + p[P_AZ] * lz * gz) / p[P_MZ];
    double quad = dlt * (htt * dlt + htz * dlz) + dlz * (htz * dlt + hzz * dlz);
    *h = w_safe - w;
    *hd = -(gt * dlt + gz * dlz);
    *a = gt * fxt + gz * fxz;
    *b = -quad - (gt * ft + gz * fz) + (a1 + a2) * (*hd) + a1 * a2 * (*h);
}

static double margin(const double *p, double w_safe, double a1, double a2, const double *s) {
    double h, hd, a, b;
    barrier(p, w_safe, a1, a2, s, &h, &hd, &a, &b);
    double psi = h + hd / a1;
    return h < psi ? h : psi;
}

long shielded_run(const double *p, double w_safe, double a1, double a2, const double *s0,
                  const double *u_nom, long n, double dt, double *u_out, double *traj) {
    double s[4] = {s0[0], s0[1], s0[2], s0[3]}, nxt[4], h, hd, a, b;
    long corrections = 0;
    for (int j = 0; j < 4; j++) traj[j] = s[j];
    barrier(p, w_safe, a1, a2, s, &h, &hd, &a, &b);
    for (long k = 0; k < n; k++) {
        double u = u_nom[k];
        if (a > 0.0 && u > b / a) u = b / a;
        else if (a < 0.0 && u < b / a) u = b / a;
        rk4(p, s, u, dt, nxt);
        double m = margin(p, w_safe, a1, a2, nxt);
        if (m < 0.0) { /* secant on the margin towards lower pressure, as the project does */
            corrections++;
            double step = 1e-3 * (fabs(u) > 1000.0 ? fabs(u) : 1000.0), lo = u, mlo = m;
            for (int i = 0; i < 40 && mlo < 0.0; i++) {
                lo = u - step;
                rk4(p, s, lo, dt, nxt);
                mlo = margin(p, w_safe, a1, a2, nxt);
                step *= 4.0;
            }
            double su = lo, sm = mlo, bu = u, bm = m;
            for (int i = 0; i < 60; i++) {
                double c = su + (bu - su) * sm / (sm - bm);
                c = su + 0.999999 * (c - su);
                rk4(p, s, c, dt, nxt);
                double mc = margin(p, w_safe, a1, a2, nxt);
                if (mc >= 0.0) { su = c; sm = mc; if (mc <= 1e-9 * (w_safe + 1.0)) break; }
                else { bu = c; bm = mc; }
            }
            u = su;
            rk4(p, s, u, dt, nxt);
        }
        for (int j = 0; j < 4; j++) s[j] = nxt[j];
        barrier(p, w_safe, a1, a2, s, &h, &hd, &a, &b);
        u_out[k] = u;
        for (int j = 0; j < 4; j++) traj[4 * (k + 1) + j] = s[j];
    }
    return corrections;
}
