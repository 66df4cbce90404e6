/* Galactic potential: disc (thesis eq. 3.1), halo (eq. 3.2), Cox & Gomez
 * (2002) spiral (eq. 3.3 / CG02 eq. 8) with analytic gradients
 * (rs_extpot.h).  Each component adds its potential and gradient to
 * (*phi, g[3]) at a galactic-frame point. */
#include <math.h>
#include <stddef.h>
#include "rs_core.h"
#include "rs_extpot.h"
#include "../core/scan.h"

static const double PI = 3.14159265358979323846;

/* Eq. 3.1 (Binney & Tremaine 1987 logarithmic potential):
 *   Phi = 0.5 v0^2 ln(R^2 + Rc^2 + z^2/q^2)
 *   dPhi/dx = v0^2 x / D, dPhi/dy = v0^2 y / D, dPhi/dz = v0^2 z / (q^2 D). */
static inline void disc_term(const rs_galactic_params *p, double x, double y,
                             double z, double *phi, double *g)
{
    double iq2 = 1.0 / (p->q * p->q);
    double D = x * x + y * y + p->r_c * p->r_c + z * z * iq2;
    double v2 = p->v0 * p->v0;
    *phi += 0.5 * v2 * log(D);
    g[0] += v2 * x / D;
    g[1] += v2 * y / D;
    g[2] += v2 * z * iq2 / D;
}

/* Eq. 3.2: density rho_h / (1 + s^2), s = r/r_h (Caldwell & Ostriker 1981).
 * Enclosed mass M(r) = 4 pi rho_h r_h^3 (s - atan s); with Phi(0) = 0,
 *   Phi(r)  = 4 pi G rho_h r_h^2 [atan(s)/s + 0.5 ln(1 + s^2) - 1]
 *   dPhi/dr = G M(r) / r^2 = 4 pi G rho_h r_h (s - atan s) / s^2.
 * Series for s < 1e-3 (relative truncation error < 1e-18). */
static inline void halo_term(const rs_galactic_params *p, double x, double y,
                             double z, double *phi, double *g)
{
    double r = sqrt(x * x + y * y + z * z);
    double s = r / p->r_h, s2 = s * s;
    double k = 4.0 * PI * p->G * p->rho_h;
    double pot, f_over_r;   /* f_over_r = (dPhi/dr) / r */
    if (s < 1.0e-3) {
        /* atan(s)/s - 1 + ln(1+s^2)/2 = s^2/6 - s^4/20 + ...;
         * (s - atan s)/s^3 = 1/3 - s^2/5 + s^4/7 */
        pot = k * p->r_h * p->r_h * s2 * (1.0 / 6.0 - s2 / 20.0);
        f_over_r = k * (1.0 / 3.0 - s2 / 5.0 + s2 * s2 / 7.0);
    } else {
        double at = atan(s);
        pot = k * p->r_h * p->r_h * (at / s + 0.5 * log1p(s2) - 1.0);
        f_over_r = k * (s - at) / (s2 * s);
    }
    *phi += pot;
    g[0] += f_over_r * x;
    g[1] += f_over_r * y;
    g[2] += f_over_r * z;
}

/* ln cosh(u), stable for large |u|. */
static inline double lncosh(double u)
{
    double a = fabs(u);
    return a + log1p(exp(-2.0 * a)) - 0.6931471805599453;
}

