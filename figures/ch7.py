"""Chapter 7 figures (the OB association), drawn from the diagnostics tables only.

Inputs are the tables of `clustertrace.diagnostics.system_diagnostics`
(``systems``: one row per system per snapshot; ``members``: one row per
member per snapshot; ``final_sinks``), of
`clustertrace.associations.detect_associations` (``evidence``,
``comparisons``) and, for Fig. 7.4, `clustertrace.diagnostics.system_map_table`.
Colours follow the thesis: the association red, the comparison clusters blue
and green.  `draw_chapter7` draws every figure the tables support and saves
them with provenance (`figures.style.save_figure`).
"""
from __future__ import annotations

import textwrap
import os

import numpy as np
from matplotlib.patches import Circle

from clustertrace.associations import chosen_system

from .style import new_figure, save_figure

__all__ = ["SYSTEM_COLOURS", "fig_7_1", "fig_7_2", "fig_7_3", "fig_7_4", "fig_7_5",
           "fig_7_6", "fig_7_7", "fig_7_8", "fig_7_9", "fig_7_10", "fig_7_11", "fig_7_12",
           "compactness_times", "draw_chapter7"]

#: Line colours: the association first, then its comparison clusters.
SYSTEM_COLOURS = ("red", "blue", "green", "orange", "purple", "brown")

_T = "time [Myr]"
_PC = "[pc]"
_RHO = r"[M$_\odot$ pc$^{-3}$]"


def _rows(systems, system):
    r = systems[systems["system"] == system].sort_values("time")
    if not len(r):
        raise ValueError(f"system {system!r}: not in the diagnostics table (systems: "
                         f"{sorted(systems['system'].unique().tolist(), key=str)})")
    return r


def _member_rows(members, system):
    m = members[members["system"] == system]
    if not len(m):
        raise ValueError(f"system {system!r}: no rows in the members table")
    return m


def _label(system, k):
    return f"association {system}" if k == 0 else f"cluster {system}"


