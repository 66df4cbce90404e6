"""Chapter 4 figures, drawn from the pipeline's stage outputs only."""
from __future__ import annotations

import numpy as np

from clustertrace.calibration import THESIS_PHI_BG

from .style import new_figure


def fig_4_1(change, *, phi_bg=THESIS_PHI_BG):
    """Fig. 4.1: ratio of local potentials at successive snapshots vs their mean.

    Parameters
    ----------
    change : pandas.DataFrame
        ``phi_mean_cgs`` [cm^2 s^-2] and ``ratio`` per sink and snapshot pair
        (`clustertrace.potential_change_data` or the pipeline's table).
    phi_bg : float
        Background threshold to mark [cm^2 s^-2] (default the thesis's,
        `clustertrace.calibration.THESIS_PHI_BG`).
    """
    fig, ax = new_figure()
    ok = (change["phi_mean_cgs"] < 0) & np.isfinite(change["ratio"])
    ax.scatter(-change.loc[ok, "phi_mean_cgs"], change.loc[ok, "ratio"], s=2,
               c="k", alpha=0.4, lw=0)
    ax.axvline(-phi_bg, color="r", ls="--", lw=1, label=r"$\Phi_{bg}$")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.invert_xaxis()
    ax.set_xlabel(r"$-(\Phi_i + \Phi_{i+1})/2$ [cm$^2$ s$^{-2}$]")
    ax.set_ylabel(r"$\Phi_{i+1} / \Phi_i$")
    ax.legend(loc="upper left")
    return fig


#: The six tracing events of Fig. 4.2 (thesis 4.2), in the tracer's names.
TRACING_EVENTS = ("merger", "split", "formation", "dissolution", "accretion", "ejection")


def _cluster(ax, x, y, r, n, rng, colour):
    from matplotlib.patches import Circle
    ax.add_patch(Circle((x, y), r, fill=False, ec=colour, lw=1.5))
    a = rng.uniform(0, 2 * np.pi, n)
    d = r * 0.8 * np.sqrt(rng.uniform(0, 1, n))
    ax.plot(x + d * np.cos(a), y + d * np.sin(a), "o", ms=2.5, color=colour)


def _stars(ax, x, y, n, rng, spread=0.35):
    ax.plot(x + rng.normal(scale=spread, size=n), y + rng.normal(scale=spread, size=n),
            "o", ms=2.5, color="0.35")


def _arrow(ax, x0, x1, y=0.0):
    ax.annotate("", xy=(x1, y), xytext=(x0, y),
                arrowprops=dict(arrowstyle="-|>", color="k", lw=1.2))


def fig_4_2():
    """Fig. 4.2: schematic of the six events the tracer reports (a drawn cartoon).

    Each panel shows one event, earlier snapshot left, later right: merger
    (two clusters become one; the more massive keeps its identity), split
    (one becomes two), formation (unclustered sinks gather into a cluster),
    dissolution (a cluster no longer meets the finder's criteria), sink
    accretion (an unclustered sink joins) and sink ejection (a member
    leaves).  The events themselves are data: the trace stage's
    ``events.h5``, one row per event with the same names.
    """
    fig, axes = new_figure(nrows=2, ncols=3, figsize=(7.5, 3.6))
    rng = np.random.default_rng(42)
    titles = {"merger": "merger (major / minor)", "split": "split",
              "formation": "formation", "dissolution": "dissolution",
              "accretion": "sink accretion", "ejection": "sink ejection"}
    for ax, kind in zip(axes.ravel(), TRACING_EVENTS):
        ax.set_xlim(-3.2, 3.2)
        ax.set_ylim(-1.8, 1.8)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(titles[kind])
        if kind == "merger":
            _cluster(ax, -2.2, 0.6, 0.6, 10, rng, "tab:blue")
            _cluster(ax, -2.2, -0.8, 0.45, 6, rng, "tab:orange")
            _cluster(ax, 2.0, 0.0, 0.9, 16, rng, "tab:blue")
        elif kind == "split":
            _cluster(ax, -2.0, 0.0, 0.9, 16, rng, "tab:blue")
            _cluster(ax, 2.0, 0.6, 0.6, 10, rng, "tab:blue")
            _cluster(ax, 2.0, -0.8, 0.45, 6, rng, "tab:green")
        elif kind == "formation":
            _stars(ax, -2.0, 0.0, 8, rng, 0.6)
            _cluster(ax, 2.0, 0.0, 0.6, 8, rng, "tab:green")
        elif kind == "dissolution":
            _cluster(ax, -2.0, 0.0, 0.6, 8, rng, "tab:blue")
            _stars(ax, 2.0, 0.0, 8, rng, 0.6)
        elif kind == "accretion":
            _cluster(ax, -2.0, 0.0, 0.7, 10, rng, "tab:blue")
            ax.plot([-0.9], [0.9], "o", ms=4, color="tab:red")
            _cluster(ax, 2.0, 0.0, 0.75, 10, rng, "tab:blue")
            ax.plot([2.3], [0.3], "o", ms=4, color="tab:red")
        else:
            _cluster(ax, -2.0, 0.0, 0.75, 10, rng, "tab:blue")
            ax.plot([-1.7], [0.2], "o", ms=4, color="tab:red")
            _cluster(ax, 2.0, 0.0, 0.7, 10, rng, "tab:blue")
            ax.plot([0.9], [1.2], "o", ms=4, color="tab:red")
        _arrow(ax, -0.9 if kind not in ("accretion", "ejection") else -0.8, 0.8)
        ax.text(-2.1, -1.65, r"$t_i$", ha="center", fontsize=8)
        ax.text(2.0, -1.65, r"$t_{i+1}$", ha="center", fontsize=8)
    return fig
