/* Octree construction (rs_tree.h): Morton sort, preorder node layout,
 * monopole + quadrupole moments about each node's centre of mass. */
#include <string.h>
#include "tree_internal.h"
#include "../core/scan.h"

#define RS_KEY_BITS 21

static unsigned long long spread3(unsigned long long v)
{   /* insert two zero bits between each of the low 21 bits */
    v &= 0x1fffffULL;
    v = (v | v << 32) & 0x1f00000000ffffULL;
    v = (v | v << 16) & 0x1f0000ff0000ffULL;
    v = (v | v << 8) & 0x100f00f00f00f00fULL;
    v = (v | v << 4) & 0x10c30c30c30c30c3ULL;
    v = (v | v << 2) & 0x1249249249249249ULL;
    return v;
}

unsigned long long rs_tree_key(const rs_tree *t, double x, double y, double z)
{
    const double scale = (double)(1L << RS_KEY_BITS) / t->rsize;
    const long top = (1L << RS_KEY_BITS) - 1;
    double c[3] = {x, y, z};
    unsigned long long k = 0;
    for (int a = 0; a < 3; a++) {
        double f = (c[a] - t->rmin[a]) * scale;
        long i = (f <= 0.0) ? 0 : (f >= (double)top ? top : (long)f);
        k |= spread3((unsigned long long)i) << (2 - a); /* x highest bit of each triple */
    }
    return k;
}

/* Stable LSD radix sort, 8 bits per pass; each pass counts and scatters
 * contiguous chunks of the keys in parallel (chunk c's items of one digit go
 * after those of chunks < c), so the result equals the serial sort's. */
int rs_radix_sort(long n, unsigned long long *keys, long *idx)
{
    long nch = n >= 65536 ? 32 : 1;          /* chunks (not threads: fixed) */
    unsigned long long *k2 = (unsigned long long *)malloc((size_t)(n > 0 ? n : 1) * sizeof *k2);
    long *i2 = (long *)malloc((size_t)(n > 0 ? n : 1) * sizeof *i2);
    long (*cnt)[256] = malloc((size_t)nch * sizeof *cnt);
    if (!k2 || !i2 || !cnt) { free(k2); free(i2); free(cnt); return RS_ENOMEM; }
    unsigned long long *ka = keys, *kb = k2;
    long *ia = idx, *ib = i2;
    for (int pass = 0; pass < 8; pass++) {   /* 63-bit keys: 8 passes of 8 bits */
        const int sh = 8 * pass;
#pragma omp parallel for schedule(static) if (nch > 1)
        for (long c = 0; c < nch; c++) {
            memset(cnt[c], 0, sizeof cnt[c]);
            for (long i = c * n / nch; i < (c + 1) * n / nch; i++) cnt[c][(ka[i] >> sh) & 0xff]++;
        }
        long d0 = n > 0 ? (long)((ka[0] >> sh) & 0xff) : 0, tot = 0;
        for (long c = 0; c < nch; c++) tot += cnt[c][d0];
        if (tot == n) continue;              /* all keys share this digit: skip */
        long run = 0;
        for (int d = 0; d < 256; d++)
            for (long c = 0; c < nch; c++) { long k = cnt[c][d]; cnt[c][d] = run; run += k; }
#pragma omp parallel for schedule(static) if (nch > 1)
        for (long c = 0; c < nch; c++) {
            long *off = cnt[c];
            for (long i = c * n / nch; i < (c + 1) * n / nch; i++) {
                long d = off[(ka[i] >> sh) & 0xff]++;
                kb[d] = ka[i]; ib[d] = ia[i];
            }
        }
        unsigned long long *tk = ka; ka = kb; kb = tk;
        long *ti = ia; ia = ib; ib = ti;
    }
    if (ka != keys) { memcpy(keys, ka, (size_t)n * sizeof *keys); memcpy(idx, ia, (size_t)n * sizeof *idx); }
    free(k2); free(i2); free(cnt);
    return RS_OK;
}

