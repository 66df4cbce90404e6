/* SPH forces (rs_sph.h): pressure with the grad-h terms (thesis eq. 2.23),
 * Monaghan-Gingold viscosity (eqs. 2.24-2.25, 2.28), the energy equation
 * (eq. 2.42) with viscous heating, the signal speed and div v.
 *
 * Neighbour walk: targets are grouped by the largest tree nodes holding at
 * most GROUP_SIZE particles; one stackless walk per group collects every
 * particle j that may have r_ij < 2 max(h_i, h_j) for a target i of the group.
 * A node is skipped when its particle box is at least 2 max(h_group, h_max)
 * from the group's box, h_max being the node's largest h (which is why the
 * tree must carry the current h, rs_tree_set_h).  The pair sums are then
 * evaluated per target over the candidates.  No global state. */
#include "simd.h"   /* first: the no-trapping-math pragma and RS_CLONES */
#include <string.h>
#include "../tree/tree_internal.h"
#include "rs_sph.h"
#include "../core/scan.h"

/* Targets sharing one walk: smaller groups pay more walks, larger ones more
 * candidates outside the kernels (8 / 16 / 32 measured, docs/solver.md).
 * Overridable at compile time for such measurements. */
#ifndef GROUP_SIZE
#define GROUP_SIZE 16
#endif

/* Per-particle inputs in Morton order.  A full evaluation copies them into a
 * table first (read-only, shared by the threads; a particle is a candidate
 * of several groups, so each is derived once).  An active subset derives
 * each candidate's fields as it is gathered instead: the table of all N
 * cost 15-17 ms per call at N = 177,648 (page faults of the fresh arrays
 * and the fill), more than the forces of 3,000 targets (issue 19); the
 * fields are the same expressions in both ways, so the results are
 * bitwise the same. */
enum { F_X, F_Y, F_Z, F_VX, F_VY, F_VZ, F_M, F_H, F_HINV, F_K4, F_A, F_AM, F_C, F_RHO,
       F_ORHO, NFIELD };
/* Candidates carry the fields before F_ORHO (only targets need Omega rho). */
#define NCAND F_ORHO

/* Subsets of up to n / LAZY_FRACTION targets skip the table. */
#define LAZY_FRACTION 8

typedef struct {
    const rs_tree *t;
    const double *vel, *h, *rho, *omega, *P, *cs, *agrav;   /* caller's order */
    double *f[NFIELD];  /* the table (NULL: derive on the fly) */
} inputs;

/* The fields of Morton index j into dst[0..NFIELD) (eq. 2.23: A = P /
 * (Omega rho^2); k4 = 1/(pi h^4) so dW/dr = f'(q) k4; AM = A + agrav, the
 * momentum equation's coefficient with the gravitational softening
 * correction folded in, agrav = G zeta / (2 Omega), Price & Monaghan 2007;
 * the energy equation uses A alone; ORHO = Omega rho, div v's
 * normalisation). */
static inline void derive(const inputs *in, long j, double *dst)
{
    const rs_tree *t = in->t;
    long i = t->perm[j];
    double hinv = 1.0 / in->h[i];
    double A = in->P[i] / (in->omega[i] * in->rho[i] * in->rho[i]);
    dst[F_X] = t->x[3 * j]; dst[F_Y] = t->x[3 * j + 1];
    dst[F_Z] = t->x[3 * j + 2];
    dst[F_VX] = in->vel[3 * i]; dst[F_VY] = in->vel[3 * i + 1];
    dst[F_VZ] = in->vel[3 * i + 2];
    dst[F_M] = t->m[j];
    dst[F_H] = in->h[i];
    dst[F_HINV] = hinv;
    dst[F_K4] = hinv * hinv * hinv * hinv / RS_PI;
    dst[F_A] = A;
    dst[F_AM] = A + (in->agrav ? in->agrav[i] : 0.0);
    dst[F_C] = in->cs[i];
    dst[F_RHO] = in->rho[i];
    dst[F_ORHO] = in->omega[i] * in->rho[i];
}

/* The fields of Morton index j: from the table if there is one, else
 * derived. */
static inline void fields_of(const inputs *in, long j, double *dst)
{
    if (in->f[0]) for (int f = 0; f < NFIELD; f++) dst[f] = in->f[f][j];
    else derive(in, j, dst);
}

/* Candidate neighbours of one group, the first NCAND fields (structure of
 * arrays). */
typedef struct { double *f[NCAND]; long n, cap; } cands;

static void inputs_free(inputs *in)
{
    for (int k = 0; k < NFIELD; k++) free(in->f[k]);
}

