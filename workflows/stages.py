"""The pipeline's stage functions (what each stage computes and writes).

Every cached stage is ``compute(p, folder) -> manifest``: ``p`` is the
running `workflows.pipeline.Pipeline` (its configuration, the results of the
earlier stages, the series view, the accretion history, progress bars and
the dask helpers), ``folder`` the fresh folder its tables go into, and the
returned dict becomes the stage's ``done.json`` manifest.  The stages that
are not one cached call (``series``, ``clusters``: one cached task per
snapshot) are ``run(p)``.  Which stage reads what, and which configuration
keys key its cache, is the stage table (`workflows.registry.STAGES`);
docs/pipeline.md has the table of outputs.
"""
from __future__ import annotations

import glob
import math
import os

import numpy as np
import pandas as pd

from .cache import atomic_write_json, fingerprint_file, load_table, make_key, save_table
from .config import ConfigError
from .progress import Progress, ProgressSeries
from .tasks import clusters_task

#: Version of the per-map tasks of the ``maps`` stage (``OUT/cache/map/<key>``).
MAP_VERSION = 1


def table_path(folder, name):
    """Where table ``name`` of a stage folder is stored."""
    return os.path.join(folder, f"{name}.h5")


# -- series ----------------------------------------------------------------
def series(p):
    """Index the series (times, fingerprints) into ``p.index``; not cached."""
    s = p.series()
    rows = []
    for i, path in enumerate(s.paths):
        fp = fingerprint_file(path)
        rows.append({"index": i, "path": fp["path"], "size": fp["size"],
                     "mtime_ns": fp["mtime_ns"], "time": float(s.times[i])})
    p.index = pd.DataFrame(rows)


# -- history ---------------------------------------------------------------
def sink_track_files(p):
    """The Phantom ``.sink`` track files the history uses (``history.sink_tracks``)."""
    spec = p.config.history.sink_tracks
    if p.config.history.mode not in ("auto", "reconstruct") or not spec:
        return []
    if spec == "auto":
        folder = os.path.dirname(p.index["path"].iloc[0])
        return sorted(glob.glob(os.path.join(folder, "*.sink")))
    files = sorted(glob.glob(spec))
    if not files:
        raise ConfigError(f"history.sink_tracks = {spec!r}: no file matches")
    return files


def history_files(p):
    """The history key's file parts: fingerprints of every snapshot and track file."""
    tracks = sink_track_files(p)
    p.memo["sink_track_files"] = tracks
    fps = p.index[["path", "size", "mtime_ns"]].to_dict("records")
    return [fps, [fingerprint_file(f) for f in tracks]]


def history(p, folder):
    """The accretion history: exact event logs, else reconstructed, else none."""
    from clustertrace import AccretionHistory
    from clustertrace.core.errors import ClustertraceError
    hcfg = p.config.history
    s = p.series()
    mode, reason = hcfg.mode, ""
    bar = p.bar("history", 1)
    events = None
    if mode in ("auto", "exact"):
        events = s.events()
        if events is None and mode == "exact":
            raise ClustertraceError(f"{s.paths[0]}: history.mode = 'exact' but "
                                    "the files have no event logs")
    if events is not None:
        hist = AccretionHistory.from_series(s, events=events)
        del events
        mode, manifest = "exact", {}
    elif mode in ("auto", "reconstruct"):
        first = s[0]
        if len(s) < 2:
            reason = "a reconstructed history needs at least two snapshots"
        elif not len(first.gas):
            reason = "the series has no gas"
        elif "id" not in first.gas:
            reason = f"{first.path}: gas has no particle ids"
        if reason and mode == "reconstruct":
            raise ClustertraceError(f"history.mode = 'reconstruct': {reason}")
        if reason:
            mode, hist, manifest = "none", None, {}
        else:
            hist, manifest = _reconstruct(p, folder, s, p.memo.get("sink_track_files", []))
            mode = "reconstructed"
    else:
        mode, hist, manifest = "none", None, {}
        reason = "history.mode = 'none'"
    if hist is None:
        hist = AccretionHistory(pd.DataFrame({"gas_id": pd.Series(dtype="int64"),
                                              "sink_id": pd.Series(dtype="int64"),
                                              "time": pd.Series(dtype=float)}))
    save_table(hist.table, table_path(folder, "accretion"))
    save_table(hist.sinks.reset_index(), table_path(folder, "sinks"))
    bar.update(1, f"{mode}: {len(hist)} accreted, {len(hist.sinks)} sinks")
    manifest.update({"mode": mode, "reason": reason, "n_accreted": len(hist),
                     "n_sinks": int(len(hist.sinks))})
    return manifest