static long new_node(rs_tree *t)
{
    if (t->nnodes == t->cap) {
        long nc = t->cap ? 2 * t->cap : 1024;
        rs_node *p = (rs_node *)realloc(t->nodes, (size_t)nc * sizeof *p);
        if (!p) return -1;
        t->nodes = p; t->cap = nc;
    }
    return t->nnodes++;
}

/* Moments of a leaf from its particles. */
static void leaf_moments(rs_tree *t, rs_node *nd)
{
    double M = 0.0, cx = 0.0, cy = 0.0, cz = 0.0, hm = 0.0;
    double lo[3] = {HUGE_VAL, HUGE_VAL, HUGE_VAL}, hi[3] = {-HUGE_VAL, -HUGE_VAL, -HUGE_VAL};
    for (long j = nd->first; j < nd->first + nd->count; j++) {
        const double *x = t->x + 3 * j;
        double m = t->m[j];
        M += m; cx += m * x[0]; cy += m * x[1]; cz += m * x[2];
        for (int k = 0; k < 3; k++) { if (x[k] < lo[k]) lo[k] = x[k]; if (x[k] > hi[k]) hi[k] = x[k]; }
        if (t->h[j] > hm) hm = t->h[j];
    }
    if (M > 0.0) { cx /= M; cy /= M; cz /= M; }
    else { cx = 0.5 * (lo[0] + hi[0]); cy = 0.5 * (lo[1] + hi[1]); cz = 0.5 * (lo[2] + hi[2]); }
    double q[6] = {0, 0, 0, 0, 0, 0};
    for (long j = nd->first; j < nd->first + nd->count; j++) {
        const double *x = t->x + 3 * j;
        double m = t->m[j], dx = x[0] - cx, dy = x[1] - cy, dz = x[2] - cz;
        double r2 = dx * dx + dy * dy + dz * dz;
        q[0] += m * (3 * dx * dx - r2); q[1] += m * 3 * dx * dy; q[2] += m * 3 * dx * dz;
        q[3] += m * (3 * dy * dy - r2); q[4] += m * 3 * dy * dz; q[5] += m * (3 * dz * dz - r2);
    }
    nd->mass = M; nd->com[0] = cx; nd->com[1] = cy; nd->com[2] = cz;
    memcpy(nd->q, q, sizeof q);
    memcpy(nd->bmin, lo, sizeof lo); memcpy(nd->bmax, hi, sizeof hi);
    nd->hmax = hm;
}

/* Recursive build of the node covering [first, first+count) whose cube has
 * origin o and side size, at depth level.  Returns the node index or -1. */
