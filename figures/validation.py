"""Validation figures: runs of one problem by different codes, side by side.

`run_comparison` draws the four quantities by which chaotic star-forming
runs are compared (docs/validation-phantom.md): the number of sinks and the
fraction of the mass in sinks against time, the final sink mass function,
and the sinks in each traced cluster against time.
"""
from __future__ import annotations

import numpy as np

from .style import new_figure

__all__ = ["run_comparison"]


def _style(label, k, reference):
    if label == reference:
        return {"color": "k", "lw": 1.8, "zorder": 5}
    return {"color": f"C{k}", "lw": 1.0, "alpha": 0.9}


def run_comparison(runs, *, t_ff=None, reference=None):
    """The run-comparison figure.

    Parameters
    ----------
    runs : dict
        label -> {"growth": DataFrame (`clustertrace.sink_growth`),
        "growth_sinkfile": DataFrame or None (drawn instead of ``growth``
        where given: a higher cadence), "final_masses": ndarray [Msun],
        "tracks": the tracer's tracks (``cluster, time, n_members``),
        "events": the tracer's events}.
    t_ff : float, optional
        Free-fall time [Myr]; times are drawn in units of it when given.
    reference : str, optional
        The label drawn in black (e.g. the established code's run).

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, axes = new_figure(nrows=2, ncols=2, figsize=(9.0, 7.0))
    (a_n, a_f), (a_mf, a_cl) = axes
    scale = t_ff or 1.0
    tlabel = "t / t_ff" if t_ff else "t [Myr]"
    others = [k for k in runs if k != reference]
    for label, r in runs.items():
        k = others.index(label) if label in others else 0
        st = _style(label, k, reference)
        g = r["growth_sinkfile"] if r.get("growth_sinkfile") is not None else r["growth"]
        t = g["time"].to_numpy() / scale
        a_n.step(t, g["n_sinks"], where="post", label=label, **st)
        a_f.step(t, g["f_sinks"], where="post", label=label, **st)
        m = np.sort(np.asarray(r["final_masses"], float))[::-1]
        if len(m):
            a_mf.step(m, np.arange(1, len(m) + 1), where="post", label=f"{label} ({len(m)})",
                      **st)
        tr = r["tracks"]
        for j, (_, c) in enumerate(tr.groupby("cluster")):
            a_cl.plot(c["time"].to_numpy() / scale, c["n_members"], marker=".", ms=3,
                      label=label if j == 0 else None, **st)
        ev = r["events"]
        mer = ev[ev["kind"] == "merger"] if len(ev) else ev
        for _, e in mer.iterrows():
            a_cl.axvline(float(e["time"]) / scale, color=st["color"], ls=":", lw=0.8)
    a_n.set(xlabel=tlabel, ylabel="number of sinks")
    a_f.set(xlabel=tlabel, ylabel="fraction of the mass in sinks")
    a_mf.set(xscale="log", yscale="log", xlabel="final sink mass [Msun]",
             ylabel="N(> m)")
    from matplotlib.ticker import NullFormatter
    a_mf.xaxis.set_minor_formatter(NullFormatter())
    a_cl.set(xlabel=tlabel, ylabel="sinks per traced cluster", xlim=a_n.get_xlim())
    a_cl.text(0.02, 0.97, "dotted: mergers", transform=a_cl.transAxes, va="top",
              fontsize=8)
    for ax in (a_n, a_f, a_mf, a_cl):
        ax.legend(loc="best", frameon=False)
    return fig