def _reconstruct(p, folder, s, track_files):
    from clustertrace import AccretionHistory
    from clustertrace.reconstruct import reconstruct
    hcfg = p.config.history
    tracks, note = None, ""
    if track_files:
        from clustertrace.core.errors import ClustertraceError
        from clustertrace.io.phantom_sinkfile import read_phantom_sinkfile
        try:
            tracks = read_phantom_sinkfile(track_files)
        except ClustertraceError as exc:
            if hcfg.sink_tracks != "auto":
                raise
            note = f"sink tracks not used: {exc}"
    bar = p.bar("reconstruct", len(s))
    rec = reconstruct(ProgressSeries(s, bar), sink_tracks=tracks, **hcfg.keywords())
    hist = AccretionHistory.from_reconstruction(rec, time=hcfg.accretion_time)
    save_table(rec.sinks, table_path(folder, "sink_ids"))
    save_table(rec.budget, table_path(folder, "budget"))
    save_table(rec.formation, table_path(folder, "formation"))
    b = rec.budget
    dm = float(b.loc[b["dm"] > 0, "dm"].sum()) if len(b) else 0.0
    return hist, {"explained": float(b["m_assigned"].sum()) / dm if dm > 0 else None,
                  "n_unassigned": int((rec.accretion["sink_id"] < 0).sum()),
                  "sink_track_files": [os.path.basename(f) for f in track_files]
                  if tracks is not None else [], "note": note}


# -- clusters --------------------------------------------------------------
def clusters(p):
    """Run the finder on every snapshot not yet done (one dask task per
    snapshot with a scheduler); sets ``p.cluster_folders`` and the stage key
    (the list of per-snapshot keys)."""
    fcfg = p.config.finder
    fmt = p.config.run.format
    ids_table = p.sink_id_table() if "history" in p.folders else None
    ids_of = {}
    if ids_table is not None:
        for k, g in ids_table.sort_values(["snapshot", "row"]).groupby("snapshot"):
            ids_of[int(k)] = g["sink_id"].to_numpy(np.int64)
    todo, folders = [], []
    for row in p.index.itertuples():
        ids = ids_of.get(int(row.index))
        extra = [{"path": row.path, "size": row.size, "mtime_ns": row.mtime_ns}]
        if ids is not None:
            extra.append(ids.tolist())
        key = p.stage_key("clusters", extra)
        folders.append(p.store.folder("clusters", key))
        if not p.store.is_done("clusters", key):
            todo.append((row.path, key, ids))
    p.cluster_folders = folders
    p.keys["clusters"] = [os.path.basename(f) for f in folders]
    p.computed["clusters"] = len(todo)
    bar = Progress("clusters", len(p.index), p.progress)
    bar.update(len(p.index) - len(todo), "cached")
    if not todo:
        return

    def finish(key, summary):
        p.store.finish("clusters", key, summary)
        bar.update(1, f"t={summary['time']:.3g} Myr {summary['n_clusters']} cl.")

    client = p.client()
    if client is None:
        for path, key, ids in todo:
            finish(key, clusters_task(path, fmt, fcfg, p.store.begin("clusters", key), ids))
    else:
        from dask.distributed import as_completed
        futs = {}
        for path, key, ids in todo:
            fut = client.submit(clusters_task, path, fmt, fcfg.to_dict(),
                                p.store.begin("clusters", key), ids, pure=False)
            futs[fut] = key
        for fut in as_completed(futs):
            finish(futs[fut], fut.result())


