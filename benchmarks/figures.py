"""The report's figures (matplotlib, Agg canvas: no display needed), as PNG and PDF.

- ``fig4_mae_vs_horizon``: trajectory MAE vs horizon per method, one panel per arm
  and variable (x, y, z, d), band = bootstrap 95 % CI over users (the paper's Fig. 4);
- ``fig5_accuracy_vs_horizon``: state accuracy and macro-F1 vs horizon, estimators'
  current-frame recognition at 0 s (Fig. 5);
- ``fig6_state_strip``: predicted vs true state sequences of a sample test trial,
  1 s ahead (Fig. 6);
- ``fig_trajectory_sample``: the forecast paths of a sample window with the 95 %
  ellipses (x-y) and bands (z) of the methods that give a covariance (the Kalman
  filters).

The samples come from ``samples/<method>/<fold>.npz``, written by each job for the
first trial of its held-out user; the figures use the run's first fold.
"""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse, Patch

from dvbase.forecast import ESTIMATE, STATE, TRAJECTORY

from .paper import features_of
from .results import atomic_write_bytes, job_paths

_CHI2_2D_95 = 5.991464547107979  # chi-square quantile, 2 dof, 0.95
ELLIPSE_STEPS_S = (0.5, 1.0, 2.0)


def _colours(n: int) -> list:
    """``n`` distinct colours, none of them grey (grey is the observed path and the truth)."""
    from matplotlib import colormaps

    name, greys = ("tab10", {7}) if n <= 9 else ("tab20", {14, 15})
    palette = [c for i, c in enumerate(colormaps[name].colors) if i not in greys]
    return [palette[i % len(palette)] for i in range(n)]


def _save(fig: Figure, out: Path, stem: str) -> list[Path]:
    FigureCanvasAgg(fig)
    paths = []
    for ext, kw in (("png", {"dpi": 150}), ("pdf", {"metadata": {"CreationDate": None}})):
        buf = io.BytesIO()
        fig.savefig(buf, format=ext, **kw)
        path = out / "figures" / f"{stem}.{ext}"
        atomic_write_bytes(path, buf.getvalue())
        paths.append(path)
    return paths


def _legend_below(fig: Figure, handles, labels, ncol: int, top: float = 1.0) -> None:
    """A legend under the axes, with room kept for it (in inches, whatever the figure height)."""
    ncol = max(1, min(len(labels), ncol))
    rows = -(-len(labels) // ncol) if labels else 0
    bottom = (0.22 * rows + 0.12) / fig.get_figheight()
    if labels:
        fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=8, frameon=False,
                   bbox_to_anchor=(0.5, 0.0))
    fig.tight_layout(rect=(0, bottom, 1, top))


def _curves(cells, task, metric, variable):
    """``{method: (seconds, mean, low, high)}`` sorted by horizon."""
    out = {}
    for c in cells:
        if c["task"] == task and c["metric"] == metric and c["variable"] == variable:
            out.setdefault(c["method"], []).append((c["horizon_s"], c["mean"], c["ci_low"], c["ci_high"]))
    return {m: tuple(np.array(v) for v in zip(*sorted(pts))) for m, pts in out.items()}


def _style(manifest, method):
    oracle = manifest.get("method_info", {}).get(method, {}).get("oracle", False)
    return {"linestyle": "--" if oracle else "-"}


def _plot_curves(ax, curves, methods, colours, manifest, scale=1.0):
    for m in methods:
        if m not in curves:
            continue
        s, mean, lo, hi = curves[m]
        ax.plot(s, scale * mean, color=colours[m], label=m, lw=1.6, **_style(manifest, m))
        ok = np.isfinite(lo) & np.isfinite(hi)
        if ok.any():
            ax.fill_between(s[ok], scale * lo[ok], scale * hi[ok], color=colours[m], alpha=0.06, lw=0)


