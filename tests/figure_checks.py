"""Layout checks of drawn figures (no pixel values): legends off the data,
tick labels apart."""
import numpy as np


def the_legend(fig, ax=None):
    """The figure's legend (a figure legend, else the legend of ``ax``)."""
    if fig.legends:
        return fig.legends[0]
    return (ax or fig.axes[0]).get_legend()


def legend_off_axes(fig, axes):
    """True when the legend's box overlaps none of ``axes`` (after drawing)."""
    fig.canvas.draw()
    leg = the_legend(fig, np.atleast_1d(axes)[0])
    assert leg is not None, "no legend"
    box = leg.get_window_extent()
    return not any(box.overlaps(ax.get_window_extent()) for ax in np.atleast_1d(axes))


def overlapping_ticklabels(fig, axis):
    """Pairs of visible, non-empty tick labels (major and minor) of ``axis`` that overlap."""
    fig.canvas.draw()
    lo, hi = sorted(axis.get_view_interval())
    ticks = axis.get_major_ticks() + axis.get_minor_ticks()
    labels = [t.label1 for t in ticks
              if lo <= t.get_loc() <= hi and t.label1.get_visible()
              and t.label1.get_text().strip()]
    boxes = [t.get_window_extent() for t in labels]
    pairs = []
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            if boxes[i].overlaps(boxes[j]):
                pairs.append((labels[i].get_text(), labels[j].get_text()))
    return pairs
