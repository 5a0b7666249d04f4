/* Hand-written C baseline: the paper's closed loop, written from the paper's equations.
 *
 * SIDO (observer and auxiliary anti-saturation system on), Omega_id' in the "exact" mode
 * (Omega_j' = F_j + G_j sat(U_j) + D_j of the same instant, solved drone by drone in
 * topological order: acyclic graphs only), classical RK4 with a fixed step, and the
 * per-step metric accumulation of symform.metrics (tracking, consistency, saturation,
 * disturbance-estimation error, |U| maxima), the state stored every `sample_every` steps.
 * The leader (0.2 sin(0.5 t) per axis) and the disturbance
 * (0.3 sin(Theta_ik t) + 1.5 sin(0.5 t)) are the paper's, typed in.
 *
 * This is what "the practical limit" means in benchmarks/README.md: one pass per drone per
 * right-hand side, no intermediate arrays, no allocation, time as an integer tick count.
 * Layouts (per drone) mirror symform's so the benchmark compares the outputs directly:
 * state 30 = theta, omega, xi_theta, xi_omega, z_omega, d_hat, eta, sigma0..2 (3 each);
 * signals 40 = u_cmd, u_sat, d, d_hat, e_theta, e_omega, omega_id, omega_id_dot, xi_theta,
 * xi_omega, mu0, lambda0, track_err (3 each), consistency (1), then theta0, dtheta0,
 * loop_residual shared; aggregates 19 = track_max 3, track_sumsq 3, cons_max, cons_sumsq,
 * viol_steps, viol_axis_steps 3, last_viol, dtilde_max 3, u_cmd_max 3.
 *
 * Build: gcc -O3 -ffp-contract=off -shared -fPIC -fno-semantic-interposition (symform.native.FLAGS;
 * never -ffast-math).
 */
#include <math.h>
#include <string.h>

#define NX 30
#define NSIG 40
#define NSHARED 7
#define NAGG 19

enum { TH = 0, OM = 3, XT = 6, XO = 9, ZO = 12, DH = 15, ETA = 18, S0 = 21, S1 = 24, S2 = 27 };
enum { G_U = 0, G_US = 3, G_D = 6, G_DH = 9, G_ETH = 12, G_EOM = 15, G_OMID = 18, G_OMIDD = 21,
       G_XT = 24, G_XO = 27, G_MU0 = 30, G_LAM0 = 33, G_TRK = 36, G_CONS = 39 };
enum { A_TMAX = 0, A_TSS = 3, A_CMAX = 6, A_CSS = 7, A_VS = 8, A_VAS = 9, A_LV = 12, A_DTM = 13, A_UM = 16 };

typedef struct {
    int n;
    const int *order;   /* topological order (every drone after its in-neighbours) */
    const int *ptr;     /* CSR of in-neighbours: drone i receives from idx[ptr[i]..ptr[i+1]) */
    const int *idx;
    const double *w;    /* a_ij */
    const double *b;    /* b_i0 */
    double J[3], lo[3], hi[3], kth[3], kom[3], pth[3], pom[3], h1[3], h2[3];
    double g0[3], g1[3], g2[3];   /* differentiator gains on its equations 0, 1, 2 */
} loop_t;

static inline double sgn(double x) { return x < 0 ? -1.0 : (x > 0 ? 1.0 : 0.0); }

