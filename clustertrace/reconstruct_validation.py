"""How well the accretion reconstruction recovers a known history.

`validate_reconstruction` takes a series whose snapshots carry exact event
logs (our solver's runs), hides the logs (and, by default, the sink ids),
keeps every ``every``-th snapshot, reconstructs the history and scores it
against the truth; `accuracy` compares a `Reconstruction` with a true
accretion table.  Used by tests/test_reconstruct_solver.py and
benchmarks/bench_reconstruction.py (docs/formats.md, "Reconstructing the
accretion history").
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from .core.errors import SnapshotError
from .core.snapshot import Snapshot
from .reconstruct import Reconstruction, reconstruct

__all__ = ["accuracy", "validate_reconstruction"]


def accuracy(recon: Reconstruction, truth) -> dict:
    """Fraction of accreted mass assigned to the right sink.

    Parameters
    ----------
    recon : Reconstruction
    truth : mapping or Series ``gas_id -> true sink_id`` (ids in the
        reconstruction's numbering; map them first if the truth uses others).

    Returns
    -------
    dict
        ``mass_fraction_correct``, ``n``, ``n_correct``, ``n_unassigned``.
    """
    a = recon.accretion
    t = pd.Series(truth)
    true = t.reindex(a["gas_id"].to_numpy()).to_numpy()
    ok = a["sink_id"].to_numpy() == true
    m = a["mass"].to_numpy()
    return {"mass_fraction_correct": float(m[ok].sum() / m.sum()) if m.sum() else np.nan,
            "n": int(len(a)), "n_correct": int(ok.sum()),
            "n_unassigned": int((a["sink_id"] < 0).sum())}


#: Columns a dump without logs gives and the reconstruction reads.
_GAS_KEEP = ("id", "pos", "vel", "mass", "rho", "h", "accreted")


_SINK_KEEP = ("pos", "vel", "mass", "r_acc", "r_in", "t_form", "merged")


class _Forward:
    """Loader of a stripped ParticleSet: the base column, the base's copy released."""

    def __init__(self, base):
        self.base = base

    def __call__(self, name):
        arr = self.base[name]
        if getattr(self.base, "_loader", None) is not None:
            self.base.release(name)
        return arr


def _strip(snap, drop=("id",)):
    """A lazy view of ``snap`` with only what a dump without logs would give:
    no event logs, no sink ids (nor the sink columns in ``drop``), and only
    the columns the reconstruction reads (`_GAS_KEEP`, `_SINK_KEEP`)."""
    from .core.snapshot import ParticleSet

    g, k = snap.gas, snap.sinks
    gas = ParticleSet("gas", len(g), [c for c in _GAS_KEEP if c in g], loader=_Forward(g),
                      source=g.source)
    sinks = ParticleSet("sinks", len(k), [c for c in _SINK_KEEP if c in k and c not in drop],
                        loader=_Forward(k), source=k.source)
    return Snapshot(snap.time, gas, sinks, path=snap.path,
                    meta={"stripped_from": snap.path, "dropped": list(drop)})


class _Stripped(Sequence):
    """The snapshots ``keep`` of a series, each stripped (`_strip`) when asked for."""

    def __init__(self, series, keep, drop):
        self.series, self.keep, self.drop = series, list(keep), tuple(drop)

    def __len__(self):
        return len(self.keep)

    @property
    def paths(self):
        """Files of the kept snapshots (None for in-memory ones)."""
        sp = getattr(self.series, "paths", None)
        return [sp[i] if sp is not None else None for i in self.keep]

    def __getitem__(self, k):
        return _strip(self.series[self.keep[k]], self.drop)


def _true_history(series, first, last, keep=()):
    """Logged accretions and creations in (t_first, t_last] of a series with logs.

    Returns ``truth`` (indexed by gas id: ``sink_id, mass``; creation members
    included, their masses from the previous snapshot's gas), ``creations``
    (``sink_id, protosink_id, time``) and, for the snapshots ``keep``, their
    times and sink ids (None without an ``id`` column).
    """
    acc_rows, mem_rows, cre_rows = [], [], []
    keep = set(keep)
    kept = {}
    prev = series[first]

    def note(i, snap):
        if i in keep:
            sk = snap.sinks
            kept[i] = (snap.time, np.asarray(sk["id"]) if len(sk) and "id" in sk else None)
    note(first, prev)
    for i in range(first + 1, last + 1):
        s = series[i]
        note(i, s)
        if not s.has_events:
            raise SnapshotError(s.path or "<series>", "/events",
                                "event logs in every snapshot (exact accretion logs)")
        ev = s.events
        acc_rows.append(ev.accretion[["gas_id", "sink_id", "mass"]])
        if len(ev.creation_members):
            mem = ev.creation_members[["gas_id", "sink_id"]].copy()
            mass = pd.Series(np.asarray(prev.gas["mass"], float),
                             index=np.asarray(prev.gas["id"], np.int64))
            mem["mass"] = mass.reindex(mem["gas_id"].to_numpy()).to_numpy()
            mem_rows.append(mem)
            cre_rows.append(ev.creation[["sink_id", "protosink_id", "time"]])
        if getattr(prev.gas, "_loader", None) is not None:
            prev.gas.release()
        prev = s
    rows = acc_rows + mem_rows
    truth = (pd.concat(rows, ignore_index=True) if rows
             else pd.DataFrame({"gas_id": pd.Series(dtype="int64"),
                                "sink_id": pd.Series(dtype="int64"),
                                "mass": pd.Series(dtype="float64")}))
    truth = truth.drop_duplicates("gas_id", keep="first").set_index("gas_id")
    creations = (pd.concat(cre_rows, ignore_index=True) if cre_rows
                 else pd.DataFrame(columns=["sink_id", "protosink_id", "time"]))
    return truth, creations, kept


def _score_creations(recon, creations, sink_map, kept_times):
    """Per true sink created in the span: found, formation time within one
    (kept) snapshot interval, protosink right."""
    inv = {}
    for r, t in sorted(sink_map.items()):
        inv.setdefault(t, r)                       # the first reconstructed id of it
    fm = recon.formation.set_index("sink_id")
    rows = []
    for c in creations.itertuples(index=False):
        r = inv.get(int(c.sink_id))
        k = int(np.searchsorted(kept_times, c.time, side="left"))   # interval (k-1, k]
        width = (kept_times[k] - kept_times[k - 1]) if 0 < k < len(kept_times) else np.nan
        row = {"sink_id": int(c.sink_id), "t_true": float(c.time),
               "protosink_true": int(c.protosink_id), "recon_id": -1, "t_form": np.nan,
               "protosink_id": -1, "interval": width, "found": False,
               "time_right": False, "protosink_right": False}
        if r is not None and r in fm.index and fm.loc[r, "snapshot"] > 0:
            f = fm.loc[r]
            row.update(recon_id=int(r), t_form=float(f["t_form"]),
                       protosink_id=int(f["protosink_id"]), found=True,
                       time_right=bool(abs(float(f["t_form"]) - c.time) <= width),
                       protosink_right=int(f["protosink_id"]) == int(c.protosink_id))
        rows.append(row)
    table = pd.DataFrame(rows, columns=["sink_id", "t_true", "protosink_true", "recon_id",
                                        "t_form", "protosink_id", "interval", "found",
                                        "time_right", "protosink_right"])
    n = len(table)
    frac = (lambda c: float(table[c].mean()) if n else np.nan)
    return {"n_true": n, "n_found": int(table["found"].sum()),
            "n_time_right": int(table["time_right"].sum()),
            "n_protosink_right": int(table["protosink_right"].sum()),
            "fraction_time_right": frac("time_right"),
            "fraction_protosink_right": frac("protosink_right"),
            "fraction_right": float((table["time_right"] & table["protosink_right"]).mean())
            if n else np.nan, "table": table}


def validate_reconstruction(series_with_logs, every=1, *, drop_sink_columns=("id",),
                            **kwargs) -> dict:
    """Score `reconstruct` against a series that logged its accretion exactly.

    The event logs and the sink ids of the series are dropped (views of the
    snapshots, `_strip`, read lazily); the accretion history is
    reconstructed from every ``every``-th snapshot alone (the first and,
    when ``every`` does not divide the series, not the last); the answer is
    compared with the logs.

    Parameters
    ----------
    series_with_logs : SnapshotSeries or sequence of Snapshot
        Snapshots with `EventLog`\\ s (our format) and sink ``id`` columns.
        Gas removed from the arrays counts as accreted.
    every : int
        Cadence: keep snapshots 0, every, 2 every, ...
    drop_sink_columns : sequence of str
        Sink columns hidden from the reconstruction: ``("id",)`` (default:
        as Phantom dumps, which have formation times), ``("id", "t_form")``
        (as dumps without them).
    **kwargs
        Passed to `reconstruct`.

    Returns
    -------
    dict
        ``mass_fraction_correct`` (mass of true accretions, creation members
        included, assigned to the right sink / mass of all true accretions in
        the span), ``n_true, n_correct, n_wrong, n_unassigned, n_missed``
        (true accretions the reconstruction did not see),
        ``n_spurious`` (seen, not in the logs), ``confusion`` (DataFrame:
        true sink x assigned sink, ``-1`` unassigned, ``-2`` missed; counts),
        ``sink_map`` (reconstruction id -> true id, by majority over the
        snapshot rows), ``creations`` (sinks created in the span: ``n_true,
        n_found, n_time_right`` (formation time within the kept snapshot
        interval of the true one), ``n_protosink_right``, their fractions,
        ``fraction_right`` (both right) and the per-sink ``table``),
        ``every``, ``n_snapshots``, ``dt`` (median kept interval [Myr]),
        ``reconstruction``.
    """
    if every < 1:
        raise ValueError("every must be >= 1")
    n_all = len(series_with_logs)
    keep = list(range(0, n_all, every))
    if len(keep) < 2:
        raise ValueError(f"every={every} leaves fewer than two of {n_all} snapshots")
    truth, creations, kept = _true_history(series_with_logs, keep[0], keep[-1], keep)

    recon = reconstruct(_Stripped(series_with_logs, keep, drop_sink_columns), **kwargs)

    # reconstruction id -> true id: majority over the snapshot rows
    votes, kept_times = [], []
    for k, i in enumerate(keep):
        t, sid = kept[i]
        kept_times.append(t)
        if sid is not None:
            rows = recon.sinks[recon.sinks["snapshot"] == k]
            fid = sid[rows["row"].to_numpy()]
            votes.append(pd.DataFrame({"recon": rows["sink_id"].to_numpy(), "true": fid}))
    sink_map = {}
    if votes:
        v = pd.concat(votes)
        sink_map = {int(r): int(g["true"].mode().iloc[0]) for r, g in v.groupby("recon")}
    a = recon.accretion
    assigned = pd.Series(a["sink_id"].to_numpy(), index=a["gas_id"].to_numpy())
    mapped = assigned.map(lambda x: sink_map.get(int(x), -3) if x >= 0 else -1)
    got = mapped.reindex(truth.index)
    got = got.fillna(-2).astype(np.int64)
    true_sink = truth["sink_id"].astype(np.int64)
    ok = (got == true_sink).to_numpy()
    m = truth["mass"].to_numpy(dtype=float)
    confusion = pd.crosstab(true_sink.rename("true_sink"), got.rename("assigned"))
    kept_times = np.asarray(kept_times)
    return {"mass_fraction_correct": float(m[ok].sum() / m.sum()) if m.sum() else np.nan,
            "n_true": int(len(truth)), "n_correct": int(ok.sum()),
            "n_wrong": int(((got >= 0) | (got == -3)).to_numpy().sum() - ok.sum()),
            "n_unassigned": int((got == -1).sum()), "n_missed": int((got == -2).sum()),
            "n_spurious": int((~assigned.index.isin(truth.index)).sum()),
            "confusion": confusion, "sink_map": sink_map,
            "creations": _score_creations(recon, creations, sink_map, kept_times),
            "every": every, "n_snapshots": len(keep),
            "dt": float(np.median(np.diff(kept_times))), "reconstruction": recon}
