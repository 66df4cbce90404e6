"""Finding OB-association candidates among traced systems (thesis chapter 7).

The thesis found its association by eye: a traced system whose conserved-mass
half-mass radius fell from 10 pc to 2.5 pc by 4 Myr and then grew to 3.5 pc,
while the median tidal force on its members exceeded their self-gravity for
more than 1 Myr (0.1-0.3 Myr for the two comparison clusters) and its tidal
binding ratio (E_kin + E_tid) / |E_grav| stayed above one from 4 Myr on.
`detect_associations` applies that description to every system of a
`~clustertrace.diagnostics.SystemDiagnostics` table:

1. *maximum compactness*: the minimum of the (running-median smoothed)
   half-mass radius, conserved mass by default, at t_min (the snapshot of
   the smallest raw radius within the smoothing window of that minimum);
2. *collapse* before it: the largest radius at t <= t_min over the minimum is
   at least ``collapse_factor``;
3. *sustained expansion* after it: the largest radius after t_min over the
   minimum is at least ``expansion_factor``, and the radius stays above
   ``expansion_factor`` times the minimum for at least
   ``min_expansion_time``;
4. *tidal dominance*: after t_min, the time with the tidal binding ratio
   q_tid = (E_kin + E_tid,7.4) / |E_grav,sph| above one (``criterion =
   "q_tid"``, default), or with the median tidal / self-gravity force ratio
   above one (``"force_ratio"``), or both / either, is at least
   ``min_tidal_time``;
5. *not a bound cluster at the end*: not (median q_tid over the last
   ``final_window`` below one *and* median radius there below
   ``expansion_factor`` times the minimum), and not *absorbed*: at the last
   snapshot no single traced cluster holds ``absorbed_fraction`` of the
   members' mass while the members are less than half of that cluster's mass
   (a merger child spread through its parent is tidally disrupted, but is
   not an association).

Times are measured on the snapshots: each snapshot stands for the time
between the midpoints to its neighbours, clipped to [t_min, t_end]
(`time_above`), so a quantity above one at every snapshot after t_min
counts t_end - t_min.

Candidates are ranked by ``score = (t_tidal / min_tidal_time) x
(ln expansion / ln expansion_factor)`` (each factor is how many times its
threshold is exceeded, both >= 1 for a candidate).  For each candidate the
*comparison clusters* are the ``n_comparisons`` traced clusters nearest to
its centre at t_min among those whose sink mass then is within a factor
``comparison_mass_factor`` of the candidate's, excluding clusters made
mostly (>= 50 % by mass) of the candidate's own sinks.  Users may name their
own systems (``systems=``) and comparisons (``comparisons=``).

See docs/associations.md for the parameter choices against the thesis.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import pandas as pd

from .core import columns as cc
from .core import units as cu

__all__ = ["DetectorParameters", "AssociationResult", "CRITERIA", "EVIDENCE_UNITS",
           "running_median", "snapshot_weights", "time_above", "longest_time_above",
           "system_evidence", "final_host", "choose_comparisons", "detect_associations",
           "chosen_system"]

#: Which tidal-dominance measure decides (``DetectorParameters.criterion``).
CRITERIA = ("q_tid", "force_ratio", "both", "either")

#: Units of the evidence / candidates table.
EVIDENCE_UNITS = cc.schema("evidence")

COMPARISON_UNITS = cc.schema("comparisons")


@cu.code_units(min_expansion_time=cu.TIME, min_tidal_time=cu.TIME, final_window=cu.TIME)
@dataclass(frozen=True)
class DetectorParameters:
    """Thresholds of the association detector (thesis values in brackets).

    Parameters
    ----------
    collapse_factor : float
        Largest half-mass radius up to maximum compactness over the minimum
        [thesis 10 / 2.5 = 4]; default 1.5.
    expansion_factor : float
        Largest radius after maximum compactness over the minimum [3.5 / 2.5
        = 1.4]; default 1.25.
    min_expansion_time : float
        Time after the minimum with the radius above ``expansion_factor``
        times the minimum [about 1 Myr] [Myr]; default 0.5.
    min_tidal_time : float
        Time after the minimum with the tidal measure above one [association
        > 1 Myr, comparison clusters 0.1-0.3 Myr] [Myr]; default 0.5.
    criterion : {"q_tid", "force_ratio", "both", "either"}
        Tidal measure: the tidal binding ratio (E_kin + E_tid,7.4) /
        |E_grav,sph| (default; the thesis's Fig. 7.12, less noisy than the
        force ratio), the median tidal / self-gravity force ratio (Fig. 7.10),
        or the shorter ("both") or longer ("either") of the two times.
    final_window : float
        Length of the final stretch whose medians judge the end state [Myr];
        default 0.5.
    hmr : {"conserved", "sinks"}
        Which half-mass radius measures compactness (default conserved mass,
        as in the thesis's 10 -> 2.5 -> 3.5 pc).
    smooth : int
        Running-median window of the half-mass radius in snapshots (odd;
        1 = none); default 3, so that one-snapshot dips do not make the
        minimum.
    min_members : int
        Systems with fewer member sinks are not considered; default 6 (the
        finder's smallest cluster).
    absorbed_fraction : float
        Fraction of the members' mass in one other, larger traced cluster at
        the end that makes the system absorbed; default 0.5.
    n_comparisons : int
        Comparison clusters per candidate [2]; default 2.
    comparison_mass_factor : float
        A comparison cluster's sink mass is within this factor of the
        candidate's at maximum compactness; default 5 (the thesis compared
        with clusters of similar and of about three times the mass).
    """

    collapse_factor: float = 1.5
    expansion_factor: float = 1.25
    min_expansion_time: float = 0.5
    min_tidal_time: float = 0.5
    criterion: str = "q_tid"
    final_window: float = 0.5
    hmr: str = "conserved"
    smooth: int = 3
    min_members: int = 6
    absorbed_fraction: float = 0.5
    n_comparisons: int = 2
    comparison_mass_factor: float = 5.0

    def __post_init__(self):
        for name in ("collapse_factor", "expansion_factor", "comparison_mass_factor"):
            v = float(getattr(self, name))
            if not (v >= 1 and math.isfinite(v)):
                raise ValueError(f"{name}: expected a finite factor >= 1, got {v}")
            object.__setattr__(self, name, v)
        for name in ("min_expansion_time", "min_tidal_time", "final_window"):
            v = float(getattr(self, name))
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"{name}: expected a time >= 0 [Myr], got {v}")
            object.__setattr__(self, name, v)
        if self.criterion not in CRITERIA:
            raise ValueError(f"criterion: expected one of {CRITERIA}, got {self.criterion!r}")
        if self.hmr not in ("conserved", "sinks"):
            raise ValueError(f"hmr: expected 'conserved' or 'sinks', got {self.hmr!r}")
        if int(self.smooth) != self.smooth or self.smooth < 1 or self.smooth % 2 == 0:
            raise ValueError(f"smooth: expected an odd integer >= 1, got {self.smooth}")
        for name in ("min_members", "n_comparisons"):
            v = getattr(self, name)
            if int(v) != v or v < 0:
                raise ValueError(f"{name}: expected an integer >= 0, got {v}")
            object.__setattr__(self, name, int(v))
        if not 0 < float(self.absorbed_fraction) <= 1:
            raise ValueError(f"absorbed_fraction: expected a number in (0, 1], "
                             f"got {self.absorbed_fraction}")

    @property
    def hmr_column(self) -> str:
        """Column of the diagnostics table holding the chosen half-mass radius."""
        return "hmr_conserved" if self.hmr == "conserved" else "hmr_sinks"


@dataclass
class AssociationResult:
    """Output of `detect_associations`.

    Attributes
    ----------
    candidates : pandas.DataFrame
        The flagged systems, ranked (``rank`` 1 = best), columns
        `EVIDENCE_UNITS` plus ``comparisons`` (tuple of the comparison ids).
    evidence : pandas.DataFrame
        The same evidence for every system examined, candidates first, with
        ``reason`` naming the failed criteria of the others.
    comparisons : pandas.DataFrame
        One row per (system, comparison): ``system, rank, comparison,
        distance`` [pc] (at the system's maximum compactness), ``mass``
        [Msun], ``mass_ratio`` (comparison / system), ``chosen_by``
        (``"auto"`` or ``"user"``).
    parameters : dict
        The `DetectorParameters` used.
    """

    candidates: pd.DataFrame
    evidence: pd.DataFrame
    comparisons: pd.DataFrame
    parameters: dict = field(default_factory=dict)

    def comparisons_of(self, system) -> list:
        """Comparison clusters of one system, nearest first."""
        c = self.comparisons[self.comparisons["system"] == system].sort_values("rank")
        return c["comparison"].tolist()


# --------------------------------------------------------------------------
# time series helpers
# --------------------------------------------------------------------------
def running_median(values, window):
    """Centred running median ignoring NaN (windows shrink at the ends).

    Parameters
    ----------
    values : (N,) array_like
    window : int
        Odd window length in samples (1 returns a copy).

    Returns
    -------
    (N,) ndarray
        NaN where the input is NaN (a NaN is never filled in).
    """
    x = np.asarray(values, dtype=float)
    if window <= 1 or x.size == 0:
        return x.copy()
    h = window // 2
    out = np.full(x.shape, np.nan)
    for i in np.flatnonzero(np.isfinite(x)):
        w = x[max(0, i - h): i + h + 1]
        out[i] = np.median(w[np.isfinite(w)])
    return out


@cu.code_units(times=cu.TIME, start=cu.TIME)
def snapshot_weights(times, start):
    """Time each snapshot stands for within [start, t_last] [Myr].

    Snapshot k stands for the interval between the midpoints to its
    neighbours (the first and last snapshot: from/to themselves), clipped to
    [start, t_last]; the weights sum to t_last - start.

    Parameters
    ----------
    times : (N,) array_like
        Increasing snapshot times [Myr].
    start : float
        Start of the window [Myr].
    """
    t = np.asarray(times, dtype=float)
    if t.size == 0:
        return t.copy()
    mid = 0.5 * (t[1:] + t[:-1])
    lo = np.maximum(np.concatenate([[t[0]], mid]), start)
    hi = np.concatenate([mid, [t[-1]]])
    return np.clip(hi - lo, 0.0, None)


@cu.code_units(times=cu.TIME, start=cu.TIME)
def time_above(times, values, threshold, start):
    """Total time after ``start`` with ``values`` above ``threshold`` [Myr].

    NaN values count as not above.  See `snapshot_weights`.
    """
    v = np.asarray(values, dtype=float)
    w = snapshot_weights(times, start)
    with np.errstate(invalid="ignore"):
        return float(w[v > threshold].sum())


@cu.code_units(times=cu.TIME, start=cu.TIME)
def longest_time_above(times, values, threshold, start):
    """Longest unbroken stretch after ``start`` with ``values`` above ``threshold`` [Myr]."""
    v = np.asarray(values, dtype=float)
    w = snapshot_weights(times, start)
    best = run = 0.0
    with np.errstate(invalid="ignore"):
        above = (v > threshold) & (w > 0)
    for a, wk in zip(above, w):
        run = run + wk if a else 0.0
        best = max(best, run)
    return float(best)


# --------------------------------------------------------------------------
# evidence of one system
# --------------------------------------------------------------------------
def _nan_evidence(system, n_members, reason):
    ev = {k: np.nan for k in EVIDENCE_UNITS}
    ev.update(system=system, n_members=int(n_members), ends_bound=False, absorbed=False,
              collapsed=False, expanded=False, tidally_dominated=False, candidate=False,
              duplicate_of=None, score=0.0, rank=np.nan, reason=reason, host_cluster=-1)
    return ev


def system_evidence(rows, parameters=None, *, n_members=None):
    """Evidence of the association criteria for one system.

    Parameters
    ----------
    rows : pandas.DataFrame
        The system's rows of the diagnostics table
        (`~clustertrace.diagnostics.SystemDiagnostics.systems`): ``time,
        snapshot, hmr_conserved, hmr_sinks, q_tid_sph, q_kin_sph,
        median_tidal_ratio, m_sinks, m_conserved``.
    parameters : DetectorParameters, optional
        Thresholds; default `DetectorParameters()`.
    n_members : int, optional
        Size of its member set (default: the largest ``n_members`` seen).

    Returns
    -------
    dict
        The `EVIDENCE_UNITS` entries except ``host_cluster, host_fraction,
        absorbed, duplicate_of, rank`` (set by `detect_associations`);
        ``candidate`` here ignores absorption.
    """
    p = parameters or DetectorParameters()
    r = rows.sort_values("time")
    system = r["system"].iloc[0] if len(r) else None
    nm = int(r["n_members"].max()) if n_members is None and len(r) else int(n_members or 0)
    if nm < p.min_members:
        return _nan_evidence(system, nm, f"fewer than {p.min_members} member sinks ({nm})")
    t = r["time"].to_numpy(float)
    raw = r[p.hmr_column].to_numpy(float)
    h = running_median(raw, p.smooth)
    ok = np.isfinite(h)
    if not ok.any():
        return _nan_evidence(system, nm, "half-mass radius never defined")
    kmin = _compactness_index(raw, h, p.smooth)
    t_min, h_min = float(t[kmin]), float(h[kmin])
    before, after = h[:kmin + 1], h[kmin:]
    h_before = float(np.nanmax(before))
    h_after = float(np.nanmax(after))
    t_after = float(t[kmin + int(np.nanargmax(after))])
    q_tid = r["q_tid_sph"].to_numpy(float)
    force = r["median_tidal_ratio"].to_numpy(float)
    t_q = time_above(t, q_tid, 1.0, t_min)
    t_f = time_above(t, force, 1.0, t_min)
    if p.criterion == "q_tid":
        t_tid, longest = t_q, longest_time_above(t, q_tid, 1.0, t_min)
    elif p.criterion == "force_ratio":
        t_tid, longest = t_f, longest_time_above(t, force, 1.0, t_min)
    else:
        pick = min if p.criterion == "both" else max
        t_tid = pick(t_q, t_f)
        longest = pick(longest_time_above(t, q_tid, 1.0, t_min),
                       longest_time_above(t, force, 1.0, t_min))
    fin = t >= t[-1] - p.final_window
    q_tid_final = _nanmedian(q_tid[fin])
    q_kin_final = _nanmedian(r["q_kin_sph"].to_numpy(float)[fin])
    h_final = _nanmedian(h[fin])
    collapse = h_before / h_min if h_min > 0 else np.inf
    expansion = h_after / h_min if h_min > 0 else np.inf
    t_exp = time_above(t, h, p.expansion_factor * h_min, t_min)
    ends_bound = bool(q_tid_final < 1 and h_final < p.expansion_factor * h_min)
    collapsed = bool(collapse >= p.collapse_factor)
    expanded = bool(expansion >= p.expansion_factor and t_exp >= p.min_expansion_time
                    and kmin < len(t) - 1)
    tidal = bool(t_tid >= p.min_tidal_time and t_tid > 0)
    reasons = []
    if not collapsed:
        reasons.append(f"no collapse (factor {collapse:.3g} < {p.collapse_factor:g})")
    if not expanded:
        reasons.append(f"no sustained expansion (factor {expansion:.3g}, "
                       f"{t_exp:.3g} Myr expanded)")
    if not tidal:
        reasons.append(f"tides dominate only {t_tid:.3g} Myr (< {p.min_tidal_time:g})")
    if ends_bound:
        reasons.append(f"ends bound (q_tid {q_tid_final:.3g}, radius "
                       f"{h_final / h_min:.3g} x minimum)")
    m_s = float(r["m_sinks"].iloc[kmin])
    score = (max(0.0, t_tid / p.min_tidal_time) if p.min_tidal_time > 0 else t_tid) * \
        max(0.0, math.log(expansion) / math.log(p.expansion_factor)
            if p.expansion_factor > 1 else expansion - 1.0)
    ev = _nan_evidence(system, nm, "; ".join(reasons))
    ev.update(snapshot_min=int(r["snapshot"].iloc[kmin]), t_min=t_min, hmr_min=h_min,
              m_sinks_min=m_s, m_conserved_min=float(r["m_conserved"].iloc[kmin]),
              hmr_before_max=h_before, collapse_factor=collapse, hmr_after_max=h_after,
              t_after_max=t_after, expansion_factor=expansion, t_expanded=t_exp,
              t_tidal_q=t_q, t_tidal_force=t_f, t_tidal=t_tid, longest_tidal=longest,
              q_tid_max=float(np.nanmax(q_tid[kmin:])) if np.isfinite(q_tid[kmin:]).any()
              else np.nan,
              q_tid_final=q_tid_final, q_kin_final=q_kin_final, hmr_final=h_final,
              ends_bound=ends_bound, collapsed=collapsed, expanded=expanded,
              tidally_dominated=tidal,
              candidate=bool(collapsed and expanded and tidal and not ends_bound),
              score=float(score) if np.isfinite(score) else 0.0)
    return ev


def _compactness_index(raw, smooth, window):
    """Snapshot of maximum compactness: the minimum of the smoothed radius,
    moved to the smallest raw radius within the smoothing window around it (a
    running median turns a sharp V-shaped minimum into two equal values)."""
    ok = np.flatnonzero(np.isfinite(smooth))
    k = int(ok[np.argmin(smooth[ok])])
    h = window // 2
    lo, hi = max(0, k - h), min(len(raw), k + h + 1)
    near = np.arange(lo, hi)
    near = near[np.isfinite(raw[near]) & np.isfinite(smooth[near])]
    return int(near[np.argmin(raw[near])]) if len(near) else k


def _nanmedian(x):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else float("nan")


# --------------------------------------------------------------------------
# end state and comparisons (need the tracer)
# --------------------------------------------------------------------------
def final_host(trace, members, final_sinks):
    """The traced cluster holding most of a system's mass at the last snapshot.

    Parameters
    ----------
    trace : TraceResult
        Its last snapshot must be the diagnostics' last snapshot.
    members : (K,) array_like of int
        The system's sink ids.
    final_sinks : pandas.DataFrame
        ``sink_id, mass`` of every sink at the last snapshot.

    Returns
    -------
    host : int
        Traced cluster id (-1 if no member is clustered).
    fraction : float
        Members' mass in it / members' mass present.
    share : float
        Members' mass in it / its whole sink mass.
    """
    lab = trace.labels[-1]
    mass = pd.Series(final_sinks["mass"].to_numpy(float),
                     index=final_sinks["sink_id"].to_numpy(np.int64))
    ids = np.asarray(members, np.int64)
    present = ids[np.isin(ids, mass.index.to_numpy())]
    m_present = float(mass.reindex(present).sum())
    if not len(present) or m_present <= 0:
        return -1, float("nan"), float("nan")
    cl = lab.reindex(present).fillna(-1).to_numpy(np.int64)
    mm = mass.reindex(present).to_numpy(float)
    if not (cl >= 0).any():
        return -1, 0.0, float("nan")
    hosts, inv = np.unique(cl[cl >= 0], return_inverse=True)
    per = np.bincount(inv, weights=mm[cl >= 0])
    j = int(np.argmax(per))
    host = int(hosts[j])
    all_ids = lab.index.to_numpy(np.int64)[lab.to_numpy() == host]
    host_mass = float(mass.reindex(all_ids).fillna(0.0).sum())
    return host, float(per[j] / m_present), float(per[j] / host_mass) if host_mass > 0 \
        else float("nan")


def _cluster_table_at(diag, trace, snapshot):
    """Traced clusters (or, without a trace, the systems) at one snapshot.

    Returns a DataFrame ``id, mass, x, y, z`` and a function giving, for a
    member set, the fraction of each entry's mass made of those members.
    """
    if trace is not None:
        tr = trace.tracks[trace.tracks["snapshot"] == snapshot]
        tab = pd.DataFrame({"id": tr["cluster"].to_numpy(), "mass": tr["mass"].to_numpy(float),
                            "x": tr["x"].to_numpy(float), "y": tr["y"].to_numpy(float),
                            "z": tr["z"].to_numpy(float)})
        lab = trace.labels[snapshot]
        mem = diag.members
        at = mem[(mem["snapshot"] == snapshot) & mem["formed"]].drop_duplicates("sink_id")
        mass = pd.Series(at["mass"].to_numpy(float), index=at["sink_id"].to_numpy(np.int64))

        def share(ids):
            ids = np.asarray(ids, np.int64)
            ids = ids[np.isin(ids, lab.index.to_numpy())]
            cl = lab.reindex(ids).to_numpy(np.int64)
            m = mass.reindex(ids).fillna(0.0).to_numpy(float)
            own = {int(c): float(m[cl == c].sum()) for c in np.unique(cl[cl >= 0])}
            return np.array([own.get(int(c), 0.0) / mc if mc > 0 else 0.0
                             for c, mc in zip(tab["id"], tab["mass"])])
        return tab, share
    rows = diag.systems[diag.systems["snapshot"] == snapshot]
    tab = pd.DataFrame({"id": rows["system"].to_numpy(), "mass": rows["m_sinks"].to_numpy(float),
                        "x": rows["x"].to_numpy(float), "y": rows["y"].to_numpy(float),
                        "z": rows["z"].to_numpy(float)})

    def share(ids):
        ids = np.asarray(ids, np.int64)
        out = []
        for s in tab["id"]:
            other = diag.member_sets[s]
            n = min(len(other), len(ids))
            out.append(np.isin(other, ids).sum() / n if n else 0.0)
        return np.asarray(out, float)
    return tab, share


def _centre_at(rows, snapshot):
    row = rows[rows["snapshot"] == snapshot].iloc[0]
    c = row[["x", "y", "z"]].to_numpy(float)
    if not np.isfinite(c).all():
        c = row[["x_cons", "y_cons", "z_cons"]].to_numpy(float)
    m = float(row["m_sinks"]) if row["m_sinks"] > 0 else float(row["m_conserved"])
    return c, m


def choose_comparisons(diag, system, snapshot, *, trace=None, parameters=None, user=None):
    """Comparison clusters of one system at one snapshot.

    Parameters
    ----------
    diag : SystemDiagnostics
    system
        The system (a key of ``diag.member_sets``).
    snapshot : int
        Snapshot index (the system's maximum compactness).
    trace : TraceResult, optional
        Candidates are its traced clusters (``tracks``); without it, the
        other systems of ``diag``.
    parameters : DetectorParameters, optional
        ``n_comparisons`` and ``comparison_mass_factor``.
    user : sequence, optional
        The comparisons to use instead (ids of traced clusters, or systems
        without a trace); distance and mass are filled in where known.

    Returns
    -------
    pandas.DataFrame
        `COMPARISON_UNITS` columns, nearest first.  Rule (``chosen_by`` =
        ``"auto"``): entries whose sink mass is within a factor
        ``comparison_mass_factor`` of the system's (sinks at that snapshot;
        conserved mass before any member formed), not made for half or more
        of the system's own sinks, the ``n_comparisons`` nearest to its
        centre of mass (ties to the lower id).
    """
    p = parameters or DetectorParameters()
    rows = diag.of(system)
    centre, mass = _centre_at(rows, snapshot)
    tab, share = _cluster_table_at(diag, trace, snapshot)
    tab = tab.assign(distance=np.linalg.norm(tab[["x", "y", "z"]].to_numpy(float) - centre,
                                             axis=1),
                     mass_ratio=tab["mass"].to_numpy(float) / mass if mass > 0 else np.nan)
    if user is not None:
        user = list(user)
        known = tab.set_index("id")
        sel = pd.DataFrame({"comparison": user})
        sel["distance"] = [float(known.loc[c, "distance"]) if c in known.index else np.nan
                           for c in user]
        sel["mass"] = [float(known.loc[c, "mass"]) if c in known.index else np.nan
                       for c in user]
        sel["mass_ratio"] = [float(known.loc[c, "mass_ratio"]) if c in known.index else np.nan
                             for c in user]
        chosen_by = "user"
    else:
        own = share(diag.member_sets[system])
        f = p.comparison_mass_factor
        keep = (own < 0.5) & (tab["mass_ratio"] >= 1.0 / f) & (tab["mass_ratio"] <= f)
        if trace is None:
            keep &= tab["id"].to_numpy() != system
        sel = tab[keep.to_numpy()].sort_values(["distance", "id"]).head(p.n_comparisons)
        sel = sel.rename(columns={"id": "comparison"})[["comparison", "distance", "mass",
                                                        "mass_ratio"]]
        chosen_by = "auto"
    sel = sel.reset_index(drop=True)
    out = pd.DataFrame({"system": [system] * len(sel), "rank": np.arange(1, len(sel) + 1),
                        "comparison": sel["comparison"].tolist(),
                        "distance": sel["distance"].to_numpy(float),
                        "mass": sel["mass"].to_numpy(float),
                        "mass_ratio": sel["mass_ratio"].to_numpy(float),
                        "chosen_by": chosen_by})
    return cc.annotate(out, "comparisons")


# --------------------------------------------------------------------------
# the detector
# --------------------------------------------------------------------------
def _check_trace(trace, diag):
    times = np.unique(diag.systems["time"].to_numpy(float))
    if len(trace.times) != len(times) or not np.allclose(trace.times, times, rtol=1e-9,
                                                         atol=1e-12):
        raise ValueError(f"trace: expected the snapshots of the diagnostics ({len(times)} "
                         f"times {times[:1]}..{times[-1:]} Myr), got {len(trace.times)} "
                         "snapshots; trace and diagnose the same series")


def _overlap(a, b):
    n = min(len(a), len(b))
    return np.isin(a, b).sum() / n if n else 0.0


def _mark_duplicates(ev, member_sets):
    """Among candidates sharing half their sinks, keep the most massive."""
    cand = ev[ev["candidate"]].sort_values(["m_conserved_min", "score"],
                                           ascending=[False, False], kind="stable")
    kept = []
    for i, row in cand.iterrows():
        dup = next((k for k in kept if _overlap(member_sets[row["system"]],
                                                member_sets[k]) >= 0.5), None)
        if dup is None:
            kept.append(row["system"])
        else:
            ev.at[i, "candidate"] = False
            ev.at[i, "duplicate_of"] = dup
            ev.at[i, "reason"] = f"shares half its sinks with candidate {dup!r}"
    return ev


def detect_associations(diagnostics, trace=None, *, parameters=None, systems=None,
                        comparisons=None) -> AssociationResult:
    """Flag and rank association candidates among the diagnosed systems.

    Parameters
    ----------
    diagnostics : SystemDiagnostics
        Output of `clustertrace.diagnostics.system_diagnostics` (e.g. for
        every traced cluster, `clustertrace.diagnostics.traced_systems`).
    trace : TraceResult, optional
        The tracing of the same series: comparison clusters are chosen among
        its traced clusters and absorption into another cluster is checked at
        the last snapshot.  Without it, comparisons are chosen among the
        diagnosed systems and absorption is not checked.
    parameters : DetectorParameters, optional
        Thresholds (module docstring); default `DetectorParameters()`.
    systems : sequence, optional
        Examine only these systems (user-named or traced); comparisons are
        then chosen for each of them, flagged or not.
    comparisons : mapping, optional
        System -> sequence of comparison ids, overriding the automatic choice.

    Returns
    -------
    AssociationResult
        Ranked ``candidates``, the ``evidence`` of every system examined,
        ``comparisons`` (for every candidate, every system in ``systems`` and
        every key of ``comparisons``).
    """
    p = parameters or DetectorParameters()
    diag = diagnostics
    if trace is not None:
        _check_trace(trace, diag)
    names = list(diag.member_sets) if systems is None else list(systems)
    unknown = [s for s in names if s not in diag.member_sets]
    if unknown:
        raise ValueError(f"systems: {unknown} are not in the diagnostics "
                         f"(diagnosed: {list(diag.member_sets)})")
    comparisons = dict(comparisons or {})
    unknown = [s for s in comparisons if s not in diag.member_sets]
    if unknown:
        raise ValueError(f"comparisons: systems {unknown} are not in the diagnostics")
    evid = []
    for s in names:
        ev = system_evidence(diag.of(s), p, n_members=len(diag.member_sets[s]))
        ev["system"] = s
        if trace is not None:
            host, frac, share = final_host(trace, diag.member_sets[s], diag.final_sinks)
            absorbed = bool(host >= 0 and frac >= p.absorbed_fraction and share < 0.5)
            ev.update(host_cluster=host, host_fraction=frac, absorbed=absorbed)
            if absorbed:
                note = (f"absorbed by traced cluster {host} ({100 * frac:.0f} % of its "
                        "mass in it at the end)")
                ev.update(candidate=False,
                          reason="; ".join(x for x in (ev["reason"], note) if x))
        evid.append(ev)
    ev = pd.DataFrame(evid, columns=list(EVIDENCE_UNITS))
    ev = _mark_duplicates(ev, diag.member_sets)
    ev["_order"] = np.arange(len(ev))
    ev = ev.sort_values(["candidate", "score", "_order"], ascending=[False, False, True],
                        kind="stable").drop(columns="_order").reset_index(drop=True)
    ev["rank"] = np.where(ev["candidate"], np.arange(1, len(ev) + 1), np.nan)
    want = [s for s in ev.loc[ev["candidate"], "system"]]
    if systems is not None:
        want += [s for s in names if s not in want]
    want += [s for s in comparisons if s not in want]
    comp = []
    for s in want:
        row = ev[ev["system"] == s]
        snap = row["snapshot_min"].iloc[0] if len(row) else np.nan
        if not np.isfinite(snap):
            snap = int(diag.of(s)["snapshot"].iloc[-1])
        comp.append(choose_comparisons(diag, s, int(snap), trace=trace, parameters=p,
                                       user=comparisons.get(s)))
    comp_df = (pd.concat(comp, ignore_index=True) if comp else
               pd.DataFrame(columns=list(COMPARISON_UNITS)))
    cc.annotate(comp_df, "comparisons")
    cand = ev[ev["candidate"]].copy().reset_index(drop=True)
    cand["comparisons"] = [tuple(comp_df.loc[comp_df["system"] == s, "comparison"])
                           for s in cand["system"]]
    cc.annotate(ev, "evidence")
    cc.annotate(cand, "candidates")
    return AssociationResult(cand, ev, comp_df, asdict(p))


def chosen_system(evidence, system=None):
    """The system chapter 7 shows: the named one, else the top-ranked candidate,
    else (none flagged) the best-scoring system examined.

    Parameters
    ----------
    evidence : pandas.DataFrame
        `AssociationResult.evidence` (columns ``system, candidate, score``).
    system : optional
        A system named by the user (need not be in ``evidence``).

    Returns
    -------
    (system, flagged, row)
        The system, whether the detector flagged it, and its evidence row
        (pandas.Series, or None when the named system was not examined).
    """
    ev = evidence if evidence is not None else pd.DataFrame()
    if system is not None:
        row = ev[ev["system"] == system] if len(ev) else ev
        if not len(row):
            return system, False, None
        return system, bool(row["candidate"].iloc[0]), row.iloc[0]
    if not len(ev):
        raise ValueError("no system was examined by the detector; name the system to show")
    best = ev.sort_values(["candidate", "score"], ascending=[False, False],
                          kind="stable").iloc[0]
    return best["system"], bool(best["candidate"]), best