/* Eq. 3.3 (CG02 eq. 8), N arms, three terms n = 1, 2, 3:
 *   Phi = A(R) sum_n c_n(R) cos(n gamma) S_n(R, z)
 *   A   = -4 pi G H rho0 exp(-(R - r0)/Rs)
 *   gamma = N [phi - phase0 - Omega_p t - ln(R/r0)/tan(alpha)]
 *   K_n = n N / (R sin alpha), k_n = K_n H
 *   D_n = (1 + k_n + 0.3 k_n^2) / (1 + 0.3 k_n)
 *   beta_n = k_n (1 + 0.4 k_n)
 *   c_n = C_n / (K_n D_n), C_n = 8/(3 pi), 1/2, 8/(15 pi)
 *   S_n = [sech(K_n z / beta_n)]^beta_n  (1 if spiral_vertical == 0)
 * Derivatives (dk/dR = -k/R; u_n = K_n z / beta_n = z / (H (1 + 0.4 k_n))):
 *   d ln c_n / dR = (1 + k D'(k)/D) / R,  D'(k) = (0.7 + 0.6k + 0.09k^2)/(1+0.3k)^2
 *   d ln S_n / dR = (k/R) [(1 + 0.8k) ln cosh u - 0.4 k u tanh u]
 *   d ln S_n / dz = -K_n tanh u
 *   dA/dR = -A / Rs,  dgamma/dR = -N / (R tan alpha),  dgamma/dphi = N.
 * At R = 0 the potential and its gradient tend to zero (c_n ~ R^2); the
 * term is skipped for R < 1e-12 r0. */
static inline void spiral_term(const rs_galactic_params *p, double x, double y,
                               double z, double t, double *phi, double *g)
{
    double R = sqrt(x * x + y * y);
    if (R < 1.0e-12 * p->r0) return;
    static const double Cn[3] = {8.0 / (3.0 * PI), 0.5, 8.0 / (15.0 * PI)};
    const double N = (double)p->n_arms, H = p->h_z;
    const double sa = sin(p->pitch), ta = tan(p->pitch);
    double th = atan2(y, x);
    double gam = N * (th - p->phase0 - p->omega_p * t - log(R / p->r0) / ta);
    double dgam_dR = -N / (R * ta);
    double A = -4.0 * PI * p->G * H * p->rho0 * exp(-(R - p->r0) / p->r_s);
    double sum = 0.0, dsum_dR = 0.0, dsum_dth = 0.0, dsum_dz = 0.0;
    for (int m = 1; m <= 3; m++) {
        double K = m * N / (R * sa), k = K * H;
        double den = 1.0 + 0.3 * k;
        double D = (1.0 + k + 0.3 * k * k) / den;
        double Dp = (0.7 + 0.6 * k + 0.09 * k * k) / (den * den);
        double c = Cn[m - 1] / (K * D);
        double dlnc_dR = (1.0 + k * Dp / D) / R;
        double S = 1.0, dlnS_dR = 0.0, dlnS_dz = 0.0;
        if (p->spiral_vertical) {
            double beta = k * (1.0 + 0.4 * k);
            double u = z / (H * (1.0 + 0.4 * k));
            double lc = lncosh(u), tu = tanh(u);
            S = exp(-beta * lc);
            dlnS_dR = (k / R) * ((1.0 + 0.8 * k) * lc - 0.4 * k * u * tu);
            dlnS_dz = -K * tu;
        }
        double cs = cos(m * gam), sn = sin(m * gam);
        double term = c * S * cs;
        sum += term;
        dsum_dR += term * (dlnc_dR + dlnS_dR) - c * S * m * sn * dgam_dR;
        dsum_dth += -c * S * m * sn * N;
        dsum_dz += term * dlnS_dz;
    }
    double dPhi_dR = A * (dsum_dR - sum / p->r_s);
    double dPhi_dth = A * dsum_dth;
    double ct = x / R, st = y / R;
    *phi += A * sum;
    g[0] += ct * dPhi_dR - st * dPhi_dth / R;
    g[1] += st * dPhi_dR + ct * dPhi_dth / R;
    g[2] += A * dsum_dz;
}

/* Sum of the switched-on components at a galactic-frame point. */
static inline void total(const rs_galactic_params *p, double x, double y, double z,
                         double t, double *phi, double g[3])
{
    *phi = 0.0;
    g[0] = g[1] = g[2] = 0.0;
    if (p->use_disc) disc_term(p, x, y, z, phi, g);
    if (p->use_halo) halo_term(p, x, y, z, phi, g);
    if (p->use_spiral) spiral_term(p, x, y, z, t, phi, g);
}