def _cluster_steps(p):
    return [load_table(table_path(f, "sinks")) for f in p.cluster_folders]


# -- trace -----------------------------------------------------------------
def trace(p, folder):
    """Trace the cached per-snapshot clusters: events, tracks, lifetimes, labels, tree."""
    bar = Progress("trace", 1, p.progress)
    res = p.trace_result()
    save_table(res.events, table_path(folder, "events"))
    save_table(res.tracks, table_path(folder, "tracks"))
    save_table(res.lifetimes.reset_index(), table_path(folder, "lifetimes"))
    save_table(res.budget, table_path(folder, "budget"))
    save_table(res.bridges, table_path(folder, "bridges"))
    labels = pd.concat([pd.DataFrame({"snapshot": i, "time": res.times[i],
                                      "sink_id": lab.index.to_numpy(),
                                      "cluster": lab.to_numpy()})
                        for i, lab in enumerate(res.labels)], ignore_index=True)
    save_table(labels, table_path(folder, "labels"))
    res.to_graphml(os.path.join(folder, "tree.graphml"))
    res.to_json(os.path.join(folder, "tree.json"))
    counts = res.events["kind"].value_counts().to_dict()
    bar.update(1, f"{len(res.events)} events")
    return {"events": {k: int(v) for k, v in counts.items()},
            "bridges": int(len(res.bridges)),
            "n_clusters": int(res.tracks["cluster"].nunique()) if len(res.tracks) else 0}


# -- chapter 4-6 tables ----------------------------------------------------
def potential_change(p, folder):
    """Fig. 4.1 table from the cached local potentials."""
    from clustertrace.core import units as cu
    from clustertrace.potentials import potential_change_table
    t = potential_change_table((s.attrs["time"], s["sink_id"].to_numpy(),
                                cu.potential_from_cgs(s["phi_local"].to_numpy()))
                               for s in _cluster_steps(p))
    save_table(t, table_path(folder, "potential_change"))
    return {"rows": int(len(t))}


def totals(p, folder):
    """Fig. 6.1 totals from the finder run on every snapshot."""
    from .tables import finder_totals
    cl = [load_table(table_path(f, "clusters")) for f in p.cluster_folders]
    t = finder_totals(_cluster_steps(p), cl, p.index["time"].to_numpy(float))
    save_table(t, table_path(folder, "totals"))
    return {"rows": int(len(t))}


def sink_table(p, folder):
    """`clustertrace.property_tables.sink_table` over the series."""
    from clustertrace.property_tables import sink_table as table
    view = p.view()
    bar = p.bar("sink table", len(view))
    t = table(ProgressSeries(view, bar), p.history(), p.labels(), mu=p.config.tables.mu)
    save_table(t, table_path(folder, "sinks"))
    return {"rows": int(len(t))}


def cluster_table(p, folder):
    """`cluster_table` over the series, plus the ranked final clusters."""
    from clustertrace.property_tables import cluster_table as table
    from .tables import final_clusters
    view = p.view()
    bar = p.bar("cluster table", len(view))
    t = table(ProgressSeries(view, bar), p.history(), p.labels(),
              mass_range=tuple(p.config.tables.slope_mass_range))
    save_table(t, table_path(folder, "clusters"))
    final, members = final_clusters(p.labels(), t)
    save_table(final, table_path(folder, "final"))
    save_table(members, table_path(folder, "members"))
    return {"rows": int(len(t)), "final_clusters": int(len(final))}


