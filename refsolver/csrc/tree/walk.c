/* Tree gravity (rs_tree_gravity) and neighbour gather (rs_tree_neighbours).
 *
 * Gravity uses group walks (Barnes 1990): targets are bunched in groups of
 * up to group_size spatially close points (the largest tree nodes holding at
 * most group_size particles when the targets are the sources; Morton-ordered
 * chunks otherwise).  One walk per group builds an interaction list of
 * accepted nodes (monopole + quadrupole, exact Newtonian multipole expansion
 * about the node's centre of mass) and of the particles of opened leaves
 * (softened pair law, thesis eqs. 2.30-2.31, mean of the two kernel laws as
 * in rs_direct_gravity).  The opening criterion is the Barnes-Hut geometric
 * one with the centre-of-mass offset (Barnes 1994): accept if
 * d > l/theta + delta,  d = distance from the node's centre of mass to the
 * group's bounding box, l = node cube side, delta = |com - cube centre|; a
 * node is also opened whenever its particle box comes within
 * 2 max(h_target, h_node) of the group's box, so that every softened pair is
 * summed particle by particle.  Particles of an opened leaf that lie beyond
 * 2 max(h_target, h_j) of the whole group box go to a Newtonian list, the
 * rest to the "near" one; each target splits the near list again, pair by
 * pair, into Newtonian pairs and the softened ones (r < 2 max(h_i, h_j)),
 * which alone get the kernel law (eval_target).
 *
 * Walks are shared in two levels: the groups of one "super-group" (up to
 * RS_SUPER_GROUPS groups, the largest tree nodes holding at most that many
 * times group_size particles) share one walk of the far tree.  A node the
 * super-group's box accepts is accepted by every group inside it (a group's
 * box is inside the super-group's, so its distance is no smaller); a node
 * that fails even at the super-group box's far side (d + diam < l/theta +
 * delta) is opened by every group, so the shared walk descends into it; any
 * other node is left to each group's own walk of that subtree.  The lists
 * are the same as those of separate walks per group.
 *
 * Far-field terms are summed in single precision where that is safe (see
 * RS_FLOAT_RATIO below), softened pairs always in double. */
/* Without -ftrapping-math: under it (GCC's default) GCC 12 does not
 * vectorise a select on a floating-point comparison for AVX2 (the x86-64-v3
 * clone), only with AVX-512 masks, so the softened pair loops below ran
 * scalar on CPUs without AVX-512 (measured: 1.6-1.7x slower tree gravity
 * with SPH softening, N = 1e5, 1 thread).  Nothing here reads or traps
 * floating-point exception flags; the results change only in the last bits
 * (summation order of the vector lanes). */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("no-trapping-math")
#endif
#include <string.h>
#include "tree_internal.h"
#include "../core/scan.h"

#ifdef _OPENMP
#include <omp.h>
#endif

/* Hot loops are compiled three times (AVX-512, AVX2/FMA and baseline) and
 * chosen at load time, when the compiler supports function multiversioning. */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && __GNUC__ >= 12 \
    && !defined(RS_NO_CLONES)
#define RS_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define RS_CLONES
#endif

/* Helpers of the hot function must be inlined into each of its clones (a
 * helper compiled on its own gets only the baseline instruction set). */
#if defined(__GNUC__)
#define RS_INLINE static inline __attribute__((always_inline))
#else
#define RS_INLINE static inline
#endif

#if defined(__GNUC__)
#define RS_PREFETCH(p) __builtin_prefetch(p)
#else
#define RS_PREFETCH(p) ((void)0)
#endif

/* Groups per super-group (shared far-field walk). */
#define RS_SUPER_GROUPS 8

/* Growable structure-of-arrays buffers of nf double or float fields. */
typedef struct { double *f[10]; long n, cap; int nf; } soa;
typedef struct { float *f[10]; long n, cap; int nf; } fsoa;

/* Room for `need` entries in every field of a (doubling). */
#define RS_SOA_RESERVE(NAME, SOA, T)                                              \
static int NAME(SOA *a, long need)                                                \
{                                                                                 \
    if (need <= a->cap) return RS_OK;                                             \
    long nc = a->cap ? a->cap : 256;                                              \
    while (nc < need) nc *= 2;                                                    \
    for (int k = 0; k < a->nf; k++) {                                             \
        T *p = (T *)realloc(a->f[k], (size_t)nc * sizeof(T));                     \
        if (!p) return RS_ENOMEM;                                                 \
        a->f[k] = p;                                                              \
    }                                                                             \
    a->cap = nc;                                                                  \
    return RS_OK;                                                                 \
}
RS_SOA_RESERVE(soa_reserve, soa, double)
RS_SOA_RESERVE(fsoa_reserve, fsoa, float)

