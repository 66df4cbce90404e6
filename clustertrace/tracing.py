"""Tracing clusters through time into merger trees (thesis 4.2).

`trace` finds clusters independently at every snapshot
(`clustertrace.find_clusters`), connects each snapshot to the next by sink
mass, optionally smooths the memberships over a window of snapshots, and
reports the six events of thesis 4.2.2, the merger tree (a
`networkx.DiGraph`), per-cluster tracks and lifetimes.

Connecting snapshots i and i+1 (the overlap O[A, B] is the mass of the sinks,
matched by id, that are in cluster A at i and in cluster B at i+1):

``direction="forward"``
    The main descendant of A is the B holding most of A's sink mass (masses
    at i).  A B that is the main descendant of one A continues A's identity;
    of several A, it is a merger and the most massive parent (mass at i)
    keeps its identity; of none, it is a split (from the A giving it most
    mass) or, if no cluster at i gave it mass, a formation.  An A that is
    the main descendant of no B and gives no mass to any cluster dissolves.
``direction="backward"`` (the thesis choice)
    The main progenitor of B is the A holding most of B's sink mass (masses
    at i+1).  An A that is the main progenitor of one B continues in it; of
    several, it splits and the B with most of its mass keeps its identity; of
    none, it merged into the B that got most of its mass, or dissolved if
    none did.  A B with no progenitor forms.

A merger is major when the child's contribution (its sinks' mass in the
merged cluster, at i+1) exceeds ``major_fraction`` (30 %) of the merged
cluster's mass, minor otherwise.  Sink events: a sink unclustered (or not yet
existing) at i and in a cluster that continues from i to i+1 is an accretion
onto it; a sink in a continuing cluster at i and unclustered at i+1 an
ejection.  Sinks moving between clusters are part of the merger/split events
(or, between two continuing clusters, only an edge of the tree).

Smoothing (``smooth_window`` = w >= 2): a sink in traced cluster C at i and
at i + g + 1 (g <= w - 1) and unclustered in between (or, with
``smooth_from_other``, in other clusters) is put back in C at the missing
snapshots, provided C exists there; the snapshots are then connected again
from the smoothed memberships.  ``smooth_window`` = 2 is the thesis example
(i and i+2); 0 or 1 switches smoothing off.
"""
from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
import pandas as pd

from .core import columns as cc
from .core import units as cu
from .finder import find_clusters
from .core.atomic import atomic_path
from .core.snapshot import Snapshot
from .sink_identity import merged_mask

__all__ = ["trace", "trace_labels", "TraceResult", "EVENT_KINDS", "THESIS_EVENT_KINDS",
           "DEFAULT_GAP"]

#: the six events of thesis 4.2.2
THESIS_EVENT_KINDS = ("merger", "split", "formation", "dissolution", "accretion", "ejection")
#: ... and a sink moving from one cluster to another outside a merger or split
EVENT_KINDS = THESIS_EVENT_KINDS + ("transfer",)
EVENT_COLUMNS = ["kind", "snapshot", "time", "t_before", "cluster", "other", "sink",
                 "mass", "mass_cluster", "mass_other", "fraction", "major", "new_sink"]
BUDGET_COLUMNS = ["snapshot", "time", "t_before", "cluster", "mass_before", "mass_after",
                  "growth", "accreted", "transferred_in", "merged_in", "ejected",
                  "transferred_out", "split_off", "vanished", "residual"]
BRIDGE_COLUMNS = ["cluster", "last_snapshot", "snapshot", "t_last", "time", "n_missing",
                  "mass_before", "mass_after", "mass_back"]
#: default of ``gap``: snapshots a cluster may be missing and keep its identity
DEFAULT_GAP = 2


@dataclass
class _Step:
    """One snapshot: sinks sorted by id, and cluster labels."""

    time: float
    ids: np.ndarray
    pos: np.ndarray
    vel: np.ndarray | None
    mass: np.ndarray
    raw: np.ndarray          # finder labels
    labels: np.ndarray = None  # traced ids (after linking)