def cluster_reservoirs(p, folder):
    """`cluster_reservoir_table` of each final cluster's member set."""
    from clustertrace.property_tables import cluster_reservoir_table
    from .tables import member_sets
    final, members = p.final_clusters()
    if not len(final):
        return {"skipped": "no traced cluster at the last snapshot"}
    view = p.view()
    bar = p.bar("cluster reservoirs", len(view))
    t = cluster_reservoir_table(ProgressSeries(view, bar), p.history(), member_sets(members),
                                mass_range=tuple(p.config.tables.slope_mass_range),
                                labels=p.labels())
    save_table(t, table_path(folder, "cluster_reservoirs"))
    return {"rows": int(len(t))}


def reservoirs(p, folder):
    """`reservoir_table` (every sink, every snapshot) and `hmr_age_bins`."""
    from clustertrace.reservoirs import hmr_age_bins, reservoir_table
    if not p.has_history():
        return {"skipped": p.no_history_reason()}
    t = p.map_series("reservoirs", reservoir_table, p.history())
    save_table(t, table_path(folder, "reservoirs"))
    save_table(hmr_age_bins(t, tuple(p.config.tables.mass_bins)),
               table_path(folder, "hmr_age_bins"))
    return {"rows": int(len(t))}


def presink(p, folder):
    """Pre-formation reservoir profiles and their final-mass-bin means (5.4, 5.5)."""
    from clustertrace.reservoirs import bin_profiles, default_r_grid, presink_profiles
    from .tables import sink_radii
    tc = p.config.tables
    if not p.has_history():
        return {"skipped": p.no_history_reason()}
    view, hist = p.view(), p.history()
    soft = tc.softening_length()
    r_grid = default_r_grid(tc.r_min, tc.r_max, int(tc.n_r))
    lead = None if tc.presink_lead < 0 else tc.presink_lead
    # group sinks by the snapshot their profile is taken at: one call
    # (one dask task with a scheduler) per snapshot
    times = view.times
    tform = hist.formation_time(hist.sinks.index.to_numpy())
    kk = (np.searchsorted(times, tform, side="left") - 1 if lead is None else
          np.searchsorted(times, tform - lead, side="right") - 1)
    ids = hist.sinks.index.to_numpy(np.int64)
    ok = (kk >= 0) & np.isfinite(tform)
    calls = []
    for k in np.unique(kk[ok]):
        want = ids[ok & (kk == k)]
        calls.append(({"lead": lead, "softening": soft, "method": tc.gravity,
                       "sink_ids": want}, f"{len(want)} sinks at t={times[k]:.3g}"))
    parts = p.call_each("presink profiles", presink_profiles, (hist, r_grid), calls)
    if not parts or not sum(len(x) for x in parts):
        return {"skipped": "no sink forms after the first snapshot, so no "
                           "reservoir can be seen before formation"}
    prof = pd.concat(parts, ignore_index=True)
    prof.attrs = dict(parts[0].attrs)
    r_acc, r_in = sink_radii(view[-1])
    meta = {"r_acc": r_acc, "r_in": r_in, "mass_bins": list(tc.mass_bins)}
    save_table(prof, table_path(folder, "profiles"))
    for name, col in (("bins_mass", "m_enc"), ("bins_binding", "binding")):
        b = bin_profiles(prof, col, tuple(tc.mass_bins))
        b.attrs.update(meta)
        save_table(b, table_path(folder, name))
    return {"sinks": int(prof["sink_id"].nunique()), **meta}


def _density_bins(p):
    from clustertrace.timescales import default_density_bins
    tc = p.config.tables
    return default_density_bins(tc.n_min, tc.n_max, int(tc.bins_per_decade))


def _gas_history_reason(p):
    """Why the first-snapshot gas tables cannot be made (None if they can)."""
    if not p.has_history():
        return p.no_history_reason()
    if not p.n_gas(0):
        return "the first snapshot has no gas"
    return None


