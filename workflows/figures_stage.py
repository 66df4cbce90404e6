"""The figures stage: stored stage tables -> PNG files -> HTML gallery.

Physics is never recomputed here: every figure is drawn from tables the
pipeline's stages wrote (`workflows.pipeline.PipelineResult.table`); this
module only picks the rows a figure shows (e.g. the last snapshot) and calls
the drawing function of `figures.ch4` / `ch5` / `ch6`.

Figures are registered in `FIGURES` (number, caption, drawing recipe) with
`register`.  A recipe returns the figure, or ``(figure, fields)`` when its
caption names run-dependent things (the chapter 7 system and its comparison
clusters): the caption is then ``caption.format(**fields)``.  A recipe whose input
table is missing (a stage skipped, e.g. for a series without gas) or empty
raises `MissingInput`; the figure is then listed in the gallery as skipped,
with the reason, instead of failing the run.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import pandas as pd

from clustertrace import __version__
from clustertrace.reconstruct import ASSIGNED_WARNING, assigned_warning  # noqa: F401 (the summary's threshold)
from figures import ch4, ch5, ch6, ch7
from figures.gallery import write_gallery
from figures.style import save_figure
from .result import MissingInput, PipelineResult


@dataclass
class FigureSpec:
    """One gallery entry: thesis figure number, caption, and how to draw it."""

    number: str
    caption: str
    draw: Callable


#: Every registered figure, in gallery order.
FIGURES: list[FigureSpec] = []


def register(number, caption):
    """Decorator: add ``draw(inputs) -> Figure`` to `FIGURES` as figure ``number``."""
    def deco(fn):
        FIGURES.append(FigureSpec(number, caption, fn))
        return fn
    return deco


class Inputs:
    """The stored tables of one run, loaded on demand and remembered.

    ``used`` lists the ``stage/table`` names read since the last `reset`
    (recorded in each figure's provenance).
    """

    def __init__(self, result: PipelineResult):
        self.result = result
        self._cache = {}
        self.used = []
        self.memo = {}

    def reset(self):
        """Start recording the inputs of a new figure."""
        self.used = []

    def table(self, stage, name, *, nonempty=None):
        """Table ``name`` of ``stage``; `MissingInput` if absent, or if empty and
        ``nonempty`` (the reason) is given."""
        key = (stage, name)
        if key not in self._cache:
            self._cache[key] = self.result.table(stage, name)
        self.used.append(f"{stage}/{name}")
        df = self._cache[key]
        if nonempty is not None and not len(df):
            raise MissingInput(nonempty)
        return df

    # -- common selections --------------------------------------------------
    def clusters(self):
        """The cluster table (all traced clusters, all snapshots)."""
        return self.table("cluster_table", "clusters",
                          nonempty="no cluster was found in any snapshot")

    def final(self):
        """Ranked final clusters and their members."""
        return (self.table("cluster_table", "final",
                           nonempty="no traced cluster at the last snapshot"),
                self.table("cluster_table", "members"))

    def at_last_time(self, df):
        """Rows of ``df`` at its last ``time``."""
        return df[np.isclose(df["time"], df["time"].max())] if len(df) else df

    def require_history(self):
        """`MissingInput` unless the run has an accretion history with accreted gas."""
        man = self.result.manifest("history")
        if man.get("mode", "none") == "none":
            raise MissingInput(f"no accretion history: {man.get('reason', 'not computed')}")
        if not man.get("n_accreted", 0):
            raise MissingInput("no accretion history: no gas was accreted in the series")

    def last_sinks(self):
        """Sink-table rows of the last snapshot."""
        s = self.table("sink_table", "sinks", nonempty="no sink in any snapshot")
        return self.at_last_time(s)


# ---------------------------------------------------------------- chapter 4
@register("4.1", "Ratio of each sink's local potential (eq. 4.1) at successive snapshots "
          "against their mean, for all sinks over all snapshots; the dashed line is the "
          "background threshold Φ_bg.")
def _f4_1(inp):
    return ch4.fig_4_1(inp.table("potential_change", "potential_change",
                                 nonempty="no sink has a local potential in two "
                                          "successive snapshots"),
                       phi_bg=inp.result.config["finder"]["phi_bg"])


@register("4.2", "The six events of cluster tracing (schematic): merger, split, formation, "
          "dissolution, sink accretion and sink ejection. The tracer reports each as a row "
          "of the trace stage's events table.")
def _f4_2(inp):
    return ch4.fig_4_2()


# ---------------------------------------------------------------- chapter 5
@register("5.1", "All gas at the first snapshot (x-y column density), coloured by the "
          "mass-weighted v_y relative to the centre of mass of gas and sinks.")
def _f5_1(inp):
    return ch5.fig_5_1(inp.table("maps", "t0_xy"))


def _accreted_t0(inp):
    return inp.table("maps", "scatter_t0", nonempty="no gas of the first snapshot is "
                                                     "accreted later")


@register("5.2", "All gas at the first snapshot (grey column density) and the gas accreted "
          "later, at its initial position, coloured by accretion time.")
def _f5_2(inp):
    return ch5.fig_5_2(inp.table("maps", "t0_xy"), _accreted_t0(inp))


@register("5.3", "\"Cities diagram\": gas number density against y at the first snapshot; "
          "grey all gas (mass per cell), coloured the gas accreted later, by accretion time.")
def _f5_3(inp):
    return ch5.fig_5_3(inp.table("maps", "scatter_t0/cities"), _accreted_t0(inp))


@register("5.4", "Cumulative reservoir mass around each protosink at the last snapshot "
          "before its sink forms, mean per final-sink-mass bin (count in brackets), with "
          "log-standard-deviation error bars; triangles mark the bins' half-mass radii, "
          "dashed/dotted lines the outer/inner accretion radii.")
def _f5_4(inp):
    return ch5.fig_5_4(inp.table("presink", "bins_mass"))


@register("5.5", "Binding ratio (E_kin + E_th)/|E_grav| of the reservoir enclosed within r, "
          "same bins and epoch as Fig. 5.4; below 1 the enclosed reservoir is bound.")
def _f5_5(inp):
    return ch5.fig_5_5(inp.table("presink", "bins_binding"))


@register("5.6", "Reservoir half-mass radius of every (proto)sink against sink age, "
          "coloured by final sink mass; large dots are means per final-mass bin. After "
          "formation it is defined only while gas still to be accreted outweighs the sink.")
def _f5_6(inp):
    return ch5.fig_5_6(inp.table("reservoirs", "reservoirs",
                                 nonempty="no reservoir at any snapshot"),
                       inp.table("reservoirs", "hmr_age_bins"))


@register("5.7", "Median ratio of the predicted sink formation time (t_clump eq. 5.1, t_core "
          "eq. 5.2, t_flow eq. 5.3) to the depletion time (eq. 5.4) against initial gas "
          "density, for first-snapshot gas accreted later (t_flow: receding gas counts as "
          "infinite); particles per bin at the bottom, bins of fewer than "
          f"{ch5.MIN_BIN_COUNT} particles masked.")
def _f5_7(inp):
    return ch5.fig_5_7(inp.table("timescales", "timescale_bins"))


@register("5.8", "Gas mass per initial density bin: all gas, and gas accreted within each "
          "accretion window (windows longer than the run are dropped; one window ending "
          "with the run takes their place).")
def _f5_8(inp):
    return ch5.fig_5_8(inp.table("density_mass", "density_mass"))


@register("5.9", "Star formation efficiency per free-fall time (eq. 5.5) against initial "
          "density for the gas accreted within each window, each normalised by the time "
          "it covers (windows longer than the run dropped).")
def _f5_9(inp):
    return ch5.fig_5_9(inp.table("density_mass", "density_mass"))


# ---------------------------------------------------------------- chapter 6
@register("6.1", "Total sink mass, mass in clusters, mean and maximum cluster mass (left) "
          "and number of clusters (right) over time; the cluster finder run independently "
          "on every snapshot.")
def _f6_1(inp):
    return ch6.fig_6_1(inp.table("totals", "totals"))


@register("6.2", "Column density of gas in x-z (grey), sinks (gold dots) and cluster "
          "centres of mass (open red circles) at the last snapshot.")
def _f6_2(inp):
    cl = inp.at_last_time(inp.table("cluster_table", "clusters"))
    return ch6.fig_6_2(inp.table("maps", "last_xz"), inp.last_sinks(), cl)


@register("6.3", "Sinks at the last snapshot in x-z, coloured by star formation age (time "
          "minus the mean accretion time of the gas they hold).")
def _f6_3(inp):
    inp.require_history()
    return ch6.fig_6_3(inp.last_sinks())


@register("6.4", "The most massive final cluster at four times, centred on the centre of "
          "mass of its sinks and gas still to be accreted: all gas (left) and only that "
          "gas (right); white dots are its member sinks.")
def _f6_4(inp):
    panels = [tuple(inp.table("maps", f"zoom_{j}{part}") for part in ("", "/cluster",
                                                                     "/sinks"))
              for j in range(4) if inp.result.has("maps", f"zoom_{j}")]
    if not panels:
        inp.table("maps", "zoom_0")     # raises MissingInput with the reason
    return ch6.fig_6_4(panels)


@register("6.5", "First-snapshot positions of the gas accreted by each final cluster, "
          "coloured by the cluster's final (conserved) mass, over all gas in grey.")
def _f6_5(inp):
    acc = _accreted_t0(inp)
    cg = acc[acc["cluster_id"] >= 0]
    if not len(cg):
        raise MissingInput("no first-snapshot gas goes to a final cluster")
    return ch6.fig_6_5(inp.table("maps", "t0_xy"), cg)


@register("6.6", "Gas of the two most massive final clusters at its accretion position, "
          "relative to the centre of mass of the most massive final clusters, coloured by "
          "accretion time; purple dots are sink formation sites, grey lines sink paths.")
def _f6_6(inp):
    return ch6.fig_6_6(inp.table("figure_data", "accretion_6_6"),
                       inp.table("figure_data", "paths_6_6"),
                       inp.table("figure_data", "formation_6_6"))


@register("6.7", "Sink local density (eq. 6.1, 5th-7th neighbours) at two times against the "
          "first-snapshot density of its protosink; unclustered sinks grey, clustered ones "
          "coloured by the mass of their cluster.")
def _f6_7(inp):
    s = inp.table("figure_data", "sinks_6_7", nonempty="no sink in any snapshot")
    s = s[np.isfinite(s["n_proto0"]) & (s["rho_local"] > 0)]
    if not len(s):
        raise MissingInput("no sink has both a local density (needs more than 7 sinks) "
                           "and a protosink in the first snapshot")
    return ch6.fig_6_7(s)


@register("6.8", "Sink local density against distance from the centre of mass of each final "
          "cluster at the last snapshot; the three most massive in colour with the fitted "
          "inner slope of their members, the others grey.")
def _f6_8(inp):
    return ch6.fig_6_8(inp.table("figure_data", "profiles_6_8"),
                       inp.table("figure_data", "slopes_6_8"))


@register("6.9", "Mass merger tree: cluster mass against time, lines coloured by lifetime "
          "along the main branch, mergers as dots (red major > 30 %, blue minor).")
def _f6_9(inp):
    r = inp.result
    tracks = r.trace_table("tracks")
    if not len(tracks):
        raise MissingInput("no cluster was traced")
    return ch6.fig_6_9(tracks, r.trace_table("events"), r.trace_table("lifetimes"))


@register("6.10", "Half-mass radius of the conserved mass (sinks + gas still to be accreted) "
          "of each final cluster against time, coloured by its final mass.")
def _f6_10(inp):
    return ch6.fig_6_10(inp.table("cluster_reservoirs", "cluster_reservoirs"))


@register("6.11", "Cluster mass against twice the half-mass radius of its sinks, all clusters "
          "at all times, coloured by time, with iso-density (dashed) and iso-potential "
          "(dotted) lines, and the clump mass-radius relation of Urquhart et al. (2014) "
          "(solid magenta, at R_eff = half the abscissa).")
def _f6_11(inp):
    return ch6.fig_6_11(inp.clusters(), inp.table("figure_data", "mass_radius_reference"))


@register("6.12", "Specific angular momentum of the member sinks about their centre of mass "
          "against cluster mass, all clusters at all times, coloured by time.")
def _f6_12(inp):
    return ch6.fig_6_12(inp.clusters())


@register("6.13", "Sinks (grey), cluster centres of mass (red) and the direction of each "
          "cluster's angular momentum projected on the plane holding its largest component "
          "(named on the axes), coloured by its magnitude, at the last snapshot.")
def _f6_13(inp):
    return ch6.fig_6_13(inp.last_sinks(), inp.at_last_time(inp.clusters()))


@register("6.14", "v_y relative to the centre of mass against distance for the second most "
          "massive final cluster (the most massive if it is the only one) at the last "
          "snapshot: member sinks red, gas within the radius grey.")
def _f6_14(inp):
    return ch6.fig_6_14(inp.table("figure_data", "velocity_6_14"))


@register("6.15", "Enclosed mass slope against sphericity of the second most massive final "
          "cluster (the most massive if it is the only one) over time: sinks only (squares, "
          "dashed) and sinks + gas still to be accreted (circles, solid), arrows towards "
          "later times, coloured by the sink mass fraction.")
def _f6_15(inp):
    final, _ = inp.final()
    cid = int(final.loc[final["rank"] == (1 if len(final) > 1 else 0), "cluster_id"].iloc[0])
    res = inp.table("cluster_reservoirs", "cluster_reservoirs")
    return ch6.fig_6_15(res[res["cluster_id"] == cid])


@register("6.16", "Fraction of cluster mass accreted by sinks while they were members, "
          "against cluster mass, all clusters at all times; the two most massive final "
          "clusters as red and blue tracks.")
def _f6_16(inp):
    inp.require_history()
    cl = inp.clusters()
    final, _ = inp.final()
    tracks = [cl[cl["cluster_id"] == c] for c in final["cluster_id"].head(2)]
    return ch6.fig_6_16(cl, tracks)


@register("6.17", "Accretion time of gas against its distance from the cluster centre of "
          "mass at accretion (small dots), sink paths (lines) and sink formation (large "
          "dots) for the three most massive final clusters.")
def _f6_17(inp):
    return ch6.fig_6_17(inp.table("figure_data", "accretion_6_17"),
                        inp.table("figure_data", "paths_6_17"),
                        inp.table("figure_data", "formation_6_17"))


@register("6.18", "Mean star formation age of the member sinks against cluster mass, all "
          "clusters at all times, coloured by time.")
def _f6_18(inp):
    cl = inp.clusters()
    if not np.isfinite(cl["sf_age_mean"]).any():
        raise MissingInput("no cluster sink holds gas with a known accretion time "
                           "(no accretion history)")
    return ch6.fig_6_18(cl)


@register("6.19", "Star formation age dispersion (mass-weighted standard deviation of the "
          "accretion times of all gas in the cluster's sinks) against cluster mass, "
          "coloured by time.")
def _f6_19(inp):
    cl = inp.clusters()
    if not np.isfinite(cl["sf_age_dispersion"]).any():
        raise MissingInput("no cluster sink holds gas with a known accretion time "
                           "(no accretion history)")
    return ch6.fig_6_19(cl)


# ---------------------------------------------------------------- chapter 7
#: Caption fields of a chapter 7 figure that was not drawn (gallery "skipped").
CAPTION_FIELDS = {"what": "the association candidate", "cmp": "", "tmin": ""}


class Association:
    """The associations stage's tables and its choice of system (chapter 7)."""

    def __init__(self, inp):
        choice = inp.table("associations", "choice",
                           nonempty="the detector examined no system")
        row = choice.iloc[0]
        self.systems = inp.table("associations", "systems")
        self.members = inp.table("associations", "members")
        self.inp = inp
        self.flagged = bool(row["flagged"])
        self.system = int(row["system"])
        self.comparisons = [int(c) for c in str(row["comparisons"]).split()]
        self.t_min = float(row["t_min"]) if np.isfinite(row["t_min"]) else None
        what = f"traced cluster {self.system}"
        what += (" (flagged as an association)" if bool(row["flagged"]) else
                 " (the best-scoring system; not flagged as an association)")
        cmp_txt = ("; comparison clusters " + ", ".join(str(c) for c in self.comparisons)
                   + " (blue, green)" if self.comparisons else "")
        self.fields = dict(CAPTION_FIELDS, what=what, cmp=cmp_txt)

    def out(self, fig, **extra):
        if not self.flagged:      # the figures call the shown system "association"
            for ax in fig.axes:
                leg = ax.get_legend()
                for t in leg.get_texts() if leg is not None else ():
                    t.set_text(t.get_text().replace("association ", "cluster "))
        return fig, dict(self.fields, **extra)


def _assoc(inp):
    if "association" not in inp.memo:
        inp.memo["association"] = Association(inp)
    a = inp.memo["association"]
    inp.used += ["associations/choice", "associations/systems", "associations/members"]
    return a


@register("7.1", "x-z paths of the members of {what}: protosinks grey, sinks coloured by "
          "time.")
def _f7_1(inp):
    a = _assoc(inp)
    return a.out(ch7.fig_7_1(a.members, a.system))


@register("7.2", "{what} before, at and after maximum compactness{tmin} and at "
          "the end: member positions red over all their paths grey.")
def _f7_2(inp):
    a = _assoc(inp)
    times = ch7.compactness_times(a.systems, a.system, a.t_min)
    return a.out(ch7.fig_7_2(a.members, a.system, times), tmin=f" ({times[1]:.2f} Myr)")


@register("7.3", "Positions and velocity arrows relative to the centre of mass of {what} "
          "(red) and of the other sinks (grey) at the last snapshot.")
def _f7_3(inp):
    a = _assoc(inp)
    return a.out(ch7.fig_7_3(inp.table("associations", "final_sinks"), a.members,
                             a.systems, a.system))


@register("7.4", "x-y and x-z maps at the first snapshot, maximum compactness and the last "
          "snapshot (the middle one when maximum compactness is the first or the last) "
          "of {what}{cmp}: their sinks (large dots) and their gas still to be "
          "accreted (small dots) over a sample of the other gas (grey).")
def _f7_4(inp):
    a = _assoc(inp)
    maps = inp.table("associations", "maps", nonempty="no particle to map")
    return a.out(ch7.fig_7_4(maps, a.system, a.comparisons))


@register("7.5", "Half-mass radius of {what}: conserved mass (sinks and gas still to be "
          "accreted, blue) and sinks only (red).")
def _f7_5(inp):
    a = _assoc(inp)
    return a.out(ch7.fig_7_5(a.systems, a.system))


@register("7.6", "Local density (eq. 6.1) of each member sink of {what} (grey) and the "
          "median over the members inside the half-mass radius (red).")
def _f7_6(inp):
    a = _assoc(inp)
    return a.out(ch7.fig_7_6(a.systems, a.members, a.system))


def _register_compared(number, caption, draw):
    """A time-series figure of the shown system against its comparison clusters:
    ``draw(systems, system, comparisons)``."""
    def recipe(inp):
        a = _assoc(inp)
        return a.out(draw(a.systems, a.system, a.comparisons))
    register(number, caption)(recipe)


_register_compared("7.7", "Volume density inside the half-mass radius, sinks only: {what} "
                   "(red){cmp}.", ch7.fig_7_7)
_register_compared("7.8", "Volume density inside the half-mass radius, sinks and gas still "
                   "to be accreted: {what} (red){cmp}.", ch7.fig_7_8)


@register("7.9", "The tidal force construction (schematic): the pulls of an external source "
          "on the members, their mean, and the tidal forces of two sources and their sum.")
def _f7_9(inp):
    return ch7.fig_7_9()


_register_compared("7.10", "Median ratio of the tidal force to the self-gravity force on the "
                   "members: {what} (red){cmp}.", ch7.fig_7_10)
_register_compared("7.11", "Binding ratio E_kin / |E_grav| (spherical): {what} (red){cmp}.",
                   ch7.fig_7_11)
_register_compared("7.12", "Tidal binding ratio (E_kin + E_tid) / |E_grav| (spherical, eq. "
                   "7.4): {what} (red){cmp}.", ch7.fig_7_12)


# ---------------------------------------------------------------- key numbers
def key_numbers(result: PipelineResult) -> dict:
    """The gallery's table of key numbers (clusters, masses, mergers, age spreads,
    the final clusters' mass range, the first maximum compactness of a system)."""
    s = result.series
    key = {"source": result.source, "snapshots": len(s),
           "time span [Myr]": f"{s['time'].iloc[0]:.4g} - {s['time'].iloc[-1]:.4g}"}
    hman = result.manifest("history")
    if hman:
        mode = hman.get("mode", "?")
        if mode == "reconstructed" and hman.get("explained") is not None:
            mode += f" ({100 * hman['explained']:.2f} % of sink mass growth assigned)"
            warning = assigned_warning(hman["explained"])
            if warning:
                key["warning: accretion history"] = warning
        if hman.get("reason"):
            mode += f": {hman['reason']}"
        key["accretion history"] = mode
        key["accreted gas particles"] = hman.get("n_accreted", 0)
    last = result.sink_labels(len(s) - 1)
    key["sinks at the end"] = int(len(last))
    key["sink mass at the end [Msun]"] = f"{last['mass'].sum():.4g}"
    events = result.trace_table("events")
    tracks = result.trace_table("tracks")
    key["traced clusters"] = int(tracks["cluster"].nunique()) if len(tracks) else 0
    mer = events[events["kind"] == "merger"]
    major = mer["major"].astype(bool) if len(mer) else pd.Series(dtype=bool)
    key["mergers (major / minor)"] = f"{int(major.sum())} / {int((~major).sum())}"
    key["sink transfers between clusters"] = int((events["kind"] == "transfer").sum())
    mf = result.manifest("trace")
    if "bridges" in mf:
        key["cluster gaps bridged"] = int(mf["bridges"])
    if result.has("cluster_table", "final"):
        final = result.table("cluster_table", "final")
        key["clusters at the end"] = int(len(final))
        if len(final):
            top = final.iloc[0]
            key["most massive final cluster: sink mass [Msun]"] = f"{top['m_sinks']:.4g}"
            key["most massive final cluster: members"] = int(top["n_sinks"])
            key["most massive final cluster: half-mass radius [pc]"] = \
                f"{top['hmr_sinks']:.3g}"
            if np.isfinite(top["sf_age_mean"]):
                key["most massive final cluster: mean star formation age [Myr]"] = \
                    f"{top['sf_age_mean']:.3g}"
                key["most massive final cluster: age spread (dispersion) [Myr]"] = \
                    f"{top['sf_age_dispersion']:.3g}"
            m = final["m_sinks"].to_numpy(float)
            key["final cluster mass range (min - max) [Msun]"] = \
                f"{m.min():.4g} - {m.max():.4g} ({np.log10(m.max() / m.min()):.2f} dex)"
            spread = final["sf_age_dispersion"].to_numpy(float)
            if np.isfinite(spread).any():
                key["age spread of final clusters (min - max) [Myr]"] = \
                    f"{np.nanmin(spread):.3g} - {np.nanmax(spread):.3g}"
    for kind, n in events["kind"].value_counts().items():
        key[f"events: {kind}"] = int(n)
    if result.has("associations", "evidence"):
        t_min = result.table("associations", "evidence")["t_min"].to_numpy(float)
        if np.isfinite(t_min).any():
            first = float(np.nanmin(t_min))
            key["first maximum compactness of a system [Myr]"] = (
                f"{first:.3g} ({s['time'].iloc[-1] - first:.3g} Myr before the end)")
    if result.has("associations", "choice"):
        row = result.table("associations", "choice").iloc[0]
        key["associations flagged"] = int(row["n_candidates"])
        label = "association shown (chapter 7)" if bool(row["flagged"]) else \
            "system shown in chapter 7 (not flagged)"
        key[label] = (f"traced cluster {int(row['system'])}, {int(row['n_members'])} sinks"
                      + (f", maximum compactness at {row['t_min']:.3g} Myr"
                         if np.isfinite(row["t_min"]) else ""))
    return key


# ---------------------------------------------------------------- drawing
def _capital(text, template):
    """A caption that opens with a field ("{what} ...") starts with a capital."""
    return text[:1].upper() + text[1:] if template.startswith("{") else text


def draw_figures(result, config=None, source=None, *, numbers=None, progress=False) -> dict:
    """Draw every registered figure the stored tables support; write the gallery.

    Parameters
    ----------
    result : PipelineResult or str
        A run's result, or its output folder (read through its run record).
    config, source : optional
        Override the configuration and source recorded with the result (they
        go into each figure's provenance).
    numbers : sequence of str, optional
        Draw only these figures (default all of `FIGURES`).
    progress : bool
        Draw a progress bar on stderr.

    Returns
    -------
    dict
        ``gallery`` (path of index.html), ``figures`` (drawn: number, caption,
        path), ``skipped`` (number, caption, reason), ``key_numbers``,
        ``seconds``.
    """
    from .progress import Progress
    t0 = time.perf_counter()
    if not isinstance(result, PipelineResult):
        result = PipelineResult.from_dir(result)
    if config is not None:
        result.config = config.to_dict() if hasattr(config, "to_dict") else dict(config)
    out = os.path.join(result.out, "figures")
    os.makedirs(out, exist_ok=True)
    prov = {"source": str(source if source is not None else result.source),
            "config": result.config, "version": __version__}
    inp = Inputs(result)
    specs = [f for f in FIGURES if numbers is None or f.number in numbers]
    bar = Progress("figures", len(specs), progress)
    entries, skipped = [], []
    for spec in specs:
        inp.reset()
        caption = spec.caption
        try:
            fig = spec.draw(inp)
            if isinstance(fig, tuple):
                fig, fields = fig
                caption = _capital(caption.format(**fields), spec.caption)
        except MissingInput as exc:
            skipped.append({"number": spec.number,
                            "caption": _capital(spec.caption.format(**CAPTION_FIELDS),
                                                spec.caption),
                            "reason": str(exc.args[0] if exc.args else exc)})
            bar.update(1, f"{spec.number} skipped")
            continue
        path = os.path.join(out, f"fig_{spec.number.replace('.', '_')}.png")
        stages = sorted({u.split("/")[0] for u in inp.used})
        save_figure(fig, path, dict(prov, figure=spec.number, inputs=sorted(set(inp.used)),
                                    stage_keys={st: os.path.basename(
                                        result.folders.get(st, "")) for st in stages}))
        entries.append({"number": spec.number, "caption": caption, "path": path})
        bar.update(1, spec.number)
    key = key_numbers(result)
    from .findings_report import compute_findings
    findings = [f.to_dict() for f in compute_findings(result)]
    gallery = write_gallery(out, entries, key, skipped=skipped, findings=findings)
    return {"gallery": gallery, "figures": entries, "skipped": skipped,
            "key_numbers": key, "seconds": time.perf_counter() - t0}
