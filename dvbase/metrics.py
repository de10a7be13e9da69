"""Per-horizon trajectory and state metrics.

Every metric is computed for each horizon step on its own prediction and returned
as tidy rows ``horizon_step, horizon_s, variable, metric, value, n`` (the columns of
a results folder's ``metrics.csv``, less the run's keys).

Trajectory variables are the targets (x1..z2) and ``d1``, ``d2`` (distance of each
arm's end-effector from the camera, the norm of its position). Metrics:

- ``rmse``, ``mae`` (mm), ``mape`` and ``mape_range`` (both in %) per variable:

  - ``mape``: the mean of ``|e / y|`` in %, frames with y = 0 left out: the daVinciNet
    paper's definition, kept so that its quoted rows and older results folders keep
    their meaning. It depends on where the camera frame's origin is: a coordinate
    whose positions pass near 0 blows up, one far from 0 shrinks;
  - ``mape_range``: ``100 * mae / range``, the range being the span between the
    :data:`MAPE_RANGE_PERCENTILES` (1st and 99th) percentiles of the variable's true
    values over the scored windows at that step, so a stray sample does not set it.
    The workspace range is a fixed, origin-free scale (adding a constant to truth
    and forecast leaves it unchanged), whereas a per-window division by the
    displacement from the last observed position explodes during pauses. A zero
    range leaves the row out;
- ``ade`` (mean Euclidean error of an arm over steps 1..h) and ``fde`` (at step h),
  variables ``arm1``, ``arm2`` and ``arms`` (their mean);
- where a covariance exists (a method without one gets none of these rows):

  - ``nll`` (Gaussian negative log-likelihood, nats; per variable from the marginal,
    ``all`` from the full r-dim covariance);
  - ``coverage95`` per variable (share of truths with ``|e| <= 1.96 sigma``);
  - ``crps`` per variable (mm): the CRPS of the marginal N(mean, sigma^2), closed
    form (``scoringrules.crps_normal``);
  - ``interval95`` per variable (mm): the interval score (Gneiting & Raftery 2007)
    of the central 95 % interval ``[l, u] = mean -/+ 1.96 sigma``, unscaled:
    ``(u - l) + (2 / alpha) (l - y)`` below it, ``+ (2 / alpha) (y - u)`` above it,
    alpha = 0.05 (``scoringrules.interval_score``);
  - ``energy`` per arm (``arm1``, ``arm2``; mm): the energy score
    ``E||X - y|| - E||X - X'|| / 2`` of the arm's 3-D Gaussian marginal, estimated
    with ``scoringrules.es_ensemble`` (0.10's name of ``energy_score``, now a
    deprecated alias; estimator ``akr_circperm``) from
    :data:`ENERGY_MEMBERS` fixed draws of the Gaussian (see :func:`energy_draws`);
  - ``coverage50``, ``coverage80``, ``coverage90``, ``coverage95``, ``coverage99``
    (:data:`COVERAGE_LEVELS`) per arm (``arm1``, ``arm2``: share of truths with
    Mahalanobis^2 <= chi2.ppf(level, 3) under the arm's 3x3 marginal) and for
    ``all`` (the r-dim ellipsoid, chi2.ppf(level, r)).

State metrics (variable ``state``): ``accuracy``, ``macro_f1`` (over the states that
occur in the truth at that step), ``brier`` (sum over states of the squared
probability error, averaged over frames), ``ece`` (expected calibration error of the
top-label confidence: :data:`ECE_BINS` equal-width bins on [0, 1], right-closed,
``sum_b (n_b / n) |accuracy_b - mean confidence_b|``) and ``log_loss`` (mean of
``-log p(true state)``, p clipped at 1e-12, nats). Unlabeled frames (-1) are left
out. :func:`reliability_bins` gives the per-bin counts behind ``ece``, to be summed
over folds for a reliability diagram.

Sequence metrics of surgical-gesture recognition (:func:`sequence_scores`), on one
trial's sequence of frame labels, prediction against truth; a segment is a run of
one label (:func:`segments`):

- ``edit``: the edit score (Lea et al. 2016, "Temporal convolutional networks"),
  ``100 * (1 - d / max(m, n))``, d the Levenshtein distance between the predicted
  and the true sequence of segment labels, m and n their numbers of segments
  (:func:`edit_score`). It counts over-segmentation (a flicker to another label
  and back costs two edits) and ignores where the boundaries are;
- ``f1_10``, ``f1_25``, ``f1_50``: the segmental F1 at IoU overlaps of 10, 25 and
  50 % (:data:`SEGMENTAL_OVERLAPS`; Lea et al. 2017), in % (:func:`segmental_f1`).

Frames whose truth is unlabeled (-1) are removed from both sequences before they
are cut into segments. The benchmark computes them per held-out trial and averages
over trials (see :func:`benchmarks.run.jobs.score_forecasts`).
"""

