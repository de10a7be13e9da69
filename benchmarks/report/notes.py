"""What the lines above and under a table say: the legend, the key of the marks, a method tuned to hold.

Shared by the tables (:mod:`benchmarks.report.tables`) and the summary
(:mod:`benchmarks.report.summary`).
"""

from __future__ import annotations

from collections import defaultdict

from dvbase.forecast import TRAJECTORY

from .formatting import count_text
from .stats import BETTER_MARK, P_THRESHOLD, WORSE_MARK


HOLD_TOLERANCE = 1e-9
"""How close (mm) a method's per-fold MAE must be to ``hold``'s to count as tuned to hold."""


def cell_legend(manifest: dict) -> str:
    """The legend of a table: what a cell is (mean ± std over folds, the CI), what bold is, what (k seeds) is."""
    n = len(manifest.get("folds", []))
    text = (f"Each cell: mean ± std over {count_text(n, 'LOUO fold')} [bootstrap 95 % CI over users]. Bold: the "
            "best non-oracle method of the column.")
    n_seeds = {len(i["seeds"]) for i in manifest.get("method_info", {}).values() if i.get("seeds")}
    if n_seeds and max(n_seeds) >= 2:
        text += (" A method marked (k seeds) was trained once per seed: mean over the seeds of its "
                 "fold-averaged value ± its std over seeds; the CI and the test use its per-fold means "
                 "over seeds.")
    elif n_seeds:
        text += " A method marked (1 seed) was trained with the one seed of --seeds (± over folds)."
    return text


def marks_note(manifest: dict, short: bool = False) -> str:
    """What the marks of a table say, for the line under it.

    ``▲`` / ``▼``: significantly better / worse than the column's bold cell by a
    two-sided Wilcoxon signed-rank test paired over folds; says when the run's
    folds are too few for any mark.

    Parameters
    ----------
    manifest : dict
        The run's ``manifest.json`` (its ``folds``).
    short : bool, default False
        The one-line key under a table of the summary, whose legend has the rest.
    """
    n = len(manifest.get("folds", []))
    if short:
        return (f"{BETTER_MARK} / {WORSE_MARK}: significantly better / worse than the bold cell of the column "
                "(Wilcoxon signed-rank, see above); oracles are not marked.")
    text = (f"{BETTER_MARK} / {WORSE_MARK}: significantly better / worse than the bold cell of the column "
            f"(two-sided Wilcoxon signed-rank test paired over the held-out users, p < {P_THRESHOLD:g}; the "
            "direction is the way the users' paired differences lean); no mark: no significant difference. "
            "Oracles read the true labels: never bold, never marked.")
    if n < 2:
        return text + f" With {count_text(n, 'LOUO fold')} there is no test, so no mark."
    p_min = 2.0 / 2 ** n
    if p_min >= P_THRESHOLD:
        text += (f" With {count_text(n, 'LOUO fold')} the smallest attainable p is 2 / {2 ** n} = {p_min:.3g}, so no "
                 "cell can be marked.")
    return text


def hold_limited(cells: list[dict], methods: list[str] = ()) -> list[str]:
    """Trajectory methods whose tuning collapsed to ``hold``: the same per-fold MAE at every step.

    A method is listed when it has MAE cells at the same (step, variable) as
    ``hold``, over the same folds, each fold's value within
    :data:`HOLD_TOLERANCE` of ``hold``'s: e.g. a Kalman filter whose fitted
    noise chose the hold limit. Cells need their per-fold
    values (``folds``, as :func:`~benchmarks.report.cells.load_cells` gives them); without them no method
    is listed.

    Parameters
    ----------
    cells : list of dict
    methods : list of str, optional
        The table order of the result (else sorted).
    """
    mae: dict = defaultdict(dict)
    for c in cells:
        if c["task"] == TRAJECTORY and c["metric"] == "mae" and c.get("folds") and not c.get("oracle"):
            mae[c["method"]][(c["horizon_step"], c["variable"])] = c["folds"]
    hold = mae.get("hold")
    if not hold:
        return []

    def same(a: dict, b: dict) -> bool:
        return set(a) == set(b) and all(abs(a[f] - b[f]) <= HOLD_TOLERANCE for f in a)

    found = {m for m, got in mae.items()
             if m != "hold" and set(got) == set(hold) and all(same(got[k], hold[k]) for k in hold)}
    order = [m for m in methods if m in found]
    return order + sorted(found - set(order))


def hold_note(method: str) -> str:
    """The note under Table II on a ``method`` that :func:`hold_limited` lists."""
    why = ("is tuned to hold (its fitted noise chose the hold limit)" if method.startswith("kf-")
           else "reduces to hold")
    tolerance = f"{HOLD_TOLERANCE:.0e}".replace("e-0", "e-")
    return f"`{method}` {why}: its MAE equals `hold`'s in every fold at every step (within {tolerance} mm)."
