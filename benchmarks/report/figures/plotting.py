"""Small plotting helpers shared by the report's figure modules (colours, a legend under the axes)."""

from __future__ import annotations

from matplotlib.figure import Figure


def colours(n: int) -> list:
    """``n`` distinct colours, none of them grey (grey is the observed path and the truth)."""
    from matplotlib import colormaps

    name, greys = ("tab10", {7}) if n <= 9 else ("tab20", {14, 15})
    palette = [c for i, c in enumerate(colormaps[name].colors) if i not in greys]
    return [palette[i % len(palette)] for i in range(n)]


def legend_below(fig: Figure, handles, labels, ncol: int, top: float = 1.0) -> None:
    """A legend under the axes, with room kept for it (in inches, whatever the figure height).

    Parameters
    ----------
    fig : Figure
    handles, labels : list
        What ``Axes.get_legend_handles_labels`` returns.
    ncol : int
        Columns of the legend, at most.
    top : float, default 1.0
        The top of the area ``tight_layout`` fills (below a suptitle).
    """
    ncol = max(1, min(len(labels), ncol))
    rows = -(-len(labels) // ncol) if labels else 0
    bottom = (0.22 * rows + 0.12) / fig.get_figheight()
    if labels:
        fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=8, frameon=False,
                   bbox_to_anchor=(0.5, 0.0))
    fig.tight_layout(rect=(0, bottom, 1, top))