/* xdot and, when sig != NULL, the output signals. acc: scratch (3 N) of Omega_j'. */
static void rhs(const loop_t *L, const double *x, double t, double *xdot, double *acc, double *sig)
{
    const double s05 = sin(0.5 * t), c05 = cos(0.5 * t);
    const double th0 = 0.2 * s05, dth0 = 0.1 * c05, ddth0 = -0.05 * s05;
    const double dcommon = 1.5 * s05;
    const double *J = L->J;
    for (int oi = 0; oi < L->n; ++oi) {
        const int i = L->order[oi];
        const double *xi = x + NX * i;
        double *fi = xdot + NX * i;
        double sth[3] = {0, 0, 0}, som[3] = {0, 0, 0}, sdo[3] = {0, 0, 0}, deg = 0;
        for (int e = L->ptr[i]; e < L->ptr[i + 1]; ++e) {
            const int j = L->idx[e];
            const double a = L->w[e];
            const double *xj = x + NX * j, *aj = acc + 3 * j;
            deg += a;
            for (int k = 0; k < 3; ++k) {
                sth[k] += a * xj[TH + k];
                som[k] += a * xj[OM + k];
                sdo[k] += a * aj[k];
            }
        }
        const double b = L->b[i], c = deg + b;
        const double *om = xi + OM;
        const double f[3] = {(J[1] - J[2]) * om[1] * om[2] / J[0],      /* paper: F_i */
                             (J[2] - J[0]) * om[0] * om[2] / J[1],
                             (J[0] - J[1]) * om[0] * om[1] / J[2]};
        for (int k = 0; k < 3; ++k) {
            const double th = xi[TH + k], w = om[k], xt = xi[XT + k], xo = xi[XO + k];
            const double zo = xi[ZO + k], dh = xi[DH + k], eta = xi[ETA + k];
            const double s0 = xi[S0 + k], s1 = xi[S1 + k], s2 = xi[S2 + k];
            const double G = 1.0 / J[k];
            const double e_th = deg * th - sth[k] + b * (th - th0) - xt;
            const double om_id = (-L->kth[k] * e_th + som[k] + b * dth0 - L->pth[k] * xt) / c;
            const double xt_dot = -L->pth[k] * xt + c * xo;
            const double e_th_dot = c * w - som[k] - b * dth0 - xt_dot;     /* by hand */
            const double om_id_dot = (-L->kth[k] * e_th_dot + sdo[k] + b * ddth0 - L->pth[k] * xt_dot) / c;
            const double e_om = w - om_id - xo;
            const double u = -(L->kom[k] * e_om + f[k] + dh - om_id_dot + L->pom[k] * xo + c * (e_th - xt)) / G;
            const double us = fmin(fmax(u, L->lo[k]), L->hi[k]);
            const double d = 0.3 * sin(th * t) + dcommon;
            const double a = f[k] + G * us + d;
            acc[3 * i + k] = a;
            fi[TH + k] = w;
            fi[OM + k] = a;
            fi[XT + k] = xt_dot;
            fi[XO + k] = -L->pom[k] * xo - c * xt + G * (us - u);
            fi[ZO + k] = f[k] + G * u + dh - om_id_dot + L->pom[k] * xo + c * xt;
            const double mu0 = zo - e_om;
            const double r0 = s0 - mu0;
            const double v0 = -L->g0[k] * (pow(fabs(r0), 2.0 / 3.0) * sgn(r0)) + s1;
            const double r1 = s1 - v0;
            const double v1 = -L->g1[k] * (sqrt(fabs(r1)) * sgn(r1)) + s2;
            fi[S0 + k] = v0;
            fi[S1 + k] = v1;
            fi[S2 + k] = -L->g2[k] * sgn(s2 - v1);
            const double lam0 = s1, mu1 = mu0 + lam0;
            fi[DH + k] = -L->h1[k] * (sqrt(fabs(mu1)) * sgn(mu1)) - L->h2[k] * eta - lam0;
            fi[ETA + k] = sgn(mu1);
            if (sig) {
                double *si = sig + NSIG * i;
                si[G_U + k] = u; si[G_US + k] = us; si[G_D + k] = d; si[G_DH + k] = dh;
                si[G_ETH + k] = e_th; si[G_EOM + k] = e_om; si[G_OMID + k] = om_id;
                si[G_OMIDD + k] = om_id_dot; si[G_XT + k] = xt; si[G_XO + k] = xo;
                si[G_MU0 + k] = mu0; si[G_LAM0 + k] = lam0; si[G_TRK + k] = th - th0;
            }
        }
        if (sig) {
            double ss = 0;
            for (int e = L->ptr[i]; e < L->ptr[i + 1]; ++e) {
                const double *xj = x + NX * L->idx[e];
                double q = 0;
                for (int k = 0; k < 3; ++k) {
                    const double dd = xi[TH + k] - xj[TH + k];
                    q += dd * dd;
                }
                ss += L->w[e] * q;
            }
            sig[NSIG * i + G_CONS] = sqrt(ss);
        }
    }
    if (sig) {
        double *sh = sig + NSIG * L->n;
        for (int k = 0; k < 3; ++k) { sh[k] = th0; sh[3 + k] = dth0; }
        sh[6] = 0.0;
    }
}

