"""The findings report: ``OUT/findings.md`` from a run's stored tables (issue #18).

`compute_findings` reads the tables each finding needs from a
`workflows.result.PipelineResult` and calls the rule of
`clustertrace.findings`; a finding whose table is missing (a stage skipped,
e.g. no accretion history) is reported as not testable with the stage's
reason.  One input is not a stage table: the box-edge check of the reservoir
finding reads the first snapshot's gas positions (`_reservoir_edge`), since
no stage stores the extent of the gas; if that file cannot be read, the
reservoir finding is not testable and says why.  `write_findings` writes
the Markdown table atomically (a hidden temporary name, then
``os.replace``); the gallery shows the same rows
(`figures.gallery.write_gallery`).  Called at the end of every pipeline run
(`workflows.pipeline.Pipeline.run`), so ``clustertrace trace`` and
``clustertrace demo`` both write it.
"""
from __future__ import annotations

import os

import numpy as np

from clustertrace import findings as fd
from clustertrace.core.atomic import atomic_path
from clustertrace.core.errors import ClustertraceError

from .result import MissingInput

__all__ = ["FINDINGS_FILE", "compute_findings", "findings_markdown", "write_findings"]

#: The report's file name in the output folder.
FINDINGS_FILE = "findings.md"


def _final_at_end(res):
    """Rows of the cluster table at the last time for the final clusters."""
    cl = res.table("cluster_table", "clusters")
    final = res.table("cluster_table", "final")
    if not len(cl) or not len(final):
        return cl.iloc[:0]
    last = cl[np.isclose(cl["time"], cl["time"].max())]
    return last[last["cluster_id"].isin(final["cluster_id"])]


def _mergers_and_lifetimes(res):
    life = res.trace_table("lifetimes")
    events = res.trace_table("events")
    mer = events[events["kind"] == "merger"]
    counts = mer["cluster"].value_counts()
    n_mer = life["cluster"].map(counts).fillna(0).to_numpy(float)
    return life["peak_mass"].to_numpy(float), n_mer, life["lifetime"].to_numpy(float)


def _merger_counts(res, cluster_ids):
    """Mergers in the history of each cluster: every merger event of the cluster
    or of any cluster merged into it, recursively (trace ``events``)."""
    events = res.trace_table("events")
    mer = events[events["kind"] == "merger"]
    into = {}
    for parent, child in zip(mer["cluster"].to_numpy(), mer["other"].to_numpy()):
        if int(child) >= 0:
            into.setdefault(int(parent), []).append(int(child))
    out = []
    for cid in cluster_ids:
        seen, todo, n = {int(cid)}, [int(cid)], 0
        while todo:
            for child in into.get(todo.pop(), []):
                n += 1
                if child not in seen:
                    seen.add(child)
                    todo.append(child)
        out.append(n)
    return np.asarray(out, dtype=float)


def _reservoir_edge(res):
    """How close the final clusters' reservoirs come to the edge of the gas at
    the first snapshot (`clustertrace.findings.box_edge_distance`) and the
    fraction of their particles near it (`edge_band_fraction`), or why it
    cannot be measured.

    The reservoir at the first snapshot is what ``cluster_reservoirs`` holds
    there: the member sinks already formed and all gas still to be accreted
    by them (history ``accretion``); its positions and the box (the range of
    the live gas positions) come from the first snapshot itself, which no
    stage table stores.
    """
    from clustertrace.io import open_snapshot
    from .series_view import view_snapshot
    try:
        members = res.table("cluster_table", "members")
        acc = res.table("history", "accretion")
        sink_ids = res.table("history", "sink_ids") if res.has("history", "sink_ids") else None
    except (MissingInput, FileNotFoundError) as exc:
        return f"input table missing: {exc}"
    if not len(members):
        return "no final cluster"
    ids = members["sink_id"].to_numpy(np.int64)
    t0 = float(res.series["time"].iloc[0])
    path = str(res.series["path"].iloc[0])
    take = acc["sink_id"].isin(ids).to_numpy() & (acc["time"].to_numpy(float) > t0)
    gas_ids = np.unique(acc["gas_id"].to_numpy(np.int64)[take])
    fmt = (res.config.get("run") or {}).get("format") or None
    try:
        snap = open_snapshot(path, format=fmt)
        rows0 = None if sink_ids is None else \
            sink_ids[sink_ids["snapshot"] == 0].sort_values("row")["sink_id"].to_numpy(np.int64)
        snap = view_snapshot(snap, sink_ids=rows0 if rows0 is not None and len(rows0) else None)
        gas = snap.gas
        if not len(gas):
            return "the first snapshot has no gas"
        pos = np.asarray(gas["pos"], dtype=float)
        gid = np.asarray(gas["id"], dtype=np.int64)
        sinks = snap.sinks
        spos = np.asarray(sinks["pos"], dtype=float)[
            np.isin(np.asarray(sinks["id"], dtype=np.int64), ids)] if len(sinks) else \
            np.zeros((0, 3))
    except (ClustertraceError, OSError, KeyError, ValueError) as exc:
        return f"the first snapshot {path} cannot be read: {exc}"
    lo, hi = pos.min(axis=0), pos.max(axis=0)
    pts = np.concatenate([pos[np.isin(gid, gas_ids)], spos.reshape(-1, 3)])
    del pos, gid
    gas.release()
    return fd.box_edge_distance(pts, lo, hi) + (fd.edge_band_fraction(pts, lo, hi),)