def timescales(p, folder):
    """Timescales of the first snapshot's later-accreted gas and their binned ratios."""
    from clustertrace.timescales import binned_ratios, timescale_table
    reason = _gas_history_reason(p)
    if reason:
        return {"skipped": reason}
    bar = p.bar("timescales", 1)
    t = timescale_table(p.view()[0], p.history(), mu=p.config.tables.mu)
    save_table(t, table_path(folder, "timescales"))
    save_table(binned_ratios(t, _density_bins(p)), table_path(folder, "timescale_bins"))
    bar.update(1, f"{len(t)} particles")
    return {"rows": int(len(t))}


def density_mass(p, folder):
    """Mass per initial density bin, all and accreted within each window (5.8, 5.9)."""
    from clustertrace.timescales import density_mass_table
    reason = _gas_history_reason(p)
    if reason:
        return {"skipped": reason}
    tc = p.config.tables
    view = p.view()
    t = density_mass_table(view[0], p.history(), times=tuple(tc.accretion_windows),
                           bins=_density_bins(p), mu=tc.mu, t_end=float(view.times[-1]))
    save_table(t, table_path(folder, "density_mass"))
    return {"rows": int(len(t))}


def figure_data(p, folder):
    """The systems and epochs of Figs. 6.6-6.8, 6.11, 6.14, 6.17 (`workflows.tables`)."""
    from . import tables as tb
    tc = p.config.tables
    sinks = p.load("sink_table", "sinks")
    clusters_ = p.load("cluster_table", "clusters")
    final, members = p.final_clusters()
    missing = {}
    bar = p.bar("figure data", 5)

    def save(name, df):
        save_table(df, table_path(folder, name))
    save("sinks_6_7", tb.sink_density_epochs(sinks, clusters_))
    save("mass_radius_reference", tb.mass_radius_reference(
        clusters_, tc.iso_densities, tc.iso_potentials, clumps=tc.clump_relation or None))
    bar.update(1, "6.7, 6.11")
    no_final = "no traced cluster at the last snapshot"
    if len(final):
        prof, slopes = tb.density_profiles(sinks, clusters_, final, members)
        save("profiles_6_8", prof)
        save("slopes_6_8", slopes)
    else:
        missing["profiles_6_8"] = missing["slopes_6_8"] = no_final
    bar.update(1, "6.8")
    gas_last = p.n_gas(len(p.series()) - 1)
    if len(final) and gas_last:
        save("velocity_6_14", tb.velocity_profile_6_14(p.view()[-1], final, members,
                                                       tc.gas_radius))
    else:
        missing["velocity_6_14"] = no_final if not len(final) else \
            "the last snapshot has no gas"
    bar.update(1, "6.14")
    hist_reason = None if p.has_history() else p.no_history_reason()
    if len(final) and not hist_reason:
        res = p.load("cluster_reservoirs", "cluster_reservoirs")
        hist = p.history()
        for suffix, tabs in (("6_6", tb.accretion_maps_6_6(
                hist, sinks, res, final, members, tc.n_reference_clusters)),
                ("6_17", tb.accretion_distance_6_17(hist, sinks, res, final, members))):
            for name, df in zip(("accretion", "paths", "formation"), tabs):
                save(f"{name}_{suffix}", df)
    else:
        for suffix in ("6_6", "6_17"):
            for name in ("accretion", "paths", "formation"):
                missing[f"{name}_{suffix}"] = hist_reason or no_final
    bar.finish("6.6, 6.17")
    return {"missing": missing}


