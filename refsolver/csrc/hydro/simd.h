/* SIMD set-up shared by the SPH loops (density.c, forces.c); include it
 * first, before any header with inline functions.
 *
 * Without -ftrapping-math, as tree/walk.c: under it (GCC's default) GCC 12
 * does not vectorise a select on a floating-point comparison (the r < 2h cut,
 * the branches of the kernel) for AVX2, only with AVX-512 masks, so the
 * kernel sums of density.c and the pair-term loop of forces.c ran scalar on
 * CPUs without AVX-512 (measured in docs/benchmarks.md).  Nothing in the
 * library reads or traps floating-point exception flags (no
 * fetestexcept/feenableexcept; bad inputs are caught by isfinite checks);
 * the results change only in the last bits (summation order of the vector
 * lanes).
 *
 * RS_CLONES: the hot loops compiled for AVX2/FMA (x86-64-v3) and baseline,
 * chosen at load time; the baseline (SSE2) has no masked loads, so loops with
 * a cut vectorise only in the AVX2 clone.  (tree/walk.c has its own, which
 * adds an x86-64-v4 clone.) */
#ifndef RS_HYDRO_SIMD_H
#define RS_HYDRO_SIMD_H

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("no-trapping-math")
#endif

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && __GNUC__ >= 12 \
    && !defined(RS_NO_CLONES)
#define RS_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define RS_CLONES
#endif

#endif