# --------------------------------------------------------------------------
# maps of one system (7.1-7.4)
# --------------------------------------------------------------------------
def fig_7_1(members, system, *, axes=("x", "z"), centre=(0.0, 0.0, 0.0)):
    """Fig. 7.1: x-z paths of an association's members over all snapshots.

    Parameters
    ----------
    members : pandas.DataFrame
        Members table (``system, time, formed, x, y, z``).
    system
        The association.
    axes : (str, str)
        Projection (thesis: x-z).
    centre : (3,) sequence
        Subtracted from the positions [pc] (the thesis: the centre of mass
        of the simulation).

    Notes
    -----
    Protosinks (members not formed yet, ``formed`` False) are small grey
    dots (collection 0), formed sinks dots coloured by time (collection 1).
    """
    m = _member_rows(members, system)
    off = dict(zip("xyz", np.asarray(centre, float)))
    a, b = axes
    fig, ax = new_figure()
    pre, post = m[~m["formed"].astype(bool)], m[m["formed"].astype(bool)]
    ax.scatter(pre[a] - off[a], pre[b] - off[b], s=1, c="0.6", lw=0, label="protosinks")
    sc = ax.scatter(post[a] - off[a], post[b] - off[b], s=3, c=post["time"], cmap="viridis",
                    lw=0, label="sinks")
    fig.colorbar(sc, ax=ax, label=_T)
    ax.set_xlabel(f"{a} {_PC}")
    ax.set_ylabel(f"{b} {_PC}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="upper left", markerscale=4)
    return fig


def compactness_times(systems, system, t_min=None, *, offset=0.5, hmr="hmr_conserved"):
    """The four times of Fig. 7.2: before, at and after maximum compactness, the end.

    Parameters
    ----------
    systems : pandas.DataFrame
        Diagnostics table.
    system
        The association.
    t_min : float, optional
        Time of maximum compactness [Myr] (the detector's ``t_min``);
        default the time of the smallest ``hmr``.
    offset : float
        "Before" and "after" are the snapshots nearest t_min -/+ offset [Myr].
    hmr : str
        Column used when ``t_min`` is not given.

    Returns
    -------
    list of float
        Four snapshot times [Myr].
    """
    r = _rows(systems, system)
    t = r["time"].to_numpy(float)
    if t_min is None:
        h = r[hmr].to_numpy(float)
        if not np.isfinite(h).any():
            raise ValueError(f"system {system!r}: {hmr} is never defined; give t_min")
        t_min = t[int(np.nanargmin(h))]

    def near(x):
        return float(t[int(np.argmin(np.abs(t - x)))])
    return [near(t_min - offset), near(t_min), near(t_min + offset), float(t[-1])]


#: What each of Fig. 7.2's four times is (`compactness_times` order).
EPOCH_NAMES = ("before maximum compactness", "maximum compactness",
               "after maximum compactness", "end")


def distinct_epochs(times, names=EPOCH_NAMES):
    """Merge coinciding epochs: one (time, "name = name") per distinct time.

    Parameters
    ----------
    times : sequence of float
        Epoch times [Myr].
    names : sequence of str
        What each time is.

    Returns
    -------
    list of (float, str)
        In the order of first appearance; times within 1e-9 Myr are one epoch.
    """
    out = []
    for t, name in zip(times, names):
        for k, (t0, n0) in enumerate(out):
            if abs(t0 - float(t)) <= 1e-9:
                out[k] = (t0, f"{n0} = {name}")
                break
        else:
            out.append((float(t), name))
    return out


def fig_7_2(members, system, times, *, axes=("x", "z")):
    """Fig. 7.2: the association at its distinct epochs, members red over all paths grey.

    Parameters
    ----------
    members : pandas.DataFrame
        Members table.
    system
        The association.
    times : sequence of 4 float
        Snapshot times [Myr] (`compactness_times`): before, at and after
        maximum compactness and the end.  Coinciding times are drawn once
        (`distinct_epochs`), the panel title naming every epoch it shows.
    axes : (str, str)
        Projection.

    Notes
    -----
    One panel per distinct time (2 x 2 for four, one row for fewer).  Each
    panel: collection 0 the paths (every member row, grey), collection 1 the
    members at that time (red; formed sinks only).
    """
    m = _member_rows(members, system)
    a, b = axes
    epochs = distinct_epochs(times)
    n = len(epochs)
    shape = (2, 2) if n == 4 else (1, max(n, 1))
    size = (8.0, 5.5) if n == 4 else (3.2 * max(n, 1) + 1.0, 3.4)
    fig, axs = new_figure(nrows=shape[0], ncols=shape[1], sharex=True, sharey=True,
                          figsize=size, squeeze=False)
    for ax, (t, title) in zip(axs.ravel(), epochs):
        ax.scatter(m[a], m[b], s=1, c="0.75", lw=0)
        now = m[np.isclose(m["time"], t) & m["formed"].astype(bool)]
        ax.scatter(now[a], now[b], s=8, c="red", lw=0)
        ax.set_title(textwrap.fill(f"{title}: {t:.2f} Myr", 48), fontsize=8)
        ax.set_aspect("equal", adjustable="box")
    for ax in axs[-1]:
        ax.set_xlabel(f"{a} {_PC}")
    for ax in axs[:, 0]:
        ax.set_ylabel(f"{b} {_PC}")
    return fig


def fig_7_3(final_sinks, members, systems, system, *, axes=("x", "z"), scale=None):
    """Fig. 7.3: positions and velocities of members (red) and other sinks (grey).

    Velocities are relative to the association's centre-of-mass velocity at
    the last snapshot; arrows show the two projected components [pc/Myr].

    Parameters
    ----------
    final_sinks : pandas.DataFrame
        Every sink at the last snapshot (``sink_id, x, y, z, vx, vy, vz``).
    members : pandas.DataFrame
        Members table (for the member ids at the last snapshot).
    systems : pandas.DataFrame
        Diagnostics table (the centre-of-mass velocity ``vx, vy, vz``).
    system
        The association.
    axes : (str, str)
        Projection.
    scale : float, optional
        Quiver scale (matplotlib units); default automatic.

    Notes
    -----
    Quiver 0: the other sinks (grey), quiver 1: the members (red).
    """
    last = _rows(systems, system).iloc[-1]
    vcom = {c: float(last[f"v{c}"]) for c in "xyz"}
    m = _member_rows(members, system)
    ids = m.loc[np.isclose(m["time"], last["time"]) & m["formed"].astype(bool), "sink_id"]
    mine = final_sinks["sink_id"].isin(ids.to_numpy())
    a, b = axes
    if scale is None:
        speed = np.hypot(final_sinks[f"v{a}"] - vcom[a], final_sinks[f"v{b}"] - vcom[b])
        top = float(np.nanmax(speed)) if len(speed) else 0.0
        scale = None if top > 0 else 1.0          # all at rest: no autoscaling by 0
    fig, ax = new_figure()
    for sel, colour in ((~mine, "0.6"), (mine, "red")):
        s = final_sinks[sel]
        ax.quiver(s[a], s[b], s[f"v{a}"] - vcom[a], s[f"v{b}"] - vcom[b], color=colour,
                  angles="xy", scale=scale, width=0.003)
        ax.scatter(s[a], s[b], s=6, c=colour, lw=0)
    ax.set_xlabel(f"{a} {_PC}")
    ax.set_ylabel(f"{b} {_PC}")
    ax.set_title(f"t = {float(last['time']):.2f} Myr, velocities relative to the "
                 "association [pc/Myr]", fontsize=8)
    ax.set_aspect("equal", adjustable="datalim")
    return fig


_MAP_COLOURS = (("orange", "red"), ("cyan", "darkblue"), ("violet", "green"),
                ("gold", "brown"))


def fig_7_4(maps, system, comparisons=()):
    """Fig. 7.4: x-y and x-z maps of the association and two neighbours at three times.

    Parameters
    ----------
    maps : pandas.DataFrame
        `clustertrace.diagnostics.system_map_table` rows (``snapshot, time,
        system, kind, x, y, z``) at three snapshots; optional
        ``attrs["epochs"]``: snapshot (str) -> what it is (e.g. "maximum
        compactness"), named in the row's titles.
    system
        The association.
    comparisons : sequence
        The comparison clusters.

    Notes
    -----
    Per system: sinks large dots and gas still to be accreted small dots, in
    the thesis colours (association orange / red, first cluster cyan / deep
    blue, second light pink / green); other gas grey.  One legend below the
    axes names the sinks and the gas of each system and the other gas.
    """
    from matplotlib.lines import Line2D
    snaps = sorted(maps["snapshot"].unique())
    epochs = {str(k): v for k, v in dict(maps.attrs.get("epochs", {})).items()}
    fig, axs = new_figure(nrows=len(snaps), ncols=2, figsize=(7.0, 3.0 * len(snaps) + 0.6),
                          squeeze=False)
    order = [system] + list(comparisons)
    for i, (row, k) in enumerate(zip(axs, snaps)):
        at = maps[maps["snapshot"] == k]
        t = float(at["time"].iloc[0])
        env = at[at["kind"] == "environment"]
        what = epochs.get(str(int(k)))
        for ax, (a, b) in zip(row, (("x", "y"), ("x", "z"))):
            ax.scatter(env[a], env[b], s=0.5, c="0.8", lw=0)
            for j, s in enumerate(order):
                sink_c, gas_c = _MAP_COLOURS[j % len(_MAP_COLOURS)]
                mine = at[at["system"] == s]
                g, sk = mine[mine["kind"] == "gas"], mine[mine["kind"] == "sink"]
                ax.scatter(g[a], g[b], s=1, c=gas_c, lw=0)
                ax.scatter(sk[a], sk[b], s=10, c=sink_c, lw=0)
            ax.set_xlabel(f"{a} {_PC}")
            ax.set_ylabel(f"{b} {_PC}")
            ax.set_title(f"{what}: t = {t:.2f} Myr" if what else f"t = {t:.2f} Myr",
                         fontsize=8)
    handles = []
    for j, s in enumerate(order):
        sink_c, gas_c = _MAP_COLOURS[j % len(_MAP_COLOURS)]
        handles.append(Line2D([], [], ls="none", marker="o", ms=5, color=sink_c,
                              label=f"{_label(s, j)}: sinks"))
        handles.append(Line2D([], [], ls="none", marker="o", ms=2.5, color=gas_c,
                              label=f"{_label(s, j)}: gas still to be accreted"))
    handles.append(Line2D([], [], ls="none", marker="o", ms=2.5, color="0.8",
                          label="other gas (sample)"))
    fig.legend(handles=handles, loc="outside lower center", ncols=2)
    return fig


# --------------------------------------------------------------------------
# time series (7.5-7.8, 7.10-7.12)
# --------------------------------------------------------------------------
def fig_7_5(systems, system):
    """Fig. 7.5: half-mass radius against time, conserved mass (blue) and sinks only (red).

    Line 0 is ``hmr_conserved``, line 1 ``hmr_sinks`` (NaN where the thesis
    rule leaves the radius undefined: gaps).
    """
    r = _rows(systems, system)
    fig, ax = new_figure()
    ax.plot(r["time"], r["hmr_conserved"], "b-", label="conserved mass (sinks + gas)")
    ax.plot(r["time"], r["hmr_sinks"], "r-", label="sinks only")
    ax.set_yscale("log")
    ax.set_xlabel(_T)
    ax.set_ylabel(f"half-mass radius {_PC}")
    ax.legend(loc="best")
    return fig


def fig_7_6(systems, members, system):
    """Fig. 7.6: local density of every member (grey) and the median inside the HMR (red).

    One grey line per member sink from its formation (lines 0..K-1, sorted
    by sink id), then the red median line (``rho_local_median``).
    """
    r = _rows(systems, system)
    m = _member_rows(members, system)
    m = m[m["formed"].astype(bool)].sort_values(["sink_id", "time"])
    fig, ax = new_figure()
    for _, g in m.groupby("sink_id", sort=True):
        ax.plot(g["time"], g["rho_local"], "-", color="0.6", lw=0.6)
    ax.plot(r["time"], r["rho_local_median"], "r-", lw=2, label="median inside r$_{half}$")
    ax.set_yscale("log")
    ax.set_xlabel(_T)
    ax.set_ylabel(f"local density {_RHO}")
    ax.legend(loc="best")
    return fig


def _per_system(systems, names, column, ylabel, *, log=True, unity=False):
    fig, ax = new_figure()
    for k, s in enumerate(names):
        r = _rows(systems, s)
        ax.plot(r["time"], r[column], "-", color=SYSTEM_COLOURS[k % len(SYSTEM_COLOURS)],
                label=_label(s, k))
    if unity:
        ax.axhline(1.0, color="k", ls="--", lw=1)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel(_T)
    ax.set_ylabel(ylabel)
    ax.legend(loc="best")
    return fig


def fig_7_7(systems, system, comparisons=()):
    """Fig. 7.7: volume density inside the sinks-only half-mass radius against time.

    One line per system (association first, line k = system k), column
    ``rho_hmr_sinks``.
    """
    return _per_system(systems, [system, *comparisons], "rho_hmr_sinks",
                       f"density inside r$_{{half}}$, sinks {_RHO}")


def fig_7_8(systems, system, comparisons=()):
    """Fig. 7.8: as Fig. 7.7 with the conserved mass (``rho_hmr_conserved``)."""
    return _per_system(systems, [system, *comparisons], "rho_hmr_conserved",
                       f"density inside r$_{{half}}$, sinks + gas {_RHO}")


def fig_7_10(systems, system, comparisons=()):
    """Fig. 7.10: median tidal / self-gravity force ratio against time.

    One line per system (``median_tidal_ratio``), then the dashed line at 1.
    """
    return _per_system(systems, [system, *comparisons], "median_tidal_ratio",
                       r"median $|F_{tid}| / |F_{self}|$", unity=True)


def fig_7_11(systems, system, comparisons=()):
    """Fig. 7.11: binding ratio E_kin / |E_grav| (spherical E_grav, ``q_kin_sph``)."""
    return _per_system(systems, [system, *comparisons], "q_kin_sph",
                       r"$E_{kin} / |E_{grav}|$", unity=True)


def fig_7_12(systems, system, comparisons=()):
    """Fig. 7.12: binding ratio (E_kin + E_tid) / |E_grav| (eq. 7.4 E_tid, ``q_tid_sph``)."""
    return _per_system(systems, [system, *comparisons], "q_tid_sph",
                       r"$(E_{kin} + E_{tid}) / |E_{grav}|$", unity=True)


# --------------------------------------------------------------------------
# the sketch (7.9)
# --------------------------------------------------------------------------
def fig_7_9(n_members=12):
    """Fig. 7.9: the tidal force construction, computed on a ring of members.

    Left (a): the pull of one external source (green) on each member and
    the mean pull.  Right (b): tidal forces (pull minus mean pull) from the
    green source (green arrows), from a second (yellow) source (yellow) and
    their sum (red), from `clustertrace.tidal.tidal_forces`.  Lengths are in
    arbitrary units (each set of arrows scaled to be visible).
    """
    from clustertrace.tidal import tidal_forces

    ang = np.linspace(0.0, 2.0 * np.pi, n_members, endpoint=False)
    ring = np.column_stack([np.cos(ang), np.sin(ang), np.zeros(n_members)])
    mass = np.ones(n_members)
    src = {"green": np.array([4.0, 0.0, 0.0]), "gold": np.array([-1.5, 3.5, 0.0])}
    fig, (a, b) = new_figure(ncols=2, figsize=(8.0, 4.0))
    # (a) pulls of the green source
    d = src["green"] - ring
    pull = d / np.linalg.norm(d, axis=1)[:, None] ** 3
    k = 1.5 / np.abs(pull).max()
    a.quiver(ring[:, 0], ring[:, 1], k * pull[:, 0], k * pull[:, 1], color="green",
             angles="xy", scale_units="xy", scale=1)
    mean = pull.mean(axis=0)
    a.quiver([0], [0], [k * mean[0]], [k * mean[1]], color="k", angles="xy",
             scale_units="xy", scale=1)
    a.text(0.05, -0.25, "mean pull", fontsize=8)
    # (b) tidal forces
    total = np.zeros((n_members, 3))
    parts = {}
    for colour, x in src.items():
        tf = tidal_forces(ring, mass, x[None], [1.0])
        parts[colour] = tf.tidal
        total += tf.tidal
    kt = 0.8 / max(np.linalg.norm(v, axis=1).max() for v in (*parts.values(), total))
    for colour, v in (*parts.items(), ("red", total)):
        b.quiver(ring[:, 0], ring[:, 1], kt * v[:, 0], kt * v[:, 1], color=colour,
                 angles="xy", scale_units="xy", scale=1)
    for ax, title in ((a, "(a) pull of one external source"),
                      (b, "(b) tidal forces: pull minus mean pull")):
        ax.add_patch(Circle((0, 0), 1.0, fill=False, ls=":", color="0.5"))
        ax.scatter(ring[:, 0], ring[:, 1], s=20, c="k", zorder=3)
        for colour, x in src.items():
            ax.scatter([x[0]], [x[1]], s=120, c=colour, edgecolors="k", zorder=3)
        ax.set_xlim(-2.5, 4.8)
        ax.set_ylim(-2.5, 4.3)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(title, fontsize=9)
    b.text(2.2, -2.2, "expansive along the line to a source,\ncompressive at 90 degrees",
           fontsize=7, ha="center")
    return fig


# --------------------------------------------------------------------------
# all of chapter 7
# --------------------------------------------------------------------------
def _tables(diagnostics, detection):
    if hasattr(diagnostics, "systems"):
        d = {"systems": diagnostics.systems, "members": diagnostics.members,
             "final_sinks": diagnostics.final_sinks}
    else:
        d = dict(diagnostics)
    missing = [k for k in ("systems", "members") if k not in d]
    if missing:
        raise ValueError(f"diagnostics: expected tables {missing} (a SystemDiagnostics or "
                         "a mapping with 'systems', 'members' and optionally 'final_sinks')")
    det = {}
    if detection is not None:
        det = ({"evidence": detection.evidence, "comparisons": detection.comparisons}
               if hasattr(detection, "evidence") else dict(detection))
    return d, det


def _pick_system(det, system):
    """(system, flagged?, evidence row or None)."""
    ev = det.get("evidence")
    if system is None and (ev is None or not len(ev)):
        raise ValueError("draw_chapter7: no detection given; name the system to draw "
                         "(system=)")
    return chosen_system(ev, system)


def draw_chapter7(diagnostics, detection, out_dir, provenance, *, system=None,
                  comparisons=None, maps=None, offset=0.5):
    """Draw Figs. 7.1-7.12 for one association and save them with provenance.

    Parameters
    ----------
    diagnostics : SystemDiagnostics or mapping
        Its ``systems``, ``members`` and (for Fig. 7.3) ``final_sinks``
        tables.
    detection : AssociationResult, mapping or None
        Its ``evidence`` and ``comparisons`` tables; picks the system (the
        top-ranked candidate, else the best-scoring system, captioned as not
        flagged), its time of maximum compactness and its comparisons.
    out_dir : str
        Folder of the PNG files (``fig_7_<n>.png``).
    provenance : dict
        Stored in each PNG (`figures.style.save_figure`), with ``figure``,
        ``system`` and ``comparisons`` added.
    system : optional
        Draw this system instead (any system of the diagnostics).
    comparisons : sequence, optional
        Its comparison clusters instead of the detector's.
    maps : pandas.DataFrame, optional
        `clustertrace.diagnostics.system_map_table` rows; Fig. 7.4 is drawn
        only when given.
    offset : float
        Fig. 7.2's "before" and "after" distance from maximum compactness [Myr].

    Returns
    -------
    list of dict
        Gallery entries ``number, caption, path`` in figure order.
    """
    d, det = _tables(diagnostics, detection)
    systems, members = d["systems"], d["members"]
    name, flagged, ev = _pick_system(det, system)
    if comparisons is None:
        comp = det.get("comparisons")
        comparisons = (comp[comp["system"] == name].sort_values("rank")["comparison"].tolist()
                       if comp is not None and len(comp) else [])
    comparisons = [c for c in comparisons if (systems["system"] == c).any()]
    t_min = float(ev["t_min"]) if ev is not None and np.isfinite(ev["t_min"]) else None
    what = f"system {name}" + ("" if flagged else " (not flagged as an association)")
    cmp_txt = (", comparison clusters " + ", ".join(str(c) for c in comparisons)
               if comparisons else "")
    entries = []
    prov = dict(provenance, system=str(name), comparisons=[str(c) for c in comparisons])

    def add(number, caption, fig):
        path = os.path.join(out_dir, f"fig_{number.replace('.', '_')}.png")
        save_figure(fig, path, dict(prov, figure=number))
        entries.append({"number": number, "caption": caption, "path": path})

    add("7.1", f"x-z paths of the members of {what}: protosinks grey, sinks coloured by "
        "time.", fig_7_1(members, name))
    times = compactness_times(systems, name, t_min, offset=offset)
    add("7.2", f"{what.capitalize()} before, at and after maximum compactness "
        f"({times[1]:.2f} Myr) and at the end: members red over all their paths grey.",
        fig_7_2(members, name, times))
    if d.get("final_sinks") is not None:
        add("7.3", f"Positions and velocities relative to {what} (red) and of the other "
            "sinks (grey) at the last snapshot.",
            fig_7_3(d["final_sinks"], members, systems, name))
    if maps is not None and len(maps):
        add("7.4", f"x-y and x-z maps of {what}{cmp_txt}: sinks and gas still to be "
            "accreted in distinct colours over the other gas.",
            fig_7_4(maps, name, comparisons))
    add("7.5", f"Half-mass radius of {what}: conserved mass (blue) and sinks only (red).",
        fig_7_5(systems, name))
    add("7.6", f"Local density of each member of {what} (grey) and the median over the "
        "members inside the half-mass radius (red).", fig_7_6(systems, members, name))
    add("7.7", f"Volume density inside the half-mass radius, sinks only: {what} (red)"
        f"{cmp_txt}.", fig_7_7(systems, name, comparisons))
    add("7.8", f"Volume density inside the half-mass radius, sinks and gas still to be "
        f"accreted: {what} (red){cmp_txt}.", fig_7_8(systems, name, comparisons))
    add("7.9", "The tidal force construction: pulls of an external source, their mean, "
        "and the tidal forces of two sources and their sum.", fig_7_9())
    add("7.10", f"Median tidal / self-gravity force ratio: {what} (red){cmp_txt}.",
        fig_7_10(systems, name, comparisons))
    add("7.11", f"Binding ratio E_kin / |E_grav| (spherical): {what} (red){cmp_txt}.",
        fig_7_11(systems, name, comparisons))
    add("7.12", f"Binding ratio (E_kin + E_tid) / |E_grav| (spherical, eq. 7.4): {what} "
        f"(red){cmp_txt}.", fig_7_12(systems, name, comparisons))
    return entries
