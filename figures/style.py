"""One matplotlib style for every figure, and saving with provenance.

Figures are drawn with the non-interactive Agg backend.  `save_figure` writes a
PNG whose text chunks record where the data came from (input series,
parameters, code version), so a figure file can always be traced back.
"""
from __future__ import annotations

import json
import os

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from clustertrace.core.atomic import atomic_path  # noqa: E402

STYLE = {
    "figure.figsize": (5.0, 4.0),
    "figure.dpi": 110,
    "savefig.dpi": 110,
    "font.size": 10,
    "axes.labelsize": 10,
    "axes.titlesize": 10,
    "legend.fontsize": 8,
    "xtick.direction": "in",
    "ytick.direction": "in",
    "xtick.top": True,
    "ytick.right": True,
    "axes.grid": False,
    "image.cmap": "viridis",
}


def new_figure(**kwargs):
    """A figure and axes drawn in the project style (``plt.subplots`` arguments)."""
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(**kwargs)
    fig.set_layout_engine("constrained")
    return fig, ax


def legend_outside(fig, ax=None, *, ncols=2, **kwargs):
    """A figure legend below the axes (outside every data area).

    Uses the constrained layout's ``"outside lower center"`` placement, so the
    axes shrink to make room instead of the legend covering data.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        Drawn with `new_figure` (constrained layout).
    ax : matplotlib.axes.Axes or sequence of Axes, optional
        Where the labelled artists are (default every axes of ``fig``);
        labels repeated across axes are shown once.
    ncols : int
        Legend columns.
    **kwargs
        Passed to ``fig.legend``.

    Returns
    -------
    matplotlib.legend.Legend or None
        None when no artist has a label.
    """
    axes = fig.axes if ax is None else np.atleast_1d(ax).ravel()
    handles, labels = [], []
    for a in axes:
        for h, lab in zip(*a.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    if not handles:
        return None
    return fig.legend(handles, labels, loc="outside lower center",
                      ncols=min(ncols, len(handles)), **kwargs)


def map_image(table, column="sigma_cgs"):
    """A map table (one row per pixel, `workflows.tables.map_table`) as an image.

    Returns
    -------
    image : (ny, nx) ndarray
        ``table[column]`` on the pixel grid (row = second projected axis).
    extent : (x0, x1, y0, y1)
        Map limits [pc] for ``imshow(origin="lower")``.
    """
    a = table.attrs
    img = np.full((int(a["ny"]), int(a["nx"])), np.nan)
    img[table["iy"].to_numpy(int), table["ix"].to_numpy(int)] = table[column].to_numpy(float)
    xe, ye = a["x_edges"], a["y_edges"]
    return img, (xe[0], xe[-1], ye[0], ye[-1])


AXIS_NAMES = ("x", "y", "z")


def map_axis_labels(ax, table):
    """Label a map's axes with its projected coordinates [pc]."""
    i, j = table.attrs.get("axes", (0, 1))
    ax.set_xlabel(f"{AXIS_NAMES[i]} [pc]")
    ax.set_ylabel(f"{AXIS_NAMES[j]} [pc]")


def grey_column_density(ax, table, *, vmin_fraction=1e-4):
    """Draw a map table's column density [g cm^-2] in grey (log scale); return the image."""
    from matplotlib.colors import LogNorm
    img, extent = map_image(table, "sigma_cgs")
    pos = img[np.isfinite(img) & (img > 0)]
    if not len(pos):
        return None
    norm = LogNorm(vmin=max(pos.max() * vmin_fraction, pos.min()), vmax=pos.max())
    return ax.imshow(np.where(img > 0, img, np.nan), origin="lower", extent=extent,
                     cmap="Greys", norm=norm, interpolation="nearest", aspect="equal")


def save_figure(fig, path, provenance: dict):
    """Save ``fig`` as PNG with ``provenance`` in its metadata, atomically.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : str
        Target ``.png`` file.
    provenance : dict
        JSON-serialisable: input series, parameters, code version, figure id.
    """
    from clustertrace import __version__
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    meta = {"Software": f"clustertrace {__version__}",
            "Description": json.dumps(provenance, sort_keys=True, default=str)}
    try:
        with atomic_path(path, suffix=".png") as tmp, plt.rc_context(STYLE):
            fig.savefig(tmp, format="png", metadata=meta)
    finally:
        plt.close(fig)
    return path


def read_provenance(path) -> dict:
    """The provenance dict stored in a PNG written by `save_figure`."""
    from PIL import Image
    with Image.open(path) as im:
        return json.loads(im.text["Description"])