def _presink_groups(res):
    b = res.table("presink", "bins_mass")
    bins = b.attrs.get("mass_bins") or (res.config.get("tables") or {}).get("mass_bins") \
        or [100.0, 300.0, 1000.0]
    return float(b.attrs.get("r_acc", np.nan)), bins


def _run_times(totals):
    """(first snapshot, first sink (nan without sinks), last snapshot) [Myr]."""
    t = totals["time"].to_numpy(float)
    ks = np.flatnonzero(totals["n_sinks"].to_numpy() > 0)
    return float(t[0]), (t[ks[0]] if len(ks) else np.nan), float(t[-1])


def _recipes(res):
    """(key, section, thunk) of every finding, in report order."""
    memo = {}

    def totals():
        # the totals table, read once for the findings that use it
        if "totals" not in memo:
            memo["totals"] = res.table("totals", "totals")
        return memo["totals"]

    def times():
        return _run_times(totals())

    def final_at_end():
        # the final clusters' rows, read once for the findings that use them
        if "end" not in memo:
            memo["end"] = _final_at_end(res)
        return memo["end"]

    def trend(key):
        def go():
            end = final_at_end()
            col = {"j_spec": "j_spec", "age_spread_trend": "sf_age_dispersion",
                   "accretion_in_cluster": "f_acc_clustered"}[key]
            return fd.mass_trend(key, end["m_sinks"], end[col])
        return go

    def merger_trend(key):
        def go():
            m, n_mer, life = _mergers_and_lifetimes(res)
            return fd.mass_trend(key, m, n_mer if key == "mergers" else life)
        return go

    return [
        ("cluster_onset", "6.1", lambda: fd.cluster_onset(totals())),
        ("clustered_plateau", "6.1",
         lambda: fd.clustered_fraction_plateau(totals())),
        ("cluster_count", "8.1", lambda: fd.cluster_count(res.trace_table("lifetimes"))),
        ("reservoir_extent", "6.4",
         lambda: fd.reservoir_extent(res.table("cluster_reservoirs", "cluster_reservoirs"),
                                     _reservoir_edge(res))),
        ("shock_velocity", "5.1.1", lambda: fd.shock_velocity(res.table("maps", "t0_xy"))),
        ("sfe_ff", "5.4", lambda: fd.sfe_per_free_fall(res.table("density_mass",
                                                                  "density_mass"))),
        ("accretion_densities", "5.4",
         lambda: fd.accretion_densities(res.table("density_mass", "density_mass"),
                                        times()[1] - times()[0])),
        ("core_timescale", "5.3",
         lambda: fd.core_timescale(res.table("timescales", "timescales"),
                                   res.table("timescales", "timescale_bins"))),
        ("low_density_flow", "5.3",
         lambda: fd.low_density_flow(res.table("timescales", "timescales"),
                                     res.table("timescales", "timescale_bins"))),
        ("sink_reservoir", "5.2", lambda: fd.sink_reservoir_scale(res.table("presink",
                                                                            "profiles"))),
        ("sink_formation", "5.2.1",
         lambda: fd.sink_formation_mass(res.table("presink", "profiles"),
                                        *_presink_groups(res))),
        ("continuous_accretion", "8.1",
         lambda: fd.continuous_accretion(res.table("history", "accretion"),
                                         times()[2])),
        ("density_slope", "6.6.2",
         lambda: fd.density_slope(res.table("figure_data", "profiles_6_8"))),
        ("mergers", "6.6.3", merger_trend("mergers")),
        ("lifetimes", "6.6.3", merger_trend("lifetimes")),
        ("mass_radius", "6.6.5",
         lambda: fd.mass_radius(final_at_end()["m_sinks"], final_at_end()["hmr_sinks"])),
        ("j_spec", "6.6.6", trend("j_spec")),
        ("angmom_directions", "6.6.7",
         lambda: fd.angular_momentum_directions(final_at_end()[["Lx", "Ly", "Lz"]]
                                                .to_numpy(float))),
        ("accretion_in_cluster", "6.7", trend("accretion_in_cluster")),
        ("age_spread_trend", "6.8.2", trend("age_spread_trend")),
        ("age_spread", "6.8.2",
         lambda: fd.age_spread(res.table("cluster_table", "final"), *times()[1:])),
        ("merger_age_spread", "6.8",
         lambda: fd.merger_age_spread(final_at_end()["sf_age_dispersion"],
                                      _merger_counts(res, final_at_end()["cluster_id"]))),
        ("association", "7",
         lambda: fd.association_expansion(res.table("associations", "evidence"),
                                          times()[2])),
        ("tidal_unbinding", "7.7",
         lambda: fd.tidal_unbinding(res.table("associations", "systems"),
                                    res.table("associations", "choice"))),
    ]


