"""The gravitational-potential-based cluster finder (thesis 4.1).

Entry point: `find_clusters` (arrays, Quantities or a `Snapshot`).  The
potential method follows the nine steps of thesis 4.1.2:

1. local potentials (eq. 4.1) of all sinks, sorted, deepest first;
2. walk down the list, stopping at the background threshold Phi_bg (or at
   zero: a sink with no neighbour within R_pot_out takes no part);
3. the first sink seeds the first cluster;
4. for every later sink, the clusters are tried in order of the distance of
   their (current) centre of mass from the sink, nearest first, and the
   enclosed potential of the sink relative to each (eq. 4.2) is computed;
5. the sink joins the nearest cluster with Phi_local / Phi_enc <= ratio;
6. if no cluster passes, the sink seeds a new cluster;
7. a joining sink updates the cluster's mass and centre of mass at once;
8. repeat until the list or the threshold ends;
9. clusters with fewer than ``min_members`` sinks, and clusters that are not
   gravitationally bound (`is_bound`), are removed (their sinks become
   unclustered, label -1).

Cluster labels are 0, 1, ... in the order the clusters were seeded, i.e. by
the local potential of their deepest sink.  See ``docs/finder.md``.

Efficiency: the walk is a Python loop over the sinks below Phi_bg, but no
step of it is O(N).  Cluster centres are kept in a hash grid of cell
R_pot_out (the clusters whose centre is within R_pot_out of the sink are found
in O(1)); each cluster caches the sinks within R_pot_out + delta of the centre
it had when the cache was made (one KD-tree ball query), which stays exact
while the centre has moved less than delta; the ratio test against a cluster
is decided from bounds on eq. 4.2 in O(log n) (sorted cache radii, prefix
sums), the O(n) sum over the cache only when they do not decide
(`_Clusters.passes`); clusters further than R_pot_out all have the flat
enclosed potential, kept per cluster and scanned as one vectorised array only
when the near clusters all fail.  The local potentials (eq. 4.1) and the
boundness energies are summed pair by pair in blocks of bounded size
(`clustertrace.potentials.local_potential_sorted`, `_pair_energy`).
"""
from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
import dataclasses
from dataclasses import dataclass, field, fields, asdict

import numpy as np
import pandas as pd
import astropy.units as u
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from .calibration import THESIS_PHI_BG
from .core import columns as cc
from .core import units as cu
from .potentials import BEYOND_FORMS, ENCLOSED_FORMS, local_potential_sorted, spatial_order

__all__ = ["FinderParameters", "ClusterResult", "find_clusters",
           "find_clusters_snapshot", "is_bound", "apply_cuts", "cluster_table",
           "METHODS"]

METHODS = ("potential", "fof", "hdbscan")
_CGS_POT = u.cm ** 2 / u.s ** 2