static void soa_free(soa *a) { for (int k = 0; k < a->nf; k++) free(a->f[k]); }
static void fsoa_free(fsoa *a) { for (int k = 0; k < a->nf; k++) free(a->f[k]); }

/* Far-field terms (accepted nodes, Newtonian particles) are summed in single
 * precision when that is safe, in double otherwise.  A single-precision
 * entry stores its position relative to an origin o (the centre of its
 * group's or super-group's box) in units of the root cube side L, its mass
 * in units of the total mass M and its quadrupole in M L^2, so that every
 * value is of order one or less whatever the caller's units.  It is used
 * only if the distance d from its centre of mass to the box is at least
 * diam/RS_FLOAT_RATIO (diam = the box's diagonal), at least 1e-6 L and at
 * most 1e6 L (beyond, r^-3 would approach the float underflow): the
 * separation target - source, formed from two single-precision offsets of
 * size <= d + diam, is then exact to 1.5 RS_FLOAT_RATIO + 1 = 13 float
 * roundings (8e-7) relative to itself, and r^-5 of the quadrupole stays
 * below the float range limit.  Everything else (near nodes of sparse
 * groups, e.g. widely spaced sinks) goes to the double-precision lists. */
#define RS_FLOAT_RATIO 8.0

/* Scales and origin of the single-precision lists. */
typedef struct { double o[3], lsc, msc, dmin2, dmax2; } fscale;

/* The interaction list of one group.  The super-group's shared nodes are
 * kept apart (shared lists, with their own origin). */
typedef struct {
    soa nodes;     /* accepted nodes: x, y, z, mass, qxx, qxy, qxz, qyy, qyz, qzz */
    fsoa fnodes;   /* the same in single precision (fscale) */
    soa far;       /* particles beyond every softening length: x, y, z, m */
    fsoa ffar;     /* the same in single precision */
    soa near;      /* particles that may be softened: x, y, z, m, h, 1/h */
    long *nj; long njcap; /* Morton index of each near particle (self skip) */
    long *inside, *sel; /* scratch of eval_target (njcap each): softened
                           pair marks, their indices */
    double nhmin, nhmax;  /* smallest and largest h of the near particles */
    fscale sc;     /* of fnodes and ffar: the group box's centre */
} ilist;

typedef struct { soa nodes; fsoa fnodes; fscale sc; } shlist;

static void ilist_init(ilist *L)
{
    memset(L, 0, sizeof *L);
    L->nodes.nf = 10; L->fnodes.nf = 10; L->far.nf = 4; L->ffar.nf = 4; L->near.nf = 6;
}

static void ilist_free(ilist *L)
{
    soa_free(&L->nodes); fsoa_free(&L->fnodes); soa_free(&L->far); fsoa_free(&L->ffar);
    soa_free(&L->near); free(L->nj); free(L->sel); free(L->inside);
}

/* Origin and scales for a box [lo, hi]; returns its diagonal. */
static double set_fscale(const rs_tree *t, const double *lo, const double *hi, fscale *sc)
{
    const double mtot = t->nodes[0].mass;     /* the root's */
    double d2 = 0.0;
    for (int k = 0; k < 3; k++) {
        sc->o[k] = 0.5 * (lo[k] + hi[k]);
        d2 += (hi[k] - lo[k]) * (hi[k] - lo[k]);
    }
    sc->lsc = 1.0 / t->rsize;
    sc->msc = mtot > 0.0 ? 1.0 / mtot : 1.0;
    sc->dmin2 = 1e-12 * t->rsize * t->rsize;
    sc->dmax2 = 1e12 * t->rsize * t->rsize;
    return sqrt(d2);
}

/* Whether an entry at squared distance d2 from a box of diagonal diam may be
 * summed in single precision (see RS_FLOAT_RATIO). */
static inline int float_ok(double d2, double diam, const fscale *sc)
{
    return d2 >= sc->dmin2 && d2 <= sc->dmax2
           && d2 * (RS_FLOAT_RATIO * RS_FLOAT_RATIO) >= diam * diam;
}

static int push_node(soa *a, const rs_node *nd)
{
    if (soa_reserve(a, a->n + 1)) return RS_ENOMEM;
    long k = a->n++;
    a->f[0][k] = nd->com[0]; a->f[1][k] = nd->com[1]; a->f[2][k] = nd->com[2];
    a->f[3][k] = nd->mass;
    for (int c = 0; c < 6; c++) a->f[4 + c][k] = nd->q[c];
    return RS_OK;
}

