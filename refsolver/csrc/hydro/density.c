/* Grad-h SPH density (rs_sph.h): per-leaf neighbour gather from the tree,
 * per-particle safeguarded Newton-Raphson on h (thesis 2.3, 2.4.1). */
#include "simd.h"   /* first: the no-trapping-math pragma and RS_CLONES */
#include <string.h>
/* public headers have no include guards: each is included once, rs_core.h
 * and rs_tree.h through tree_internal.h */
#include "../tree/tree_internal.h"
#include "rs_sph.h"
#include "../core/scan.h"

/* Candidate neighbours of one group: positions and masses (SoA). */
typedef struct { double *x, *y, *z, *m; long n, cap; rs_idlist ids; } cands;

static int cands_fill(const rs_tree *t, const double *lo, const double *hi, double R, cands *c)
{
    c->ids.n = 0;
    if (rs_tree_gather_box(t, lo, hi, R, &c->ids)) return RS_ENOMEM;
    long n = c->ids.n;
    if (n > c->cap) {
        long nc = n + n / 2 + 64;
        free(c->x); free(c->y); free(c->z); free(c->m);
        c->x = malloc((size_t)nc * sizeof(double)); c->y = malloc((size_t)nc * sizeof(double));
        c->z = malloc((size_t)nc * sizeof(double)); c->m = malloc((size_t)nc * sizeof(double));
        c->cap = nc;
        if (!c->x || !c->y || !c->z || !c->m) { c->cap = 0; return RS_ENOMEM; }
    }
    for (long k = 0; k < n; k++) {
        long j = c->ids.j[k];
        c->x[k] = t->x[3 * j]; c->y[k] = t->x[3 * j + 1]; c->z[k] = t->x[3 * j + 2];
        c->m[k] = t->m[j];
    }
    c->n = n;
    return RS_OK;
}

/* Kernel sums at smoothing length h: rho = sum m W (eq. 2.17), dsum =
 * sum m dW/dh with dW/dh = -(3 f + q f') / (pi h^4), nn = #(r < 2h). */
RS_CLONES
static void sums(const cands *c, const double *xi, double h, double *rho, double *dsum, long *nn)
{
    const double hinv = 1.0 / h, h2 = 4.0 * h * h;
    /* arrays and target in locals: loaded from c / xi inside the loop they
     * are not recognised as invariant and the loop does not vectorise */
    const double *X = c->x, *Y = c->y, *Z = c->z, *M = c->m;
    const double x0 = xi[0], y0 = xi[1], z0 = xi[2];
    double r_ = 0.0, d_ = 0.0;
    long k_ = 0;
    for (long k = 0; k < c->n; k++) {
        double dx = x0 - X[k], dy = y0 - Y[k], dz = z0 - Z[k];
        double r2 = dx * dx + dy * dy + dz * dz;
        if (r2 >= h2) continue;
        double q = sqrt(r2) * hinv;
        double f = rs_cubic_f(q), df = rs_cubic_df(q);
        r_ += M[k] * f;
        d_ -= M[k] * (3.0 * f + q * df);
        k_++;
    }
    double n3 = hinv * hinv * hinv / RS_PI;
    *rho = r_ * n3;
    *dsum = d_ * n3 * hinv;
    *nn = k_;
}

/* Solve for h of one particle with candidates covering radius R around it.
 * Returns 0 converged, 1 needs candidates beyond R (*h = new guess),
 * 2 not converged within maxiter. */