# --------------------------------------------------------------------------
# parameters and result
# --------------------------------------------------------------------------
@cu.code_units(phi_bg=cu.POTENTIAL_CGS_UNIT, r_pot_out=cu.LENGTH, epsilon=cu.LENGTH)
@dataclass(frozen=True)
class FinderParameters:
    """The free parameters of the potential finder (thesis 4.1.3).

    Parameters
    ----------
    phi_bg : float or Quantity
        Background threshold of the local potential.  A plain number is in
        cm^2 s^-2 (the thesis unit), default
        `clustertrace.calibration.THESIS_PHI_BG` (-1e11).  Sinks with a local
        potential above it (or equal to zero) take no part.
    ratio : float
        Critical ratio Phi_local / Phi_enc; a sink joins a cluster when its
        ratio does not exceed it (default 2).
    r_pot_out : float or Quantity
        Outer radius of both potentials [pc] (default 2).
    epsilon : float or Quantity
        Smoothing length of the potentials [pc] (default 0.05); also the
        Plummer softening of the boundness check (`is_bound`).
    min_members : int
        Smallest number of sinks a cluster may have (default 6).
    enclosed : {"spherical", "literal"}
        Reading of eq. 4.2: the potential of a spherical mass distribution
        (default) or the printed form; see `clustertrace.potentials`.
    beyond : {"none", "flat"}
        Enclosed potential of a candidate at R_pot_out or more from a cluster
        centre: none at all, so that the candidate cannot join that cluster
        ("none", the default: potentials are local within R_pot_out), or held
        at its value at R_pot_out ("flat", as the thesis text says; with it a
        massive cluster captures deep sinks tens of pc away, see
        ``docs/finder.md``).
    check_bound : bool
        Remove clusters that are not gravitationally bound (default True;
        needs velocities).
    """

    phi_bg: float = THESIS_PHI_BG
    ratio: float = 2.0
    r_pot_out: float = 2.0
    epsilon: float = 0.05
    min_members: int = 6
    enclosed: str = "spherical"
    beyond: str = "none"
    check_bound: bool = True

    def __post_init__(self):
        def put(name, value):
            object.__setattr__(self, name, value)
        put("phi_bg", float(cu.to_code(self.phi_bg, _CGS_POT, name="phi_bg")))
        put("r_pot_out", float(cu.to_code(self.r_pot_out, cu.LENGTH, name="r_pot_out")))
        put("epsilon", float(cu.to_code(self.epsilon, cu.LENGTH, name="epsilon")))
        put("ratio", float(self.ratio))
        if not math.isfinite(self.phi_bg):
            raise ValueError(f"phi_bg: expected a finite potential, got {self.phi_bg}")
        if not (self.r_pot_out > 0 and math.isfinite(self.r_pot_out)):
            raise ValueError(f"r_pot_out: expected a positive length, got {self.r_pot_out}")
        if not (self.epsilon >= 0 and math.isfinite(self.epsilon)):
            raise ValueError(f"epsilon: expected a length >= 0, got {self.epsilon}")
        if not (self.ratio > 0 and math.isfinite(self.ratio)):
            raise ValueError(f"ratio: expected a positive number, got {self.ratio}")
        if int(self.min_members) != self.min_members or self.min_members < 1:
            raise ValueError(f"min_members: expected an integer >= 1, got {self.min_members}")
        put("min_members", int(self.min_members))
        if self.enclosed not in ENCLOSED_FORMS:
            raise ValueError(f"enclosed: expected one of {ENCLOSED_FORMS}, got {self.enclosed!r}")
        if self.beyond not in BEYOND_FORMS:
            raise ValueError(f"beyond: expected one of {BEYOND_FORMS}, got {self.beyond!r}")
        put("check_bound", bool(self.check_bound))

    @property
    def phi_bg_code(self) -> float:
        """Phi_bg in code units (pc/Myr)^2."""
        return float(cu.potential_from_cgs(self.phi_bg))

    def replace(self, **changes) -> "FinderParameters":
        """A copy with some parameters changed (checked again)."""
        return dataclasses.replace(self, **changes)

    #: The `FinderParameters` fields each finder method takes: the potential
    #: method all of them, the comparison finders (`clustertrace.finders_alt`)
    #: only the minimum-size and boundness cuts that follow every method.
    METHOD_KEYS = {"potential": ("phi_bg", "ratio", "r_pot_out", "epsilon", "min_members",
                                 "enclosed", "beyond", "check_bound"),
                   "fof": ("min_members", "epsilon", "check_bound"),
                   "hdbscan": ("min_members", "epsilon", "check_bound")}

    def keywords(self, method="potential") -> dict:
        """The keyword arguments of `find_clusters` for ``method``.

        Parameters
        ----------
        method : {"potential", "fof", "hdbscan"}
            The finder.

        Returns
        -------
        dict
            ``{field: value}`` of the fields ``method`` takes
            (`METHOD_KEYS`), in code units (``phi_bg`` in cm^2 s^-2).

        Raises
        ------
        ValueError
            An unknown method.
        """
        if method not in self.METHOD_KEYS:
            raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
        return {k: getattr(self, k) for k in self.METHOD_KEYS[method]}


@dataclass
class ClusterResult:
    """Clusters found in one set of sinks.

    Attributes
    ----------
    labels : ndarray of int, shape (N,)
        Cluster of each sink (0, 1, ...), -1 for unclustered.
    table : pandas.DataFrame
        One row per cluster: ``cluster``, ``mass`` [Msun], ``n_members``,
        centre of mass ``x, y, z`` [pc] and velocity ``vx, vy, vz`` [pc/Myr]
        (NaN without velocities), ``virial_ratio`` (T/|W|, NaN without
        velocities).  Units in ``table.attrs["units"]``.
    method : str
        ``"potential"``, ``"fof"`` or ``"hdbscan"``.
    parameters : dict
        The parameters used (code units; ``phi_bg`` in cm^2 s^-2).
    local_potential : ndarray or None
        Local potential of every sink (eq. 4.1) [(pc/Myr)^2]; potential method
        only.
    bound_checked : bool
        Whether the boundness cut was applied.
    """

    labels: np.ndarray
    table: pd.DataFrame
    method: str
    parameters: dict = field(default_factory=dict)
    local_potential: np.ndarray | None = None
    bound_checked: bool = False

    @property
    def n_clusters(self) -> int:
        """Number of clusters."""
        return len(self.table)

    @property
    def local_potential_cgs(self):
        """Local potentials in cm^2 s^-2 (or None)."""
        return None if self.local_potential is None else cu.potential_to_cgs(self.local_potential)

    def members(self, cluster) -> np.ndarray:
        """Indices of the sinks in ``cluster``."""
        return np.flatnonzero(self.labels == cluster)