static int push_fnode(fsoa *a, const rs_node *nd, const fscale *sc)
{
    if (fsoa_reserve(a, a->n + 1)) return RS_ENOMEM;
    long k = a->n++;
    double qs = sc->msc * sc->lsc * sc->lsc;
    for (int c = 0; c < 3; c++) a->f[c][k] = (float)((nd->com[c] - sc->o[c]) * sc->lsc);
    a->f[3][k] = (float)(nd->mass * sc->msc);
    for (int c = 0; c < 6; c++) a->f[4 + c][k] = (float)(nd->q[c] * qs);
    return RS_OK;
}

/* An accepted node at squared distance dc2 from a box of diagonal diam: to
 * the single-precision list if that is safe, else to the double one. */
static int push_accepted(soa *d, fsoa *f, const rs_node *nd, double dc2, double diam,
                         const fscale *sc)
{
    return float_ok(dc2, diam, sc) ? push_fnode(f, nd, sc) : push_node(d, nd);
}

/* Shared walk of a super-group with box [lo, hi], largest target softening
 * gh: accepted nodes go to *sh, nodes its groups must decide to *roots. */
static int walk_super(const rs_tree *t, const double *lo, const double *hi, double gh,
                      double inv_theta, shlist *sh, rs_idlist *roots)
{
    sh->nodes.n = sh->fnodes.n = 0; roots->n = 0;
    double diam = set_fscale(t, lo, hi, &sh->sc);
    long i = 0;
    while (i < t->nnodes) {
        const rs_node *nd = &t->nodes[i];
        double ro = nd->size * inv_theta + nd->delta;
        double hs = 2.0 * (gh > nd->hmax ? gh : nd->hmax);
        double bb = rs_box_box_d2(lo, hi, nd->bmin, nd->bmax);
        double dc2 = rs_box_point_d2(lo, hi, nd->com);
        if (bb > hs * hs && bb > 0.0 && dc2 > ro * ro) {
            if (push_accepted(&sh->nodes, &sh->fnodes, nd, dc2, diam, &sh->sc))
                return RS_ENOMEM;
            i = nd->next;
        } else if (!nd->leaf && sqrt(dc2) + diam <= ro) {
            i++;                                    /* opened by every group */
        } else {
            if (rs_idlist_push(roots, i)) return RS_ENOMEM;
            i = nd->next;
        }
    }
    return RS_OK;
}

/* Walk of one group with box [lo, hi], largest target softening gh, over the
 * subtrees roots[0..nr) (opening criterion in the file header). */
static int walk_group(const rs_tree *t, const double *lo, const double *hi, double gh,
                      double inv_theta, const long *roots, long nr, ilist *L)
{
    L->nodes.n = L->fnodes.n = L->far.n = L->ffar.n = L->near.n = 0;
    L->nhmin = HUGE_VAL; L->nhmax = -HUGE_VAL;
    const fscale *sc = &L->sc;
    double diam = set_fscale(t, lo, hi, &L->sc);
    for (long r = 0; r < nr; r++) {
        long i = roots[r], end = t->nodes[roots[r]].next;
        while (i < end) {
            const rs_node *nd = &t->nodes[i];
            /* the node after a skip is far ahead: fetch its first two cache
             * lines now (6 % faster at N = 1e6, 2 threads) */
            if (nd->next < t->nnodes) {
                RS_PREFETCH(&t->nodes[nd->next]);
                RS_PREFETCH((const char *)&t->nodes[nd->next] + 64);
            }
            double ro = nd->size * inv_theta + nd->delta;
            double hs = 2.0 * (gh > nd->hmax ? gh : nd->hmax);
            double bb = rs_box_box_d2(lo, hi, nd->bmin, nd->bmax);
            int clear = bb > hs * hs && bb > 0.0;  /* no kernel overlap, disjoint */
            double dc2 = clear ? rs_box_point_d2(lo, hi, nd->com) : 0.0;
            if (clear && dc2 > ro * ro) {
                if (push_accepted(&L->nodes, &L->fnodes, nd, dc2, diam, sc)) return RS_ENOMEM;
                i = nd->next;
            } else if (nd->leaf) {
                if (soa_reserve(&L->far, L->far.n + nd->count)
                    || fsoa_reserve(&L->ffar, L->ffar.n + nd->count)
                    || soa_reserve(&L->near, L->near.n + nd->count)) return RS_ENOMEM;
                if (L->near.cap > L->njcap) {
                    size_t nc = (size_t)L->near.cap;
                    long *p = (long *)realloc(L->nj, nc * sizeof(long));
                    if (p) L->nj = p;
                    long *c = (long *)realloc(L->inside, nc * sizeof(long));
                    if (c) L->inside = c;
                    long *q = (long *)realloc(L->sel, nc * sizeof(long));
                    if (q) L->sel = q;
                    if (!p || !c || !q) return RS_ENOMEM;
                    L->njcap = L->near.cap;
                }
                for (long j = nd->first; j < nd->first + nd->count; j++) {
                    const double *xj = t->x + 3 * j;
                    double hj = t->h[j], hp = 2.0 * (gh > hj ? gh : hj);
                    /* distance of the particle from the box: >= the boxes' */
                    double d2 = clear ? bb : rs_box_point_d2(lo, hi, xj);
                    if (clear || d2 > hp * hp) {
                        if (float_ok(d2, diam, sc)) {
                            fsoa *a = &L->ffar;
                            long k = a->n++;
                            for (int c = 0; c < 3; c++)
                                a->f[c][k] = (float)((xj[c] - sc->o[c]) * sc->lsc);
                            a->f[3][k] = (float)(t->m[j] * sc->msc);
                        } else {
                            soa *a = &L->far;
                            long k = a->n++;
                            a->f[0][k] = xj[0]; a->f[1][k] = xj[1]; a->f[2][k] = xj[2];
                            a->f[3][k] = t->m[j];
                        }
                        continue;
                    }
                    soa *a = &L->near;
                    long k = a->n++;
                    a->f[0][k] = xj[0]; a->f[1][k] = xj[1]; a->f[2][k] = xj[2];
                    a->f[3][k] = t->m[j];
                    a->f[4][k] = hj; a->f[5][k] = hj > 0.0 ? 1.0 / hj : 0.0;
                    L->nj[k] = j;
                    if (hj < L->nhmin) L->nhmin = hj;
                    if (hj > L->nhmax) L->nhmax = hj;
                }
                i = nd->next;
            } else {
                i++;
            }
        }
    }
    return RS_OK;
}

