/* Input checks over n items, threaded: the first failing index is found by
 * an OpenMP min-reduction, and its status is what the serial loop (which
 * returns at its first failure) would return.  The checks were serial
 * loops over all N particles at every call: a per-step serial section
 * (issue 19).  Private header (not read by cffi). */
#ifndef RS_SCAN_H
#define RS_SCAN_H

/* first = the smallest i in [0, n) with FAIL (an expression of i) true, else n. */
#define RS_SCAN_FIRST(n, first, FAIL) do {                                      \
        const long rs_n_ = (n);                                                 \
        long rs_f_ = rs_n_;                                                     \
        _Pragma("omp parallel for schedule(static) reduction(min:rs_f_)")       \
        for (long i = 0; i < rs_n_; i++)                                        \
            if ((FAIL) && i < rs_f_) rs_f_ = i;                                 \
        (first) = rs_f_;                                                        \
    } while (0)

#endif