static int check_params(const rs_galactic_params *p)
{
    if (!p) return RS_EINVAL;
    const double v[] = {p->G, p->v0, p->r_c, p->q, p->rho_h, p->r_h, p->pitch,
                        p->omega_p, p->phase0, p->rho0, p->r0, p->r_s, p->h_z,
                        p->frame_origin[0], p->frame_origin[1], p->frame_origin[2],
                        p->frame_velocity[0], p->frame_velocity[1],
                        p->frame_velocity[2], p->frame_t0};
    for (unsigned i = 0; i < sizeof v / sizeof v[0]; i++)
        if (!isfinite(v[i])) return RS_ENONFINITE;
    if (p->G < 0.0) return RS_EINVAL;
    if (p->use_disc && (p->r_c < 0.0 || p->q <= 0.0)) return RS_EINVAL;
    if (p->use_halo && (p->r_h <= 0.0 || p->rho_h < 0.0)) return RS_EINVAL;
    if (p->use_spiral && (p->n_arms < 1 || !(p->pitch > 0.0 && p->pitch < 0.5 * PI)
                          || p->r0 <= 0.0 || p->r_s <= 0.0 || p->h_z <= 0.0
                          || p->rho0 < 0.0))
        return RS_EINVAL;
    if (p->frame_mode != 0 && p->frame_mode != 1) return RS_EINVAL;
    return RS_OK;
}

/* Eqs. 3.1-3.3 at n points in the chosen frame. */
int rs_galactic_eval(const rs_galactic_params *p, long n, const double *pos,
                     double t, double *phi, double *acc)
{
    int st = check_params(p);
    if (st) return st;
    if (n < 0) return RS_EINVAL;
    if (!isfinite(t)) return RS_ENONFINITE;
    long bad;
    RS_SCAN_FIRST(3 * n, bad, !isfinite(pos[i]));
    if (bad < 3 * n) return RS_ENONFINITE;
    double X[3];
    for (int d = 0; d < 3; d++)
        X[d] = p->frame_origin[d] + p->frame_velocity[d] * (t - p->frame_t0);
    /* free-falling frame: subtract the potential and field at the origin */
    double phi0 = 0.0, g0[3] = {0.0, 0.0, 0.0};
    if (p->frame_mode == 1) total(p, X[0], X[1], X[2], t, &phi0, g0);
    const int tidal = p->frame_mode == 1;

#pragma omp parallel for schedule(static)
    for (long i = 0; i < n; i++) {
        const double *xi = pos + 3 * i;
        double ph, g[3];
        total(p, X[0] + xi[0], X[1] + xi[1], X[2] + xi[2], t, &ph, g);
        if (tidal) {
            ph -= phi0 + xi[0] * g0[0] + xi[1] * g0[1] + xi[2] * g0[2];
            g[0] -= g0[0];
            g[1] -= g0[1];
            g[2] -= g0[2];
        }
        if (phi) phi[i] = ph;
        if (acc) {
            acc[3 * i] = -g[0];
            acc[3 * i + 1] = -g[1];
            acc[3 * i + 2] = -g[2];
        }
    }
    return RS_OK;
}

/* vc^2 = R dPhi/dR at z = 0 of the disc (eq. 3.1) and halo (eq. 3.2). */
int rs_galactic_circular_speed(const rs_galactic_params *p, long n,
                               const double *R, double *vc)
{
    int st = check_params(p);
    if (st) return st;
    if (n < 0) return RS_EINVAL;
    for (long i = 0; i < n; i++) {
        if (!isfinite(R[i])) return RS_ENONFINITE;
        if (R[i] < 0.0) return RS_EINVAL;
    }
#pragma omp parallel for schedule(static)
    for (long i = 0; i < n; i++) {
        double ph = 0.0, g[3] = {0.0, 0.0, 0.0};
        if (p->use_disc) disc_term(p, R[i], 0.0, 0.0, &ph, g);
        if (p->use_halo) halo_term(p, R[i], 0.0, 0.0, &ph, g);
        double v2 = R[i] * g[0];
        vc[i] = v2 > 0.0 ? sqrt(v2) : 0.0;
    }
    return RS_OK;
}