/* The far-field sums, written once for double and for float lists (T the
 * type, SQRT its square root), accumulating into p, ax, ay, az per unit G:
 * Newtonian monopole + quadrupole terms of the nodes in *A at (tx, ty, tz),
 *   phi = -M/r - (1/2) r.Q.r / r^5
 *   a   = -M r/r^3 + Q.r/r^5 - (5/2) (r.Q.r) r / r^7,   r = x - com,
 * and point-mass terms of the particles in *A. */
#define RS_NODE_SUM(T, SQRT, A, tx, ty, tz, p, ax, ay, az) do {                    \
    const T *cx = (A)->f[0], *cy = (A)->f[1], *cz = (A)->f[2], *cm = (A)->f[3];   \
    const T *q0 = (A)->f[4], *q1 = (A)->f[5], *q2 = (A)->f[6], *q3 = (A)->f[7],   \
            *q4 = (A)->f[8], *q5 = (A)->f[9];                                     \
    const long nn_ = (A)->n;                                                      \
    _Pragma("omp simd reduction(+:p, ax, ay, az)")                                \
    for (long k = 0; k < nn_; k++) {                                              \
        T dx = tx - cx[k], dy = ty - cy[k], dz = tz - cz[k];                      \
        T r2 = dx * dx + dy * dy + dz * dz;                                       \
        T rinv = (T)1 / SQRT(r2), rinv2 = rinv * rinv;                            \
        T mr = cm[k] * rinv;                                                      \
        T qx = q0[k] * dx + q1[k] * dy + q2[k] * dz;                              \
        T qy = q1[k] * dx + q3[k] * dy + q4[k] * dz;                              \
        T qz = q2[k] * dx + q4[k] * dy + q5[k] * dz;                              \
        T rqr = dx * qx + dy * qy + dz * qz;                                      \
        T rinv5 = rinv2 * rinv2 * rinv;                                           \
        T c = -(mr + (T)2.5 * rqr * rinv5) * rinv2;                               \
        p -= mr + (T)0.5 * rqr * rinv5;                                           \
        ax += c * dx + qx * rinv5;                                                \
        ay += c * dy + qy * rinv5;                                                \
        az += c * dz + qz * rinv5;                                                \
    }                                                                             \
} while (0)