static int solve_h(const cands *c, const double *xi, double mi, double R, double hfact,
                   double tol, int maxiter, double *h, double *rho, double *omega, long *nn)
{
    double hh = *h, lo = 0.0, hi = HUGE_VAL;
    const double c3 = mi * hfact * hfact * hfact;
    if (2.0 * hh > R) { *h = hh; return 1; }
    for (int it = 0; it < maxiter; it++) {
        double rs, ds; long k;
        sums(c, xi, hh, &rs, &ds, &k);
        double rho_h = c3 / (hh * hh * hh);
        double f = rho_h - rs, fp = -3.0 * rho_h / hh - ds;
        if (f > 0.0) lo = hh; else hi = hh;       /* f > 0: h too small */
        double hn = (fp < 0.0) ? hh - f / fp : -1.0;
        if (!(hn > lo && hn < hi)) {               /* outside bracket: bisect/expand */
            hn = (hi < HUGE_VAL) ? 0.5 * (lo + hi) : 1.5 * hh;
            if (lo == 0.0 && hi < HUGE_VAL) hn = 0.7 * hh;
        }
        if (fabs(hn - hh) < tol * hh) {            /* converged at hh */
            *h = hh; *rho = rs; *nn = k;
            *omega = 1.0 + hh / (3.0 * rs) * ds;   /* eq. 2.22 */
            return 0;
        }
        if (2.0 * hn > R) { *h = hn; return 1; }
        hh = hn;
    }
    *h = hh;
    sums(c, xi, hh, rho, omega, nn);
    *omega = 1.0 + hh / (3.0 * *rho) * *omega;
    return 2;
}

/* h^2 dphi/dh of the M4 softening (Price & Monaghan 2007, eq. A3). */
static inline double dphidh_q(double q)
{
    double q2 = q * q;
    if (q < 1.0) return 1.4 + q2 * (-2.0 + q2 * (1.5 - 0.6 * q));
    if (q < 2.0) return 1.6 + q2 * (-4.0 + q * (4.0 + q * (-1.5 + 0.2 * q)));
    return 0.0;
}

/* zeta_i = -h_i / (3 rho_i) h_i^-2 sum_{j != i, r < 2 h_i} m_j h^2 dphi/dh(q)
 * over the candidates c (they cover 2 h_i around particle s). */
RS_CLONES
static double zeta_of(const cands *c, long s, const double *xi, double hi, double rhoi)
{
    const double hinv = 1.0 / hi, h2 = 4.0 * hi * hi;
    const double *X = c->x, *Y = c->y, *Z = c->z, *M = c->m;   /* as in sums */
    const long *J = c->ids.j;
    const double x0 = xi[0], y0 = xi[1], z0 = xi[2];
    double sum = 0.0;
    for (long k = 0; k < c->n; k++) {
        if (J[k] == s) continue;                     /* no self term */
        double dx = x0 - X[k], dy = y0 - Y[k], dz = z0 - Z[k];
        double r2 = dx * dx + dy * dy + dz * dz;
        if (r2 >= h2) continue;
        sum += M[k] * dphidh_q(sqrt(r2) * hinv);
    }
    return -hi / (3.0 * rhoi) * sum * hinv * hinv;
}

