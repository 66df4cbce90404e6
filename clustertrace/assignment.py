"""Assigning particles to sinks under mass budgets: a capacitated assignment.

The accretion reconstruction knows, for each sink, how many particles it
gained between two snapshots (its budget, from its mass growth) and, for
each accreted particle, the sinks that could have taken it with a cost.
`capacitated_assignment` assigns as many particles as the budgets allow at
the least total cost: a min-cost flow from particles to sinks, with memory
proportional to the candidate pairs plus sinks^2.  `slot_assignment_dense`
solves the same problem with scipy's `linear_sum_assignment` on a dense
(particles x budget slots) matrix: exact, but its memory grows with the
square and its time with the cube of an interval's accretion; it is kept
as the reference the tests compare against (issue 16, "sparse cadence").

Our own code rather than a library's: scipy's assignment solvers
(`linear_sum_assignment`, ``scipy.sparse.csgraph.min_weight_full_bipartite_matching``)
need one column per unit of budget, the dense blow-up measured in
docs/benchmarks.md ("sparse cadence": 1021 MiB and 62 s CPU against 8 MiB and
6.5 s for this code on the shared Phantom run at 0.24 Myr); networkx's
``min_cost_flow`` takes integer costs (ours are floats) and was not measured.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["capacitated_assignment", "slot_assignment_dense"]


def capacitated_assignment(ei, ej, cost, cap, n, *, tol=1e-12):
    """Minimum-cost assignment of particles to sinks of limited capacity.

    Particle ``ei[e]`` may go to sink ``ej[e]`` at ``cost[e]`` (the candidate
    pairs only, sorted by particle then sink); sink ``j`` takes at most
    ``cap[j]`` particles, a particle at most one sink.  The answer has the
    largest number of particles assigned and, among those, the least total
    cost: the optimum of `slot_assignment_dense` (one column per slot, a
    large cost off the candidate pairs, `scipy.optimize.linear_sum_assignment`)
    without its particles x slots matrix.

    Successive shortest paths (min-cost flow) on the residual graph contracted
    to the sinks: a path enters sink j with its cheapest unassigned candidate
    (``entry``) and may move a particle assigned to k on to j at ``c_ij - c_ik``
    (``W[k, j]``, the cheapest such move, kept in heaps); Bellman-Ford over
    the sinks finds the cheapest path to a sink with room, which is applied;
    until no unassigned particle can be placed.  Memory O(pairs + sinks^2),
    time O(assigned x (sinks^2 x path length)).  ``tol``: improvements
    smaller than it are ignored (round-off; costs are of order 1).

    Returns
    -------
    (n,) ndarray of int64
        Sink of each particle, -1 when unassigned.
    """
    import heapq

    assign = np.full(n, -1, np.int64)
    cap = np.asarray(cap, np.int64)
    M = len(cap)
    keep = cap[ej] > 0 if len(ej) else np.zeros(0, bool)
    ei, ej, cost = ei[keep], ej[keep], np.asarray(cost, float)[keep]
    if not len(ei):
        return assign
    pstart = np.searchsorted(ei, np.arange(n + 1))            # a particle's pairs
    o = np.lexsort((ei, cost, ej))                            # per sink, cheapest first
    s_part, s_cost = ei[o], cost[o]
    sstart = np.searchsorted(ej[o], np.arange(M + 1))
    ptr = sstart[:-1].copy()
    entry = np.full(M, np.inf)
    entry_p = np.full(M, -1, np.int64)

    def advance(j):
        p = ptr[j]
        while p < sstart[j + 1] and assign[s_part[p]] >= 0:
            p += 1
        ptr[j] = p
        if p < sstart[j + 1]:
            entry[j], entry_p[j] = s_cost[p], s_part[p]
        else:
            entry[j], entry_p[j] = np.inf, -1

    for j in range(M):
        advance(j)
    W = np.full((M, M), np.inf)
    heaps = [dict() for _ in range(M)]          # heaps[k][j]: (c_ij - c_ik, i), i in k
    load = np.zeros(M, np.int64)

    def place(i, k):
        assign[i] = k
        a, b = pstart[i], pstart[i + 1]
        ck = cost[a:b][ej[a:b] == k][0]
        for j, c in zip(ej[a:b].tolist(), cost[a:b].tolist()):
            if j != k:
                heapq.heappush(heaps[k].setdefault(j, []), (c - ck, int(i)))

    def refresh(k):
        for j, h in heaps[k].items():
            while h and assign[h[0][1]] != k:
                heapq.heappop(h)
            W[k, j] = h[0][0] if h else np.inf

    ar = np.arange(M)
    while True:
        D = entry.copy()
        pred = np.full(M, -1, np.int64)
        for _ in range(M):
            via = D[:, None] + W
            k = np.argmin(via, axis=0)
            best = via[k, ar]
            better = best < D - tol
            if not better.any():
                break
            D[better] = best[better]
            pred[better] = k[better]
        Dfree = np.where(load < cap, D, np.inf)
        t = int(np.argmin(Dfree))
        if not np.isfinite(Dfree[t]):
            break
        moves, j, seen = [], t, {t}
        while pred[j] >= 0:
            k = int(pred[j])
            if k in seen:                                     # a negative cycle
                raise RuntimeError("capacitated assignment: negative cycle in the "
                                   "residual graph (round-off beyond tol)")
            seen.add(k)
            moves.append((heaps[k][j][0][1], j))
            j = k
        p = int(entry_p[j])
        for i, to in moves:
            place(i, to)
        place(p, j)
        load[t] += 1
        a, b = pstart[p], pstart[p + 1]
        for jj in ej[a:b].tolist():
            advance(jj)
        for k in seen:
            refresh(k)
    return assign


def slot_assignment_dense(ei, ej, cost, cap, n, big=1e6):
    """The reference of `capacitated_assignment`: one column per slot of each
    sink, ``big`` off the candidate pairs, `linear_sum_assignment` on the dense
    (particles x slots) matrix (the method before the streamed one; memory
    8 n sum(cap) bytes, so for tests and small cases)."""
    cap = np.asarray(cap, np.int64)
    M = len(cap)
    chosen = np.full(n, -1, np.int64)
    slot_sink = np.repeat(np.arange(M), cap)
    if not len(slot_sink) or not n:
        return chosen
    full = np.full((n, M), big)
    full[ei, ej] = cost
    C = full[:, slot_sink]
    rows_, cols_ = linear_sum_assignment(C)
    ok = C[rows_, cols_] < big
    chosen[rows_[ok]] = slot_sink[cols_[ok]]
    return chosen