from __future__ import annotations

import re
from functools import lru_cache
from typing import Iterable, NamedTuple, Sequence

import numpy as np
import scoringrules as sr
from scipy.stats import chi2, norm, qmc

from .data.trial import UNLABELED
from .forecast import StateForecast, TrajectoryForecast

COLUMNS = ("horizon_step", "horizon_s", "variable", "metric", "value", "n")
_Z95 = 1.959963984540054  # Phi^-1(0.975): the central 95 % interval is mean -/+ _Z95 sigma
_ALPHA95 = 0.05  # scoringrules' interval_score takes the miscoverage alpha of a 1 - alpha interval

COVERAGE_LEVELS = (50, 80, 90, 95, 99)
"""Nominal levels (%) of the per-arm and ``all`` coverage rows, ``coverage{LL}``."""

ENERGY_MEMBERS = 64
"""Draws M of each arm's Gaussian for the energy score (a power of 2).

With ``akr_circperm`` (O(M) per forecast; the default ``nrg`` is O(M^2)) the energy
rows of a job of N = 5000 windows x 20 steps x 2 arms take about 1.2 s on one
core at M = 64 (twice that at 128). Measured against M = 2^16 draws on 1000 random
anisotropic 3-D Gaussians, truths inside and far outside them: with
:data:`ENERGY_SEED` the mean over windows (what a results row holds) is off by
-0.6 % and one window's score by 1.7 % rms; over 40 seeds, 1.1 % rms (at most 3 %)
and 2.3 %. Plain pseudo-random draws at M = 64 are off by 5.3 % and 10.5 %. The
same draws serve every window and method (common random numbers), so the error
shifts methods with a similar spread alike. ``tests/test_proper_scores.py`` checks
it against an independent large-M estimate.
"""
ENERGY_SEED = 20070101
"""Scrambling seed of :func:`energy_draws`: the energy scores are deterministic."""

MAPE_RANGE_PERCENTILES = (1.0, 99.0)
"""Percentiles of the true values whose span is the range of ``mape_range`` (robust to a stray sample)."""

ECE_BINS = 15
"""Equal-width confidence bins on [0, 1] of ``ece`` and :func:`reliability_bins`."""

SEGMENTAL_OVERLAPS = (0.10, 0.25, 0.50)
"""IoU thresholds of the segmental F1 rows ``f1_10``, ``f1_25``, ``f1_50`` of :func:`sequence_scores`."""
SEQUENCE_METRICS = ("edit",) + tuple(f"f1_{round(100 * o)}" for o in SEGMENTAL_OVERLAPS)
"""The metric names of :func:`sequence_scores`: ``edit``, ``f1_10``, ``f1_25``, ``f1_50``."""

_ES_CHUNK = 256  # windows per es_ensemble call: keeps the (chunk, M, 3) arrays in cache