#define RS_POINT_SUM(T, SQRT, A, tx, ty, tz, p, ax, ay, az) do {                   \
    const T *px = (A)->f[0], *py = (A)->f[1], *pz = (A)->f[2], *pm = (A)->f[3];   \
    const long np_ = (A)->n;                                                      \
    _Pragma("omp simd reduction(+:p, ax, ay, az)")                                \
    for (long k = 0; k < np_; k++) {                                              \
        T dx = tx - px[k], dy = ty - py[k], dz = tz - pz[k];                      \
        T r2 = dx * dx + dy * dy + dz * dz;                                       \
        T rinv = (T)1 / SQRT(r2);                                                 \
        T mr = pm[k] * rinv, mr3 = mr * rinv * rinv;                              \
        p -= mr;                                                                  \
        ax -= mr3 * dx; ay -= mr3 * dy; az -= mr3 * dz;                           \
    }                                                                             \
} while (0)

/* The double-precision nodes and particles at (tx, ty, tz), added to s[0]
 * (potential) and s[1..3] (acceleration). */
RS_INLINE void far_terms(const soa *nodes, const soa *pts, double tx, double ty, double tz,
                         double *s)
{
    double p = 0.0, ax = 0.0, ay = 0.0, az = 0.0;
    RS_NODE_SUM(double, sqrt, nodes, tx, ty, tz, p, ax, ay, az);
    if (pts) RS_POINT_SUM(double, sqrt, pts, tx, ty, tz, p, ax, ay, az);
    s[0] += p; s[1] += ax; s[2] += ay; s[3] += az;
}

/* The same for single-precision lists (scaled units, sc) at x, added to s
 * in the caller's units. */
RS_INLINE void ffar_terms(const fsoa *nodes, const fsoa *pts, const fscale *sc,
                          const double *x, double *s)
{
    const float tx = (float)((x[0] - sc->o[0]) * sc->lsc),
                ty = (float)((x[1] - sc->o[1]) * sc->lsc),
                tz = (float)((x[2] - sc->o[2]) * sc->lsc);
    float p = 0.0f, ax = 0.0f, ay = 0.0f, az = 0.0f;
    RS_NODE_SUM(float, sqrtf, nodes, tx, ty, tz, p, ax, ay, az);
    if (pts) RS_POINT_SUM(float, sqrtf, pts, tx, ty, tz, p, ax, ay, az);
    double ps = sc->lsc / sc->msc, as = sc->lsc * ps;
    s[0] += ps * (double)p; s[1] += as * (double)ax; s[2] += as * (double)ay;
    s[3] += as * (double)az;
}

/* Sum the interaction list (with the super-group's shared nodes) at one
 * target (x, softening hi, Morton index skip or -1).  Outputs potential and
 * acceleration per unit G. */
