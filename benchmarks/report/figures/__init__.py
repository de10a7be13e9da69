"""The report's figures (matplotlib, Agg canvas: no display needed), as PNG and PDF.

- ``fig4_mae_vs_horizon``: trajectory MAE vs horizon per method: first the headline,
  the mean over x1..z2, then one panel per arm and variable (x, y, z, d), one y-scale
  per row; band = bootstrap 95 % CI over users (the paper's Fig. 4);
- ``fig5_accuracy_vs_horizon``: state accuracy and macro-F1 vs horizon, estimators'
  current-frame recognition at 0 s (Fig. 5);
- ``fig_per_user``: each held-out user's MAE (mean over x1..z2) and state accuracy
  at 1 s, per method: the spread across surgeons behind the means;
- ``fig6_state_strip``: predicted vs true state sequences of a sample test trial,
  1 s ahead (Fig. 6), the states named by the dataset's vocabulary
  (:func:`~benchmarks.report.figures.samples.state_vocabulary`);
- ``fig_trajectory_sample``: the forecast paths of a sample window with the 95 %
  ellipses (x-y) and bands (z) of the methods that give a covariance (the Kalman
  filters);
- the calibration figures of :mod:`benchmarks.report.figures.calibration` (coverage against
  level and horizon, the state reliability diagram, a conformal band beside the
  method's own);
- ``fig_training_curves``: validation score per epoch of every learned job.

The samples come from ``samples/<method>/<fold>.npz``, written by each job for the
first trial of its held-out user; the figures use the run's first fold.

Which methods fig4, fig5 and ``fig_per_user`` draw (:func:`~benchmarks.report.figures.selection.figure_selection`): by
default the best method of each family (:func:`~benchmarks.report.figures.selection.method_family`: reference, Kalman,
Markov/HMM, daVinciNet, learned gru) at 1 s, never an oracle, plus ``hold`` (fig4) or
``prior`` and the oracles, when there are at most two of them, else the best one
(fig5). ``dvbench run`` / ``dvbench report --figure-methods NAME ...`` (the
``figure_methods`` of :func:`write_figures`) names them instead; the named ones are
then also the rows of fig6 and the paths of ``fig_trajectory_sample``. A family has
one colour, marker and (fig4) line style in every figure; oracles are dashed in fig5.

The modules: :mod:`~benchmarks.report.figures.selection` (families, styles, the
selection) and :mod:`~benchmarks.report.figures.values` (the numbers the horizon
figures draw) need no matplotlib; :mod:`~benchmarks.report.figures.horizon` (fig4,
fig5, ``fig_per_user``), :mod:`~benchmarks.report.figures.samples` (the samples,
the state vocabulary, fig6), :mod:`~benchmarks.report.figures.trajectory`,
:mod:`~benchmarks.report.figures.training` and
:mod:`~benchmarks.report.figures.calibration` draw, with the helpers of
:mod:`~benchmarks.report.figures.plotting`. This package imports the drawing modules
only in :func:`write_figures`, so that the selection is read without matplotlib.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from dvbase.forecast import ESTIMATE, STATE, TRAJECTORY

from .selection import figure_selection

if TYPE_CHECKING:
    from ..cells import RunCells

__all__ = ["write_figures"]

_SELECTED_STEMS = ("fig4_mae_vs_horizon", "fig5_accuracy_vs_horizon", "fig_per_user", "fig6_state_strip",
                   "fig_trajectory_sample")
"""The figures whose methods ``--figure-methods`` chooses (an earlier report's copy goes when one draws none)."""


def write_figures(out, run: RunCells, quoted=(),
                  figure_methods=None) -> list[Path]:
    """Write every figure the run has data for; returns the paths (PNG and PDF).

    Parameters
    ----------
    out : str or Path
        The results folder (figures go to ``out/figures``).
    run : RunCells
        The run's cells (per-cell summaries, the rows of ``per_horizon.csv``), manifest
        and methods in table order (:func:`benchmarks.report.cells.load_cells`).
    quoted : list of dict, optional
        The paper's rows, for :func:`benchmarks.report.figures.horizon.fig_mae`.
    figure_methods : list of str, optional
        The methods fig4, fig5, ``fig_per_user``, fig6 and ``fig_trajectory_sample``
        draw (``--figure-methods``); default:
        :func:`benchmarks.report.figures.selection.default_selection` (fig6 and the
        sample paths: every method).
    """
    cells, manifest, methods = run
    # the drawing modules import matplotlib: only here, not with the package
    from . import calibration as calib
    from .horizon import fig_accuracy, fig_mae, fig_per_user
    from .plotting import save
    from .samples import fig_state_strip, load_samples
    from .trajectory import fig_trajectory
    from .training import fig_training

    out = Path(out)
    given = figure_methods is not None
    sel = figure_selection(run, figure_methods) if given else {}
    drawn = list(figure_methods) if given else methods
    fold, samples = load_samples(out, manifest, methods)
    # shown=None: the figure's default selection, which its title says
    made = [("fig4_mae_vs_horizon", fig_mae(run, quoted, shown=sel.get(TRAJECTORY))),
            ("fig5_accuracy_vs_horizon",
             fig_accuracy(run, shown=sel[STATE] + sel[ESTIMATE] if given else None)),
            ("fig_per_user", fig_per_user(run, shown=drawn if given else None)),
            ("fig_training_curves", fig_training(manifest, methods))]
    if samples:
        made += [("fig6_state_strip", fig_state_strip(samples, fold, manifest, drawn)),
                 ("fig_trajectory_sample", fig_trajectory(samples, fold, manifest, drawn))]
    made += [("fig_coverage_levels", calib.fig_coverage_levels(run)),
             ("fig_coverage_horizon", calib.fig_coverage_horizon(run)),
             ("fig_state_reliability", calib.fig_state_reliability(calib.reliability_counts(out, manifest, methods),
                                                                   manifest, methods))]
    if samples:
        made.append(("fig_conformal_sample", calib.fig_conformal_sample(samples, fold, manifest, methods)))
    paths = []
    for stem, fig in made:
        if fig is not None:
            paths += save(fig, out, stem)
        elif stem in _SELECTED_STEMS and figure_methods is not None:  # none of the named methods: no stale copy
            for ext in ("png", "pdf"):
                (out / "figures" / f"{stem}.{ext}").unlink(missing_ok=True)
    return paths