# -- maps ------------------------------------------------------------------
def _map_specs(p):
    """(name, parts, compute) of every map the figures need."""
    from . import tables as tb
    mc = p.config.maps
    mu = p.config.tables.mu
    npix = int(mc.npix)
    n = len(p.series())
    specs = []
    hkey = p.keys["history"]
    specs.append(("t0_xy", (npix, hkey),
                  lambda: {"map": tb.velocity_map_t0(p.view()[0], npix)}))
    specs.append(("last_xz", (npix, hkey),
                  lambda: {"map": tb.gas_map(p.view()[-1], (0, 2), npix)}))
    final, members = p.final_clusters()
    if p.has_history():
        specs.append(("scatter_t0", (mc.max_points, mu, hkey, p.keys["cluster_table"]),
                      lambda: dict(zip(("map", "cities"), tb.scatter_t0(
                          p.view()[0], p.history(), final, members, mu=mu,
                          max_points=int(mc.max_points))))))
    if len(final) and p.has_history():
        cid = int(final["cluster_id"].iloc[0])
        ids = tb.members_of(members, cid)
        picks = sorted(set(np.round(np.linspace(0, n - 1, 4)).astype(int).tolist()))
        geom = p.memo.setdefault("zoom_geometry", {})

        def geometry():
            if not geom:
                cr = [tb.zoom_centre_and_radius(p.view()[k], p.history(), ids)
                      for k in picks]
                r95 = max((r for _, r in cr if np.isfinite(r)), default=np.nan)
                auto = 2.5 * r95 if np.isfinite(r95) and r95 > 0 else mc.zoom_width
                geom.update(width=float(min(mc.zoom_width, auto)),
                            centres=[c for c, _ in cr])
            return geom
        for j, k in enumerate(picks):
            def zoom(j=j, k=k):
                g = geometry()
                c = g["centres"][j]
                if not np.all(np.isfinite(c)):
                    c = g["centres"][-1]
                a, b, s = tb.zoom_maps(p.view()[k], p.history(), ids, c,
                                       g["width"], int(mc.zoom_npix))
                return {"map": a, "cluster": b, "sinks": s}
            specs.append((f"zoom_{j}", (mc.zoom_npix, mc.zoom_width, k, picks,
                                        cid, hkey, p.keys["cluster_table"]), zoom))
    return specs


def _write_map_index(folder, done, skipped):
    rel = {k: os.path.relpath(v, folder) for k, v in done.items()}
    atomic_write_json(os.path.join(folder, "index.json"), {"maps": rel, "skipped": skipped})
    return {"maps": sorted(done), "skipped": skipped}


def maps(p, folder):
    """One cached task per map (``OUT/cache/map/<key>``); the stage folder indexes them."""
    if not p.n_gas(0) and not p.n_gas(len(p.series()) - 1):
        return _write_map_index(folder, {}, {"*": "the series has no gas"})
    specs = _map_specs(p)
    bar = p.bar("maps", len(specs))
    done, n_new = {}, 0
    for name, parts, make in specs:
        key = make_key("map", MAP_VERSION, name, *parts)
        sub = p.store.folder("map", key)
        if not p.store.is_done("map", key):
            sub = p.store.begin("map", key)
            tabs = make()
            for tname, df in tabs.items():
                save_table(df, table_path(sub, tname))
            p.store.finish("map", key, {"name": name, "tables": list(tabs)})
            n_new += 1
        done[name] = sub
        bar.update(1, name)
    p.computed["map"] = n_new
    return _write_map_index(folder, done, {})