class Scores:
    """Tidy metric rows with lookups and a readable table.

    Parameters
    ----------
    rows : list of dict
        Keys :data:`COLUMNS`.
    """

    def __init__(self, rows: Iterable[dict]):
        self.rows = list(rows)

    def __len__(self) -> int:
        return len(self.rows)

    def __iter__(self):
        return iter(self.rows)

    def __add__(self, other: "Scores") -> "Scores":
        return Scores(self.rows + list(other.rows))

    def value(self, metric: str, variable: str, step: int) -> float:
        """The value of one metric for one variable at one horizon step.

        Parameters
        ----------
        metric : str
            e.g. ``"mae"``, ``"accuracy"``.
        variable : str
            e.g. ``"x1"``, ``"d2"``, ``"all"``, ``"state"``.
        step : int
            Horizon step, 1-based.

        Raises
        ------
        KeyError
            No such row.
        """
        for r in self.rows:
            if r["metric"] == metric and r["variable"] == variable and r["horizon_step"] == step:
                return r["value"]
        raise KeyError(f"no {metric} for {variable} at step {step}")

    def metrics(self) -> list[str]:
        """The metric names present, in first-seen order."""
        return list(dict.fromkeys(r["metric"] for r in self.rows))

    def table(self, metric: str | None = None) -> str:
        """Variables as columns, one row per (metric, step)."""
        metrics = [metric] if metric else self.metrics()
        lines = []
        for m in metrics:
            rows = [r for r in self.rows if r["metric"] == m]
            variables = list(dict.fromkeys(r["variable"] for r in rows))
            steps = sorted({r["horizon_step"] for r in rows})
            cell = {(r["variable"], r["horizon_step"]): r["value"] for r in rows}
            lines.append(f"{m:<11}" + "".join(f"{v:>9}" for v in variables))
            for s in steps:
                hs = next(r["horizon_s"] for r in rows if r["horizon_step"] == s)
                vals = "".join(f"{cell.get((v, s), np.nan):9.3f}" for v in variables)
                lines.append(f"  {hs:5.1f} s  " + vals)
        return "\n".join(lines)

    def __repr__(self) -> str:
        return self.table() if self.rows else "Scores([])"


def _truth_and_rate(truth, rate_hz):
    """Future targets/states and the rate from Windows or an array."""
    if hasattr(truth, "future_targets"):
        return truth, (rate_hz or truth.rate_hz)
    return None, rate_hz


def _steps(steps, H) -> list[int]:
    if steps is None:
        return list(range(1, H + 1))
    steps = [int(s) for s in steps]
    bad = [s for s in steps if not 1 <= s <= H]
    if bad:
        raise ValueError(f"horizon steps {bad} outside 1..{H}")
    return steps


def arm_groups(target_names: Sequence[str]) -> dict[int, list[int]]:
    """Columns of each arm's ``x{k}, y{k}, z{k}``: ``{k: [ix, iy, iz]}``."""
    groups = {}
    for i, n in enumerate(target_names):
        m = re.fullmatch(r"([xyz])(\d+)", n)
        if m:
            groups.setdefault(int(m.group(2)), {})[m.group(1)] = i
    return {k: [g["x"], g["y"], g["z"]] for k, g in sorted(groups.items()) if len(g) == 3}


def _row(step, rate, variable, metric, value, n):
    return {"horizon_step": int(step), "horizon_s": round(step / rate, 6) if rate else float("nan"),
            "variable": variable, "metric": metric, "value": float(value), "n": int(n)}


def _err_metrics(e, y, step, rate, name):
    ok = np.isfinite(e)
    n = int(ok.sum())
    if n == 0:
        return []
    ee, yy = e[ok], y[ok]
    nz = yy != 0
    rows = [_row(step, rate, name, "rmse", np.sqrt(np.mean(ee ** 2)), n),
            _row(step, rate, name, "mae", np.mean(np.abs(ee)), n)]
    if nz.any():
        rows.append(_row(step, rate, name, "mape", 100.0 * np.mean(np.abs(ee[nz] / yy[nz])), int(nz.sum())))
    lo, hi = np.percentile(yy, MAPE_RANGE_PERCENTILES)
    if hi - lo > 0:  # a zero range (one value, or a constant truth) leaves the row out
        rows.append(_row(step, rate, name, "mape_range", 100.0 * np.mean(np.abs(ee)) / (hi - lo), n))
    return rows


@lru_cache(maxsize=8)
def _energy_draws(M: int, seed: int, d: int) -> np.ndarray:
    if M < 2 or M & (M - 1):
        raise ValueError(f"energy-score members must be a power of 2 >= 2, got {M}")
    K = M // 2
    u = qmc.Sobol(d=2 * d, scramble=True, seed=seed).random_base2(int(np.log2(K)))
    w = norm.ppf(u)  # scrambled Sobol' points are inside (0, 1)
    a, b = w[:, :d], w[:, d:]
    z = np.concatenate([(a + b), (a - b)]) / np.sqrt(2.0)
    z.setflags(write=False)
    return z