_QUOTED_MARKERS = ("o", "s", "^", "D", "v")  # one hollow marker per quoted row


def _plot_quoted(ax, quoted, variable):
    """The quoted MAE of ``variable`` as hollow markers, one shape per quoted method."""
    by_method = {}
    for r in quoted:
        if r["task"] == TRAJECTORY and r["metric"] == "mae":
            by_method.setdefault(r["method"], {})[r["variable"]] = (r["horizon_s"], r["value"])
    for k, (m, values) in enumerate(by_method.items()):
        if variable in values:
            s, v = values[variable]
            label = f"paper (quoted), {features_of(m) or m}"
            ax.plot([s], [v], linestyle="none", marker=_QUOTED_MARKERS[k % len(_QUOTED_MARKERS)], ms=6,
                    markerfacecolor="none", markeredgecolor="k", markeredgewidth=1.1, label=label, zorder=5)


def fig_mae(cells, manifest, methods, quoted=()) -> Figure | None:
    """MAE vs horizon: rows = arms, columns = x, y, z, d.

    Parameters
    ----------
    cells : list of dict
        Per-cell summaries of :func:`benchmarks.stats.summarize` (the rows of
        ``per_horizon.csv``).
    manifest : dict
        The run's ``manifest.json``.
    methods : list of str
        Methods in table order (:func:`method_order`).
    quoted : list of dict, optional
        The paper's rows (:func:`benchmarks.paper.quoted_for`): their MAE at 1 s
        as hollow black markers labelled "paper (quoted)", one shape per row.
    """
    found = {c["variable"] for c in cells if c["task"] == TRAJECTORY and c["metric"] == "mae"}
    arms = sorted({int(m.group(1)) for v in found if (m := re.fullmatch(r"[xyzd](\d+)", v))})
    grid = [[f"{a}{k}" for a in "xyzd" if f"{a}{k}" in found] for k in arms]
    if not grid:
        names = sorted(found)
        grid = [names] if names else []
    if not grid:
        return None
    traj = [m for m in methods if any(c["method"] == m and c["task"] == TRAJECTORY for c in cells)]
    colours = dict(zip(traj, _colours(len(traj))))
    ncol = max(len(r) for r in grid)
    fig = Figure(figsize=(3.1 * ncol, 2.6 * len(grid) + 0.9))
    axes = fig.subplots(len(grid), ncol, squeeze=False, sharex=True)
    for i, row in enumerate(grid):
        for j in range(ncol):
            ax = axes[i][j]
            if j >= len(row):
                ax.set_visible(False)
                continue
            _plot_curves(ax, _curves(cells, TRAJECTORY, "mae", row[j]), traj, colours, manifest)
            _plot_quoted(ax, quoted, row[j])
            ax.set_title(row[j], fontsize=10)
            ax.grid(alpha=0.3)
            ax.set_ylim(bottom=0)
            if j == 0:
                ax.set_ylabel("MAE (mm)")
            if i == len(grid) - 1:
                ax.set_xlabel("horizon (s)")
    fig.suptitle(f"Trajectory MAE vs horizon ({manifest.get('dataset', {}).get('name', '')}, "
                 "mean over LOUO folds, band: 95 % CI over users)", fontsize=10)
    _legend_below(fig, *axes[0][0].get_legend_handles_labels(), ncol=6)
    return fig