# -- chapter 7 -------------------------------------------------------------
def associations(p, folder):
    """Chapter 7: diagnostics of every traced cluster, the association
    detector, and the system (with its comparisons) the figures show.

    Tables: ``systems``, ``members``, ``final_sinks`` (`system_diagnostics`),
    ``evidence``, ``comparisons`` (`detect_associations`), ``choice`` (one
    row: the system drawn, whether it is flagged, its time of maximum
    compactness and its comparisons) and ``maps`` (`system_map_table` at
    the first snapshot, maximum compactness and the last snapshot).
    """
    from clustertrace.associations import detect_associations
    from clustertrace.diagnostics import (system_diagnostics, system_map_table,
                                          traced_systems)
    from .tables import association_choice
    ac = p.config.associations
    trace_ = p.trace_result()
    systems = traced_systems(trace_, membership=ac.membership, min_members=3)
    if not systems:
        return {"skipped": "no traced cluster with three or more sinks"}
    user = int(ac.system)
    if user >= 0 and user not in systems:
        raise ConfigError(f"associations.system = {user}: not a traced cluster with "
                          f"three or more sinks (traced: {sorted(systems)})")
    hist = p.history() if p.has_history() else None
    view = p.view()
    bar = p.bar("chapter 7 diagnostics", len(view))
    diag = system_diagnostics(ProgressSeries(view, bar), systems, history=hist,
                              external_gas=bool(ac.external_gas) and hist is not None,
                              method=ac.gravity)
    params = ac.detector()
    comps = [int(c) for c in ac.comparisons]
    det = detect_associations(
        diag, trace_, parameters=params,
        systems=None if user < 0 else [user],
        comparisons={user: comps} if user >= 0 and comps else None)
    _compare_the_shown_system(det, diag, trace_, params, user if user >= 0 else None)
    choice = association_choice(det, diag, user if user >= 0 else None)
    row = choice.iloc[0]
    chosen = [int(row["system"])] + [int(c) for c in str(row["comparisons"]).split()]
    n = len(view)
    k_min = int(row["snapshot_min"]) if row["snapshot_min"] >= 0 else n - 1
    epochs = _map_epochs(n, k_min)
    maps_ = system_map_table(view, {c: diag.member_sets[c] for c in chosen
                                    if c in diag.member_sets},
                             sorted(epochs), history=hist,
                             background=int(ac.map_background))
    maps_.attrs["epochs"] = {str(k): v for k, v in epochs.items()}
    for name, df in (("systems", diag.systems), ("members", diag.members),
                     ("final_sinks", diag.final_sinks), ("evidence", det.evidence),
                     ("comparisons", det.comparisons), ("choice", choice),
                     ("maps", maps_)):
        save_table(_int_ids(df), table_path(folder, name))
    return {"systems": len(systems), "candidates": int(len(det.candidates)),
            "system": int(row["system"]), "flagged": bool(row["flagged"])}


def _map_epochs(n, k_min):
    """Fig. 7.4's snapshots -> what each is: the first, maximum compactness
    and the last; when maximum compactness is the first or the last snapshot,
    the middle snapshot stands in (named so) to keep three epochs."""
    ep = {0: "first snapshot", n - 1: "last snapshot"}
    if 0 < k_min < n - 1:
        ep[k_min] = "maximum compactness"
    else:
        ep[k_min] = f"{ep[k_min]} = maximum compactness"
        if n >= 3:
            ep[(n - 1) // 2] = "midway"
    return dict(sorted(ep.items()))


def _compare_the_shown_system(det, diag, trace_, params, user):
    """Give the system chapter 7 shows comparison clusters when the detector
    chose none for it (it chooses them for candidates and named systems only,
    so the best-scoring system of a run without a candidate has none)."""
    from clustertrace.associations import choose_comparisons, chosen_system
    name, _, ev = chosen_system(det.evidence, user)
    if len(det.comparisons) and (det.comparisons["system"] == name).any():
        return
    snap = ev["snapshot_min"] if ev is not None else math.nan
    if not math.isfinite(snap):
        snap = int(diag.of(name)["snapshot"].iloc[-1])
    extra = choose_comparisons(diag, name, int(snap), trace=trace_, parameters=params)
    units = det.comparisons.attrs.get("units", {})
    det.comparisons = pd.concat([det.comparisons, extra], ignore_index=True) \
        if len(det.comparisons) else extra
    det.comparisons.attrs["units"] = dict(units)


def _int_ids(df, columns=("system", "comparison", "duplicate_of", "host_cluster")):
    """Traced-cluster id columns as int64 (None / NaN -> -1), so that they are
    stored as numbers, not as the text HDF5 gets for object columns."""
    out = df.copy()
    out.attrs = dict(df.attrs)
    for c in columns:
        if c in out.columns and out[c].dtype == object:
            out[c] = np.array([-1 if v is None or (isinstance(v, float) and not v == v)
                               else int(v) for v in out[c]], np.int64)
    return out