static long build_node(rs_tree *t, const unsigned long long *keys, long first,
                       long count, int level, const double *o, double size)
{
    long id = new_node(t);
    if (id < 0) return -1;
    rs_node *nd = &t->nodes[id];
    nd->first = first; nd->count = count; nd->size = size;
    if (count <= t->leaf_size || level >= RS_KEY_BITS) {
        nd->leaf = 1;
        leaf_moments(t, nd);
    } else {
        t->nodes[id].leaf = 0;
        int sh = 3 * (RS_KEY_BITS - 1 - level);
        double M = 0.0, c[3] = {0, 0, 0}, hm = 0.0;
        double lo[3] = {HUGE_VAL, HUGE_VAL, HUGE_VAL}, hi[3] = {-HUGE_VAL, -HUGE_VAL, -HUGE_VAL};
        long kids[8]; int nk = 0;
        long s = first, end = first + count;
        while (s < end) {
            int oct = (int)((keys[s] >> sh) & 7);
            long e = s + 1;
            while (e < end && (int)((keys[e] >> sh) & 7) == oct) e++;
            double half = 0.5 * size, co[3];
            co[0] = o[0] + ((oct >> 2) & 1) * half;
            co[1] = o[1] + ((oct >> 1) & 1) * half;
            co[2] = o[2] + (oct & 1) * half;
            long k = build_node(t, keys, s, e - s, level + 1, co, half);
            if (k < 0) return -1;
            kids[nk++] = k;
            s = e;
        }
        for (int a = 0; a < nk; a++) {        /* monopole, boxes, h_max */
            const rs_node *ch = &t->nodes[kids[a]];
            M += ch->mass;
            for (int k = 0; k < 3; k++) {
                c[k] += ch->mass * ch->com[k];
                if (ch->bmin[k] < lo[k]) lo[k] = ch->bmin[k];
                if (ch->bmax[k] > hi[k]) hi[k] = ch->bmax[k];
            }
            if (ch->hmax > hm) hm = ch->hmax;
        }
        if (M > 0.0) for (int k = 0; k < 3; k++) c[k] /= M;
        else for (int k = 0; k < 3; k++) c[k] = 0.5 * (lo[k] + hi[k]);
        double q[6] = {0, 0, 0, 0, 0, 0};
        for (int a = 0; a < nk; a++) {        /* parallel-axis shift of quadrupoles */
            const rs_node *ch = &t->nodes[kids[a]];
            double m = ch->mass, dx = ch->com[0] - c[0], dy = ch->com[1] - c[1], dz = ch->com[2] - c[2];
            double r2 = dx * dx + dy * dy + dz * dz;
            q[0] += ch->q[0] + m * (3 * dx * dx - r2); q[1] += ch->q[1] + m * 3 * dx * dy;
            q[2] += ch->q[2] + m * 3 * dx * dz;        q[3] += ch->q[3] + m * (3 * dy * dy - r2);
            q[4] += ch->q[4] + m * 3 * dy * dz;        q[5] += ch->q[5] + m * (3 * dz * dz - r2);
        }
        nd = &t->nodes[id];                   /* nodes may have moved (realloc) */
        nd->mass = M; memcpy(nd->com, c, sizeof c); memcpy(nd->q, q, sizeof q);
        memcpy(nd->bmin, lo, sizeof lo); memcpy(nd->bmax, hi, sizeof hi);
        nd->hmax = hm;
    }
    nd = &t->nodes[id];
    double d2 = 0.0;
    for (int k = 0; k < 3; k++) { double d = nd->com[k] - (o[k] + 0.5 * size); d2 += d * d; }
    nd->delta = sqrt(d2);
    nd->next = t->nnodes;
    return id;
}

void rs_tree_free(rs_tree *t)
{
    if (!t) return;
    free(t->nodes); free(t->x); free(t->m); free(t->h); free(t->perm); free(t->iperm);
    free(t);
}

long rs_tree_size(const rs_tree *t) { return t ? t->n : 0; }
long rs_tree_nnodes(const rs_tree *t) { return t ? t->nnodes : 0; }

/* The checks of point i (serial order: the first failure decides). */
static int point_status(const double *pos, const double *mass, const double *h, long i)
{
    for (int k = 0; k < 3; k++)
        if (!isfinite(pos[3 * i + k])) return RS_ENONFINITE;
    if (!isfinite(mass[i]) || (h && !isfinite(h[i]))) return RS_ENONFINITE;
    if (h && h[i] < 0.0) return RS_EINVAL;
    return RS_OK;
}