static int cands_reserve(cands *c, long need)
{
    if (need <= c->cap) return RS_OK;
    long nc = c->cap ? c->cap : 512;
    while (nc < need) nc *= 2;
    for (int k = 0; k < NCAND; k++) {
        double *p = (double *)realloc(c->f[k], (size_t)nc * sizeof(double));
        if (!p) return RS_ENOMEM;
        c->f[k] = p;
    }
    c->cap = nc;
    return RS_OK;
}

static void cands_free(cands *c) { for (int k = 0; k < NCAND; k++) free(c->f[k]); }

/* The checks of particle i (serial order: the first failure decides). */
static int input_status(const rs_tree *t, const double *vel, const double *h,
                        const double *rho, const double *omega, const double *P,
                        const double *cs, const double *agrav, long i)
{
    if (!isfinite(vel[3 * i]) || !isfinite(vel[3 * i + 1]) || !isfinite(vel[3 * i + 2])
        || !isfinite(h[i]) || !isfinite(rho[i]) || !isfinite(omega[i])
        || !isfinite(P[i]) || !isfinite(cs[i]) || (agrav && !isfinite(agrav[i])))
        return RS_ENONFINITE;
    if (!(h[i] > 0.0) || !(rho[i] > 0.0) || !(omega[i] > 0.0) || P[i] < 0.0 || cs[i] < 0.0)
        return RS_EINVAL;
    /* the walk prunes with the tree's h_max: it must be built from these h */
    if (t->h[t->iperm[i]] != h[i]) return RS_EINVAL;
    return RS_OK;
}

/* Check the inputs (every tree particle may be a neighbour) and, with
 * `table`, derive every particle's fields into the table. */
static int inputs_make(const rs_tree *t, const double *vel, const double *h,
                       const double *rho, const double *omega, const double *P,
                       const double *cs, const double *agrav, int table, inputs *in)
{
    const long n = t->n;
    memset(in, 0, sizeof *in);
    in->t = t; in->vel = vel; in->h = h; in->rho = rho; in->omega = omega;
    in->P = P; in->cs = cs; in->agrav = agrav;
    long bad;
    RS_SCAN_FIRST(n, bad, input_status(t, vel, h, rho, omega, P, cs, agrav, i) != RS_OK);
    if (bad < n) return input_status(t, vel, h, rho, omega, P, cs, agrav, bad);
    if (!table) return RS_OK;
    for (int k = 0; k < NFIELD; k++)
        if (!(in->f[k] = (double *)malloc((size_t)n * sizeof(double)))) { inputs_free(in); return RS_ENOMEM; }
#pragma omp parallel for schedule(static)
    for (long s = 0; s < n; s++) {
        double v[NFIELD];
        derive(in, s, v);
        for (int k = 0; k < NFIELD; k++) in->f[k][s] = v[k];
    }
    return RS_OK;
}

/* Groups of at most EXACT_TARGETS targets (the usual case in an active
 * subset) keep only the candidates inside some target's kernel, r_ij <
 * 2 max(h_i, h_j): the rest would fail every target's first pass anyway,
 * and each one kept costs its fields.  The kept ones keep their order, so
 * the sums are bitwise those without this test. */
#ifndef EXACT_TARGETS
#define EXACT_TARGETS 4
#endif

static inline int in_some_kernel(const rs_tree *t, const long *tg, long nts, long j, double hj)
{
    const double *xj = t->x + 3 * j;
    for (long a = 0; a < nts; a++) {
        const double *xi = t->x + 3 * tg[a];
        double dx = xi[0] - xj[0], dy = xi[1] - xj[1], dz = xi[2] - xj[2];
        double hi = t->h[tg[a]], hs = 2.0 * (hi > hj ? hi : hj);
        if (dx * dx + dy * dy + dz * dz < hs * hs) return 1;
    }
    return 0;
}

/* Collect into c every particle j whose distance to the group box [lo, hi]
 * is < 2 max(gh, h_j), gh = largest h of the group's targets tg[0..nts): a
 * superset of the pairs with r_ij < 2 max(h_i, h_j) (exactly those for a
 * group of at most EXACT_TARGETS targets). */
static int gather(const rs_tree *t, const inputs *in, const double *lo, const double *hi,
                  double gh, const long *tg, long nts, cands *c)
{
    c->n = 0;
    long i = 0;
    while (i < t->nnodes) {
        const rs_node *nd = &t->nodes[i];
        double R = 2.0 * (gh > nd->hmax ? gh : nd->hmax);
        if (rs_box_box_d2(lo, hi, nd->bmin, nd->bmax) >= R * R) { i = nd->next; continue; }
        if (!nd->leaf) { i++; continue; }
        if (cands_reserve(c, c->n + nd->count)) return RS_ENOMEM;
        for (long j = nd->first; j < nd->first + nd->count; j++) {
            double hj = t->h[j], Rj = 2.0 * (gh > hj ? gh : hj);   /* = h[perm[j]] (checked) */
            if (rs_box_point_d2(lo, hi, t->x + 3 * j) >= Rj * Rj) continue;
            if (nts <= EXACT_TARGETS && !in_some_kernel(t, tg, nts, j, hj)) continue;
            long k = c->n++;
            double v[NFIELD];
            fields_of(in, j, v);
            for (int f = 0; f < NCAND; f++) c->f[f][k] = v[f];
        }
        i = nd->next;
    }
    return RS_OK;
}