static void accumulate(const loop_t *L, const double *sig, double t, double *agg)
{
    for (int i = 0; i < L->n; ++i) {
        const double *s = sig + NSIG * i;
        double *a = agg + NAGG * i;
        double any = 0;
        for (int k = 0; k < 3; ++k) {
            const double e = fabs(s[G_TRK + k]), u = s[G_U + k];
            a[A_TMAX + k] = fmax(a[A_TMAX + k], e);
            a[A_TSS + k] += e * e;
            const double out = (u > L->hi[k] || u < L->lo[k]) ? 1.0 : 0.0;
            a[A_VAS + k] += out;
            any = fmax(any, out);
            a[A_DTM + k] = fmax(a[A_DTM + k], fabs(s[G_DH + k] - s[G_D + k]));
            a[A_UM + k] = fmax(a[A_UM + k], fabs(u));
        }
        const double cs = s[G_CONS];
        a[A_CMAX] = fmax(a[A_CMAX], cs);
        a[A_CSS] += cs * cs;
        a[A_VS] += any;
        if (any != 0) a[A_LV] = t;
    }
}

/* Work array size in doubles for N drones. */
long baseline_work_size(int n) { return (long)n * (6 * NX + 3 + NSIG) + NSHARED; }

/* Run n_chunks * sample_every steps from x (updated in place: the final state).
 * xs: (n_chunks + 1) x 30 N states at the chunk starts and the end; sigs: n_chunks x (40 N + 7)
 * signals at the chunk starts; aggs: n_chunks x 19 N per-chunk aggregates. */
int baseline_run(const loop_t *L, double *x, double dt, long sample_every, long n_chunks,
                 double *xs, double *sigs, double *aggs, double *work)
{
    const int n = L->n;
    const long nx = (long)NX * n, nsig = (long)NSIG * n + NSHARED;
    double *k1 = work, *k2 = k1 + nx, *k3 = k2 + nx, *k4 = k3 + nx, *xt = k4 + nx;
    double *acc = xt + nx, *sig = acc + 3 * n;
    const double h2 = dt / 2, h6 = dt / 6;
    long tick = 0;
    for (long ch = 0; ch < n_chunks; ++ch) {
        memcpy(xs + ch * nx, x, sizeof(double) * nx);
        double *agg = aggs + ch * (long)NAGG * n;
        memset(agg, 0, sizeof(double) * NAGG * n);
        for (int i = 0; i < n; ++i) agg[NAGG * i + A_LV] = -1.0;
        for (long m = 0; m < sample_every; ++m, ++tick) {
            const double t = (double)tick * dt;
            rhs(L, x, t, k1, acc, sig);
            accumulate(L, sig, t, agg);
            if (m == 0) memcpy(sigs + ch * nsig, sig, sizeof(double) * nsig);
            for (long q = 0; q < nx; ++q) xt[q] = x[q] + h2 * k1[q];
            rhs(L, xt, t + h2, k2, acc, 0);
            for (long q = 0; q < nx; ++q) xt[q] = x[q] + h2 * k2[q];
            rhs(L, xt, t + h2, k3, acc, 0);
            for (long q = 0; q < nx; ++q) xt[q] = x[q] + dt * k3[q];
            rhs(L, xt, t + dt, k4, acc, 0);
            for (long q = 0; q < nx; ++q) x[q] += h6 * (k1[q] + 2 * k2[q] + 2 * k3[q] + k4[q]);
        }
        for (long q = 0; q < nx; ++q)
            if (!isfinite(x[q])) { memcpy(xs + (ch + 1) * nx, x, sizeof(double) * nx); return (int)(ch + 1); }
    }
    memcpy(xs + n_chunks * nx, x, sizeof(double) * nx);
    return 0;
}