def fig_accuracy(cells, manifest, methods) -> Figure | None:
    """State accuracy and macro-F1 vs horizon; estimators at 0 s.

    Parameters
    ----------
    cells : list of dict
        Per-cell summaries of :func:`benchmarks.stats.summarize` (the rows of
        ``per_horizon.csv``).
    manifest : dict
        The run's ``manifest.json``.
    methods : list of str
        Methods in table order (:func:`method_order`).
    """
    state = [m for m in methods if any(c["method"] == m and c["task"] == STATE for c in cells)]
    est = [m for m in methods if any(c["method"] == m and c["task"] == ESTIMATE for c in cells)]
    if not state and not est:
        return None
    colours = dict(zip(state + est, _colours(len(state + est))))
    fig = Figure(figsize=(10, 4.2))
    axes = fig.subplots(1, 2)
    for ax, metric, label in ((axes[0], "accuracy", "accuracy (%)"), (axes[1], "macro_f1", "macro-F1 (%)")):
        _plot_curves(ax, _curves(cells, STATE, metric, "state"), state, colours, manifest, scale=100.0)
        for m in est:
            pts = [c for c in cells if c["method"] == m and c["task"] == ESTIMATE and c["metric"] == metric]
            if pts:
                c = pts[0]
                err = [[100 * (c["mean"] - c["ci_low"])], [100 * (c["ci_high"] - c["mean"])]] \
                    if np.isfinite(c["ci_low"]) else None
                ax.errorbar([0.0], [100 * c["mean"]], yerr=err, fmt="D", color=colours[m], capsize=3,
                            label=f"{m} (recognition, 0 s)")
        ax.set_xlabel("horizon (s)")
        ax.set_ylabel(label)
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
    fig.suptitle(f"State prediction vs horizon ({manifest.get('dataset', {}).get('name', '')}, mean over "
                 "LOUO folds, band: 95 % CI over users; dashed: oracle)", fontsize=10)
    _legend_below(fig, *axes[0].get_legend_handles_labels(), ncol=4)
    return fig


def load_samples(out: Path, manifest: dict, methods) -> tuple[str | None, dict]:
    """``(fold, {method: arrays})`` of the run's first fold that has samples.

    A method trained once per seed (``--seeds``) shows its first seed's sample.

    Parameters
    ----------
    out : Path
        The results folder.
    manifest : dict
    methods : list of str
    """
    info = manifest.get("method_info", {})
    for fold in manifest.get("folds", []):
        found = {}
        for m in methods:
            seed = (info.get(m, {}).get("seeds") or [None])[0]
            path = job_paths(out, m, fold, seed)["sample"]
            if path.exists():
                with np.load(path, allow_pickle=False) as z:
                    found[m] = {k: z[k] for k in z.files}
        if found:
            return fold, found
    return None, {}


def fig_state_strip(samples: dict, fold: str, manifest, methods) -> Figure | None:
    """Rows: the true states, then each method's states predicted 1 s ahead (or recognised).

    Parameters
    ----------
    samples : dict of str to dict
        Per method, the arrays of :func:`benchmarks.jobs.prediction_sample`.
    fold : str
        The held-out user the samples come from.
    manifest : dict
    methods : list of str
    """
    rows = []
    truth = {}
    for m in methods:
        s = samples.get(m, {})
        if "state_pred" in s:
            rows.append((f"{m} ({float(s['state_step']) / float(s['rate_hz']):g} s ahead)", s["state_t"],
                         s["state_pred"]))
            truth.update(zip(s["state_t"].tolist(), s["state_true"].tolist()))
        if "estimate_pred" in s:
            rows.append((f"{m} (recognition)", s["estimate_t"], s["estimate_pred"]))
            truth.update(zip(s["estimate_t"].tolist(), s["estimate_true"].tolist()))
    if not rows:
        return None
    names = list(manifest.get("dataset", {}).get("state_names", []))
    K = max(len(names), 1 + max(int(np.max(r[2])) for r in rows), 1 + max(truth.values(), default=0))
    names += [str(k) for k in range(len(names), K)]
    t_all = np.array(sorted(truth))
    t0, t1 = int(t_all.min()), int(t_all.max())
    rate = float(next(iter(samples.values()))["rate_hz"])
    strips = [("truth", t_all, np.array([truth[t] for t in t_all]))] + rows
    img = np.full((len(strips), t1 - t0 + 1), np.nan)
    for i, (_, t, lab) in enumerate(strips):
        lab = np.asarray(lab, dtype=float)
        lab[lab < 0] = np.nan  # unlabeled
        img[i, np.asarray(t) - t0] = lab
    from matplotlib import colormaps

    colours = list(colormaps["tab10" if K <= 10 else "tab20"].colors)[:K]  # one hue per state
    cmap = ListedColormap(colours).with_extremes(bad="white")
    fig = Figure(figsize=(11, 0.45 * len(strips) + 1.8))
    ax = fig.subplots()
    ax.imshow(np.ma.masked_invalid(img), aspect="auto", interpolation="nearest", cmap=cmap,
              norm=BoundaryNorm(np.arange(K + 1) - 0.5, K),
              extent=(t0 / rate, (t1 + 1) / rate, len(strips) - 0.5, -0.5))
    ax.set_yticks(range(len(strips)), [s[0] for s in strips], fontsize=8)
    ax.set_xlabel("time in trial (s)")
    trial = str(next(iter(samples.values()))["trial_id"])
    ax.set_title(f"Predicted vs true states, trial {trial} (held-out user {fold})", fontsize=10)
    present = sorted({int(v) for v in np.unique(img[np.isfinite(img)])})
    _legend_below(fig, [Patch(color=colours[k]) for k in present], [names[k] for k in present], ncol=11)
    return fig