int rs_tree_build(long n, const double *pos, const double *mass,
                  const double *h, int leaf_size, rs_tree **out)
{
    if (!out) return RS_EINVAL;
    *out = NULL;
    if (n < 1 || !pos || !mass) return RS_EINVAL;
    if (leaf_size <= 0) leaf_size = 8;
    if (leaf_size > 64) return RS_EINVAL;
    long bad;
    RS_SCAN_FIRST(n, bad, point_status(pos, mass, h, i) != RS_OK);
    if (bad < n) return point_status(pos, mass, h, bad);
    double lo0 = HUGE_VAL, lo1 = HUGE_VAL, lo2 = HUGE_VAL;
    double hi0 = -HUGE_VAL, hi1 = -HUGE_VAL, hi2 = -HUGE_VAL;
#pragma omp parallel for schedule(static) reduction(min:lo0, lo1, lo2) reduction(max:hi0, hi1, hi2)
    for (long i = 0; i < n; i++) {   /* min/max: exact, so any order gives the same box */
        const double *x = pos + 3 * i;
        if (x[0] < lo0) lo0 = x[0];
        if (x[0] > hi0) hi0 = x[0];
        if (x[1] < lo1) lo1 = x[1];
        if (x[1] > hi1) hi1 = x[1];
        if (x[2] < lo2) lo2 = x[2];
        if (x[2] > hi2) hi2 = x[2];
    }
    double lo[3] = {lo0, lo1, lo2}, hi[3] = {hi0, hi1, hi2};
    rs_tree *t = (rs_tree *)calloc(1, sizeof *t);
    if (!t) return RS_ENOMEM;
    t->n = n; t->leaf_size = leaf_size;
    double size = 0.0;
    for (int k = 0; k < 3; k++) if (hi[k] - lo[k] > size) size = hi[k] - lo[k];
    if (size <= 0.0) size = 1.0;
    size *= 1.0 + 1e-9;
    for (int k = 0; k < 3; k++) t->rmin[k] = 0.5 * (lo[k] + hi[k]) - 0.5 * size;
    t->rsize = size;
    t->x = (double *)malloc((size_t)n * 3 * sizeof(double));
    t->m = (double *)malloc((size_t)n * sizeof(double));
    t->h = (double *)malloc((size_t)n * sizeof(double));
    t->perm = (long *)malloc((size_t)n * sizeof(long));
    t->iperm = (long *)malloc((size_t)n * sizeof(long));
    unsigned long long *keys = (unsigned long long *)malloc((size_t)n * sizeof *keys);
    if (!t->x || !t->m || !t->h || !t->perm || !t->iperm || !keys) {
        free(keys); rs_tree_free(t); return RS_ENOMEM;
    }
#pragma omp parallel for schedule(static)
    for (long i = 0; i < n; i++) {
        keys[i] = rs_tree_key(t, pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]);
        t->perm[i] = i;
    }
    if (rs_radix_sort(n, keys, t->perm) != RS_OK) { free(keys); rs_tree_free(t); return RS_ENOMEM; }
#pragma omp parallel for schedule(static)
    for (long s = 0; s < n; s++) {
        long i = t->perm[s];
        t->iperm[i] = s;
        t->x[3 * s] = pos[3 * i]; t->x[3 * s + 1] = pos[3 * i + 1]; t->x[3 * s + 2] = pos[3 * i + 2];
        t->m[s] = mass[i];
        t->h[s] = h ? h[i] : 0.0;
    }
    long root = build_node(t, keys, 0, n, 0, t->rmin, t->rsize);
    free(keys);
    if (root < 0) { rs_tree_free(t); return RS_ENOMEM; }
    *out = t;
    return RS_OK;
}

int rs_tree_set_h(rs_tree *t, const double *h)
{
    if (!t || !h) return RS_EINVAL;
    long bad;
    RS_SCAN_FIRST(t->n, bad, !(isfinite(h[i]) && h[i] >= 0.0));
    if (bad < t->n) return isfinite(h[bad]) ? RS_EINVAL : RS_ENONFINITE;
#pragma omp parallel for schedule(static)
    for (long s = 0; s < t->n; s++) t->h[s] = h[t->perm[s]];
    for (long id = t->nnodes - 1; id >= 0; id--) {  /* children after parents */
        rs_node *nd = &t->nodes[id];
        double hm = 0.0;
        if (nd->leaf) {
            for (long j = nd->first; j < nd->first + nd->count; j++) if (t->h[j] > hm) hm = t->h[j];
        } else {
            for (long c = id + 1; c < nd->next; c = t->nodes[c].next)
                if (t->nodes[c].hmax > hm) hm = t->nodes[c].hmax;
        }
        nd->hmax = hm;
    }
    return RS_OK;
}
