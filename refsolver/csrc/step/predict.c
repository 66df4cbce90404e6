/* Drift of the gas to an evaluation time (rs_step.h). */
#include <math.h>
#include "rs_core.h"
#include "rs_step.h"

int rs_predict_gas(long n, const double *x0, const double *v0, const double *a0,
                   const double *u0, const double *dudt0, const double *h0,
                   const double *divv0, const long *tstart, long tick, double dtick,
                   double *pos, double *vel, double *u, double *h)
{
    if (n < 0 || !x0 || !v0 || !a0 || !u0 || !dudt0 || !h0 || !divv0 || !tstart
        || !pos || !vel || !u || !h) return RS_EINVAL;
#pragma omp parallel for schedule(static)
    for (long i = 0; i < n; i++) {
        const double tau = (double)(tick - tstart[i]) * dtick;
        for (int k = 0; k < 3; k++) {
            const long c = 3 * i + k;
            pos[c] = x0[c] + v0[c] * tau + 0.5 * a0[c] * tau * tau;
            vel[c] = v0[c] + a0[c] * tau;
        }
        u[i] = u0[i] + dudt0[i] * tau;
        h[i] = h0[i] * exp(divv0[i] * tau / 3.0);
    }
    return RS_OK;
}