RS_CLONES
static void eval_target(const ilist *L, const shlist *sh, const double *x, double hi,
                        long skip, double *phi, double *acc)
{
    const double tx = x[0], ty = x[1], tz = x[2];
    double s[4] = {0.0, 0.0, 0.0, 0.0};
    ffar_terms(&sh->fnodes, NULL, &sh->sc, x, s);
    ffar_terms(&L->fnodes, &L->ffar, &L->sc, x, s);
    far_terms(&sh->nodes, NULL, tx, ty, tz, s);
    far_terms(&L->nodes, &L->far, tx, ty, tz, s);
    double p = s[0], ax = s[1], ay = s[2], az = s[3];
    {   /* particles that may be softened, in two passes.  The near list
         * holds every particle within 2 max h of the whole group's box, but
         * only about a tenth of them is within a kernel support of one
         * target (N = 1e5, SPH h, groups of 64: 57 of 504).  Pass 1, one
         * SIMD loop over the list: pairs with r >= 2 max(h_i, h_j) are
         * Newtonian (-m/r, -m r/r^3) and summed at once; the others are
         * marked, and a branch-free compaction lists their indices (copying
         * their data instead was slower: six stores per candidate).
         * Pass 2, a SIMD loop over those indices: the softened
         * pair law (thesis eqs. 2.30-2.31, mean of the two kernel laws as
         * rs_direct_gravity), without branches.  A pair is summed by one of
         * the two laws only, so there is no cancellation at small r.  The
         * own term (Morton index skip) is in neither. */
        const soa *a = &L->near;
        const double *px = a->f[0], *py = a->f[1], *pz = a->f[2], *pm = a->f[3],
                     *ph = a->f[4], *phinv = a->f[5];
        const long *nj = L->nj;
        long *inside = L->inside, *sel = L->sel;
        const long np = a->n;
        const double hiinv = hi > 0.0 ? 1.0 / hi : 0.0;
        double pn = 0.0, axn = 0.0, ayn = 0.0, azn = 0.0;
#pragma omp simd reduction(+:pn, axn, ayn, azn)
        for (long k = 0; k < np; k++) {
            double dx = tx - px[k], dy = ty - py[k], dz = tz - pz[k];
            double r2 = dx * dx + dy * dy + dz * dz;
            double hm = hi > ph[k] ? hi : ph[k];
            int other = nj[k] != skip;
            int in = r2 < 4.0 * hm * hm;           /* inside a kernel support */
            inside[k] = in && other;
            int use = !in && r2 > 0.0 && other;
            double rinv = 1.0 / sqrt(r2 > 0.0 ? r2 : 1.0);
            double m = use ? pm[k] : 0.0, mr = m * rinv, mr3 = mr * rinv * rinv;
            pn -= mr;
            axn -= mr3 * dx; ayn -= mr3 * dy; azn -= mr3 * dz;
        }
        p += pn; ax += axn; ay += ayn; az += azn;
        long ns = 0;
        for (long k = 0; k < np; k++) { sel[ns] = k; ns += inside[k]; }
        /* a marked pair has r < 2 max(h_i, h_j), so one of the two is > 0 */
        if (L->nhmin == hi && L->nhmax == hi) {
            /* every pair has the same softening length: one law */
#pragma omp simd reduction(+:p, ax, ay, az)
            for (long c = 0; c < ns; c++) {
                long k = sel[c];
                double dx = tx - px[k], dy = ty - py[k], dz = tz - pz[k];
                double r2 = dx * dx + dy * dy + dz * dz;
                double rinv = 1.0 / sqrt(r2 > 0.0 ? r2 : 1.0), pk, fr;
                rs_pair_law_vec(r2 * rinv, rinv, hi, hiinv, &pk, &fr);
                double m = pm[k];
                p += m * pk;
                ax -= m * fr * dx; ay -= m * fr * dy; az -= m * fr * dz;
            }
        } else {
            /* the two laws averaged: (hi, hj) if both are softened, else the
             * one softened law twice */
#pragma omp simd reduction(+:p, ax, ay, az)
            for (long c = 0; c < ns; c++) {
                long k = sel[c];
                double dx = tx - px[k], dy = ty - py[k], dz = tz - pz[k];
                double r2 = dx * dx + dy * dy + dz * dz;
                double hj = ph[k], hjinv = phinv[k];
                double hA = hi > 0.0 ? hi : hj, iA = hi > 0.0 ? hiinv : hjinv;
                double hB = hj > 0.0 ? hj : hi, iB = hj > 0.0 ? hjinv : hiinv;
                double rinv = 1.0 / sqrt(r2 > 0.0 ? r2 : 1.0), r = r2 * rinv;
                double pA, fA, pB, fB;
                rs_pair_law_vec(r, rinv, hA, iA, &pA, &fA);
                rs_pair_law_vec(r, rinv, hB, iB, &pB, &fB);
                double m = pm[k];
                p += m * 0.5 * (pA + pB);
                double mf = m * 0.5 * (fA + fB);
                ax -= mf * dx; ay -= mf * dy; az -= mf * dz;
            }
        }
    }
    *phi = p; acc[0] = ax; acc[1] = ay; acc[2] = az;
}

/* Bounding box and largest softening of the targets [s0, s1). */
static double target_box(const double *X, const double *H, long s0, long s1,
                         double *lo, double *hi)
{
    double hmax = 0.0;
    for (int k = 0; k < 3; k++) { lo[k] = HUGE_VAL; hi[k] = -HUGE_VAL; }
    for (long s = s0; s < s1; s++) {
        for (int k = 0; k < 3; k++) {
            double v = X[3 * s + k];
            if (v < lo[k]) lo[k] = v;
            if (v > hi[k]) hi[k] = v;
        }
        if (H[s] > hmax) hmax = H[s];
    }
    return hmax;
}

/* Start of each of the largest tree nodes holding <= size particles (or
 * leaves), in Morton order, into out[] (room for nnodes + 1); returns the
 * count and sets out[count] = n. */
static long node_groups(const rs_tree *t, long size, long *out)
{
    long ng = 0, i = 0;
    while (i < t->nnodes) {
        const rs_node *nd = &t->nodes[i];
        if (nd->leaf || nd->count <= size) { out[ng++] = nd->first; i = nd->next; }
        else i++;
    }
    out[ng] = t->n;
    return ng;
}

/* The checks of target i (serial order: the first failure decides). */
static int target_status(const rs_tree *t, const double *tpos, const double *th,
                         const long *self_index, long i)
{
    if (!isfinite(tpos[3 * i]) || !isfinite(tpos[3 * i + 1]) || !isfinite(tpos[3 * i + 2])
        || !isfinite(th[i])) return RS_ENONFINITE;
    if (th[i] < 0.0) return RS_EINVAL;
    if (self_index && (self_index[i] < -1 || self_index[i] >= t->n)) return RS_EINVAL;
    return RS_OK;
}

