/* Koyama & Inutsuka (2002) cooling and the implicit update of
 * Vazquez-Semadeni et al. (2007) (rs_cooling.h; thesis section 3.3).
 *
 * Lambda(T) (thesis eq. 3.4, KI02 eq. 4):
 *   Lambda / Gamma = 1e7 exp(-t_exp / (T + 1000)) + 0.014 sqrt(T) exp(-92 / T)
 * with t_exp = 118400 K (KI02) or 114800 K (thesis text, sphNG).  Lambda is
 * strictly increasing in T, so Gamma = n Lambda(T) (eq. 3.5) has exactly one
 * root T_eq(n) for every n > 0, found here by bisection in log T.
 *
 * Energy equation (eq. 3.6, with the physical signs: heating adds, cooling
 * removes; the thesis prints both terms with "+"), per unit mass:
 *   du/dt = (Gamma - n Lambda(T)) / (mu_n m_h) + du_hydro
 * Implicit update (eqs. 3.7-3.8): relax u exponentially to u_eq(n) with the
 * time-scale tau = |u - u_eq| / |net rate|. */
#include <math.h>
#include <stdlib.h>
#include "rs_core.h"
#include "rs_cooling.h"
#include "../core/scan.h"

struct rs_cooling_table {
    rs_cooling_params p;
    double lnn_min, dlnn;   /* ln n of the first point, spacing in ln n */
    double *lnteq;          /* ln T_eq at the nbins points */
};

/* Lambda(T) / Gamma [cm^3]: eq. 3.4 (KI02 eq. 4). */
static inline double lambda_over_gamma(double T, double t_exp)
{
    if (T <= 0.0) return 0.0;
    return 1.0e7 * exp(-t_exp / (T + 1000.0)) + 0.014 * sqrt(T) * exp(-92.0 / T);
}

/* Root of n Lambda(T)/Gamma = 1 (eq. 3.5) by bisection in ln T.  The bracket
 * [1e-3 K, 1e3 K] is widened by factors of 10 until it contains the root
 * (lambda_over_gamma is increasing and unbounded, so it always does for
 * n > 0 and finite; the lower widening stops at 1e-300 K). */
static double teq_root(double nden, double t_exp)
{
    double lo = 1.0e-3, hi = 1.0e3;
    while (nden * lambda_over_gamma(hi, t_exp) < 1.0 && hi < 1.0e300) hi *= 10.0;
    while (nden * lambda_over_gamma(lo, t_exp) > 1.0 && lo > 1.0e-300) lo *= 0.1;
    double a = log(lo), b = log(hi);
    for (int it = 0; it < 200 && b - a > 1.0e-15 * (fabs(a) + fabs(b) + 1.0); it++) {
        double m = 0.5 * (a + b);
        if (nden * lambda_over_gamma(exp(m), t_exp) < 1.0) a = m;
        else b = m;
    }
    return exp(0.5 * (a + b));
}

static int check_lambda_params(const rs_cooling_params *p)
{
    if (!p) return RS_EINVAL;
    if (!isfinite(p->heating) || !isfinite(p->t_exp)) return RS_ENONFINITE;
    if (p->heating <= 0.0 || p->t_exp < 0.0) return RS_EINVAL;
    return RS_OK;
}

static int check_params(const rs_cooling_params *p)
{
    int st = check_lambda_params(p);
    if (st) return st;
    const double v[] = {p->mu, p->mu_n, p->gamma, p->m_h, p->k_b, p->n_min,
                        p->n_max, p->rho_unit, p->u_unit, p->t_unit};
    for (unsigned i = 0; i < sizeof v / sizeof v[0]; i++) {
        if (!isfinite(v[i])) return RS_ENONFINITE;
        if (v[i] <= 0.0) return RS_EINVAL;
    }
    if (p->gamma <= 1.0 || p->n_max <= p->n_min || p->nbins < 2) return RS_EINVAL;
    return RS_OK;
}