def energy_draws(M: int = ENERGY_MEMBERS, seed: int = ENERGY_SEED, d: int = 3) -> np.ndarray:
    """The standard-normal draws behind the energy score, shape (M, d).

    A randomised quasi-Monte-Carlo sample: ``(a, b)`` are the K = M / 2 points of a
    scrambled 2d-dim Sobol' sequence mapped to N(0, I_2d), and the members are
    ``(a + b) / sqrt 2`` then ``(a - b) / sqrt 2``. Each member is N(0, I_d), and
    members m and m + K are independent, which is the pair ``akr_circperm`` uses
    for ``E||X - X'||``; their difference ``sqrt 2 b`` is a d-dim Sobol' set, so that
    spread term (the larger error of plain draws) is estimated well. The forecast
    members of a window are ``mean + L z`` (L its Cholesky factor): the same draws
    for every window and method (common random numbers).

    Parameters
    ----------
    M : int, default :data:`ENERGY_MEMBERS`
        A power of 2.
    seed : int, default :data:`ENERGY_SEED`
    d : int, default 3

    Returns
    -------
    ndarray, shape (M, d)
        Read-only.
    """
    return _energy_draws(int(M), int(seed), int(d))


def _cholesky(c: np.ndarray) -> np.ndarray:
    """Cholesky factors of a stack of covariances, (n, d, d); ValueError if one is not PD."""
    try:
        return np.linalg.cholesky(c)
    except np.linalg.LinAlgError:
        raise ValueError("forecast covariance is not positive definite") from None