_STEP_STYLES = ("-", "--", ":")  # ellipses at 0.5, 1 and 2 s


def _ellipse(ax, mean, cov, colour, linestyle="-"):
    vals, vecs = np.linalg.eigh(cov)
    vals = np.clip(vals, 0.0, None)
    angle = np.degrees(np.arctan2(vecs[1, -1], vecs[0, -1]))
    w, h = 2 * np.sqrt(_CHI2_2D_95 * vals[-1]), 2 * np.sqrt(_CHI2_2D_95 * vals[0])
    ax.add_patch(Ellipse(mean, w, h, angle=angle, fill=False, color=colour, lw=1.0, alpha=0.85,
                         linestyle=linestyle))


def fig_trajectory(samples: dict, fold: str, manifest, methods) -> Figure | None:
    """Per arm: the x-y path with 95 % ellipses, and z over time with 95 % bands.

    Parameters
    ----------
    samples : dict of str to dict
        Per method, the arrays of :func:`benchmarks.jobs.prediction_sample`.
    fold : str
        The held-out user the samples come from.
    manifest : dict
    methods : list of str
    """
    traj = [m for m in methods if "traj_mean" in samples.get(m, {})]
    if not traj:
        return None
    ref = samples[traj[0]]
    traj = [m for m in traj if int(samples[m]["traj_t"]) == int(ref["traj_t"])]
    names = [str(n) for n in ref["target_names"]]
    arms = sorted({int(m.group(1)) for n in names if (m := re.fullmatch(r"[xyz](\d+)", n))})
    cols = [[names.index(f"{a}{k}") for a in "xyz"] for k in arms
            if all(f"{a}{k}" in names for a in "xyz")]
    if not cols:
        return None
    rate = float(ref["rate_hz"])
    obs, true = ref["traj_observed"], ref["traj_true"]
    H = true.shape[0]
    t_obs = np.arange(-obs.shape[0] + 1, 1) / rate
    t_fut = np.arange(1, H + 1) / rate
    colours = dict(zip(traj, _colours(len(traj))))
    steps = sorted({min(H, max(1, int(round(s * rate)))) for s in ELLIPSE_STEPS_S})
    near = [h for h in range(1, H + 1) if h / rate <= 1.0] or [1]  # steps the view keeps whole
    fig = Figure(figsize=(11, 4.2 * len(cols) + 0.6))
    axes = fig.subplots(len(cols), 2, squeeze=False)
    for i, (ix, iy, iz) in enumerate(cols):
        ax, az = axes[i]
        # the view holds every path and the 95 % regions up to 1 s; longer ones may run off it
        pts = [obs[:, [ix, iy, iz]], true[:, [ix, iy, iz]]]
        for m in traj:
            mu = samples[m]["traj_mean"]
            pts.append(mu[:, [ix, iy, iz]])
            if "traj_cov" in samples[m]:
                hn = np.array(near) - 1
                half = np.sqrt(_CHI2_2D_95 * np.clip(samples[m]["traj_cov"][hn][:, [ix, iy], [ix, iy]], 0, None))
                hz = 1.96 * np.sqrt(np.clip(samples[m]["traj_cov"][hn, iz, iz], 0, None))
                pts += [mu[hn][:, [ix, iy, iz]] + np.c_[half, hz], mu[hn][:, [ix, iy, iz]] - np.c_[half, hz]]
        pts = np.concatenate(pts)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = 0.08 * np.maximum(hi - lo, 1.0)
        half = 0.5 * max(hi[0] - lo[0] + 2 * pad[0], hi[1] - lo[1] + 2 * pad[1])  # a square x-y window
        cx, cy = 0.5 * (lo[:2] + hi[:2])
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
        az.set_ylim(lo[2] - pad[2], hi[2] + pad[2])
        ax.plot(obs[:, ix], obs[:, iy], color="0.6", lw=2, label="observed")
        ax.plot(np.r_[obs[-1, ix], true[:, ix]], np.r_[obs[-1, iy], true[:, iy]], color="k", lw=2,
                label="true future")
        az.plot(t_obs, obs[:, iz], color="0.6", lw=2)
        az.plot(np.r_[0, t_fut], np.r_[obs[-1, iz], true[:, iz]], color="k", lw=2)
        for m in traj:
            s, c = samples[m], colours[m]
            mu = s["traj_mean"]
            ax.plot(np.r_[obs[-1, ix], mu[:, ix]], np.r_[obs[-1, iy], mu[:, iy]], color=c, lw=1.4, label=m,
                    marker="o", ms=3.5, markevery=[h for h in steps])  # markers at the ellipse steps
            az.plot(np.r_[0, t_fut], np.r_[obs[-1, iz], mu[:, iz]], color=c, lw=1.4)
            if "traj_cov" in s:
                cov = s["traj_cov"]
                for h, ls in zip(steps, _STEP_STYLES):
                    _ellipse(ax, mu[h - 1, [ix, iy]], cov[h - 1][np.ix_([ix, iy], [ix, iy])], c, ls)
                sd = np.sqrt(np.clip(cov[:, iz, iz], 0, None))
                for sign in (-1, 1):  # band edges as lines: several methods' bands stay readable
                    az.plot(t_fut, mu[:, iz] + sign * 1.96 * sd, color=c, lw=0.9, linestyle="--", alpha=0.8)
        ax.set_xlabel(f"{names[ix]} (mm)")
        ax.set_ylabel(f"{names[iy]} (mm)")
        ax.set_aspect("equal", adjustable="box")
        styles = {"-": "solid", "--": "dashed", ":": "dotted"}
        ax.set_title(f"arm {arms[i]}: x-y path; 95 % ellipses at "
                     + ", ".join(f"{h / rate:g} s ({styles[ls]})" for h, ls in zip(steps, _STEP_STYLES)), fontsize=9)
        az.axvline(0, color="0.8", lw=0.8)
        az.set_xlabel("time from the last observation (s)")
        az.set_ylabel(f"{names[iz]} (mm)")
        az.set_title(f"arm {arms[i]}: {names[iz]} over time, 95 % band (dashed)", fontsize=9)
        for a in (ax, az):
            a.grid(alpha=0.3)
    fig.suptitle(f"Forecast paths, trial {str(ref['trial_id'])} (held-out user {fold}), window ending at "
                 f"{int(ref['traj_t']) / rate:.1f} s", fontsize=10)
    _legend_below(fig, *axes[0][0].get_legend_handles_labels(), ncol=6)
    return fig


