"""Persistent octree of softened masses (C-owned), for gravity and neighbours.

The tree copies the particle data in Morton order; it is freed automatically
when the Python object is garbage collected (``ffi.gc``).  See
``csrc/include/rs_tree.h`` and ``docs/solver.md`` for the opening criterion.
"""
from __future__ import annotations

import numpy as np

from ._lib import as_f64, as_i64, check, dptr, ffi, lib, lptr

#: Default opening angle: the 99th percentile of the relative force error
#: against direct summation is below 1e-2 for uniform and Plummer spheres at
#: N = 1e4..1e5 (tests/test_tree_gravity.py, docs/benchmarks_tree.md).
DEFAULT_THETA = 0.7
DEFAULT_LEAF = 8
DEFAULT_GROUP = 64


def _softening(name, value, n):
    return as_f64(name, np.broadcast_to(0.0 if value is None else value, (n,)), (n,))


class Tree:
    """Octree over source particles.

    Parameters
    ----------
    positions : (N, 3) array_like
        Source positions [length].
    masses : (N,) array_like
        Source masses [mass].
    softening : (N,) array_like or float, optional
        Smoothing/softening length h of each source [length] (cubic spline,
        support 2h; 0 = point mass).  Default 0.
    leaf_size : int
        Maximum particles per leaf (1..64).
    """

    def __init__(self, positions, masses, softening=None, *, leaf_size=DEFAULT_LEAF):
        pos = as_f64("positions", positions, (None, 3))
        n = pos.shape[0]
        if n == 0:
            raise ValueError("positions: the tree needs at least one particle")
        m = as_f64("masses", masses, (n,))
        h = _softening("softening", softening, n)
        out = ffi.new("rs_tree **")
        check("rs_tree_build", lib.rs_tree_build(n, dptr(pos), dptr(m), dptr(h),
                                                 int(leaf_size), out))
        self._ptr = ffi.gc(out[0], lib.rs_tree_free)
        self.n = n
        self._h = h.copy()      # the softening the nodes hold (set_softening compares)

    @property
    def handle(self):
        """The C ``rs_tree *`` (owned by this object) for the solver's calls
        into the C library (`refsolver.sph`, `hydro`, `gravity`)."""
        return self._ptr

    @property
    def nnodes(self) -> int:
        """Number of tree nodes."""
        return int(lib.rs_tree_nnodes(self._ptr))

    def set_softening(self, softening):
        """Replace the sources' softening lengths h [length] (positions kept)."""
        h = _softening("softening", softening, self.n)
        if np.array_equal(h, self._h):
            return      # unchanged: the O(N) node update (1.3 ms at N = 1.8e5) is skipped
        check("rs_tree_set_h", lib.rs_tree_set_h(self._ptr, dptr(h)))
        self._h = h.copy()      # a copy: the caller may change its array in place

    def gravity(self, targets=None, target_softening=None, *, theta=DEFAULT_THETA,
                G=1.0, self_index=None, group_size=DEFAULT_GROUP):
        """Potential and acceleration of the sources at ``targets``.

        Parameters
        ----------
        targets : (M, 3) array_like, optional
            Evaluation points [length]; default the sources, each skipping
            itself and softened by its own h.
        target_softening : (M,) array_like or float, optional
            Softening of each target [length]; default 0 for explicit targets.
        theta : float
            Opening angle (see `refsolver.tree_gravity`).
        G : float
            Gravitational constant in the units of the inputs.
        self_index : (M,) array_like of int, optional
            For explicit targets: source index each target is (its own term is
            skipped), or -1.
        group_size : int
            Targets sharing one tree walk (interaction list).

        Returns
        -------
        phi : (M,) ndarray
            Potential [G mass / length].
        acc : (M, 3) ndarray
            Acceleration [G mass / length^2].
        """
        if targets is None:
            nt = self.n
            tpos = th = skip = None
        else:
            tpos = as_f64("targets", targets, (None, 3))
            nt = tpos.shape[0]
            th = _softening("target_softening", target_softening, nt)
            skip = None if self_index is None else as_i64("self_index", self_index, (nt,))
        phi = np.empty(nt)
        acc = np.empty((nt, 3))
        if nt:
            check("rs_tree_gravity",
                  lib.rs_tree_gravity(self._ptr, nt, dptr(tpos), dptr(th), lptr(skip),
                                      float(theta), int(group_size), float(G),
                                      dptr(phi), dptr(acc)))
        return phi, acc

    def neighbours(self, points, radius):
        """Gather search: sources within ``radius`` of each point.

        Parameters
        ----------
        points : (M, 3) array_like
            Query points [length].
        radius : (M,) array_like or float
            Search radius of each point [length] (strict: distance < radius).

        Returns
        -------
        offsets : (M + 1,) ndarray of int64
            CSR offsets.
        indices : ndarray of int64
            Source indices; point i's neighbours are
            ``indices[offsets[i]:offsets[i + 1]]`` (ascending).
        """
        p = as_f64("points", points, (None, 3))
        nt = p.shape[0]
        r = _softening("radius", radius, nt)
        off = np.zeros(nt + 1, dtype=np.int64)
        check("rs_tree_neighbours", lib.rs_tree_neighbours(self._ptr, nt, dptr(p), dptr(r),
                                                           lptr(off), 0, ffi.NULL))
        idx = np.empty(int(off[-1]), dtype=np.int64)
        check("rs_tree_neighbours", lib.rs_tree_neighbours(self._ptr, nt, dptr(p), dptr(r),
                                                           lptr(off), idx.size, lptr(idx)))
        return off, idx