/* Eq. 3.4 at n temperatures. */
int rs_ki_lambda(const rs_cooling_params *p, long n, const double *T, double *lambda)
{
    int st = check_lambda_params(p);
    if (st) return st;
    if (n < 0) return RS_EINVAL;
    for (long i = 0; i < n; i++) {
        if (!isfinite(T[i])) return RS_ENONFINITE;
        if (T[i] < 0.0) return RS_EINVAL;
    }
#pragma omp parallel for schedule(static)
    for (long i = 0; i < n; i++)
        lambda[i] = p->heating * lambda_over_gamma(T[i], p->t_exp);
    return RS_OK;
}

/* Eq. 3.5 solved exactly at n number densities. */
int rs_cooling_teq_exact(const rs_cooling_params *p, long n, const double *nden,
                         double *teq)
{
    int st = check_lambda_params(p);
    if (st) return st;
    if (n < 0) return RS_EINVAL;
    for (long i = 0; i < n; i++) {
        if (!isfinite(nden[i])) return RS_ENONFINITE;
        if (nden[i] <= 0.0) return RS_EINVAL;
    }
#pragma omp parallel for schedule(static)
    for (long i = 0; i < n; i++) teq[i] = teq_root(nden[i], p->t_exp);
    return RS_OK;
}

/* Tabulate eq. 3.5 (thesis 3.3: "tabulating ... over a logarithmic grid"). */
int rs_cooling_table_create(const rs_cooling_params *p, rs_cooling_table **out)
{
    if (!out) return RS_EINVAL;
    *out = NULL;
    int st = check_params(p);
    if (st) return st;
    rs_cooling_table *t = malloc(sizeof *t);
    if (!t) return RS_ENOMEM;
    t->lnteq = malloc((size_t)p->nbins * sizeof(double));
    if (!t->lnteq) { free(t); return RS_ENOMEM; }
    t->p = *p;
    t->lnn_min = log(p->n_min);
    t->dlnn = (log(p->n_max) - t->lnn_min) / (double)(p->nbins - 1);
    for (long k = 0; k < p->nbins; k++)
        t->lnteq[k] = log(teq_root(exp(t->lnn_min + k * t->dlnn), p->t_exp));
    *out = t;
    return RS_OK;
}

int rs_cooling_table_free(rs_cooling_table *table)
{
    if (table) {
        free(table->lnteq);
        free(table);
    }
    return RS_OK;
}

int rs_cooling_table_params(const rs_cooling_table *table, rs_cooling_params *out)
{
    if (!table || !out) return RS_EINVAL;
    *out = table->p;
    return RS_OK;
}

/* T_eq(n) from the table (eq. 3.5 inverted by interpolation). */
static inline double table_teq(const rs_cooling_table *t, double nden)
{
    double x = (log(nden) - t->lnn_min) / t->dlnn;
    if (!(x >= 0.0) || x > (double)(t->p.nbins - 1))
        return teq_root(nden, t->p.t_exp);
    long k = (long)x;
    if (k >= t->p.nbins - 1) k = t->p.nbins - 2;
    double f = x - (double)k;
    return exp((1.0 - f) * t->lnteq[k] + f * t->lnteq[k + 1]);
}

int rs_cooling_teq(const rs_cooling_table *table, long n, const double *nden,
                   double *teq)
{
    if (!table || n < 0) return RS_EINVAL;
    for (long i = 0; i < n; i++) {
        if (!isfinite(nden[i])) return RS_ENONFINITE;
        if (nden[i] <= 0.0) return RS_EINVAL;
    }
#pragma omp parallel for schedule(static)
    for (long i = 0; i < n; i++) teq[i] = table_teq(table, nden[i]);
    return RS_OK;
}

