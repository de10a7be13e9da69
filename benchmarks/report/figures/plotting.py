"""Small plotting helpers shared by the report's figure modules and the studies: colours, a legend, saving.

matplotlib is imported where a helper draws, so that importing this module needs none.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import TYPE_CHECKING

from ...results import atomic_write_bytes

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def save(fig: Figure, out: Path, stem: str) -> list[Path]:
    """Write ``fig`` as ``out/figures/<stem>.png`` (150 dpi) and ``.pdf`` (no creation date), atomically.

    Parameters
    ----------
    fig : Figure
        A figure without a canvas (an Agg one is attached).
    out : Path
        The results folder.
    stem : str
        The file name without its suffix.

    Returns
    -------
    list of Path
        The PNG and the PDF.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    paths = []
    for ext, kw in (("png", {"dpi": 150}), ("pdf", {"metadata": {"CreationDate": None}})):
        buf = io.BytesIO()
        fig.savefig(buf, format=ext, **kw)
        path = out / "figures" / f"{stem}.{ext}"
        atomic_write_bytes(path, buf.getvalue())
        paths.append(path)
    return paths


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