# --------------------------------------------------------------------------
# input checks
# --------------------------------------------------------------------------
def _as_array(value, unit, name, shape_tail):
    arr = cu.to_code(value, unit, name=name)
    arr = np.array(arr, dtype=float, copy=True) if not np.isscalar(arr) else np.array([arr])
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        want = "(N, 3)" if shape_tail else "(N,)"
        raise ValueError(f"{name}: expected an array of shape {want}, got shape {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        first = int(np.argwhere(bad)[0][0])
        raise ValueError(f"{name}: expected finite values; {int(bad.any(axis=-1).sum()) if arr.ndim > 1 else int(bad.sum())}"
                         f" row(s) are not, first at row {first}")
    return arr


def check_sinks(positions, masses, velocities=None):
    """Check and convert sink arrays to code units.

    Returns ``(pos [pc], mass [Msun], vel [pc/Myr] or None)``; raises
    `ValueError` naming the argument for a bad shape, non-finite values,
    non-positive masses or mismatched lengths.
    """
    pos = _as_array(positions, cu.LENGTH, "positions", (3,))
    if masses is None:
        raise ValueError("masses: expected an array of shape (N,), got None")
    mass = _as_array(masses, cu.MASS, "masses", ())
    if len(mass) != len(pos):
        raise ValueError(f"masses: expected {len(pos)} values (one per position), got {len(mass)}")
    if (mass <= 0).any():
        first = int(np.flatnonzero(mass <= 0)[0])
        raise ValueError(f"masses: expected positive values; {int((mass <= 0).sum())} are not,"
                         f" first at row {first} ({mass[first]})")
    vel = None
    if velocities is not None:
        vel = _as_array(velocities, cu.VELOCITY, "velocities", (3,))
        if len(vel) != len(pos):
            raise ValueError(f"velocities: expected {len(pos)} rows (one per position), got {len(vel)}")
    return pos, mass, vel


# --------------------------------------------------------------------------
# the cuts shared by every method
# --------------------------------------------------------------------------
# Pair distances held at once by `_pair_energy` (one block, 8 bytes each).
_ENERGY_BLOCK = 1 << 17
_ENERGY_ROWS = 128


def _pair_energy(pos, mass, epsilon, *, block=None, stats=None):
    """W = -G sum_{i<j} m_i m_j / sqrt(r_ij^2 + eps^2) [Msun (pc/Myr)^2].

    Every pair once, in blocks of at most ``block`` pairs (default
    ``_ENERGY_BLOCK``): rows [q0, q1) against the columns [q0, n), by
    `scipy.spatial.distance.cdist` and a BLAS matrix-vector product; the
    rows' own h x h square is counted in both orders and halved.  Memory
    O(n + block), whatever n (the former version built all n^2 / 2 pair
    indices for n <= 4000 and an n-column block of (i, j, 3) differences
    above, and evaluated every pair twice).  ``stats``, if given, gets
    ``max_block_pairs``.
    """
    n = len(mass)
    if n < 2:
        return 0.0
    pos = np.ascontiguousarray(pos, dtype=float)
    mass = np.ascontiguousarray(mass, dtype=float)
    blk = _ENERGY_BLOCK if block is None else max(1, int(block))
    eps2 = float(epsilon) ** 2
    buf = np.empty(min(blk, n * n))
    total = 0.0
    largest = 0
    h = min(max(1, blk // n), _ENERGY_ROWS)
    with np.errstate(divide="ignore"):          # eps = 0 and coincident sinks: inf, as before
        for q0 in range(0, n, h):
            q1 = min(q0 + h, n)
            hh = q1 - q0
            rows, rm = pos[q0:q1], mass[q0:q1]
            cw = max(1, blk // hh)
            for c0 in range(q0, n, cw):
                c1 = min(c0 + cw, n)
                w = c1 - c0
                d = buf[:hh * w].reshape(hh, w)
                cdist(rows, pos[c0:c1], "sqeuclidean", out=d)
                d += eps2
                np.sqrt(d, out=d)
                np.divide(1.0, d, out=d)
                if c0 < q1:                       # the rows' own square: halve, no diagonal
                    k = min(q1, c1) - c0          # its columns in this piece
                    r_lo = c0 - q0                # row r is column q0 + r
                    d.reshape(-1)[r_lo * w:(r_lo + k) * (w + 1):w + 1] = 0.0
                    colsum = rm @ d
                    total += 0.5 * float(colsum[:k] @ mass[c0:c0 + k])
                    total += float(colsum[k:] @ mass[c0 + k:c1])
                else:
                    total += float((rm @ d) @ mass[c0:c1])
                largest = max(largest, hh * w)
    if stats is not None:
        stats["max_block_pairs"] = largest
    return -cu.G * total


@cu.code_units(pos=cu.LENGTH, vel=cu.VELOCITY, mass=cu.MASS, epsilon=cu.LENGTH)
def is_bound(pos, vel, mass, epsilon=0.05):
    """Whether a group of sinks is gravitationally bound.

    Parameters
    ----------
    pos : ndarray, shape (n, 3)
        Positions [pc].
    vel : ndarray, shape (n, 3)
        Velocities [pc/Myr].
    mass : ndarray, shape (n,)
        Masses [Msun].
    epsilon : float
        Plummer softening of the pair potential [pc] (the finder passes its
        epsilon, so that close binaries do not bind a group on their own).

    Returns
    -------
    bound : bool
        True when the total energy T + W < 0, with T the kinetic energy in the
        group's centre-of-mass frame, 1/2 sum m_i |v_i - v_com|^2, and W the
        potential energy of all member pairs, -G sum_{i<j} m_i m_j /
        sqrt(r_ij^2 + eps^2) (all pairs, not truncated at R_pot_out; the
        group is taken in isolation).
    virial_ratio : float
        T / |W|.
    """
    pos = np.asarray(pos, float)
    vel = np.asarray(vel, float)
    mass = np.asarray(mass, float)
    vcom = np.average(vel, axis=0, weights=mass)
    t = 0.5 * float(np.sum(mass * np.sum((vel - vcom) ** 2, axis=1)))
    w = _pair_energy(pos, mass, epsilon)
    q = t / abs(w) if w != 0 else np.inf
    return bool(t + w < 0), q


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS, vel=cu.VELOCITY, epsilon=cu.LENGTH)
def apply_cuts(labels, pos, mass, vel=None, *, min_members=6, epsilon=0.05,
               check_bound=True):
    """Remove small and unbound clusters and renumber the rest (step 9).

    Used by every finder (potential, FoF, HDBSCAN), so that they are compared
    under the same cuts.

    Parameters
    ----------
    labels : ndarray of int, shape (N,)
        Raw labels (>= 0) or -1; labels are renumbered 0, 1, ... keeping
        their order.
    pos, mass, vel : ndarray
        Sink positions [pc], masses [Msun], velocities [pc/Myr] or None.
    min_members : int
        Clusters with fewer sinks are removed.
    epsilon : float
        Smoothing length of the boundness check [pc].
    check_bound : bool
        Remove clusters that are not bound (`is_bound`); ignored when
        ``vel`` is None.

    Returns
    -------
    labels : ndarray of int
        The new labels.
    virial : ndarray of float
        T/|W| of each kept cluster (NaN when not checked).
    """
    labels = np.asarray(labels, np.int64)
    out = np.full(len(labels), -1, np.int64)
    if not (labels >= 0).any():
        return out, np.zeros(0)
    sel = np.flatnonzero(labels >= 0)
    lab = labels[sel]
    uniq, inv, counts = np.unique(lab, return_inverse=True, return_counts=True)
    order = np.argsort(inv, kind="stable")
    starts = np.concatenate([[0], np.cumsum(counts)])
    kept, virial = [], []
    do_bound = check_bound and vel is not None
    for c in range(len(uniq)):
        if counts[c] < min_members:
            continue
        idx = sel[order[starts[c]:starts[c + 1]]]
        if do_bound:
            ok, q = is_bound(pos[idx], vel[idx], mass[idx], epsilon)
            if not ok:
                continue
            virial.append(q)
        else:
            virial.append(np.nan)
        kept.append(idx)
    for new, idx in enumerate(kept):
        out[idx] = new
    return out, np.asarray(virial, float)


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS, vel=cu.VELOCITY)
def cluster_table(labels, pos, mass, vel=None, virial=None):
    """The table of clusters: mass, members, centre of mass and its velocity.

    Parameters
    ----------
    labels : ndarray of int
        Labels 0..K-1, -1 for unclustered.
    pos, mass, vel : ndarray
        Code units; ``vel`` may be None (velocity columns are then NaN).
    virial : ndarray, optional
        T/|W| per cluster.

    Returns
    -------
    pandas.DataFrame
        Columns ``cluster, mass, n_members, x, y, z, vx, vy, vz,
        virial_ratio``; units in ``attrs["units"]``.
    """
    labels = np.asarray(labels, np.int64)
    k = int(labels.max()) + 1 if len(labels) and labels.max() >= 0 else 0
    sel = labels >= 0
    lab = labels[sel]
    m = mass[sel]
    msum = np.bincount(lab, weights=m, minlength=k)
    cols = {"cluster": np.arange(k, dtype=np.int64), "mass": msum,
            "n_members": np.bincount(lab, minlength=k).astype(np.int64)}
    with np.errstate(invalid="ignore", divide="ignore"):
        for a, name in enumerate("xyz"):
            cols[name] = np.bincount(lab, weights=m * pos[sel, a], minlength=k) / msum
        for a, name in enumerate(("vx", "vy", "vz")):
            cols[name] = (np.bincount(lab, weights=m * vel[sel, a], minlength=k) / msum
                          if vel is not None else np.full(k, np.nan))
    cols["virial_ratio"] = (np.asarray(virial, float) if virial is not None and len(virial) == k
                            else np.full(k, np.nan))
    df = pd.DataFrame(cols)
    return cc.annotate(df, "finder_clusters")


# --------------------------------------------------------------------------
# the potential walk (steps 1-8)
# --------------------------------------------------------------------------
class _Clusters:
    """Growing set of clusters with the structures the walk needs.

    Per cluster: mass, sum of m x, centre of mass (Python floats for the
    scalar work and a numpy row for the vectorised work), the grid cell of the
    centre, and a cache of the sinks within R_out + delta of the centre the
    cluster had when the cache was made (exact while the centre stays within
    delta of it).  ``flat`` is the flat enclosed potential (lazily updated,
    ``dirty``); ``flat_lb`` a lower bound of it valid for the life of the
    cache, used to skip clusters that cannot pass.
    """

    def __init__(self, pos, mass, tree, prm: FinderParameters):
        self.pos, self.mass, self.tree = pos, mass, tree
        self.xs, self.ys, self.zs = (pos[:, a].tolist() for a in range(3))
        self.ms = mass.tolist()
        self.r_out = prm.r_pot_out
        self.r_out2 = prm.r_pot_out ** 2
        self.eps = prm.epsilon
        self.spherical = prm.enclosed == "spherical"
        self.delta = 0.1 * prm.r_pot_out
        self.delta2 = self.delta ** 2
        self.cellsize = 2.0 * prm.r_pot_out
        self.k = 0
        cap = 64
        self.com = np.zeros((cap, 3))
        self.flat = np.zeros(cap)
        self.flat_lb = np.zeros(cap)
        self.msum = []
        self.mx = []          # [sum m x, sum m y, sum m z] per cluster
        self.comx, self.comy, self.comz = [], [], []
        self.cell = []
        self.grid: dict[tuple, list] = {}
        self.cache = []       # (x0, y0, z0, P, M) per cluster
        self.bounds = []      # per cluster: None or the sorted radii of `_build_bounds`
        self.n_exact = 0      # ratio tests the bounds left to the full sum
        self.dirty = set()

    def _key(self, x, y, z):
        s = self.cellsize
        return (math.floor(x / s), math.floor(y / s), math.floor(z / s))

    def _build_cache(self, c):
        cx, cy, cz = self.comx[c], self.comy[c], self.comz[c]
        idx = self.tree.query_ball_point((cx, cy, cz), self.r_out + self.delta,
                                         return_sorted=False)
        idx = np.asarray(idx, dtype=np.intp)
        P, M = self.pos[idx], self.mass[idx]
        self.cache[c] = (cx, cy, cz, P, M)
        self.bounds[c] = None
        if self.spherical:
            lb = np.add.reduce(M) / (self.r_out + self.eps)
        else:
            d = P - self.com[c]
            r0 = np.sqrt(np.einsum("ij,ij->i", d, d))
            lb = np.add.reduce(M / (np.maximum(r0 - self.delta, 0.0) + self.eps))
        self.flat_lb[c] = -cu.G * float(lb)

    def seed(self, i):
        x, y, z = self.xs[i], self.ys[i], self.zs[i]
        m = self.ms[i]
        c = self.k
        self.k += 1
        if c == len(self.flat):
            self.com = np.concatenate([self.com, np.zeros_like(self.com)])
            self.flat = np.concatenate([self.flat, np.zeros_like(self.flat)])
            self.flat_lb = np.concatenate([self.flat_lb, np.zeros_like(self.flat_lb)])
        self.com[c] = (x, y, z)
        self.msum.append(m)
        self.mx.append([m * x, m * y, m * z])
        self.comx.append(x)
        self.comy.append(y)
        self.comz.append(z)
        key = self._key(x, y, z)
        self.cell.append(key)
        self.grid.setdefault(key, []).append(c)
        self.cache.append(None)
        self.bounds.append(None)
        self._build_cache(c)
        self.dirty.add(c)
        return c

    def join(self, c, i):
        x, y, z = self.xs[i], self.ys[i], self.zs[i]
        m = self.ms[i]
        ms = self.msum[c] + m
        self.msum[c] = ms
        mx = self.mx[c]
        mx[0] += m * x
        mx[1] += m * y
        mx[2] += m * z
        cx, cy, cz = mx[0] / ms, mx[1] / ms, mx[2] / ms
        self.comx[c], self.comy[c], self.comz[c] = cx, cy, cz
        self.com[c] = (cx, cy, cz)
        key = self._key(cx, cy, cz)
        if key != self.cell[c]:
            self.grid[self.cell[c]].remove(c)
            self.grid.setdefault(key, []).append(c)
            self.cell[c] = key
        ent = self.cache[c]
        dx, dy, dz = cx - ent[0], cy - ent[1], cz - ent[2]
        if dx * dx + dy * dy + dz * dz > self.delta2:
            self._build_cache(c)
        self.dirty.add(c)

    def near(self, x, y, z):
        """Clusters with centre within R_pot_out of (x, y, z), nearest first."""
        s = self.cellsize
        fx, fy, fz = x / s, y / s, z / s
        kx, ky, kz = math.floor(fx), math.floor(fy), math.floor(fz)
        ax = (kx, kx - 1 if fx - kx < 0.5 else kx + 1)
        ay = (ky, ky - 1 if fy - ky < 0.5 else ky + 1)
        az = (kz, kz - 1 if fz - kz < 0.5 else kz + 1)
        out = []
        g = self.grid
        comx, comy, comz, r2 = self.comx, self.comy, self.comz, self.r_out2
        for a in ax:
            for b in ay:
                for cz in az:
                    lst = g.get((a, b, cz))
                    if lst:
                        for c in lst:
                            dx = x - comx[c]
                            dy = y - comy[c]
                            dz = z - comz[c]
                            d2 = dx * dx + dy * dy + dz * dz
                            if d2 < r2:
                                out.append((d2, c))
        if len(out) > 1:
            out.sort()
        return out

    def _radii(self, c):
        """Distances from the current centre of c of the sinks in its cache."""
        ent = self.cache[c]
        d = ent[3] - self.com[c]
        return np.sqrt(np.einsum("ij,ij->i", d, d)), ent[4]

    def flat_value(self, c):
        """Enclosed potential of c beyond R_pot_out [(pc/Myr)^2]."""
        r, m = self._radii(c)
        within = r < self.r_out
        if self.spherical:
            s = np.add.reduce(m[within]) / (self.r_out + self.eps)
        else:
            s = np.add.reduce(m[within] / (r[within] + self.eps))
        return -cu.G * float(s)

    def enclosed(self, c, i, rk):
        """Enclosed potential (eq. 4.2) of sink i at distance rk < R_out of c."""
        r, m = self._radii(c)
        eps = self.eps
        inside = r < rk
        outside = r >= rk
        outside &= r < self.r_out
        ro = r[outside]
        if self.spherical:
            s = (np.add.reduce(m[inside]) / (rk + eps)
                 + np.add.reduce(m[outside] / (ro + eps)))
        else:
            s = (np.add.reduce(m[inside] / (r[inside] + eps))
                 + np.add.reduce(m[outside]) / (rk + eps))
        s -= self.ms[i] / (rk + eps)      # leave the candidate out
        return -cu.G * float(s)

    def _build_bounds(self, c):
        """Radii of the cached sinks from the current centre, sorted, with the
        prefix sums of m and of m / (r + eps) (Python lists, for bisect)."""
        cx, cy, cz = self.comx[c], self.comy[c], self.comz[c]
        r0, m = self._radii(c)
        o = np.argsort(r0, kind="stable")
        r0, m = r0[o], m[o]
        cum_m = np.concatenate([[0.0], np.cumsum(m)])
        with np.errstate(divide="ignore", invalid="ignore"):   # eps = 0: inf, then no decision
            cum_w = np.concatenate([[0.0], np.cumsum(m / (r0 + self.eps))])
        b = (cx, cy, cz, r0.tolist(), cum_m.tolist(), cum_w.tolist())
        self.bounds[c] = b
        return b

    def _decide(self, b, c, i, rk, p, ratio):
        """The ratio test from bounds on eq. 4.2, or None when they do not decide.

        With the radii r0_j of the cached sinks from the bounds' centre b and
        s = |com - b|, every radius from the current centre is within
        [r0_j - s, r0_j + s] (triangle inequality), and m_j / (max(r_j, R_k) +
        eps) [r_j < R_out] (the spherical eq. 4.2) decreases with r_j, so

          upper: M(r0 < R_k + s) / (R_k + eps)
                 + (R_k + s + eps) / (R_k + eps) W(R_k + s <= r0 < R_out + s),
          lower: M(r0 <= R_k - s) / (R_k + eps)
                 + (b + eps) / (b + s + eps) W(R_k - s < r0 < R_out - s),

        b = max(R_k - s, 0), M and W the prefix sums of m and m / (r0 + eps).
        Rounding: s is enlarged by 1e-9 of itself, of R_out and 1e-12 of the
        coordinates (the radii are differences of coordinates), and the
        decision needs a margin of 1e-9 of M / (R_k + eps) (>= the upper
        bound), of the threshold and of the whole W (the prefix sums of n
        terms are exact to n u of it, u = 1.1e-16), so a decided test has the
        result of the exact sum in floating point.  The lower bound comes
        first (most candidates pass).
        """
        bx, by, bz, r0, cum_m, cum_w = b
        dx, dy, dz = self.comx[c] - bx, self.comy[c] - by, self.comz[c] - bz
        eps, r_out = self.eps, self.r_out
        s = math.sqrt(dx * dx + dy * dy + dz * dz)
        s = s * (1.0 + 1e-9) + 1e-9 * r_out + 1e-12 * (abs(bx) + abs(by) + abs(bz))
        den = rk + eps
        if not den > 0.0:
            return None
        own = self.ms[i] / den                 # the candidate is left out
        need = -p / (ratio * cu.G) + own       # passes iff the cache sum >= need (p < 0)
        # one margin for both sides: the upper bound is <= M / (R_k + eps)
        margin = 1e-9 * (cum_m[-1] / den + need + cum_w[-1])
        lo_r = rk - s
        k3 = bisect_right(r0, lo_r) if lo_r >= 0.0 else 0
        k4 = bisect_left(r0, r_out - s, k3)
        lower = cum_m[k3] / den
        if k4 > k3:
            b0 = lo_r if lo_r > 0.0 else 0.0
            lower += (b0 + eps) / (b0 + s + eps) * (cum_w[k4] - cum_w[k3])
        if lower - margin >= need:
            return True
        k1 = bisect_left(r0, rk + s, k3)
        k2 = bisect_left(r0, r_out + s, k1)
        upper = cum_m[k1] / den
        if k2 > k1:
            upper += (rk + s + eps) / den * (cum_w[k2] - cum_w[k1])
        if upper + margin < need:
            return False
        return None

    def passes(self, c, i, rk, p, ratio):
        """Whether sink i (local potential p, at rk < R_out from the centre of
        c) passes the ratio test against c: p >= ratio * Phi_enc (step 5).

        Exactly the test on `enclosed`.  In the spherical reading the test is
        first decided from bounds in O(log n) (`_decide`, from sorted radii
        made once per cache); only when they do not decide is eq. 4.2 summed
        over the cache (O(n)).  Measured (walk CPU time, identical labels):
        1e5 sinks in 10 Plummer spheres of 10,000: no full sum in 97,771
        tests, 35.3 s -> 1.4 s; in 100 spheres of 1,000: 36 full sums in
        97,167, 6.6 s -> 1.7 s; `clumpy_population(1e5)` (caches of ~70
        sinks): none in 55,433, 2.9 s -> 1.3 s.
        """
        if self.spherical:
            b = self.bounds[c]
            if b is None:
                b = self._build_bounds(c)
            ok = self._decide(b, c, i, rk, p, ratio)
            if ok is not None:
                return ok
            self.n_exact += 1
        return p >= ratio * self.enclosed(c, i, rk)

    def refresh_flat(self, which):
        for c in which:
            if c in self.dirty:
                self.flat[c] = self.flat_value(c)
                self.dirty.discard(c)


def _potential_walk(pos, mass, phi, prm: FinderParameters, tree, tiebreak=None):
    """Steps 1-8: raw labels in seeding order (-1 for sinks not clustered).

    ``tiebreak`` orders sinks of equal local potential (default: index).
    """
    n = len(mass)
    labels = np.full(n, -1, np.int64)
    thr = min(prm.phi_bg_code, 0.0)
    order = np.lexsort((np.arange(n) if tiebreak is None else tiebreak, phi))
    sphi = phi[order]
    ncand = int(np.searchsorted(sphi, thr, side="right"))
    # sinks at exactly zero potential never take part
    while ncand and sphi[ncand - 1] >= 0:
        ncand -= 1
    if ncand == 0:
        return labels
    cand_l = order[:ncand].tolist()
    phis = sphi[:ncand].tolist()
    cl = _Clusters(pos, mass, tree, prm)
    xs, ys, zs = cl.xs, cl.ys, cl.zs
    ratio = prm.ratio
    r_out2 = prm.r_pot_out ** 2
    flat = prm.beyond == "flat"
    lab = labels
    for t in range(ncand):
        i = cand_l[t]
        p = phis[t]
        if cl.k == 0:
            lab[i] = cl.seed(i)
            continue
        target = -1
        for d2, c in cl.near(xs[i], ys[i], zs[i]):
            if cl.passes(c, i, math.sqrt(d2), p, ratio):   # p / pe <= ratio (both negative)
                target = c
                break
        if target < 0 and flat:
            # clusters at >= R_out have the flat enclosed potential; take the
            # nearest that passes.  flat_lb <= flat bounds which can pass.
            k = cl.k
            ok = np.flatnonzero(ratio * cl.flat_lb[:k] <= p)
            if len(ok):
                cl.refresh_flat(ok.tolist())
                ok = ok[ratio * cl.flat[ok] <= p]
            if len(ok):
                d = cl.com[ok] - pos[i]
                dd = np.einsum("ij,ij->i", d, d)
                far = dd >= r_out2
                if far.any():
                    ok, dd = ok[far], dd[far]
                    target = int(ok[np.argmin(dd)])
        if target >= 0:
            cl.join(target, i)
            lab[i] = target
        else:
            lab[i] = cl.seed(i)
    return labels


def reference_walk(pos, mass, prm: FinderParameters | None = None):
    """Steps 1-8 written plainly: all-pairs potentials, O(N) per enclosed potential.

    The naive baseline of the benchmark and the reference the fast walk is
    tested against (they must give identical raw labels).  O(N^2) memory-free
    but O(N_cand * N) time: only for small N.

    Parameters
    ----------
    pos : ndarray, shape (N, 3)
        Positions [pc].
    mass : ndarray, shape (N,)
        Masses [Msun].
    prm : FinderParameters, optional
        Parameters (thesis defaults).

    Returns
    -------
    raw : ndarray of int
        Raw labels in seeding order, before the cuts of step 9.
    phi : ndarray
        Local potentials [(pc/Myr)^2].
    """
    from .potentials import enclosed_potential, local_potential_naive
    prm = FinderParameters() if prm is None else prm
    pos = np.asarray(pos, float)
    mass = np.asarray(mass, float)
    n = len(mass)
    phi = local_potential_naive(pos, mass, prm.r_pot_out, prm.epsilon)
    order = np.lexsort((np.arange(n), phi))
    raw = np.full(n, -1, np.int64)
    coms, msums = [], []
    thr = min(prm.phi_bg_code, 0.0)
    for i in order:
        if not (phi[i] <= thr and phi[i] < 0):
            break
        target = -1
        if coms:
            cen = np.array(coms)
            dist = np.linalg.norm(cen - pos[i], axis=1)
            for c in np.argsort(dist, kind="stable"):
                others = np.ones(n, bool)
                others[i] = False
                r_all = np.linalg.norm(pos[others] - cen[c], axis=1)
                pe = enclosed_potential(dist[c], r_all, mass[others], prm.r_pot_out,
                                        prm.epsilon, prm.enclosed, prm.beyond)
                if phi[i] / pe <= prm.ratio if pe < 0 else False:
                    target = int(c)
                    break
        if target < 0:
            coms.append(pos[i].copy())
            msums.append(mass[i])
            raw[i] = len(coms) - 1
        else:
            m0 = msums[target]
            msums[target] = m0 + mass[i]
            coms[target] = (coms[target] * m0 + pos[i] * mass[i]) / msums[target]
            raw[i] = target
    return raw, phi


def _potential_clusters(pos, mass, vel, prm: FinderParameters):
    """Local potentials, the walk and the cuts, in KD-tree leaf order."""
    n = len(pos)
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
    perm = spatial_order(pos)
    spos, smass = pos[perm], mass[perm]
    tree = cKDTree(spos)
    sphi = local_potential_sorted(spos, smass, prm.r_pot_out, prm.epsilon, tree=tree)
    raw_s = _potential_walk(spos, smass, sphi, prm, tree, tiebreak=perm)
    raw = np.empty(n, np.int64)
    raw[perm] = raw_s
    phi = np.empty(n)
    phi[perm] = sphi
    labels, virial = apply_cuts(raw, pos, mass, vel, min_members=prm.min_members,
                                epsilon=prm.epsilon, check_bound=prm.check_bound)
    return labels, virial, phi


# --------------------------------------------------------------------------
# entry points
# --------------------------------------------------------------------------
def _snapshot_arrays(snap):
    s = snap.sinks
    if len(s) == 0:
        return np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3))
    vel = s["vel"] if "vel" in s else None
    return s["pos"], s["mass"], vel