@dataclass
class TraceResult:
    """The clusters of a snapshot series traced through time.

    Attributes
    ----------
    times : ndarray
        Snapshot times [Myr].
    labels : list of pandas.Series
        Per snapshot, the traced cluster id of every sink (index: sink id;
        -1 unclustered), after smoothing.
    raw_labels : list of pandas.Series
        Per snapshot, the labels the finder gave (before tracing/smoothing).
    events : pandas.DataFrame
        One row per event (columns in ``EVENT_COLUMNS``): ``kind`` (one of
        `EVENT_KINDS`), ``snapshot`` (i+1) and ``time`` [Myr] at which the
        event is first seen, ``t_before`` (time of i), ``cluster`` (the
        cluster concerned: the merged cluster, the new cluster of a split or
        formation, the dissolved cluster, the cluster gaining or losing a
        sink), ``other`` (the child of a merger, the parent of a split, -1
        otherwise), ``sink`` (sink id of accretion/ejection, else -1),
        ``mass`` [Msun] (child's contribution / new cluster's mass / dissolved
        cluster's mass / sink mass), ``mass_cluster`` and ``mass_other``
        (masses of the two clusters at i), ``fraction`` (merger: child
        contribution / merged mass), ``major`` (merger only), ``new_sink``.
    tree : networkx.DiGraph
        Nodes ``(cluster, snapshot)`` with ``mass`` [Msun], ``n_members``,
        ``x, y, z`` [pc], ``time`` [Myr]; edges from i to i+1 with ``mass``
        (sink mass passed on, at i+1) and ``kind`` ("continuation", "merger",
        "split", "transfer": sinks passed between two clusters that both go
        on, e.g. part of A joining B while the rest of A survives, or
        "bridge").  A cluster missing for up to ``gap`` snapshots has nodes
        there with ``bridged=True`` and no mass (NaN, ``n_members`` 0), joined
        by "bridge" edges whose ``mass`` is the sink mass that came back;
        one whose sinks come back inside another cluster within ``gap``
        snapshots has its bridged nodes end in a "merger" edge (a late
        merger, recorded in ``events`` where the sinks return); every other
        node has ``bridged=False``.
    tracks : pandas.DataFrame
        Tidy table ``cluster, snapshot, time, mass, n_members, x, y, z, vx,
        vy, vz``.
    lifetimes : pandas.DataFrame
        Per cluster: ``t_start``, ``t_end`` (first and last time seen),
        ``lifetime`` = t_end - t_start [Myr] along its main branch (its
        identity), ``n_snapshots`` (seen), ``n_bridged`` (missing snapshots
        bridged), ``start`` ("formation", "split" or "initial"), ``end``
        ("merger", "dissolution" or "survives"), ``peak_mass``.
    budget : pandas.DataFrame
        The mass budget of every cluster that goes on from one snapshot to
        the next (or across a bridge, from the snapshot last seen), columns
        ``BUDGET_COLUMNS`` [Msun]: ``mass_after - mass_before = growth +
        accreted + transferred_in + merged_in - ejected - transferred_out -
        split_off - vanished`` (``residual``: zero up to rounding).  Each
        term is a sum over the sinks of the corresponding events (growth:
        the mass the sinks that stayed gained; vanished: sinks absorbed by
        other sinks), so every change of a cluster's mass is explained.
    bridges : pandas.DataFrame
        One row per gap bridged (``BRIDGE_COLUMNS``): the cluster, the
        snapshot it was last seen at and the one it came back at, the
        number of snapshots missing, its mass before and after, and the
        mass of its sinks that came back.
    parameters : dict
        The tracing and finder parameters used.
    """

    times: np.ndarray
    labels: list
    raw_labels: list
    events: pd.DataFrame
    tree: nx.DiGraph
    tracks: pd.DataFrame
    lifetimes: pd.DataFrame
    budget: pd.DataFrame = None
    bridges: pd.DataFrame = None
    parameters: dict = field(default_factory=dict)

    def events_of(self, kind):
        """Events of one kind."""
        if kind not in EVENT_KINDS:
            raise ValueError(f"kind: expected one of {EVENT_KINDS}, got {kind!r}")
        return self.events[self.events["kind"] == kind].reset_index(drop=True)

    def _export_graph(self):
        g = nx.DiGraph()
        for (c, s), d in self.tree.nodes(data=True):
            g.add_node(f"c{c}_s{s}", cluster=int(c), snapshot=int(s),
                       **{k: float(v) if k != "n_members" else int(v) for k, v in d.items()})
        for (a, b, d) in self.tree.edges(data=True):
            g.add_edge(f"c{a[0]}_s{a[1]}", f"c{b[0]}_s{b[1]}", mass=float(d["mass"]),
                       kind=str(d["kind"]))
        return g

    def to_graphml(self, path):
        """Write the merger tree as GraphML (node names ``c<cluster>_s<snapshot>``).

        Written to a temporary file in the same folder, then renamed.
        """
        g = self._export_graph()
        _atomic_write(path, lambda f: nx.write_graphml(g, f), binary=True)

    def to_json(self, path):
        """Write the merger tree (node-link form) and the events as JSON.

        Written to a temporary file in the same folder, then renamed.
        """
        g = self._export_graph()
        data = {"tree": nx.node_link_data(g, edges="links"),
                "events": json.loads(self.events.to_json(orient="records")),
                "times_myr": self.times.tolist(),
                "parameters": {k: (v if isinstance(v, (int, float, str, bool, type(None)))
                                   else str(v)) for k, v in self.parameters.items()}}
        _atomic_write(path, lambda f: json.dump(data, f, indent=1), binary=False)


def _atomic_write(path, writer, binary):
    with atomic_path(path) as tmp, open(tmp, "wb" if binary else "w") as f:
        writer(f)


# --------------------------------------------------------------------------
def _read_step(snap, find_kwargs, ids=None):
    """Sinks of one snapshot, sorted by id, with the finder's labels.

    ``ids`` replaces the file's sink ids (reconstructed identities).  Sinks a
    code keeps in their slot after a sink-sink merger (``merged``) are left
    out.
    """
    s = snap.sinks
    if len(s) == 0:
        z = np.zeros(0)
        return _Step(snap.time, np.zeros(0, np.int64), np.zeros((0, 3)), None, z,
                     np.zeros(0, np.int64))
    if ids is None:
        ids = np.asarray(s["id"], np.int64)
    live = ~merged_mask(s)
    ids = np.asarray(ids, np.int64)[live]
    order = np.argsort(ids, kind="stable")
    pos = np.asarray(s["pos"], float)[live][order]
    mass = np.asarray(s["mass"], float)[live][order]
    vel = np.asarray(s["vel"], float)[live][order] if "vel" in s else None
    res = find_clusters(pos, mass, vel, **find_kwargs)
    return _Step(snap.time, ids[order], pos, vel, mass, res.labels.copy())