def compute_findings(result) -> list:
    """Every finding of the report, measured on one run.

    Parameters
    ----------
    result : workflows.result.PipelineResult

    Returns
    -------
    list of clustertrace.findings.Finding
        In report order; a finding whose input table is missing is
        ``NOT_TESTABLE`` with the reason the table is missing.
    """
    rows = []
    for key, section, thunk in _recipes(result):
        try:
            rows.append(thunk())
        except (MissingInput, FileNotFoundError) as exc:
            rows.append(fd.Finding(key, section, "(see the thesis section)", "-",
                                   verdict=fd.NOT_TESTABLE,
                                   reason=f"input table missing: {exc}"))
    return rows


def _cell(text):
    return str(text).replace("|", "\\|").replace("\n", " ")


def findings_markdown(rows, *, source="") -> str:
    """The report as Markdown (a title, the counts of verdicts, one table row per finding).

    Parameters
    ----------
    rows : list of clustertrace.findings.Finding
    source : str
        The run's source (shown under the title).
    """
    counts = {v: sum(r.verdict == v for r in rows)
              for v in (fd.HOLDS, fd.DOES_NOT_HOLD, fd.NOT_TESTABLE)}
    head = ["# Thesis findings tested on this run", "",
            f"Source: `{source}`" if source else "", "",
            "Computed from the pipeline's stored tables by `clustertrace.findings` "
            "(rules and thresholds: docs/pipeline.md, \"The findings report\").", "",
            "; ".join(f"{v}: {n}" for v, n in counts.items()), "",
            "| finding (thesis) | section | measured on this run | value | uncertainty | "
            "verdict | reason |", "|---|---|---|---|---|---|---|"]
    body = [f"| {_cell(r.statement)} | {r.section} | {_cell(r.quantity)} | {_cell(r.value)} | "
            f"{_cell(r.uncertainty)} | **{r.verdict}** | {_cell(r.reason)} |" for r in rows]
    return "\n".join(head + body) + "\n"


def write_findings(result, rows=None) -> str:
    """Write ``result.out/findings.md`` atomically; return its path.

    Parameters
    ----------
    result : workflows.result.PipelineResult
    rows : list of Finding, optional
        Already computed (default `compute_findings`).
    """
    rows = compute_findings(result) if rows is None else rows
    path = os.path.join(result.out, FINDINGS_FILE)
    with atomic_path(path, suffix=".md") as tmp, open(tmp, "w") as fh:
        fh.write(findings_markdown(rows, source=result.source))
    return path