int rs_sph_density(const rs_tree *t, long nt, const long *targets,
                   const double *h_guess, double hfact, double tol, int maxiter,
                   double *rho, double *h, double *omega, long *nneigh, double *zeta)
{
    if (!t || !h_guess || !rho || !h || !omega || !nneigh) return RS_EINVAL;
    if (!(hfact > 0.0) || !(tol > 0.0) || maxiter < 1) return RS_EINVAL;
    long bad;
    RS_SCAN_FIRST(t->n, bad, !(t->m[i] > 0.0));   /* every mass, in tree order */
    if (bad < t->n) return RS_EINVAL;
    /* Target flags in Morton order (NULL: everyone); the leaf loop below then
     * skips non-targets, so their outputs are never touched. */
    unsigned char *mark = NULL;
    if (targets) {
        int st = rs_tree_mark_targets(t, nt, targets, &mark);
        if (st != RS_OK) return st;
    }
    /* i is the Morton index here */
    RS_SCAN_FIRST(t->n, bad, (!mark || mark[i]) && !(isfinite(h_guess[t->perm[i]])
                                                     && h_guess[t->perm[i]] > 0.0));
    if (bad < t->n) {
        free(mark);
        return isfinite(h_guess[t->perm[bad]]) ? RS_EINVAL : RS_ENONFINITE;
    }
    int status = RS_OK, noconv = 0;
#pragma omp parallel
    {
        cands c;
        memset(&c, 0, sizeof c);
        int st = RS_OK;
        long pend[64];
#pragma omp for schedule(dynamic, 16)
        for (long g = 0; g < t->nnodes; g++) {
            const rs_node *nd = &t->nodes[g];
            if (!nd->leaf || st != RS_OK) continue;
            long np = 0;
            double R = 0.0;
            for (long s = nd->first; s < nd->first + nd->count; s++) {
                if (mark && !mark[s]) continue;
                double hg = h_guess[t->perm[s]];
                h[t->perm[s]] = hg;
                pend[np++] = s;
                if (2.0 * hg > R) R = 2.0 * hg;
            }
            R *= 1.1;                              /* room for h to grow */
            if (R > 2.0 * t->rsize) R = HUGE_VAL;
            while (np > 0) {
                st = cands_fill(t, nd->bmin, nd->bmax, R, &c);
                if (st != RS_OK) break;
                long keep = 0;
                double need = R;
                for (long a = 0; a < np; a++) {
                    long s = pend[a], i = t->perm[s];
                    double hi = h[i], r_, o_; long k_;
                    int res = solve_h(&c, t->x + 3 * s, t->m[s], R, hfact, tol, maxiter,
                                      &hi, &r_, &o_, &k_);
                    h[i] = hi;
                    if (res == 1) {
                        pend[keep++] = s;
                        if (2.0 * hi * 1.1 > need) need = 2.0 * hi * 1.1;
                        continue;
                    }
                    if (res == 2) {
#pragma omp atomic write
                        noconv = 1;
                    }
                    rho[i] = r_; omega[i] = o_; nneigh[i] = k_;
                    if (zeta) zeta[i] = zeta_of(&c, s, t->x + 3 * s, hi, r_);
                }
                np = keep;
                if (R >= HUGE_VAL) break;             /* cannot happen: all are candidates */
                R = need > 1.25 * R ? need : 1.25 * R;
                if (R > 2.0 * t->rsize) R = HUGE_VAL; /* the whole tree: no limit left */
            }
        }
        free(c.x); free(c.y); free(c.z); free(c.m); free(c.ids.j);
        if (st != RS_OK) {
#pragma omp atomic write
            status = st;
        }
    }
    free(mark);
    if (status != RS_OK) return status;
    return noconv ? RS_ENOCONV : RS_OK;
}

/* The checks of particle i (input order) of rs_grav_zeta. */
static int zeta_status(const double *h, const double *rho, long i)
{
    if (!isfinite(h[i]) || !isfinite(rho[i])) return RS_ENONFINITE;
    if (!(h[i] > 0.0) || !(rho[i] > 0.0)) return RS_EINVAL;
    return RS_OK;
}

int rs_grav_zeta(const rs_tree *t, long nt, const long *targets, const double *h,
                 const double *rho, double *zeta)
{
    if (!t || !h || !rho || !zeta) return RS_EINVAL;
    unsigned char *mark = NULL;
    if (targets) {
        int st = rs_tree_mark_targets(t, nt, targets, &mark);
        if (st != RS_OK) return st;
    }
    long bad;   /* i is the Morton index here */
    RS_SCAN_FIRST(t->n, bad, (!mark || mark[i]) && zeta_status(h, rho, t->perm[i]) != RS_OK);
    if (bad < t->n) {
        free(mark);
        return zeta_status(h, rho, t->perm[bad]);
    }
    int status = RS_OK;
#pragma omp parallel
    {
        cands c;
        memset(&c, 0, sizeof c);
        int st = RS_OK;
#pragma omp for schedule(dynamic, 16)
        for (long g = 0; g < t->nnodes; g++) {
            const rs_node *nd = &t->nodes[g];
            if (!nd->leaf || st != RS_OK) continue;
            double R = 0.0;
            long any = 0;
            for (long s = nd->first; s < nd->first + nd->count; s++) {
                if (mark && !mark[s]) continue;
                double hs = h[t->perm[s]];
                if (2.0 * hs > R) R = 2.0 * hs;
                any++;
            }
            if (!any) continue;
            st = cands_fill(t, nd->bmin, nd->bmax, R, &c);
            if (st != RS_OK) continue;
            for (long s = nd->first; s < nd->first + nd->count; s++) {
                if (mark && !mark[s]) continue;
                long i = t->perm[s];
                zeta[i] = zeta_of(&c, s, t->x + 3 * s, h[i], rho[i]);
            }
        }
        free(c.x); free(c.y); free(c.z); free(c.m); free(c.ids.j);
        if (st != RS_OK) {
#pragma omp atomic write
            status = st;
        }
    }
    free(mark);
    return status;
}
