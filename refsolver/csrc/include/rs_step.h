/* refsolver public C API: per-particle work of the integrator's step loop
 * (refsolver/integrator.py), threaded with OpenMP.  Declarations only (read
 * by cffi as its cdef). */

/* Drift of n gas particles from the start of their steps to tick:
 * tau = (tick - tstart) dtick,
 * pos = x0 + v0 tau + a0 tau^2 / 2, vel = v0 + a0 tau, u = u0 + dudt0 tau,
 * h = h0 exp(divv0 tau / 3), evaluated in the same order as the numpy
 * expressions they replace (bitwise the same results: ISO C, no FMA
 * contraction).  x0, v0, a0, pos, vel are (n, 3) row-major. */
int rs_predict_gas(long n, const double *x0, const double *v0, const double *a0,
                   const double *u0, const double *dudt0, const double *h0,
                   const double *divv0, const long *tstart, long tick, double dtick,
                   double *pos, double *vel, double *u, double *h);