@cu.code_units(positions=cu.LENGTH, masses=cu.MASS, velocities=cu.VELOCITY,
               phi_bg=cu.POTENTIAL_CGS_UNIT, r_pot_out=cu.LENGTH, epsilon=cu.LENGTH,
               linking_length=cu.LENGTH)
def find_clusters(positions, masses=None, velocities=None, *, method="potential",
                  parameters: FinderParameters | None = None, **kwargs) -> ClusterResult:
    """Find clusters of sinks.

    Parameters
    ----------
    positions : array_like, shape (N, 3), Quantity, or `clustertrace.Snapshot`
        Sink positions (plain numbers in pc).  A `Snapshot` may be passed
        instead, in which case its sinks' ``pos``, ``mass`` and ``vel`` are
        used and ``masses``/``velocities`` must be omitted.
    masses : array_like, shape (N,), or Quantity
        Sink masses (plain numbers in Msun), positive.
    velocities : array_like, shape (N, 3), or Quantity, optional
        Sink velocities (plain numbers in pc/Myr).  Needed for the boundness
        cut and the velocity columns; without them the cut is skipped.
    method : {"potential", "fof", "hdbscan"}
        The thesis potential finder, or one of the comparison finders of
        `clustertrace.finders_alt` (the same minimum-size and boundness cuts
        follow every method).
    parameters : FinderParameters, optional
        Parameters of the potential method (defaults: the thesis values).
    **kwargs
        Potential method: any `FinderParameters` field (overrides
        ``parameters``).  ``fof``: ``linking_length``, ``min_members``,
        ``epsilon``, ``check_bound``.  ``hdbscan``: ``min_cluster_size``,
        ``min_samples``, ``min_members``, ``epsilon``, ``check_bound`` and
        other `sklearn.cluster.HDBSCAN` arguments.

    Returns
    -------
    ClusterResult
        ``labels`` (one per sink, -1 unclustered) and ``table``.

    Raises
    ------
    ValueError
        On a bad shape, non-finite values, non-positive masses, an unknown
        method or a bad parameter (the message names the argument).
    """
    from .core.snapshot import Snapshot
    if isinstance(positions, Snapshot):
        if masses is not None or velocities is not None:
            raise ValueError("masses/velocities: omit them when a Snapshot is given")
        positions, masses, velocities = _snapshot_arrays(positions)
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    pos, mass, vel = check_sinks(positions, masses, velocities)
    if method == "potential":
        prm = parameters if parameters is not None else FinderParameters()
        if kwargs:
            unknown = set(kwargs) - {f.name for f in fields(FinderParameters)}
            if unknown:
                raise TypeError(f"find_clusters: unknown parameter(s) {sorted(unknown)} "
                                f"for method 'potential'")
            prm = prm.replace(**kwargs)
        labels, virial, phi = _potential_clusters(pos, mass, vel, prm)
        table = cluster_table(labels, pos, mass, vel, virial)
        return ClusterResult(labels, table, "potential", asdict(prm), phi,
                             bool(prm.check_bound and vel is not None))
    from . import finders_alt
    if parameters is not None:
        raise TypeError("parameters: only for method 'potential'")
    fn = finders_alt.fof_labels if method == "fof" else finders_alt.hdbscan_labels
    rest = dict(kwargs)
    min_members = rest.pop("min_members", 6)
    if int(min_members) != min_members or min_members < 1:
        raise ValueError(f"min_members: expected an integer >= 1, got {min_members}")
    min_members = int(min_members)
    eps = float(cu.to_code(rest.pop("epsilon", 0.05), cu.LENGTH, name="epsilon"))
    check = bool(rest.pop("check_bound", True))
    raw, used = fn(pos, min_members=min_members, **rest)
    labels, virial = apply_cuts(raw, pos, mass, vel, min_members=min_members,
                                epsilon=eps, check_bound=check)
    used.update(min_members=min_members, epsilon=eps, check_bound=check)
    table = cluster_table(labels, pos, mass, vel, virial)
    return ClusterResult(labels, table, method, used, None, bool(check and vel is not None))


@cu.code_units(phi_bg=cu.POTENTIAL_CGS_UNIT, r_pot_out=cu.LENGTH, epsilon=cu.LENGTH,
               linking_length=cu.LENGTH)
def find_clusters_snapshot(snapshot, **kwargs) -> ClusterResult:
    """`find_clusters` on the sinks of a `clustertrace.Snapshot`.

    Equivalent to ``find_clusters(snapshot, **kwargs)``.
    """
    return find_clusters(snapshot, **kwargs)