int rs_tree_gravity(const rs_tree *t, long nt, const double *tpos,
                    const double *th, const long *self_index, double theta,
                    int group_size, double G, double *phi, double *acc)
{
    if (!t || !(theta > 0.0) || !isfinite(G) || group_size > 4096) return RS_EINVAL;
    const int self = (tpos == NULL);
    if (self) nt = t->n;
    if (nt < 0) return RS_EINVAL;
    if (nt == 0) return RS_OK;
    if (!self) {
        if (!th) return RS_EINVAL;
        long bad;
        RS_SCAN_FIRST(nt, bad, target_status(t, tpos, th, self_index, i) != RS_OK);
        if (bad < nt) return target_status(t, tpos, th, self_index, bad);
    }
    const long gsize = group_size > 0 ? group_size : 64;
    /* Targets in group order: gx (positions), gh, gskip (Morton index of the
     * source to skip), gout (output slot); groups [gstart[g], gstart[g+1]),
     * super-groups of groups [sup[u], sup[u+1]).  Own particles: groups and
     * super-groups are tree nodes (node_groups).  Other targets:
     * Morton-sorted chunks of gsize, RS_SUPER_GROUPS chunks per super-group. */
    double *gx = NULL, *gh = NULL; long *gskip = NULL, *gout = NULL, *gstart = NULL, *sup = NULL;
    long ng = 0, nsup = 0;
    int status = RS_OK;
    if (self) {
        gstart = (long *)malloc((size_t)(t->nnodes + 1) * sizeof(long));
        long *sfirst = (long *)malloc((size_t)(t->nnodes + 1) * sizeof(long));
        sup = (long *)malloc((size_t)(t->nnodes + 1) * sizeof(long));
        if (!gstart || !sfirst || !sup) { free(gstart); free(sfirst); free(sup); return RS_ENOMEM; }
        ng = node_groups(t, gsize, gstart);
        nsup = node_groups(t, gsize * RS_SUPER_GROUPS, sfirst);
        /* groups are nested in super-groups (both are tree nodes, and a group
         * node has an ancestor-or-self among the super-group nodes) */
        for (long u = 0, g = 0; u <= nsup; u++) {
            while (g < ng && gstart[g] < sfirst[u]) g++;
            sup[u] = (u == nsup) ? ng : g;
        }
        free(sfirst);
    } else {
        long *ord = (long *)malloc((size_t)nt * sizeof(long));
        unsigned long long *keys = (unsigned long long *)malloc((size_t)nt * sizeof *keys);
        gx = (double *)malloc((size_t)nt * 3 * sizeof(double));
        gh = (double *)malloc((size_t)nt * sizeof(double));
        gskip = (long *)malloc((size_t)nt * sizeof(long));
        gout = (long *)malloc((size_t)nt * sizeof(long));
        ng = (nt + gsize - 1) / gsize;
        nsup = (ng + RS_SUPER_GROUPS - 1) / RS_SUPER_GROUPS;
        gstart = (long *)malloc((size_t)(ng + 1) * sizeof(long));
        sup = (long *)malloc((size_t)(nsup + 1) * sizeof(long));
        if (!ord || !keys || !gx || !gh || !gskip || !gout || !gstart || !sup) status = RS_ENOMEM;
        if (status == RS_OK) {
            for (long i = 0; i < nt; i++) {
                keys[i] = rs_tree_key(t, tpos[3 * i], tpos[3 * i + 1], tpos[3 * i + 2]);
                ord[i] = i;
            }
            status = rs_radix_sort(nt, keys, ord);
        }
        if (status == RS_OK) {
            for (long s = 0; s < nt; s++) {
                long i = ord[s];
                memcpy(gx + 3 * s, tpos + 3 * i, 3 * sizeof(double));
                gh[s] = th[i];
                gskip[s] = (self_index && self_index[i] >= 0) ? t->iperm[self_index[i]] : -1;
                gout[s] = i;
            }
            for (long g = 0; g <= ng; g++) gstart[g] = (g * gsize < nt) ? g * gsize : nt;
            for (long u = 0; u <= nsup; u++)
                sup[u] = (u * RS_SUPER_GROUPS < ng) ? u * RS_SUPER_GROUPS : ng;
        }
        free(ord); free(keys);
        if (status != RS_OK) {
            free(gx); free(gh); free(gskip); free(gout); free(gstart); free(sup);
            return status;
        }
    }
    const double inv_theta = 1.0 / theta;
    const double *X = self ? t->x : gx;
    const double *H = self ? t->h : gh;

#pragma omp parallel
    {
        ilist L;
        ilist_init(&L);
        shlist shared = {.nodes.nf = 10, .fnodes.nf = 10};
        rs_idlist roots = {NULL, 0, 0};
        int st = RS_OK;
#pragma omp for schedule(dynamic, 1)
        for (long u = 0; u < nsup; u++) {
            if (st != RS_OK) continue;
            double lo[3], hi[3];
            double hmax = target_box(X, H, gstart[sup[u]], gstart[sup[u + 1]], lo, hi);
            st = walk_super(t, lo, hi, hmax, inv_theta, &shared, &roots);
            for (long g = sup[u]; g < sup[u + 1] && st == RS_OK; g++) {
                long s0 = gstart[g], s1 = gstart[g + 1];
                hmax = target_box(X, H, s0, s1, lo, hi);
                st = walk_group(t, lo, hi, hmax, inv_theta, roots.j, roots.n, &L);
                if (st != RS_OK) break;
                for (long s = s0; s < s1; s++) {
                    double p, a[3];
                    eval_target(&L, &shared, X + 3 * s, H[s], self ? s : gskip[s], &p, a);
                    long o = self ? t->perm[s] : gout[s];
                    if (phi) phi[o] = G * p;
                    if (acc) { acc[3 * o] = G * a[0]; acc[3 * o + 1] = G * a[1]; acc[3 * o + 2] = G * a[2]; }
                }
            }
        }
        ilist_free(&L);
        soa_free(&shared.nodes); fsoa_free(&shared.fnodes);
        free(roots.j);
        if (st != RS_OK) {
#pragma omp atomic write
            status = st;
        }
    }
    free(gx); free(gh); free(gskip); free(gout); free(gstart); free(sup);
    return status;
}

