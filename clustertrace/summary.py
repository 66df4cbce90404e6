"""Plain-text summaries of snapshots and series (used by ``clustertrace info``)."""
from __future__ import annotations


from .core.snapshot import Snapshot, SnapshotSeries

__all__ = ["describe_snapshot", "describe_series", "absent_lines"]


def describe_snapshot(snap: Snapshot) -> str:
    """A few lines saying what one snapshot holds (reads the header only)."""
    lines = [f"file:    {snap.path}",
             f"format:  {snap.format}",
             f"time:    {snap.time:.6g} Myr",
             f"gas:     {len(snap.gas)} particles; columns: "
             f"{', '.join(snap.gas.columns) or '-'}",
             f"sinks:   {len(snap.sinks)}; columns: "
             f"{', '.join(snap.sinks.columns) or '-'}"]
    lines += absent_lines(snap)
    if snap.units:
        lines.append("units:   " + ", ".join(f"{k}={v}" for k, v in
                                              sorted(snap.units.items())))
    if snap.has_events:
        ev = snap.events
        lines.append(f"events:  {len(ev.accretion)} accretion, {len(ev.creation)} "
                     f"sink creation, covering ({ev.t_start:.6g}, {ev.t_end:.6g}] Myr")
    else:
        lines.append("events:  none")
    return "\n".join(lines)


def absent_lines(snap: Snapshot, note="") -> list:
    """Lines naming the columns of the snapshot's format that it lacks, per
    particle kind with particles (`clustertrace.io.registry.absent_columns`):
    optional ones, and for our format those the analysis needs.

    Parameters
    ----------
    snap : Snapshot
    note : str
        Appended to each label (e.g. " (first snapshot)").

    Returns
    -------
    list of str
        Empty when nothing is absent (or the format declares no columns).
    """
    from .io.registry import absent_columns
    lines = []
    for kind, (required, optional) in absent_columns(snap).items():
        if required:
            lines.append(f"{kind} columns absent, needed by the analysis{note}: "
                         + ", ".join(required))
        if optional:
            lines.append(f"{kind} columns absent, optional{note}: " + ", ".join(optional))
    return lines


def describe_series(series: SnapshotSeries) -> str:
    """A table of the snapshots of a series: time, gas and sink counts, events."""
    rows = [f"series:  {len(series)} snapshots, t = {series.times[0]:.6g} .. "
            f"{series.times[-1]:.6g} Myr"]
    first = series[0]
    rows.append(f"format:  {first.format}")
    rows.append(f"gas columns:  {', '.join(first.gas.columns) or '-'}")
    rows.append(f"sink columns: {', '.join(first.sinks.columns) or '-'}")
    rows += absent_lines(first, " (first snapshot)")
    if first.units:
        rows.append("units:   " + ", ".join(f"{k}={v}" for k, v in
                                              sorted(first.units.items())))
    rows.append(f"{'#':>4} {'time [Myr]':>12} {'n_gas':>10} {'n_sinks':>8} "
                f"{'accretions':>10} {'creations':>9}  file")
    n_events = 0
    for i, path in enumerate(series.paths):
        s = series[i]
        if s.has_events:
            n_events += 1
            acc, cre = len(s.events.accretion), len(s.events.creation)
        else:
            acc = cre = "-"
        rows.append(f"{i:>4} {s.time:>12.6g} {len(s.gas):>10} {len(s.sinks):>8} "
                    f"{acc!s:>10} {cre!s:>9}  {path}")
    rows.append(f"event logs: {'in every snapshot' if n_events == len(series) else ('none' if n_events == 0 else f'in {n_events} of {len(series)}')}")
    skipped = getattr(series, "skipped", [])
    if skipped:
        rows.append(f"skipped (damaged, left out of the series): {len(skipped)}")
        rows += [f"    {f}: {r}" for f, r in skipped]
    return "\n".join(rows)