/* df/dq of the cubic spline (thesis eq. 2.19), branch-free for SIMD. */
static inline double dfq(double q)
{
    double t = 2.0 - q;
    double outer = (t > 0.0) ? -0.75 * t * t : 0.0;
    return (q < 1.0) ? q * (2.25 * q - 3.0) : outer;
}

/* Viscosity parameters. */
typedef struct { double alpha, beta, beta_sig; } visc_par;

/* Pair sums of target s (Morton index) over its neighbours among the
 * candidates: out = {a_x, a_y, a_z, du/dt, vsig, div v}.
 * Two passes: a cheap one keeps the candidates with r_ij < 2 max(h_i, h_j)
 * (indices into nb[], capacity c->n), then the pair terms run over those
 * only: most candidates of a group lie outside the kernels of any one of its
 * targets (measured: 3.5 instead of 5.3-5.9 us per particle, docs/solver.md).
 * Every pair quantity is computed from symmetric combinations of i and j
 * (sums and products in the same order from both sides), so that the pair
 * forces are antisymmetric to the last bit up to the final multiplication
 * by m_j. */
RS_CLONES
static void eval_target(const cands *c, const double *ti, visc_par vp, long *nb,
                        double *out)
{
    const double xi = ti[F_X], yi = ti[F_Y], zi = ti[F_Z];
    const double vxi = ti[F_VX], vyi = ti[F_VY], vzi = ti[F_VZ];
    const double hi = ti[F_H], hinvi = ti[F_HINV], k4i = ti[F_K4];
    const double ai = ti[F_A], ami = ti[F_AM];
    const double ci = ti[F_C], rhoi = ti[F_RHO];
    const double alpha = vp.alpha, beta = vp.beta, bsig = vp.beta_sig;
    const double *X = c->f[F_X], *Y = c->f[F_Y], *Z = c->f[F_Z];
    const double *VX = c->f[F_VX], *VY = c->f[F_VY], *VZ = c->f[F_VZ];
    const double *M = c->f[F_M], *H = c->f[F_H], *HINV = c->f[F_HINV], *K4 = c->f[F_K4];
    const double *AM = c->f[F_AM], *C = c->f[F_C], *RHO = c->f[F_RHO];
    long nn = 0;
    for (long k = 0; k < c->n; k++) {              /* pass 1: the kernel overlaps */
        double dx = xi - X[k], dy = yi - Y[k], dz = zi - Z[k];
        double r2 = dx * dx + dy * dy + dz * dz;
        double hj = H[k], hs = 2.0 * (hi > hj ? hi : hj);
        nb[nn] = k;
        nn += (r2 < hs * hs);                      /* branch-free compaction */
    }
    double ax = 0.0, ay = 0.0, az = 0.0, S = 0.0, Q = 0.0, vs = 0.0;
#pragma omp simd reduction(+:ax, ay, az, S, Q) reduction(max:vs)
    for (long b = 0; b < nn; b++) {                /* pass 2: the pair terms */
        long k = nb[b];
        double dx = xi - X[k], dy = yi - Y[k], dz = zi - Z[k];
        double r2 = dx * dx + dy * dy + dz * dz;
        double hj = H[k];
        double r = sqrt(r2);
        double rinv = (r > 0.0) ? 1.0 / r : 0.0;     /* self / coincident: no force */
        double Fi = dfq(r * hinvi) * k4i, Fj = dfq(r * HINV[k]) * K4[k];  /* dW/dr */
        double vdr = (vxi - VX[k]) * dx + (vyi - VY[k]) * dy + (vzi - VZ[k]) * dz;
        /* eq. 2.24 with mu of eq. 2.25 in the standard form (docs/solver.md) */
        double hb = 0.5 * (hi + hj);
        double mu = hb * vdr / (r2 + 0.01 * hb * hb);
        double cb = 0.5 * (ci + C[k]), rb = 0.5 * (rhoi + RHO[k]);
        double pij = (vdr < 0.0) ? (-alpha * cb * mu + beta * mu * mu) / rb : 0.0;
        double Fb = 0.5 * (Fi + Fj);                  /* grad W_bar: mean gradient */
        double g = M[k] * ((ami * Fi + AM[k] * Fj) + pij * Fb) * rinv;
        ax -= g * dx; ay -= g * dy; az -= g * dz;     /* eq. 2.28 */
        double mvr = M[k] * vdr * rinv;
        S += mvr * Fi;                                /* sum m_j v_ij . grad W(h_i) */
        Q += mvr * pij * Fb;                          /* viscous heating sum */
        double w = vdr * rinv;
        double vij = ci + C[k] - bsig * (w < 0.0 ? w : 0.0);
        vs = vij > vs ? vij : vs;
    }
    out[0] = ax; out[1] = ay; out[2] = az;
    out[3] = ai * S + 0.5 * Q;                        /* eq. 2.42 + heating */
    out[4] = vs;
    out[5] = -S / ti[F_ORHO];
}

