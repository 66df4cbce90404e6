/* Private layout of the octree (rs_tree.h) shared by the tree and hydro code.
 *
 * Nodes are stored in depth-first preorder: a non-leaf node's first child is
 * the next node in the array, and `next` is the index of the node that
 * follows its whole subtree, so walks are stackless (open: i+1, skip: next).
 * Particles are copied in Morton (Z-order) order; each node covers the
 * contiguous range [first, first+count) of that order. */
#ifndef RS_TREE_INTERNAL_H
#define RS_TREE_INTERNAL_H

#include <math.h>
#include <stdlib.h>
#include "rs_core.h"
#include "rs_tree.h"
#include "../kernels/cubic.h"

typedef struct {
    /* read at every visit of a walk: first, so that it spans two cache lines
     * (measured 3 % faster at N = 1e6 than the moments first) */
    double bmin[3], bmax[3]; /* bounding box of the node's particles */
    double com[3];      /* centre of mass [length] */
    double size;        /* side l of the node's cube [length] */
    double delta;       /* |com - cube centre| [length] */
    double hmax;        /* largest softening length inside */
    long next;          /* preorder index after this subtree */
    int leaf;
    int pad_;
    /* read when the node is accepted or opened */
    double mass;        /* total mass */
    double q[6];        /* traceless quadrupole about com, sum m (3 x_a x_b - r^2 d_ab):
                           xx, xy, xz, yy, yz, zz [mass length^2] */
    long first, count;  /* particle range (Morton order) */
    double pad2_;       /* to 192 bytes, three cache lines */
} rs_node;

struct rs_tree {
    long n;
    long nnodes, cap;
    rs_node *nodes;
    double *x;          /* positions [3n], Morton order */
    double *m, *h;      /* masses, softening lengths, Morton order */
    long *perm;         /* Morton index -> original index */
    long *iperm;        /* original index -> Morton index */
    double rmin[3];     /* root cube origin */
    double rsize;       /* root cube side */
    int leaf_size;
};

/* Morton key (21 bits per axis) of a point in the root cube, clamped. */
unsigned long long rs_tree_key(const rs_tree *t, double x, double y, double z);

/* Sort keys[n] ascending, permuting idx[n] alongside (LSD radix sort).
 * Returns RS_OK or RS_ENOMEM. */
int rs_radix_sort(long n, unsigned long long *keys, long *idx);

/* Squared distance from point p to the box [lo, hi] (0 inside). */
static inline double rs_box_point_d2(const double *lo, const double *hi, const double *p)
{
    double d2 = 0.0;
    for (int k = 0; k < 3; k++) {
        double d = 0.0;
        if (p[k] < lo[k]) d = lo[k] - p[k];
        else if (p[k] > hi[k]) d = p[k] - hi[k];
        d2 += d * d;
    }
    return d2;
}

/* Squared separation of boxes [alo, ahi] and [blo, bhi] (0 if they overlap). */
static inline double rs_box_box_d2(const double *alo, const double *ahi,
                                   const double *blo, const double *bhi)
{
    double d2 = 0.0;
    for (int k = 0; k < 3; k++) {
        double d = 0.0;
        if (blo[k] > ahi[k]) d = blo[k] - ahi[k];
        else if (alo[k] > bhi[k]) d = alo[k] - bhi[k];
        d2 += d * d;
    }
    return d2;
}

/* Softened pair law of one softening length h (thesis eqs. 2.30-2.31 via the
 * kernels of cubic.h): potential per unit mass *pk [1/length] and force
 * factor *fr [1/length^3], a = -m fr dx; h = 0 or r >= 2h: Newtonian.
 * Written without branches, for vector loops: takes r, 1/r (any finite value
 * at r = 0), h and 1/h (both 0 for a point mass).  The force factor is
 * f(q)/q of rs_soft_force_q, finite at q = 0; the outer branch uses
 * 1/q = h/r, so that no division beyond 1/r is needed. */
static inline void rs_pair_law_vec(double r, double rinv, double h, double hinv,
                                   double *pk, double *fr)
{
    double q = r * hinv, q2 = q * q, u = h * rinv;   /* u = 1/q */
    double pin = q2 * (2.0 / 3.0 - q2 * (0.3 - 0.1 * q)) - 1.4;
    double fin = 4.0 / 3.0 - q2 * (1.2 - 0.5 * q);
    double pout = q2 * (4.0 / 3.0 - q + q2 * (0.3 - q * (1.0 / 30.0))) - 1.6
                  + u * (1.0 / 15.0);
    double fout = 8.0 / 3.0 - 3.0 * q + q2 * (1.2 - q * (1.0 / 6.0))
                  - u * u * u * (1.0 / 15.0);
    int soft = h > 0.0 && q < 2.0, in = q < 1.0;
    *pk = soft ? (in ? pin : pout) * hinv : -rinv;
    *fr = soft ? (in ? fin : fout) * hinv * hinv * hinv : rinv * rinv * rinv;
}

/* Growable list of particle indices (Morton order), thread-private. */
typedef struct { long *j; long n, cap; } rs_idlist;

static inline int rs_idlist_push(rs_idlist *l, long j)
{
    if (l->n == l->cap) {
        long nc = l->cap ? 2 * l->cap : 256;
        long *p = (long *)realloc(l->j, (size_t)nc * sizeof(long));
        if (!p) return RS_ENOMEM;
        l->j = p; l->cap = nc;
    }
    l->j[l->n++] = j;
    return RS_OK;
}

/* Append to *l every particle (Morton index) whose distance to the box
 * [lo, hi] is < radius.  Returns RS_OK or RS_ENOMEM. */
int rs_tree_gather_box(const rs_tree *t, const double *lo, const double *hi,
                       double radius, rs_idlist *l);

/* Target subset of the tree's particles: *mark (allocated here, n bytes,
 * Morton order, free with free()) flags the Morton index of each original
 * index targets[k], k < nt.  RS_EINVAL if nt < 0, an index is out of range
 * or repeated (two threads would write the same outputs); RS_ENOMEM. */
int rs_tree_mark_targets(const rs_tree *t, long nt, const long *targets,
                         unsigned char **mark);

#endif