static int particle_status(const double *rho, const double *u, const double *du,
                           const double *dt, long i)
{
    if (!isfinite(rho[i]) || !isfinite(u[i])) return RS_ENONFINITE;
    if (du && !isfinite(du[i])) return RS_ENONFINITE;
    if (dt && !isfinite(dt[i])) return RS_ENONFINITE;
    if (rho[i] <= 0.0 || u[i] < 0.0) return RS_EINVAL;
    if (dt && dt[i] < 0.0) return RS_EINVAL;
    return RS_OK;
}

static int check_particles(long n, const double *rho, const double *u,
                           const double *du, const double *dt)
{
    if (n < 0) return RS_EINVAL;
    long bad;
    RS_SCAN_FIRST(n, bad, particle_status(rho, u, du, dt, i) != RS_OK);
    return bad < n ? particle_status(rho, u, du, dt, bad) : RS_OK;
}

/* Radiative part of eq. 3.6 per unit mass, (Gamma - n Lambda(T))/(mu_n m_h),
 * in caller units [u_unit / t_unit]. */
int rs_cooling_dudt(const rs_cooling_table *table, long n, const double *rho,
                    const double *u, double *dudt)
{
    if (!table) return RS_EINVAL;
    int st = check_particles(n, rho, u, NULL, NULL);
    if (st) return st;
    const rs_cooling_params *p = &table->p;
    const double mpart = p->mu_n * p->m_h;                       /* [g] */
    const double t_of_u = (p->gamma - 1.0) * p->mu * p->m_h / p->k_b * p->u_unit;
    const double to_caller = p->t_unit / p->u_unit;              /* erg/g/s -> caller */
#pragma omp parallel for schedule(static)
    for (long i = 0; i < n; i++) {
        double nden = rho[i] * p->rho_unit / mpart;              /* [cm^-3] */
        double T = t_of_u * u[i];                                /* [K] */
        double rate = p->heating * (1.0 - nden * lambda_over_gamma(T, p->t_exp)) / mpart;
        dudt[i] = rate * to_caller;
    }
    return RS_OK;
}

/* Eqs. 3.6-3.8: implicit exponential relaxation to u_eq(n). */
int rs_cooling_update(const rs_cooling_table *table, long n, const double *rho,
                      const double *u, const double *du_hydro, const double *dt,
                      double *u_new, double *tau)
{
    if (!table || !dt || !u_new) return RS_EINVAL;
    int st = check_particles(n, rho, u, du_hydro, dt);
    if (st) return st;
    const rs_cooling_params *p = &table->p;
    const double mpart = p->mu_n * p->m_h;
    const double t_of_u = (p->gamma - 1.0) * p->mu * p->m_h / p->k_b * p->u_unit;
    const double u_of_t = 1.0 / t_of_u;                          /* caller u per K */
    const double rate_unit = p->t_unit / p->u_unit;              /* erg/g/s -> caller */
#pragma omp parallel for schedule(static)
    for (long i = 0; i < n; i++) {
        const double ui = u[i];
        double nden = rho[i] * p->rho_unit / mpart;
        double ueq = u_of_t * table_teq(table, nden);
        double T = t_of_u * ui;
        /* denominator of eq. 3.7, in caller units: n Lambda - Gamma (per mass)
         * minus the hydrodynamic rate */
        double cool = p->heating * (nden * lambda_over_gamma(T, p->t_exp) - 1.0)
                      / mpart * rate_unit;
        double denom = cool - (du_hydro ? du_hydro[i] : 0.0);
        double du = ui - ueq;
        if (du == 0.0) {
            u_new[i] = ueq;
            if (tau) tau[i] = 0.0;
            continue;
        }
        double inv_tau = fabs(denom) / fabs(du);                 /* 1 / tau, eq. 3.7 */
        u_new[i] = ueq + du * exp(-dt[i] * inv_tau);             /* eq. 3.8 */
        if (tau) tau[i] = inv_tau > 0.0 ? 1.0 / inv_tau : INFINITY;
    }
    return RS_OK;
}