def _overlap(a: _Step, la, b: _Step, lb, use_mass_of):
    """Overlap masses between clusters of a (labels la) and b (labels lb).

    Returns a dict {(A, B): mass} over pairs with A >= 0 and B >= 0, with the
    masses of the sinks at a (``use_mass_of="a"``) or at b.
    """
    common, ia, ib = np.intersect1d(a.ids, b.ids, assume_unique=True, return_indices=True)
    A, B = la[ia], lb[ib]
    m = a.mass[ia] if use_mass_of == "a" else b.mass[ib]
    sel = (A >= 0) & (B >= 0)
    if not sel.any():
        return {}
    A, B, m = A[sel], B[sel], m[sel]
    nb = int(B.max()) + 1
    code = A * nb + B
    uniq, inv = np.unique(code, return_inverse=True)
    sums = np.bincount(inv, weights=m)
    return {(int(c // nb), int(c % nb)): float(v) for c, v in zip(uniq, sums)}


def _cluster_masses(step: _Step, lab):
    sel = lab >= 0
    if not sel.any():
        return {}
    uniq, inv = np.unique(lab[sel], return_inverse=True)
    sums = np.bincount(inv, weights=step.mass[sel])
    return {int(c): float(v) for c, v in zip(uniq, sums)}


def _argmax_by(pairs, key_index):
    """For pairs {(A, B): m}, the best partner of each A (key_index 0) or B (1):
    most mass, ties to the lower label."""
    best = {}
    for (A, B), m in pairs.items():
        k, other = (A, B) if key_index == 0 else (B, A)
        cur = best.get(k)
        if cur is None or m > cur[1] or (m == cur[1] and other < cur[0]):
            best[k] = (other, m)
    return {k: v[0] for k, v in best.items()}


def _link(a: _Step, la, b: _Step, lb, direction):
    """Identity of the clusters of b given traced ids la of a.

    ``la`` are traced ids at a; ``lb`` are any labels at b.  Returns
    (mapping label_b -> traced id, or None for a cluster that needs a new id
    (formation or split), and the structural info of the step).
    """
    ma = _cluster_masses(a, la)
    mb = _cluster_masses(b, lb)
    ov_a = _overlap(a, la, b, lb, "a")
    ov_b = _overlap(a, la, b, lb, "b")
    mapping, kind_b, parent_b = {}, {}, {}
    merged_into, dissolved = {}, []
    if direction == "forward":
        desc = _argmax_by(ov_a, 0)            # main descendant of each A
        parents = {}
        for A, B in desc.items():
            parents.setdefault(B, []).append(A)
        src = _argmax_by(ov_a, 1)             # A giving most mass to each B
        for B in sorted(mb):
            ps = parents.get(B, [])
            if ps:
                keep = max(ps, key=lambda A: (ma.get(A, 0.0), -A))
                mapping[B] = keep
                kind_b[B] = "continuation"
                for A in ps:
                    if A != keep:
                        merged_into[A] = B
            else:
                mapping[B] = None
                if B in src:
                    kind_b[B] = "split"
                    parent_b[B] = src[B]
                else:
                    kind_b[B] = "formation"
        dissolved = [A for A in sorted(ma) if A not in desc]
    else:
        prog = _argmax_by(ov_b, 1)            # main progenitor of each B
        children = {}
        for B, A in prog.items():
            children.setdefault(A, []).append(B)
        for A, bs in children.items():
            keep = max(bs, key=lambda B: (ov_b.get((A, B), 0.0), -B))
            mapping[keep] = A
            kind_b[keep] = "continuation"
            for B in bs:
                if B != keep:
                    kind_b[B] = "split"
                    parent_b[B] = A
        for B in sorted(mb):
            if B not in prog:
                kind_b[B] = "formation"
            mapping.setdefault(B, None)
        dest = _argmax_by(ov_a, 0)            # B getting most of each A's mass
        for A in sorted(ma):
            if A in children:
                continue
            if A in dest:
                merged_into[A] = dest[A]
            else:
                dissolved.append(A)
    info = dict(ma=ma, mb=mb, kind_b=kind_b, parent_b=parent_b, merged_into=merged_into,
                dissolved=dissolved, ov_b=ov_b, bridged={})
    return mapping, info


def _home(d, b: _Step, lb, together):
    """Where the sinks of dormant cluster ``d`` are at step b (labels ``lb``).

    Returns ``(home, by_b)``: the label of the cluster holding most of d's
    sink mass still present (masses at d's last step; ties: the lower label)
    if it holds at least ``together`` of it, else None; and {label: mass at
    b of d's sinks in that cluster}.
    """
    _, ia, ib = np.intersect1d(d["ids"], b.ids, assume_unique=True, return_indices=True)
    lab = lb[ib]
    sel = lab >= 0
    present = float(d["mass"][ia].sum())
    if not sel.any() or present <= 0:
        return None, {}
    uniq, inv = np.unique(lab[sel], return_inverse=True)
    by_a = np.bincount(inv, weights=d["mass"][ia][sel])
    by_b = np.bincount(inv, weights=b.mass[ib][sel])
    k = int(np.argmax(by_a))              # ties: the lower label (np.unique order)
    home = int(uniq[k]) if by_a[k] >= together * present else None
    return home, dict(zip(uniq.astype(int).tolist(), by_b.tolist()))


def _bridge(dormant, b: _Step, lb, info, j, gap, together):
    """Clusters formed at step j that are a dormant cluster come back.

    ``dormant`` maps a traced id to the members of a cluster that dissolved
    (``last``: the step it was last seen, ``ids``, ``mass``: its sinks there).
    A cluster B formed at j (no progenitor at j - 1) continues dormant cluster
    D when D was last seen at most ``gap`` snapshots before j - 1 and the two
    are each other's best match: B holds more of D's sink mass (masses at D's
    last step) than any other cluster at j does, D gave more of B's mass
    (masses at j) than any other dormant cluster, and the sinks come back
    together (B holds at least ``together`` of D's mass still present at j).
    The rule looks at both ends of the gap alike, so it does not depend on
    the direction of tracing.  Returns {label_b: (D, last)}.
    """
    cands = {D: d for D, d in dormant.items() if j - d["last"] - 1 <= gap}
    new = [B for B, k in info["kind_b"].items() if k == "formation"]
    if not cands or not new:
        return {}
    desc, prog_mass = {}, {}
    for D, d in cands.items():
        home, by_b = _home(d, b, lb, together)
        if home is not None:
            desc[D] = home
        for B, m in by_b.items():
            prog_mass[(D, B)] = m
    out = {}
    for B in sorted(new):
        ms = [(m, -D) for (D, BB), m in prog_mass.items() if BB == B]
        if not ms:
            continue
        D = -max(ms)[1]
        if desc.get(D) == B:
            out[B] = (D, cands[D]["last"])
    return out


def _late_mergers(dormant, b: _Step, lb, j, gap, together):
    """Dormant clusters whose sinks come back inside another cluster at step j.

    A dormant cluster D (dissolved, last seen at most ``gap`` snapshots
    before j - 1, not bridged at j) whose sinks come back together (at least
    ``together`` of its sink mass still present at j, masses at D's last
    step) in one cluster B at j merged into B: the finder lost D for a few
    snapshots while it fell into B (a flicker of the background cut, as two
    subclusters meet).  Returns {D: (label_b, last)}.
    """
    out = {}
    for D, d in dormant.items():
        if j - d["last"] - 1 > gap:
            continue
        home, _ = _home(d, b, lb, together)
        if home is not None:
            out[D] = (home, d["last"])
    return out


def _smooth(steps, window, from_other):
    """Fill membership gaps of up to window-1 snapshots (in traced ids)."""
    if window < 2 or len(steps) < 3:
        return
    all_ids = np.unique(np.concatenate([s.ids for s in steps]))
    n, k = len(all_ids), len(steps)
    L = np.full((n, k), -2, np.int64)          # -2: sink absent
    for j, s in enumerate(steps):
        L[np.searchsorted(all_ids, s.ids), j] = s.labels
    exists = [set(np.unique(s.labels[s.labels >= 0]).tolist()) for s in steps]
    for i in range(k - 2):
        for g in range(1, window):
            j = i + g + 1
            if j >= k:
                break
            a = L[:, i]
            cand = (a >= 0) & (L[:, j] == a)
            mid = L[:, i + 1:j]
            if from_other:
                ok = (mid >= -1) & (mid != a[:, None])
            else:
                ok = mid == -1
            cand &= ok.all(axis=1)
            if not cand.any():
                continue
            rows = np.flatnonzero(cand)
            # the cluster must exist at every snapshot of the gap
            have = np.ones(len(rows), bool)
            for col in range(i + 1, j):
                have &= np.isin(a[rows], np.fromiter(exists[col], np.int64))
            rows = rows[have]
            L[rows, i + 1:j] = a[rows, None]
    for j, s in enumerate(steps):
        s.labels = L[np.searchsorted(all_ids, s.ids), j]


def _trace_labels(steps, direction, label_attr, gap=0, together=0.5):
    """Traced ids for every step from labels ``label_attr``; returns info list.

    A cluster that dissolves and comes back within ``gap`` snapshots keeps
    its id (`_bridge`); its dissolution is then struck off and the step
    where it returns records the bridge in ``info["bridged"]``.  One whose
    sinks come back inside another cluster within ``gap`` snapshots merged
    into it (`_late_mergers`): its dissolution is struck off and the step
    records ``info["merged_late"]`` = {D: (traced id it merged into, last
    step seen)}.
    """
    first = getattr(steps[0], label_attr)
    uniq = np.unique(first[first >= 0])
    steps[0].labels = first.copy()
    next_id = int(uniq.max()) + 1 if len(uniq) else 0
    # start ids at 0.. in the finder's order
    infos = [None]
    dormant = {}
    for i in range(1, len(steps)):
        prev, cur = steps[i - 1], steps[i]
        lb = getattr(cur, label_attr)
        mapping, info = _link(prev, prev.labels, cur, lb, direction)
        if gap > 0:
            for B, (D, last) in _bridge(dormant, cur, lb, info, i, gap, together).items():
                mapping[B] = D
                info["kind_b"][B] = "bridge"
                info["bridged"][D] = last
                infos[last + 1]["dissolved"].remove(D)
                del dormant[D]
        for B in sorted(mapping):
            if mapping[B] is None:
                mapping[B] = next_id
                next_id += 1
        info["merged_late"] = {}
        if gap > 0:
            for D, (B, last) in _late_mergers(dormant, cur, lb, i, gap, together).items():
                info["merged_late"][D] = (mapping[B], last)
                infos[last + 1]["dissolved"].remove(D)
                del dormant[D]
        for A in info["dissolved"]:
            mem = prev.labels == A
            dormant[A] = dict(last=i - 1, ids=prev.ids[mem], mass=prev.mass[mem])
        dormant = {D: d for D, d in dormant.items() if i - d["last"] <= gap}
        new = np.full(len(lb), -1, np.int64)
        for b, tid in mapping.items():
            new[lb == b] = tid
        info["mapping"] = mapping
        cur.labels = new
        infos.append(info)
    return infos


def _row(base, kind, cluster, *, other=-1, sink=-1, mass=np.nan, mass_cluster=np.nan,
         mass_other=np.nan, fraction=np.nan, major=None, new_sink=False):
    return dict(base, kind=kind, cluster=int(cluster), other=int(other), sink=int(sink),
                mass=float(mass), mass_cluster=mass_cluster, mass_other=mass_other,
                fraction=fraction, major=major, new_sink=new_sink)


def _sum_by(labels, weights):
    """{label: sum of weights} over labels >= 0."""
    sel = labels >= 0
    if not sel.any():
        return {}
    uniq, inv = np.unique(labels[sel], return_inverse=True)
    return dict(zip(uniq.tolist(), np.bincount(inv, weights=weights[sel]).tolist()))


def _budget_rows(base, clusters, a: _Step, la, b: _Step, lb, kind_of_move):
    """Mass budget of ``clusters`` (present at both a and b) over one link.

    Every sink of cluster C at b either stayed, was accreted (unclustered or
    new at a), transferred in, or came with a merged child; every sink of C
    at a stayed, was ejected, transferred out, left with a split, or
    vanished (absorbed by another sink).  ``kind_of_move(A, B)`` names the
    move of a sink from cluster A at a to cluster B at b: "merger",
    "split" or "transfer".  Returns one row per cluster; ``residual`` is
    zero up to rounding by construction.
    """
    common, ia, ib = np.intersect1d(a.ids, b.ids, assume_unique=True, return_indices=True)
    ca, cb = la[ia], lb[ib]
    ma_c, mb_c = a.mass[ia], b.mass[ib]
    gone = ~np.isin(a.ids, b.ids, assume_unique=True)
    new = ~np.isin(b.ids, a.ids, assume_unique=True)
    rows = []
    for C in sorted(clusters):
        stay = (ca == C) & (cb == C)
        into = (cb == C) & (ca != C)
        out = (ca == C) & (cb != C)
        moves_in = [kind_of_move(A, C) if A >= 0 else "accretion" for A in ca[into]]
        moves_out = [kind_of_move(C, B) if B >= 0 else "ejection" for B in cb[out]]
        m_in, m_out = mb_c[into], ma_c[out]
        r = dict(base, cluster=int(C), mass_before=float(a.mass[la == C].sum()),
                 mass_after=float(b.mass[lb == C].sum()),
                 growth=float((mb_c[stay] - ma_c[stay]).sum()),
                 accreted=float(m_in[[k == "accretion" for k in moves_in]].sum()
                                + b.mass[new & (lb == C)].sum()),
                 transferred_in=float(m_in[[k == "transfer" for k in moves_in]].sum()),
                 merged_in=float(m_in[[k == "merger" for k in moves_in]].sum()),
                 ejected=float(m_out[[k == "ejection" for k in moves_out]].sum()),
                 transferred_out=float(m_out[[k == "transfer" for k in moves_out]].sum()),
                 split_off=float(m_out[[k == "split" for k in moves_out]].sum()),
                 vanished=float(a.mass[gone & (la == C)].sum()))
        r["residual"] = r["mass_after"] - r["mass_before"] - (
            r["growth"] + r["accreted"] + r["transferred_in"] + r["merged_in"]
            - r["ejected"] - r["transferred_out"] - r["split_off"] - r["vanished"])
        rows.append(r)
    return rows


def _sink_event_rows(base, a: _Step, la, b: _Step, lb, cont, ma, kind_of_move):
    """Accretion, ejection and transfer events of sinks between a and b.

    Accretion: unclustered (or new) at a, in a continuing cluster at b;
    ejection: in a continuing cluster at a, unclustered at b; transfer: in
    cluster A at a and another cluster B at b, where the move is neither part
    of a merger (A merged into B) nor of a split (B split from A).
    """
    rows = []
    common, ia, ib = np.intersect1d(a.ids, b.ids, assume_unique=True, return_indices=True)
    ca, cb = la[ia], lb[ib]
    cont_arr = np.array(sorted(cont), np.int64)
    for k in np.flatnonzero((ca == -1) & np.isin(cb, cont_arr)):
        c = int(cb[k])
        rows.append(_row(base, "accretion", c, sink=common[k], mass=b.mass[ib[k]],
                         mass_cluster=ma.get(c, np.nan)))
    new = ~np.isin(b.ids, a.ids, assume_unique=True)
    for k in np.flatnonzero(new & np.isin(lb, cont_arr)):
        c = int(lb[k])
        rows.append(_row(base, "accretion", c, sink=b.ids[k], mass=b.mass[k],
                         mass_cluster=ma.get(c, np.nan), new_sink=True))
    for k in np.flatnonzero(np.isin(ca, cont_arr) & (cb == -1)):
        c = int(ca[k])
        rows.append(_row(base, "ejection", c, sink=common[k], mass=a.mass[ia[k]],
                         mass_cluster=ma.get(c, np.nan)))
    for k in np.flatnonzero((ca >= 0) & (cb >= 0) & (ca != cb)):
        A, B = int(ca[k]), int(cb[k])
        if kind_of_move(A, B) == "transfer":
            rows.append(_row(base, "transfer", B, other=A, sink=common[k],
                             mass=b.mass[ib[k]], mass_cluster=ma.get(B, np.nan),
                             mass_other=ma.get(A, np.nan)))
    return rows


def _events_and_tree(steps, infos, major_fraction):
    rows, budget = [], []
    bridges = []
    g = nx.DiGraph()
    track_rows = []
    for j, s in enumerate(steps):
        lab = s.labels
        sel = lab >= 0
        for c in np.unique(lab[sel]):
            mem = lab == c
            m = s.mass[mem]
            mt = float(m.sum())
            cen = (m[:, None] * s.pos[mem]).sum(0) / mt
            v = ((m[:, None] * s.vel[mem]).sum(0) / mt if s.vel is not None
                 else np.full(3, np.nan))
            g.add_node((int(c), j), mass=mt, n_members=int(mem.sum()), x=cen[0], y=cen[1],
                       z=cen[2], time=s.time, bridged=False)
            track_rows.append((int(c), j, s.time, mt, int(mem.sum()), *cen, *v))
    for j in range(1, len(steps)):
        a, b = steps[j - 1], steps[j]
        info = infos[j]
        ids_b = info["mapping"]           # label_b -> traced id at b
        ma, mb_raw = info["ma"], info["mb"]
        mb = {ids_b[k]: v for k, v in mb_raw.items()}
        t0, t1 = a.time, b.time
        kinds = {ids_b[k]: v for k, v in info["kind_b"].items()}
        cont = {c for c, k in kinds.items() if k == "continuation"}
        base = dict(snapshot=j, time=t1, t_before=t0)
        merged_into = {A: ids_b[B] for A, B in info["merged_into"].items()}
        split_parent = {ids_b[B]: A for B, A in info["parent_b"].items()}
        # sinks of a cluster lost for a few snapshots that come back inside
        # another at j count as that cluster's at j - 1 (unclustered there),
        # so the merger is neither accretion events nor accreted mass
        la_eff, late = a.labels, {}
        if info["merged_late"]:
            la_eff = a.labels.copy()
            for D, (tb, last) in info["merged_late"].items():
                src = steps[last]
                was_d = np.isin(a.ids, src.ids[src.labels == D], assume_unique=True)
                la_eff[was_d & (a.labels == -1)] = D
                late[D] = tb

        def kind_of_move(A, B):
            if merged_into.get(A) == B or late.get(A) == B:
                return "merger"
            if split_parent.get(B) == A:
                return "split"
            return "transfer"

        # tree edges
        contrib = {}
        for (A, B), m in info["ov_b"].items():
            tb = ids_b[B]
            contrib[(A, tb)] = contrib.get((A, tb), 0.0) + m
            kind = "continuation" if tb == A else kind_of_move(A, tb)
            g.add_edge((int(A), j - 1), (int(tb), j), mass=float(m), kind=kind)
        # cluster events
        for A, tb in sorted(merged_into.items()):
            cm = contrib.get((A, tb), 0.0)
            frac = cm / mb[tb] if mb.get(tb) else np.nan
            rows.append(_row(base, "merger", tb, other=A, mass=cm,
                             mass_cluster=ma.get(tb, np.nan), mass_other=ma[A],
                             fraction=frac, major=bool(frac > major_fraction)))
        for tb, k in sorted(kinds.items()):
            if k == "split":
                A = split_parent[tb]
                rows.append(_row(base, "split", tb, other=A, mass=mb[tb], mass_other=ma[A]))
            elif k == "formation":
                rows.append(_row(base, "formation", tb, mass=mb[tb]))
        for A in sorted(info["dissolved"]):
            rows.append(_row(base, "dissolution", A, mass=ma[A], mass_cluster=ma[A]))
        rows += _sink_event_rows(base, a, la_eff, b, b.labels, cont, ma, kind_of_move)
        budget += _budget_rows(base, cont, a, la_eff, b, b.labels, kind_of_move)
        # clusters back after a gap: bridged nodes, and the link from the last
        # snapshot seen (the sinks' moves over the whole gap)
        for D, last in sorted(info["bridged"].items()):
            src = steps[last]
            bbase = dict(snapshot=j, time=t1, t_before=src.time)
            md = float(src.mass[src.labels == D].sum())
            _, ia, ib = np.intersect1d(src.ids, b.ids, assume_unique=True, return_indices=True)
            back = float(b.mass[ib][(src.labels[ia] == D) & (b.labels[ib] == D)].sum())
            chain = [(int(D), last)] + [(int(D), k) for k in range(last + 1, j)] + [(int(D), j)]
            for k in range(last + 1, j):
                g.add_node((int(D), k), mass=np.nan, n_members=0, x=np.nan, y=np.nan,
                           z=np.nan, time=steps[k].time, bridged=True)
            for u, v in zip(chain[:-1], chain[1:]):
                g.add_edge(u, v, mass=back, kind="bridge")
            bridges.append(dict(cluster=int(D), last_snapshot=int(last), snapshot=j,
                                t_last=src.time, time=t1, n_missing=j - last - 1,
                                mass_before=md, mass_after=mb[D], mass_back=back))
            la = np.where(src.labels == D, D, -1)
            lb = np.where(b.labels == D, D, -1)
            rows += _sink_event_rows(bbase, src, la, b, lb, {D}, {D: md},
                                     lambda A, B: "transfer")
            budget += _budget_rows(bbase, {D}, src, la, b, lb, lambda A, B: "transfer")
        # clusters lost for a few snapshots that come back inside another:
        # mergers, seen at j; the tree bridges the gap to the merger edge
        for D, (tb, last) in sorted(info["merged_late"].items()):
            src = steps[last]
            md = float(src.mass[src.labels == D].sum())
            # the mass it brings: its sinks unclustered at j - 1, in tb at j
            # (as the budget counts them)
            _, ia, ib = np.intersect1d(a.ids, b.ids, assume_unique=True, return_indices=True)
            cm = float(b.mass[ib][(la_eff[ia] == D) & (b.labels[ib] == tb)].sum())
            for k in range(last + 1, j):
                g.add_node((int(D), k), mass=np.nan, n_members=0, x=np.nan, y=np.nan,
                           z=np.nan, time=steps[k].time, bridged=True)
            chain = [(int(D), k) for k in range(last, j)]
            for u, v in zip(chain[:-1], chain[1:]):
                g.add_edge(u, v, mass=cm, kind="bridge")
            g.add_edge(chain[-1], (int(tb), j), mass=cm, kind="merger")
            frac = cm / mb[tb] if mb.get(tb) else np.nan
            rows.append(_row(dict(base, t_before=src.time), "merger", tb, other=int(D),
                             mass=cm, mass_cluster=ma.get(tb, np.nan), mass_other=md,
                             fraction=frac, major=bool(frac > major_fraction)))
    events = pd.DataFrame(rows, columns=EVENT_COLUMNS)
    if len(events):
        events = events.astype({"snapshot": "int64", "cluster": "int64", "other": "int64",
                                "sink": "int64", "new_sink": bool})
    cc.annotate(events, "events")
    tracks = pd.DataFrame(track_rows, columns=["cluster", "snapshot", "time", "mass",
                                               "n_members", "x", "y", "z", "vx", "vy", "vz"])
    tracks = tracks.sort_values(["cluster", "snapshot"]).reset_index(drop=True)
    cc.annotate(tracks, "tracks")
    budget = pd.DataFrame(budget, columns=BUDGET_COLUMNS)
    budget = budget.sort_values(["snapshot", "cluster"], kind="stable").reset_index(drop=True)
    cc.annotate(budget, "budget")
    bridges = cc.annotate(pd.DataFrame(bridges, columns=BRIDGE_COLUMNS), "bridges")
    return events, g, tracks, budget, bridges


def _lifetimes(tracks, events, bridges, n_snap):
    rows = []
    n_bridged = bridges.groupby("cluster")["n_missing"].sum().to_dict() if len(bridges) else {}
    for c, grp in tracks.groupby("cluster"):
        first, last = int(grp.snapshot.min()), int(grp.snapshot.max())
        ev_start = events[(events.cluster == c) & events.kind.isin(["formation", "split"])
                          & (events.snapshot == first)]
        start = ev_start.kind.iloc[0] if len(ev_start) else ("initial" if first == 0 else "formation")
        merged = events[(events.kind == "merger") & (events.other == c)]
        diss = events[(events.kind == "dissolution") & (events.cluster == c)]
        end = "merger" if len(merged) else ("dissolution" if len(diss) else
                                            ("survives" if last == n_snap - 1 else "dissolution"))
        rows.append(dict(cluster=int(c), t_start=float(grp.time.min()),
                         t_end=float(grp.time.max()),
                         lifetime=float(grp.time.max() - grp.time.min()),
                         n_snapshots=len(grp), n_bridged=int(n_bridged.get(int(c), 0)),
                         start=start, end=end, peak_mass=float(grp.mass.max())))
    df = pd.DataFrame(rows, columns=["cluster", "t_start", "t_end", "lifetime", "n_snapshots",
                                     "n_bridged", "start", "end", "peak_mass"])
    return cc.annotate(df, "lifetimes")


@cu.code_units(phi_bg=cu.POTENTIAL_CGS_UNIT, r_pot_out=cu.LENGTH, epsilon=cu.LENGTH,
               linking_length=cu.LENGTH)
def trace(series, *, direction="backward", smooth_window=2, smooth_from_other=False,
          major_fraction=0.3, gap=DEFAULT_GAP, id_pos_tol=3.0, method="potential",
          **finder_parameters) -> TraceResult:
    """Trace clusters through a snapshot series (thesis 4.2).

    Parameters
    ----------
    series : `clustertrace.SnapshotSeries` or sequence of `clustertrace.Snapshot`
        Time-ordered snapshots with sink columns ``pos``, ``mass`` (and
        ``vel`` for the boundness cut) and ``id``.  Where the files carry no
        sink ids (Phantom, sphNG), identities are reconstructed from
        consecutive snapshots by `clustertrace.sink_identity.sink_identities`,
        the same rule the pipeline's history stage uses, and
        ``parameters["sink_ids"]`` of the result says "reconstructed"
        ("file" otherwise).
    direction : {"backward", "forward"}
        How identities are carried from one snapshot to the next (module
        docstring); the thesis uses backward tracing.
    smooth_window : int
        Membership smoothing window in snapshots (2: a sink in the same
        cluster at i and i+2 but not i+1 is put back at i+1); 0 or 1: off.
    smooth_from_other : bool
        Also put back sinks that were in another cluster in the gap (default:
        only unclustered ones).
    major_fraction : float
        Child contribution above which a merger is major (0.3).
    gap : int
        A cluster missing for up to ``gap`` snapshots whose sinks come back
        together keeps its identity (`_bridge`; docs/finder.md explains the
        default, 2); 0 switches bridging off.
    id_pos_tol : float
        Matching tolerance of reconstructed sink identities (`match_sinks`).
    method : str
        Finder method (`clustertrace.find_clusters`).
    **finder_parameters
        Passed to `clustertrace.find_clusters` (e.g. ``phi_bg``, ``ratio``).

    Returns
    -------
    TraceResult
        Labels per snapshot, events, merger tree, tracks and lifetimes.
    """
    params = _tracing_params(direction, smooth_window, smooth_from_other, major_fraction,
                             gap, method=method, **finder_parameters)
    snaps = list(series) if not isinstance(series, Snapshot) else [series]
    if not snaps:
        raise ValueError("series: expected at least one snapshot")
    times = np.array([s.time for s in snaps], float)
    if np.any(np.diff(times) <= 0):
        raise ValueError("series: expected snapshots in strictly increasing time order")
    kw = dict(finder_parameters, method=method)
    ids = [None] * len(snaps)
    params["sink_ids"] = "file"
    if any(len(s.sinks) and "id" not in s.sinks for s in snaps):
        # Phantom, sphNG: no sink ids in the files; the pipeline's identities
        from .sink_identity import sink_identities
        ids = sink_identities(snaps, pos_tol=id_pos_tol)
        params["sink_ids"] = "reconstructed"
    steps = [_read_step(snap, kw, i) for snap, i in zip(snaps, ids)]
    res = _trace_steps(steps, times, params)
    if (not len(res.tracks) and kw.get("check_bound", True)
            and not any(len(s.gas) for s in snaps)
            and any(len(s.sinks) and "vel" in s.sinks for s in snaps)):
        warnings.warn("trace: no cluster found in a series without gas; the boundness "
                      "cut sees the sinks alone and removes clusters that gas would bind: "
                      "pass check_bound=False (--set finder.check_bound=false) to skip it",
                      SinkOnlyWarning, stacklevel=2)
    return res


class SinkOnlyWarning(UserWarning):
    """A series without gas traced with the sinks-only boundness cut."""


def trace_labels(steps, *, direction="backward", smooth_window=2, smooth_from_other=False,
                 major_fraction=0.3, gap=DEFAULT_GAP) -> TraceResult:
    """Trace clusters from labels found beforehand (e.g. cached by a pipeline).

    Parameters
    ----------
    steps : sequence of pandas.DataFrame
        One table per snapshot, in time order, with columns ``sink_id``,
        ``label`` (finder label, -1 unclustered), ``mass`` [Msun] and ``x``,
        ``y``, ``z`` [pc] (``vx, vy, vz`` [pc/Myr] optional), and the
        snapshot time [Myr] in ``attrs["time"]``.
    direction, smooth_window, smooth_from_other, major_fraction, gap
        As in `trace`.

    Returns
    -------
    TraceResult
        The same as `trace` gives for snapshots whose finder labels these are.
    """
    params = _tracing_params(direction, smooth_window, smooth_from_other, major_fraction,
                             gap, method="precomputed")
    built = []
    for k, df in enumerate(steps):
        if "time" not in df.attrs:
            raise ValueError(f"steps[{k}]: expected the snapshot time in attrs['time']")
        order = np.argsort(df["sink_id"].to_numpy(np.int64), kind="stable")
        d = df.iloc[order]
        vel = (d[["vx", "vy", "vz"]].to_numpy(float)
               if {"vx", "vy", "vz"} <= set(d.columns) else None)
        built.append(_Step(float(df.attrs["time"]), d["sink_id"].to_numpy(np.int64),
                           d[["x", "y", "z"]].to_numpy(float), vel,
                           d["mass"].to_numpy(float), d["label"].to_numpy(np.int64).copy()))
    times = np.array([s.time for s in built], float)
    if np.any(np.diff(times) <= 0):
        raise ValueError("steps: expected snapshots in strictly increasing time order")
    return _trace_steps(built, times, params)


def _tracing_params(direction, smooth_window, smooth_from_other, major_fraction, gap,
                    **extra):
    """Check the tracing parameters; return them as the result's ``parameters``."""
    if direction not in ("backward", "forward"):
        raise ValueError(f"direction: expected 'backward' or 'forward', got {direction!r}")
    if int(smooth_window) != smooth_window or smooth_window < 0:
        raise ValueError(f"smooth_window: expected an integer >= 0, got {smooth_window}")
    if not 0 < major_fraction < 1:
        raise ValueError(f"major_fraction: expected a number in (0, 1), got {major_fraction}")
    if int(gap) != gap or gap < 0:
        raise ValueError(f"gap: expected an integer >= 0 (snapshots), got {gap}")
    return dict(direction=direction, smooth_window=int(smooth_window),
                smooth_from_other=bool(smooth_from_other),
                major_fraction=float(major_fraction), gap=int(gap), **extra)


def _trace_steps(steps, times, params) -> TraceResult:
    direction = params["direction"]
    smooth_window = params["smooth_window"]
    gap = params["gap"]
    infos = _trace_labels(steps, direction, "raw", gap)
    if smooth_window >= 2:
        _smooth(steps, int(smooth_window), params["smooth_from_other"])
        for s in steps:
            s.smoothed = s.labels.copy()
        infos = _trace_labels(steps, direction, "smoothed", gap)
    events, tree, tracks, budget, bridges = _events_and_tree(steps, infos,
                                                             params["major_fraction"])
    lifetimes = _lifetimes(tracks, events, bridges, len(steps))
    labels = [pd.Series(s.labels, index=pd.Index(s.ids, name="sink"), name="cluster")
              for s in steps]
    raw = [pd.Series(s.raw, index=pd.Index(s.ids, name="sink"), name="label") for s in steps]
    return TraceResult(times, labels, raw, events, tree, tracks, lifetimes, budget, bridges,
                       params)