def _energy_scores(y: np.ndarray, mu: np.ndarray, chol: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Energy score of N(mu_n, L_n L_n^T) at y_n from the members mu_n + L_n z_m, shape (n,)."""
    out = np.empty(len(y))
    for i in range(0, len(y), _ES_CHUNK):
        s = slice(i, i + _ES_CHUNK)
        members = mu[s, None, :] + z @ np.swapaxes(chol[s], 1, 2)  # (n, M, d)
        out[s] = sr.es_ensemble(y[s], members, estimator="akr_circperm", backend="numpy")
    return out


@lru_cache(maxsize=None)
def _chi2_radii(dim: int) -> tuple:
    return tuple(chi2.ppf(lv / 100, dim) for lv in COVERAGE_LEVELS)


def _coverage_rows(step, rate, name, maha, dim):
    """``coverage{LL}`` rows: share of Mahalanobis^2 within chi2.ppf(LL %, dim)."""
    return [_row(step, rate, name, f"coverage{lv}", np.mean(maha <= q), len(maha))
            for lv, q in zip(COVERAGE_LEVELS, _chi2_radii(int(dim)))]


def trajectory_scores(truth, forecast: TrajectoryForecast, steps: Sequence[int] | None = None, *,
                      rate_hz: float | None = None, target_names: Sequence[str] | None = None) -> Scores:
    """Trajectory metrics per horizon step.

    Parameters
    ----------
    truth : Windows or ndarray, shape (N, H', r)
        Windows (their ``future_targets``) or the true future positions; H' >= H.
        NaN truths (missing) are left out.
    forecast : TrajectoryForecast
        ``mean`` (N, H, r), optional ``cov`` (N, H, r, r).
    steps : sequence of int, optional
        1-based horizon steps to score (all H by default).
    rate_hz : float, optional
        For ``horizon_s``; taken from the windows when given.
    target_names : sequence of str, optional
        Taken from the forecast or the windows when not given.

    Returns
    -------
    Scores
        The rows of the module docstring; the covariance rows (``nll``,
        ``coverage{LL}``, ``crps``, ``interval95``, ``energy``) only where the forecast
        has a ``cov``.

    Raises
    ------
    ValueError
        Shapes that do not match, or a covariance that is not positive definite
        where a truth is scored.
    """
    windows, rate = _truth_and_rate(truth, rate_hz)
    y_all = np.asarray(windows.future_targets if windows is not None else truth, dtype=np.float64)
    mu = forecast.mean
    N, H, r = mu.shape
    if y_all.ndim != 3 or y_all.shape[0] != N or y_all.shape[2] != r or y_all.shape[1] < H:
        raise ValueError(f"truth shape {y_all.shape} does not match forecast mean {mu.shape}")
    names = tuple(target_names or forecast.target_names or (windows.target_names if windows else ())
                  or [f"y{i}" for i in range(r)])
    y = y_all[:, :H]
    e = mu - y
    groups = arm_groups(names)
    rows = []
    cov = forecast.cov
    logdet = maha = None
    if cov is not None:
        ok = np.isfinite(y).all(axis=2)
        _cholesky(cov[ok])  # a sign check of the determinant misses an even number of negative eigenvalues
        logdet = np.linalg.slogdet(cov)[1]
        e0 = np.where(np.isfinite(e), e, 0.0)
        maha = np.einsum("nhi,nhi->nh", e0, np.linalg.solve(cov, e0[..., None])[..., 0])
        draws = energy_draws()
    var = None if cov is None else np.diagonal(cov, axis1=2, axis2=3)
    for s in _steps(steps, H):
        h = s - 1
        for j, name in enumerate(names):
            rows += _err_metrics(e[:, h, j], y[:, h, j], s, rate, name)
            if var is not None:
                ok = np.isfinite(e[:, h, j])
                if ok.any():
                    v, ee = var[ok, h, j], e[ok, h, j]
                    sd, yy, mm = np.sqrt(v), y[ok, h, j], mu[ok, h, j]
                    rows.append(_row(s, rate, name, "nll",
                                     np.mean(0.5 * (np.log(2 * np.pi * v) + ee ** 2 / v)), ok.sum()))
                    rows.append(_row(s, rate, name, "coverage95",
                                     np.mean(np.abs(ee) <= _Z95 * sd), ok.sum()))
                    rows.append(_row(s, rate, name, "crps", np.mean(sr.crps_normal(yy, mm, sd)), ok.sum()))
                    # scoringrules returns the unscaled score: width + (2 / alpha) * miss
                    rows.append(_row(s, rate, name, "interval95", np.mean(sr.interval_score(
                        yy, mm - _Z95 * sd, mm + _Z95 * sd, _ALPHA95)), ok.sum()))
        fde_all, ade_all = [], []
        for k, cols in groups.items():
            pd, yd = np.linalg.norm(mu[:, h, cols], axis=1), np.linalg.norm(y[:, h, cols], axis=1)
            rows += _err_metrics(pd - yd, yd, s, rate, f"d{k}")
            dist = np.linalg.norm(e[:, :s][:, :, cols], axis=2)  # (N, s)
            ok = np.isfinite(dist).all(axis=1)
            if ok.any():
                ade, fde = dist[ok].mean(axis=1), dist[ok, -1]
                rows.append(_row(s, rate, f"arm{k}", "ade", ade.mean(), ok.sum()))
                rows.append(_row(s, rate, f"arm{k}", "fde", fde.mean(), ok.sum()))
                ade_all.append(ade.mean())
                fde_all.append(fde.mean())
            if cov is not None:
                ok = np.isfinite(y[:, h, cols]).all(axis=1)
                if ok.any():
                    c = cov[ok, h][:, cols][:, :, cols]  # the arm's 3x3 marginal, (n, 3, 3)
                    chol = _cholesky(c)
                    ya, ma = y[ok, h][:, cols], mu[ok, h][:, cols]
                    w = np.linalg.solve(chol, (ya - ma)[..., None])[..., 0]  # whitened error, (n, 3)
                    es = _energy_scores(ya, ma, chol, draws)
                    rows.append(_row(s, rate, f"arm{k}", "energy", es.mean(), ok.sum()))
                    rows += _coverage_rows(s, rate, f"arm{k}", np.sum(w ** 2, axis=1), len(cols))
        if len(groups) > 1 and ade_all:
            n_ok = int(np.isfinite(np.linalg.norm(e[:, :s], axis=2)).all(axis=1).sum())
            rows.append(_row(s, rate, "arms", "ade", np.mean(ade_all), n_ok))
            rows.append(_row(s, rate, "arms", "fde", np.mean(fde_all), n_ok))
        if cov is not None:
            ok = np.isfinite(y[:, h]).all(axis=1)
            if ok.any():
                nll = 0.5 * (r * np.log(2 * np.pi) + logdet[ok, h] + maha[ok, h])
                rows.append(_row(s, rate, "all", "nll", nll.mean(), ok.sum()))
                rows += _coverage_rows(s, rate, "all", maha[ok, h], r)
    return Scores(rows)


class ReliabilityBins(NamedTuple):
    """Per-bin sums of top-label confidence, each of shape (n_bins,).

    Arrays of several folds (or steps) add up element-wise, e.g.
    ``np.sum([b.count for b in bins], axis=0)``; a bin's accuracy is
    ``correct / count`` and its mean confidence ``confidence / count``.

    Attributes
    ----------
    count : ndarray of int, shape (n_bins,)
        Labeled frames whose top-label confidence falls in the bin.
    confidence : ndarray of float, shape (n_bins,)
        Sum of those confidences.
    correct : ndarray of int, shape (n_bins,)
        How many of them have the top label right.
    """

    count: np.ndarray
    confidence: np.ndarray
    correct: np.ndarray

    @property
    def ece(self) -> float:
        """Expected calibration error: ``sum |correct - confidence| / sum count`` (NaN with no frame)."""
        n = float(np.sum(self.count))
        return float(np.sum(np.abs(np.asarray(self.correct) - np.asarray(self.confidence))) / n) if n else np.nan


def _labeled(y, probs):
    """The labeled frames' true states and probabilities, checked: (n,), (n, K)."""
    y = np.asarray(y)
    probs = np.asarray(probs, dtype=np.float64)
    if probs.ndim != 2 or y.shape != probs.shape[:1]:
        raise ValueError(f"states of shape {y.shape} do not match probabilities of shape {probs.shape}")
    K = probs.shape[1]
    lab = y != UNLABELED
    if (y[lab] >= K).any() or (y < UNLABELED).any():
        raise ValueError(f"true states outside 0..{K - 1}")
    return y[lab].astype(np.intp), probs[lab]


def _bins(yt, p, n_bins):
    conf = p.max(axis=1)
    correct = p.argmax(axis=1) == yt
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    # right-closed bins (b_i, b_i+1], the first [0, b_1]; a confidence a rounding error above 1 goes last
    idx = np.searchsorted(edges[1:-1], conf, side="left")
    return ReliabilityBins(np.bincount(idx, minlength=n_bins),
                           np.bincount(idx, weights=conf, minlength=n_bins),
                           np.bincount(idx, weights=correct, minlength=n_bins).astype(np.int64))


def reliability_bins(y: np.ndarray, probs: np.ndarray, n_bins: int = ECE_BINS) -> ReliabilityBins:
    """Reliability-diagram bins of the top-label confidence of labeled frames.

    Parameters
    ----------
    y : ndarray of int, shape (N,)
        True states, -1 = unlabeled (left out).
    probs : ndarray, shape (N, K)
    n_bins : int, default :data:`ECE_BINS`
        Equal-width bins on [0, 1], right-closed (the first is [0, 1 / n_bins]).

    Returns
    -------
    ReliabilityBins
        ``count``, ``confidence`` (sum), ``correct``, each of shape (n_bins,);
        ``count.sum()`` is the number of labeled frames; their ``ece`` is that
        of :func:`classification_scores`.
    """
    if int(n_bins) != n_bins or n_bins < 1:
        raise ValueError(f"n_bins must be a whole number >= 1, got {n_bins!r}")
    yt, p = _labeled(y, probs)
    return _bins(yt, p, int(n_bins))


def classification_scores(y: np.ndarray, probs: np.ndarray) -> dict:
    """Accuracy, macro-F1, Brier score, ECE and log loss of one set of state predictions.

    Parameters
    ----------
    y : ndarray of int, shape (N,)
        True states, -1 = unlabeled (left out).
    probs : ndarray, shape (N, K)

    Returns
    -------
    dict
        ``accuracy``, ``macro_f1``, ``brier``, ``ece`` (:data:`ECE_BINS` bins, see
        :func:`reliability_bins`), ``log_loss`` (nats, p clipped at 1e-12) and ``n``
        (labeled frames); NaN values when nothing is labeled.
    """
    from sklearn.metrics import f1_score

    yt, p = _labeled(y, probs)
    n = len(yt)
    if n == 0:
        return {"accuracy": np.nan, "macro_f1": np.nan, "brier": np.nan, "ece": np.nan,
                "log_loss": np.nan, "n": 0}
    pred = p.argmax(axis=1)
    onehot = np.zeros_like(p)
    onehot[np.arange(n), yt] = 1.0
    f1 = f1_score(yt, pred, labels=np.unique(yt), average="macro", zero_division=0)
    b = _bins(yt, p, ECE_BINS)
    # a forecast that gives the truth zero probability costs -log 1e-12 = 27.6 nats, not inf
    log_loss = -np.mean(np.log(np.clip(p[np.arange(n), yt], 1e-12, None)))
    return {"accuracy": float(np.mean(pred == yt)), "macro_f1": float(f1),
            "brier": float(np.mean(np.sum((p - onehot) ** 2, axis=1))),
            "ece": b.ece, "log_loss": float(log_loss), "n": n}


def state_scores(truth, forecast: StateForecast, steps: Sequence[int] | None = None, *,
                 rate_hz: float | None = None) -> Scores:
    """State metrics per horizon step (variable ``state``).

    Parameters
    ----------
    truth : Windows or ndarray of int, shape (N, H')
        Windows (their ``future_states``) or the true future states; H' >= H.
    forecast : StateForecast
        ``probs`` (N, H, K).
    steps : sequence of int, optional
    rate_hz : float, optional

    Returns
    -------
    Scores
    """
    windows, rate = _truth_and_rate(truth, rate_hz)
    y_all = np.asarray(windows.future_states if windows is not None else truth)
    p = forecast.probs
    N, H, K = p.shape
    if y_all.ndim != 2 or y_all.shape[0] != N or y_all.shape[1] < H:
        raise ValueError(f"truth shape {y_all.shape} does not match forecast probs {p.shape}")
    rows = []
    for s in _steps(steps, H):
        sc = classification_scores(y_all[:, s - 1], p[:, s - 1])
        if sc["n"]:
            rows += [_row(s, rate, "state", m, sc[m], sc["n"])
                     for m in ("accuracy", "macro_f1", "brier", "ece", "log_loss")]
    return Scores(rows)


def segments(labels) -> list[tuple[int, int, int]]:
    """The runs of one label in a sequence, in order: ``[(label, start, end), ...]``.

    Parameters
    ----------
    labels : array_like of int, shape (T,)

    Returns
    -------
    list of tuple of int
        ``(label, start, end)`` with ``end`` exclusive (frames ``start .. end - 1``);
        consecutive segments have different labels. Empty for an empty sequence.

    Examples
    --------
    >>> segments([0, 0, 1, 1, 1, 0])
    [(0, 0, 2), (1, 2, 5), (0, 5, 6)]
    """
    y = np.asarray(labels)
    if y.ndim != 1:
        raise ValueError(f"labels must be 1-D, got shape {y.shape}")
    if y.size == 0:
        return []
    starts = np.concatenate([[0], np.flatnonzero(y[1:] != y[:-1]) + 1])
    ends = np.concatenate([starts[1:], [y.size]])
    return [(int(y[a]), int(a), int(b)) for a, b in zip(starts, ends)]


def _pair(pred, true) -> tuple[np.ndarray, np.ndarray]:
    p, t = np.asarray(pred), np.asarray(true)
    if p.ndim != 1 or p.shape != t.shape:
        raise ValueError(f"predicted labels of shape {p.shape} do not match true labels of shape {t.shape}")
    return p, t


def _levenshtein(a: Sequence[int], b: Sequence[int]) -> int:
    """Edit distance (insertions, deletions, substitutions of cost 1) between two label sequences."""
    if len(a) < len(b):
        a, b = b, a
    b = np.asarray(b)
    n = len(b)
    j = np.arange(n + 1)
    row = j.copy()  # distances from the empty prefix of a
    for i, x in enumerate(a, start=1):
        step = np.empty(n + 1, dtype=np.int64)
        step[0] = i
        # deletion from above or substitution from the diagonal, then insertions along the row:
        # D[i, j] = min_k<=j (step[k] + j - k), a running minimum of step - j
        step[1:] = np.minimum(row[1:] + 1, row[:-1] + (b != x))
        row = np.minimum.accumulate(step - j) + j
    return int(row[-1])


def edit_score(pred, true) -> float:
    """The edit score of a predicted label sequence (Lea et al. 2016), in %.

    ``100 * (1 - d / max(m, n))``: d is the Levenshtein distance between the
    sequences of segment labels (:func:`segments`) of ``pred`` (m segments) and
    ``true`` (n segments). Segment lengths and boundaries do not count, only the
    order of the segments.

    Parameters
    ----------
    pred, true : array_like of int, shape (T,)
        Frame labels, aligned. Unlabeled frames are not removed here (see
        :func:`sequence_scores`).

    Returns
    -------
    float
        100 for the same segment sequence; NaN when both are empty; 0 when one is.

    Raises
    ------
    ValueError
        ``pred`` and ``true`` of different shapes, or not 1-D.
    """
    p, t = _pair(pred, true)
    a, b = [s[0] for s in segments(p)], [s[0] for s in segments(t)]
    if not a and not b:
        return float("nan")
    return float(100.0 * (1.0 - _levenshtein(a, b) / max(len(a), len(b))))


def segmental_f1(pred, true, overlap: float) -> float:
    """The segmental F1 score at an IoU overlap (Lea et al. 2017), in %.

    Each predicted segment, in order, is compared with the true segments of its
    label; the one of the highest IoU (intersection over union of their frame
    intervals) makes it a true positive when that IoU is at least ``overlap`` and
    that true segment is not yet matched (it becomes matched); otherwise the
    predicted segment is a false positive. As in the authors' code (and
    MS-TCN's), a predicted segment whose best true segment is already matched is a
    false positive even if another true segment of its label would pass.
    Unmatched true segments are false negatives. ``F1 = 2PR / (P + R)``, P = TP /
    (TP + FP), R = TP / (TP + FN), times 100.

    Parameters
    ----------
    pred, true : array_like of int, shape (T,)
        Frame labels, aligned. Unlabeled frames are not removed here (see
        :func:`sequence_scores`).
    overlap : float
        The IoU threshold tau in (0, 1] (0.1, 0.25, 0.5 in the literature: F1@10,
        F1@25, F1@50).

    Returns
    -------
    float
        In [0, 100]; 0 without a true positive; NaN when both sequences are empty.

    Raises
    ------
    ValueError
        ``pred`` and ``true`` of different shapes, or an overlap outside (0, 1].
    """
    if not 0.0 < overlap <= 1.0:
        raise ValueError(f"overlap must be an IoU threshold in (0, 1], got {overlap!r}")
    p, t = _pair(pred, true)
    ps, ts = segments(p), segments(t)
    if not ps and not ts:
        return float("nan")
    if not ps or not ts:
        return 0.0
    t_label = np.array([s[0] for s in ts])
    t_start = np.array([s[1] for s in ts])
    t_end = np.array([s[2] for s in ts])
    used = np.zeros(len(ts), dtype=bool)
    tp = fp = 0
    for label, a, b in ps:
        inter = np.clip(np.minimum(b, t_end) - np.maximum(a, t_start), 0, None)
        union = np.maximum(b, t_end) - np.minimum(a, t_start)  # the union's span where they overlap
        iou = np.where(t_label == label, inter / union, 0.0)
        k = int(np.argmax(iou))
        if iou[k] >= overlap and not used[k]:  # overlap > 0: the best has the label
            tp += 1
            used[k] = True
        else:
            fp += 1
    fn = len(ts) - tp
    if tp == 0:
        return 0.0
    precision, recall = tp / (tp + fp), tp / (tp + fn)
    return float(100.0 * 2 * precision * recall / (precision + recall))


def sequence_scores(pred, true) -> dict:
    """Edit score and segmental F1@{10, 25, 50} of one trial's label sequence.

    Frames whose truth is unlabeled (-1) are removed from both sequences first, so
    the segments on either side of an unlabeled stretch join when they have the
    same label.

    Parameters
    ----------
    pred : array_like of int, shape (T,)
        Predicted labels (e.g. the argmax of the beliefs), in time order.
    true : array_like of int, shape (T,)
        True labels, -1 = unlabeled.

    Returns
    -------
    dict
        ``edit`` (:func:`edit_score`), ``f1_10``, ``f1_25``, ``f1_50``
        (:func:`segmental_f1` at :data:`SEGMENTAL_OVERLAPS`), all in %, and ``n``
        (labeled frames); NaN values when nothing is labeled.

    Raises
    ------
    ValueError
        ``pred`` and ``true`` of different shapes, or not 1-D.
    """
    p, t = _pair(pred, true)
    lab = t != UNLABELED
    p, t = p[lab], t[lab]
    out = {"edit": edit_score(p, t)}
    for name, o in zip(SEQUENCE_METRICS[1:], SEGMENTAL_OVERLAPS):
        out[name] = segmental_f1(p, t, o)
    out["n"] = int(lab.sum())
    return out
