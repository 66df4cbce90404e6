"""Column-density maps of SPH particles and the map data of Figs. 5.1-5.3, 6.2-6.6.

`column_density` projects particles onto a regular grid with the M4 cubic
spline kernel (support 2h) integrated along the line of sight: particle i
adds m_i F(R / h_i) / h_i^2 at projected distance R, where F is the
projected kernel, tabulated once (`projected_kernel`) and normalised so that
int F 2 pi q dq = 1.  The kernel is sampled at pixel centres and the weights
of each particle are renormalised to sum to its mass (over the whole stencil,
on or off the grid), so the map conserves mass exactly: sum(Sigma) dA equals
the mass of the particles inside the map, to round-off, however small h is
(a particle whose support holds no pixel centre goes to its pixel).

Vectorised: particles are grouped by stencil size (a few dozen groups) and
each group is processed in chunks as (particles x stencil pixels) arrays,
accumulated with ``np.bincount``.

Surface densities in Msun / pc^2 (`SIGMA_CGS` converts to g cm^-2).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .core import columns as cc
from .core import units as cu
from .ids import label_array

__all__ = ["projected_kernel", "column_density", "ColumnDensityMap", "snapshot_map",
           "gas_scatter_table", "SIGMA_CGS"]

#: One Msun / pc^2 in g / cm^2.
SIGMA_CGS = float((cu.MASS / cu.LENGTH**2).to("g/cm2"))

_NTAB = 4001
_QTAB = np.linspace(0.0, 2.0, _NTAB)


def _m4(q):
    q = np.asarray(q, dtype=float)
    return np.where(q < 1.0, 1.0 - 1.5 * q**2 + 0.75 * q**3,
                    np.where(q < 2.0, 0.25 * (2.0 - q) ** 3, 0.0)) / np.pi


def _build_table():
    # F(R) = 2 int_0^sqrt(4-R^2) f(sqrt(R^2+z^2)) dz with z = sqrt(4-R^2) sin(t)^2-like
    # substitution avoided: Gauss-Legendre on [0, zmax] with many nodes is enough
    x, w = np.polynomial.legendre.leggauss(200)
    zmax = np.sqrt(np.clip(4.0 - _QTAB**2, 0.0, None))
    z = 0.5 * (x[None, :] + 1.0) * zmax[:, None]
    F = (2.0 * 0.5 * zmax[:, None] * w[None, :]
         * _m4(np.sqrt(_QTAB[:, None] ** 2 + z**2))).sum(axis=1)
    # renormalise: int_0^2 F(q) 2 pi q dq = 1 (trapezoid on the table)
    trap = getattr(np, "trapezoid", None) or np.trapz
    norm = trap(F * 2.0 * np.pi * _QTAB, _QTAB)
    return F / norm


_FTAB = _build_table()


def projected_kernel(q):
    """Line-of-sight integral of the M4 kernel, in units of 1/h^2.

    Parameters
    ----------
    q : array_like
        Projected distance over smoothing length, R / h.

    Returns
    -------
    ndarray
        F(q) with F = 0 for q >= 2 and int F 2 pi q dq = 1.
    """
    return np.interp(np.asarray(q, dtype=float), _QTAB, _FTAB, right=0.0)


_NQ2 = 40001
_Q2TAB = np.linspace(0.0, 4.0, _NQ2)
_FQ2 = np.append(np.interp(np.sqrt(_Q2TAB), _QTAB, _FTAB), 0.0)   # index _NQ2 -> 0


def _kernel_q2(q2):
    """Projected kernel by table look-up in q^2 (nearest of 40001 nodes on [0, 4])."""
    idx = np.minimum((q2 * ((_NQ2 - 1) / 4.0) + 0.5).astype(np.int32), _NQ2)
    return _FQ2[idx]


# stencil half-widths: every integer to 16, then steps of about 10 %
_LEVELS = np.unique(np.r_[np.arange(1, 17),
                          np.ceil(16 * 1.1 ** np.arange(1, 60)).astype(int)])
_LEVELS = _LEVELS[_LEVELS <= 8192]

#: Particles per block of the per-particle set-up of `column_density`.
_BLOCK = 1 << 20


@dataclass
class ColumnDensityMap:
    """A column-density map.

    Attributes
    ----------
    sigma : (ny, nx) ndarray
        Surface density [Msun / pc^2]; row = second axis (for imshow with
        ``origin="lower"`` and ``extent``).
    x_edges, y_edges : ndarray
        Pixel edges along the two projected axes [pc].
    axes : (int, int)
        Which coordinates were projected on x and y (0, 1, 2 = x, y, z).
    mass_in : float
        Mass deposited on the grid [Msun].
    mass_total : float
        Mass of all particles given [Msun].
    mean_value : (ny, nx) ndarray or None
        Mass-weighted mean of ``values`` per pixel, when given.
    """

    sigma: np.ndarray
    x_edges: np.ndarray
    y_edges: np.ndarray
    axes: tuple
    mass_in: float
    mass_total: float
    mean_value: np.ndarray | None = None

    @property
    def extent(self):
        """(x0, x1, y0, y1) for matplotlib."""
        return (self.x_edges[0], self.x_edges[-1], self.y_edges[0], self.y_edges[-1])

    @property
    def pixel_area(self):
        """Pixel area [pc^2]."""
        return float((self.x_edges[1] - self.x_edges[0]) * (self.y_edges[1] - self.y_edges[0]))

    @property
    def sigma_cgs(self):
        """Surface density [g / cm^2]."""
        return self.sigma * SIGMA_CGS


@cu.code_units(pos=cu.LENGTH, mass=cu.MASS, h=cu.LENGTH, extent=cu.LENGTH)
def column_density(pos, mass, h, *, axes=(0, 1), extent=None, npix=256, values=None,
                   max_elements=4_000_000):
    """Project SPH particles onto a grid (kernel-integrated, mass-conserving).

    Parameters
    ----------
    pos : (N, 3) array_like
        Positions [pc].
    mass : (N,) array_like
        Masses [Msun].
    h : (N,) array_like or float
        Smoothing lengths [pc] (support 2h); h = 0 deposits into one pixel.
    axes : (int, int)
        Coordinates shown on the map's x and y (e.g. (0, 2) for x-z).
    extent : (x0, x1, y0, y1), optional
        Map limits [pc]; default the particles' range.
    npix : int or (int, int)
        Pixels along x and y.
    values : (N,) array_like, optional
        A quantity whose mass-weighted projection is also returned
        (``mean_value``), e.g. v_y for Fig. 5.1.
    max_elements : int
        Memory bound on one (particles x stencil) chunk.

    Returns
    -------
    ColumnDensityMap
    """
    p = np.asarray(pos, dtype=float)
    m = np.asarray(mass, dtype=float)
    hh = np.broadcast_to(np.asarray(h, dtype=float), m.shape)
    x, y = p[:, axes[0]], p[:, axes[1]]
    if extent is None:
        extent = (x.min(), x.max(), y.min(), y.max())
    x0, x1, y0, y1 = (float(e) for e in extent)
    nx, ny = (int(npix), int(npix)) if np.isscalar(npix) else (int(npix[0]), int(npix[1]))
    dx, dy = (x1 - x0) / nx, (y1 - y0) / ny
    acc = np.zeros(nx * ny)
    accv = np.zeros(nx * ny) if values is not None else None
    vals = None if values is None else np.broadcast_to(np.asarray(values, float), m.shape)

    def cells(sel):
        """Pixel indices of the particles ``sel`` (computed where needed, not
        stored for all particles)."""
        return (np.floor((x[sel] - x0) / dx).astype(np.int64),
                np.floor((y[sel] - y0) / dy).astype(np.int64))

    # per particle only its stencil level (int16) and whether its support
    # reaches the grid, computed in blocks (no full-size float temporaries)
    n_all = len(m)
    lvl = np.empty(n_all, np.int16)
    on = np.empty(n_all, bool)
    for a in range(0, n_all, _BLOCK):
        b = slice(a, a + _BLOCK)
        hb, xb, yb = hh[b], x[b], y[b]
        need = np.ceil(2.0 * hb / min(dx, dy)).astype(np.int64)
        # reject particles whose support misses the grid entirely
        reach = 2.0 * hb
        on[b] = ((xb + reach >= x0) & (xb - reach <= x1) & (yb + reach >= y0)
                 & (yb - reach <= y1))
        lvl[b] = np.searchsorted(_LEVELS, need, side="left")
    big = lvl >= len(_LEVELS)
    if big.any():
        raise ValueError("a smoothing length spans more than 8192 pixels; "
                         "use a coarser map or a smaller extent")
    del big
    # zero-size particles: nearest grid point
    pt = on & (hh <= 0)
    if pt.any():
        i0, j0 = cells(pt)
        _deposit_point(acc, accv, i0, j0, m[pt] / (dx * dy),
                       None if vals is None else vals[pt], nx, ny)
    del pt
    on &= hh > 0
    for L in np.unique(lvl[on]):
        K = int(_LEVELS[L])
        sel = np.flatnonzero(on & (lvl == L))
        off = np.arange(-K, K + 1)
        ns = len(off)
        chunk = max(1, max_elements // (ns * ns))
        for a in range(0, len(sel), chunk):
            s = sel[a:a + chunk]
            i0s, j0s = cells(s)
            ih2 = 1.0 / hh[s] ** 2
            # separable: x and y offsets of the stencil, (n, ns) each
            ci = i0s[:, None] + off[None, :]
            cj = j0s[:, None] + off[None, :]
            qx2 = ((x0 + (ci + 0.5) * dx - x[s, None]) ** 2) * ih2[:, None]
            qy2 = ((y0 + (cj + 0.5) * dy - y[s, None]) ** 2) * ih2[:, None]
            q2 = qy2[:, :, None] + qx2[:, None, :]           # (n, ns_y, ns_x)
            w = _kernel_q2(q2)
            ws = w.sum(axis=(1, 2))
            empty = ws <= 0
            if empty.any():
                e = s[empty]
                _deposit_point(acc, accv, i0s[empty], j0s[empty], m[e] / (dx * dy),
                               None if vals is None else vals[e], nx, ny)
            keep = ~empty
            w = w[keep]
            w *= (m[s[keep]] / (ws[keep] * dx * dy))[:, None, None]
            okx = (ci[keep] >= 0) & (ci[keep] < nx)
            oky = (cj[keep] >= 0) & (cj[keep] < ny)
            ok = (oky[:, :, None] & okx[:, None, :]) & (w > 0)
            flat = (cj[keep][:, :, None] * nx + ci[keep][:, None, :])[ok]
            acc += np.bincount(flat, w[ok], minlength=nx * ny)
            if accv is not None:
                vk = np.broadcast_to(vals[s[keep], None, None], w.shape)
                accv += np.bincount(flat, (w * vk)[ok], minlength=nx * ny)
    sigma = acc.reshape(ny, nx)
    mean_value = None
    if accv is not None:
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_value = np.where(acc > 0, accv / acc, np.nan).reshape(ny, nx)
    return ColumnDensityMap(sigma=sigma, x_edges=x0 + dx * np.arange(nx + 1),
                            y_edges=y0 + dy * np.arange(ny + 1), axes=tuple(axes),
                            mass_in=float(acc.sum() * dx * dy), mass_total=float(m.sum()),
                            mean_value=mean_value)


def _deposit_point(acc, accv, i, j, sig, vals, nx, ny):
    ok = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
    flat = j[ok] * nx + i[ok]
    acc += np.bincount(flat, sig[ok], minlength=nx * ny)
    if accv is not None:
        accv += np.bincount(flat, sig[ok] * vals[ok], minlength=nx * ny)


@cu.code_units(extent=cu.LENGTH, centre=cu.LENGTH, width=cu.LENGTH)
def snapshot_map(snap, *, axes=(0, 1), extent=None, npix=256, centre=None, width=None,
                 history=None, sink_ids=None, select=None, values=None):
    """Column-density map of a snapshot's gas with the selections of the thesis figures.

    Parameters
    ----------
    snap : Snapshot
    axes : (int, int)
        Projected coordinates ((0, 2) = x-z for Figs. 6.2-6.4).
    extent : (x0, x1, y0, y1), optional
        Map limits [pc]; or give ``centre`` and ``width``.
    npix : int or (int, int)
    centre : (3,) array_like, optional
        Map centre [pc] (e.g. a cluster's centre of mass, Fig. 6.4).
    width : float, optional
        Map side [pc] (Fig. 6.4: 50 pc).
    history : AccretionHistory, optional
        With ``sink_ids``: map only gas still to be accreted by those sinks
        (right panels of Fig. 6.4).
    sink_ids : sequence of int, optional
    select : (N,) bool array or callable(snap) -> bool array, optional
        Any further gas selection.
    values : str, optional
        Name of a gas column component to project mass-weighted, e.g. "vy".

    Returns
    -------
    ColumnDensityMap
    """
    gas = snap.gas
    pos, m, h = gas["pos"], gas["mass"], gas["h"]
    keep = np.ones(len(m), bool)
    if sink_ids is not None:
        if history is None:
            raise ValueError("sink_ids needs the history")
        sid, tac = history.lookup(gas["id"])
        gas.release("id")
        keep &= np.isin(sid, np.asarray(list(sink_ids), dtype=np.int64)) & (tac > snap.time)
        del sid, tac
    if select is not None:
        keep &= np.asarray(select(snap) if callable(select) else select, dtype=bool)
    if extent is None and centre is not None and width is not None:
        c = np.asarray(centre, dtype=float)
        a, b = axes
        extent = (c[a] - width / 2, c[a] + width / 2, c[b] - width / 2, c[b] + width / 2)
    vals = None
    if values is not None:
        comp = {"vx": 0, "vy": 1, "vz": 2}
        vals = gas["vel"][:, comp[values]] if values in comp else gas[values]
    if not keep.all():            # a selection: copies of the selected rows only
        pos, m, h = pos[keep], m[keep], h[keep]
        vals = None if vals is None else vals[keep]
    del keep
    out = column_density(pos, m, h, axes=axes, extent=extent, npix=npix, values=vals)
    gas.release()
    return out


@cu.code_units(cluster_mass=cu.MASS)
def gas_scatter_table(snap, history, *, sink_to_cluster=None, cluster_mass=None,
                      mu=cu.MU_DEFAULT):
    """Per-gas-particle data of the scatter maps (Figs. 5.1, 5.2, 5.3, 6.5).

    Parameters
    ----------
    snap : Snapshot
        Usually t = 0.
    history : AccretionHistory
    sink_to_cluster : mapping sink_id -> cluster_id, optional
        E.g. the members of each final cluster (Fig. 6.5).
    cluster_mass : mapping cluster_id -> mass, optional
        Final cluster masses for the colour of Fig. 6.5.
    mu : float
        Mean particle mass [m_H].

    Returns
    -------
    pandas.DataFrame
        ``gas_id, x, y, z, vx, vy, vz`` (velocities relative to the centre of
        mass of all gas and sinks, Fig. 5.1), ``rho, n, mass, accreted,
        sink_id, t_acc, at_creation, is_protosink, cluster_id,
        cluster_mass``.
    """
    g = snap.gas
    gid = np.asarray(g["id"], dtype=np.int64)
    pos, vel, m, rho = g["pos"], g["vel"], g["mass"], g["rho"]
    mt = m.sum()
    vcom = (m[:, None] * vel).sum(0)
    if len(snap.sinks):
        vcom = vcom + (snap.sinks["mass"][:, None] * snap.sinks["vel"]).sum(0)
        mt = mt + snap.sinks["mass"].sum()
    vcom = vcom / mt
    sid, tac = history.lookup(gid)
    acr, prt = history.flags(gid)
    later = (sid >= 0) & (tac > snap.time)
    cl = np.full(len(gid), -1, dtype=np.int64)
    if sink_to_cluster:
        cl = np.where(later, label_array(dict(sink_to_cluster), sid), -1)
    cm = np.full(len(gid), np.nan)
    if cluster_mass:
        s = pd.Series(dict(cluster_mass), dtype=float)
        cm = np.where(cl >= 0, s.reindex(cl).to_numpy(float), np.nan)
    df = pd.DataFrame({"gas_id": gid, "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2],
                       "vx": vel[:, 0] - vcom[0], "vy": vel[:, 1] - vcom[1],
                       "vz": vel[:, 2] - vcom[2], "rho": rho,
                       "n": cu.number_density_cgs(rho, mu), "mass": m, "accreted": later,
                       "sink_id": np.where(later, sid, -1),
                       "t_acc": np.where(later, tac, np.nan), "at_creation": acr & later,
                       "is_protosink": prt & later, "cluster_id": cl, "cluster_mass": cm})
    g.release()
    cc.annotate(df, "gas_scatter")
    return df