def fig_training(manifest, methods) -> Figure | None:
    """Validation score against epoch of every learned job (the manifest's ``training`` records).

    One panel per learned method, one line per fold and seed (per ensemble member),
    epoch 0 being the untrained model where the method scored it (a net that starts
    as its base forecast); a dot marks the epoch kept. Each line is divided by its
    first value, since the validation users' scores differ in scale. It shows whether training
    generalises to the validation user (a best epoch after the first) or memorises
    the training users (lowest at the start, then rising).

    Parameters
    ----------
    manifest : dict
        The run's ``manifest.json``.
    methods : list of str
        Methods in table order.

    Returns
    -------
    Figure or None
        None when no job trained a net.
    """
    by_method: dict = {}
    for name, info in sorted(manifest.get("jobs", {}).items()):
        for k, h in enumerate((info or {}).get("training") or []):
            if h.get("valid_loss"):
                by_method.setdefault(name.split("/")[0], []).append((name, k, h))
    shown = [m for m in methods if m in by_method]
    if not shown:
        return None
    ncol = min(3, len(shown))
    nrow = -(-len(shown) // ncol)
    fig = Figure(figsize=(4.2 * ncol, 3.0 * nrow + 0.4))
    for i, m in enumerate(shown):
        ax = fig.add_subplot(nrow, ncol, i + 1)
        runs = by_method[m]
        folds = sorted({name.split("/")[1] for name, _, _ in runs})
        colours = dict(zip(folds, _colours(len(folds))))
        for name, k, h in runs:
            v = list(h["valid_loss"])
            epochs = list(range(1, len(v) + 1))
            if h.get("valid_loss0") is not None:
                v, epochs = [h["valid_loss0"]] + v, [0] + epochs
            v = [x / v[0] for x in v] if v[0] else v  # relative: validation users differ in scale
            c = colours[name.split("/")[1]]
            ax.plot(epochs, v, color=c, lw=1.0, alpha=0.8)
            best = int(h.get("best_epoch", 0))
            if best in epochs:
                ax.plot([best], [v[epochs.index(best)]], "o", color=c, ms=4)
        for f in folds:
            ax.plot([], [], color=colours[f], label=f"held out {f}")
        ax.set_title(f"{m} ({len(runs)} curves)", fontsize=9)
        ax.set_xlabel("epoch (0: untrained)")
        ax.set_ylabel("validation score / its first")
        ax.legend(fontsize=7, frameon=False)
        ax.grid(alpha=0.3)
    fig.suptitle("validation score per epoch (dot: the epoch kept)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return fig


def write_figures(out, cells: list[dict], manifest: dict, methods: list[str], quoted=()) -> list[Path]:
    """Write every figure the run has data for; returns the paths (PNG and PDF).

    Parameters
    ----------
    out : str or Path
        The results folder (figures go to ``out/figures``).
    cells : list of dict
        Per-cell summaries of :func:`benchmarks.stats.summarize` (the rows of
        ``per_horizon.csv``).
    manifest : dict
        The run's ``manifest.json``.
    methods : list of str
        Methods in table order (:func:`method_order`).
    quoted : list of dict, optional
        The paper's rows, for :func:`fig_mae`.
    """
    out = Path(out)
    fold, samples = load_samples(out, manifest, methods)
    made = [("fig4_mae_vs_horizon", fig_mae(cells, manifest, methods, quoted)),
            ("fig5_accuracy_vs_horizon", fig_accuracy(cells, manifest, methods)),
            ("fig_training_curves", fig_training(manifest, methods))]
    if samples:
        made += [("fig6_state_strip", fig_state_strip(samples, fold, manifest, methods)),
                 ("fig_trajectory_sample", fig_trajectory(samples, fold, manifest, methods))]
    paths = []
    for stem, fig in made:
        if fig is not None:
            paths += _save(fig, out, stem)
    return paths