int rs_tree_gather_box(const rs_tree *t, const double *lo, const double *hi,
                       double radius, rs_idlist *l)
{
    const double r2 = radius * radius;
    long i = 0;
    while (i < t->nnodes) {
        const rs_node *nd = &t->nodes[i];
        if (rs_box_box_d2(lo, hi, nd->bmin, nd->bmax) >= r2) { i = nd->next; continue; }
        if (!nd->leaf) { i++; continue; }
        for (long j = nd->first; j < nd->first + nd->count; j++)
            if (rs_box_point_d2(lo, hi, t->x + 3 * j) < r2)
                if (rs_idlist_push(l, j)) return RS_ENOMEM;
        i = nd->next;
    }
    return RS_OK;
}

static int cmp_long(const void *a, const void *b)
{
    long x = *(const long *)a, y = *(const long *)b;
    return (x > y) - (x < y);
}

int rs_tree_neighbours(const rs_tree *t, long nt, const double *tpos,
                       const double *radius, long *offsets, long cap, long *idx)
{
    if (!t || nt < 0 || !offsets || (nt > 0 && (!tpos || !radius))) return RS_EINVAL;
    for (long i = 0; i < nt; i++) {
        if (!isfinite(radius[i]) || !isfinite(tpos[3 * i]) || !isfinite(tpos[3 * i + 1])
            || !isfinite(tpos[3 * i + 2])) return RS_ENONFINITE;
        if (radius[i] < 0.0) return RS_EINVAL;
    }
    int status = RS_OK;
    const int fill = (idx != NULL);
    if (fill && offsets[nt] > cap) return RS_EINVAL;
    if (!fill) offsets[0] = 0;
#pragma omp parallel
    {
        rs_idlist l = {NULL, 0, 0};
        int st = RS_OK;
#pragma omp for schedule(dynamic, 64)
        for (long i = 0; i < nt; i++) {
            if (st != RS_OK) continue;
            l.n = 0;
            const double *p = tpos + 3 * i;
            st = rs_tree_gather_box(t, p, p, radius[i], &l);
            if (st != RS_OK) continue;
            if (!fill) { offsets[i + 1] = l.n; continue; }
            long o = offsets[i];
            for (long k = 0; k < l.n && k < offsets[i + 1] - o; k++) idx[o + k] = t->perm[l.j[k]];
            qsort(idx + o, (size_t)(offsets[i + 1] - o), sizeof(long), cmp_long);
        }
        free(l.j);
        if (st != RS_OK) {
#pragma omp atomic write
            status = st;
        }
    }
    if (status != RS_OK) return status;
    if (!fill) for (long i = 0; i < nt; i++) offsets[i + 1] += offsets[i];
    return RS_OK;
}