int rs_sph_forces(const rs_tree *t, long nt, const long *targets,
                  const double *vel, const double *h, const double *rho,
                  const double *omega, const double *pressure, const double *cs,
                  const double *agrav, double alpha, double beta, double beta_sig,
                  double *acc, double *dudt, double *vsig, double *divv)
{
    if (!t || !vel || !h || !rho || !omega || !pressure || !cs) return RS_EINVAL;
    if (!isfinite(alpha) || !isfinite(beta) || !isfinite(beta_sig)) return RS_ENONFINITE;
    if (alpha < 0.0 || beta < 0.0 || beta_sig < 0.0) return RS_EINVAL;
    unsigned char *mark = NULL;
    if (targets) {
        int st = rs_tree_mark_targets(t, nt, targets, &mark);
        if (st != RS_OK) return st;
        if (nt == 0) { free(mark); return RS_OK; }
    }
    inputs in;
    const int table = !targets || nt * LAZY_FRACTION > t->n;
    int status = inputs_make(t, vel, h, rho, omega, pressure, cs, agrav, table, &in);
    if (status != RS_OK) { free(mark); return status; }
    /* groups: the largest nodes with at most GROUP_SIZE particles */
    long *groups = (long *)malloc((size_t)t->nnodes * sizeof(long)), ng = 0;
    if (!groups) { inputs_free(&in); free(mark); return RS_ENOMEM; }
    for (long i = 0; i < t->nnodes;) {
        const rs_node *nd = &t->nodes[i];
        if (nd->leaf || nd->count <= GROUP_SIZE) { groups[ng++] = i; i = nd->next; }
        else i++;
    }
    const visc_par vp = {alpha, beta, beta_sig};

#pragma omp parallel
    {
        cands c;
        memset(&c, 0, sizeof c);
        long *tg = NULL, tcap = 0, *nb = NULL, nbcap = 0;
        int st = RS_OK;
#pragma omp for schedule(dynamic, 8)
        for (long g = 0; g < ng; g++) {
            if (st != RS_OK) continue;
            const rs_node *nd = &t->nodes[groups[g]];
            if (nd->count > tcap) {
                long *p = (long *)realloc(tg, (size_t)nd->count * sizeof(long));
                if (!p) { st = RS_ENOMEM; continue; }
                tg = p; tcap = nd->count;
            }
            long nts = 0;
            double lo[3] = {HUGE_VAL, HUGE_VAL, HUGE_VAL}, hi[3] = {-HUGE_VAL, -HUGE_VAL, -HUGE_VAL};
            double gh = 0.0;
            for (long s = nd->first; s < nd->first + nd->count; s++) {
                if (mark && !mark[s]) continue;
                tg[nts++] = s;
                for (int k = 0; k < 3; k++) {
                    double v = t->x[3 * s + k];
                    if (v < lo[k]) lo[k] = v;
                    if (v > hi[k]) hi[k] = v;
                }
                if (t->h[s] > gh) gh = t->h[s];
            }
            if (nts == 0) continue;
            st = gather(t, &in, lo, hi, gh, tg, nts, &c);
            if (st != RS_OK) continue;
            if (c.n > nbcap) {
                long *p = (long *)realloc(nb, (size_t)c.cap * sizeof(long));
                if (!p) { st = RS_ENOMEM; continue; }
                nb = p; nbcap = c.cap;
            }
            for (long a = 0; a < nts; a++) {
                long s = tg[a], o = t->perm[s];
                double out[6], ti[NFIELD];
                fields_of(&in, s, ti);
                eval_target(&c, ti, vp, nb, out);
                if (acc) { acc[3 * o] = out[0]; acc[3 * o + 1] = out[1]; acc[3 * o + 2] = out[2]; }
                if (dudt) dudt[o] = out[3];
                if (vsig) vsig[o] = out[4];
                if (divv) divv[o] = out[5];
            }
        }
        cands_free(&c);
        free(tg); free(nb);
        if (st != RS_OK) {
#pragma omp atomic write
            status = st;
        }
    }
    free(groups);
    inputs_free(&in);
    free(mark);
    return status;
}
