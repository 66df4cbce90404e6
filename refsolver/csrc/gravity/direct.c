/* Direct-summation gravity of softened masses (rs_gravity.h).
 * O(n * nt); the reference against which the tree is tested. */
#include <stddef.h>
#include "rs_core.h"
#include "rs_gravity.h"
#include "../kernels/cubic.h"
#include "../core/scan.h"

/* Potential per unit mass phi_k and force factor fr (|a| / r per unit mass)
 * of one softening length, so that a = -fr * dx. */
static inline void pair_law(double r, double r2, double h, double *phi_k, double *fr)
{
    if (h > 0.0 && r < 2.0 * h) {
        double q = r / h;
        *phi_k = rs_soft_phi_q(q) / h;
        /* force/r = f(q)/(h^2 r) = (f(q)/q) / h^3; f(q)/q is finite at q=0 */
        double fq_over_q;
        if (q < 1.0) fq_over_q = 4.0 / 3.0 - q * q * (1.2 - 0.5 * q);
        else fq_over_q = rs_soft_force_q(q) / q;
        *fr = fq_over_q / (h * h * h);
    } else {
        double inv = 1.0 / r;
        *phi_k = -inv;
        *fr = inv / r2;
    }
}

/* The checks of source j and of target i (serial order: the first failure decides). */
static int source_status(const double *pos, const double *mass, const double *h, long j)
{
    if (!isfinite(mass[j]) || !isfinite(h[j]) || !isfinite(pos[3 * j])
        || !isfinite(pos[3 * j + 1]) || !isfinite(pos[3 * j + 2]))
        return RS_ENONFINITE;
    if (h[j] < 0.0) return RS_EINVAL;
    return RS_OK;
}

static int direct_target_status(const double *tpos, const double *th, const long *self_index,
                                long n, long i)
{
    if (!isfinite(th[i]) || !isfinite(tpos[3 * i]) || !isfinite(tpos[3 * i + 1])
        || !isfinite(tpos[3 * i + 2]))
        return RS_ENONFINITE;
    if (th[i] < 0.0) return RS_EINVAL;
    if (self_index && (self_index[i] < -1 || self_index[i] >= n)) return RS_EINVAL;
    return RS_OK;
}

int rs_direct_gravity(long n, const double *pos, const double *mass,
                      const double *h, long nt, const double *tpos,
                      const double *th, const long *self_index, double G,
                      double *phi, double *acc)
{
    if (n < 0 || nt < 0) return RS_EINVAL;
    long bad;
    RS_SCAN_FIRST(n, bad, source_status(pos, mass, h, i) != RS_OK);
    if (bad < n) return source_status(pos, mass, h, bad);
    RS_SCAN_FIRST(nt, bad, direct_target_status(tpos, th, self_index, n, i) != RS_OK);
    if (bad < nt) return direct_target_status(tpos, th, self_index, n, bad);

#pragma omp parallel for schedule(dynamic, 64)
    for (long i = 0; i < nt; i++) {
        const double xi = tpos[3 * i], yi = tpos[3 * i + 1], zi = tpos[3 * i + 2];
        const double hi = th[i];
        const long skip = self_index ? self_index[i] : -1;
        double p = 0.0, ax = 0.0, ay = 0.0, az = 0.0;
        for (long j = 0; j < n; j++) {
            if (j == skip) continue;
            double dx = xi - pos[3 * j], dy = yi - pos[3 * j + 1], dz = zi - pos[3 * j + 2];
            double r2 = dx * dx + dy * dy + dz * dz;
            double hj = h[j];
            double r = sqrt(r2);
            double pk, fr;
            if (hi > 0.0 && hj > 0.0) {
                double p1, f1, p2, f2;
                pair_law(r, r2, hi, &p1, &f1);
                pair_law(r, r2, hj, &p2, &f2);
                pk = 0.5 * (p1 + p2);
                fr = 0.5 * (f1 + f2);
            } else if (hi > 0.0 || hj > 0.0) {
                pair_law(r, r2, hi > 0.0 ? hi : hj, &pk, &fr);
            } else {
                if (r2 == 0.0) continue; /* coincident point masses: no defined force */
                pair_law(r, r2, 0.0, &pk, &fr);
            }
            double m = mass[j];
            p += m * pk;
            ax -= m * fr * dx;
            ay -= m * fr * dy;
            az -= m * fr * dz;
        }
        if (phi) phi[i] = G * p;
        if (acc) {
            acc[3 * i] = G * ax;
            acc[3 * i + 1] = G * ay;
            acc[3 * i + 2] = G * az;
        }
    }
    return RS_OK;
}
