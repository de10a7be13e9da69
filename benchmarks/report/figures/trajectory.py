"""``fig_trajectory_sample``: the forecast paths of a sample window with their 95 % regions (matplotlib).

The x-y path with the 95 % ellipses and z over time with the 95 % bands, of the
methods that give a covariance (the Kalman filters).
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse

from ..stats import COORDINATE
from . import plotting


_CHI2_2D_95 = 5.991464547107979  # chi-square quantile, 2 dof, 0.95
ELLIPSE_STEPS_S = (0.5, 1.0, 2.0)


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
        Per method, the arrays of :func:`benchmarks.run.jobs.prediction_sample`.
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
    arms = sorted({int(m.group(1)) for n in names if (m := COORDINATE.fullmatch(n))})
    cols = [[names.index(f"{a}{k}") for a in "xyz"] for k in arms
            if all(f"{a}{k}" in names for a in "xyz")]
    if not cols:
        return None
    rate = float(ref["rate_hz"])
    obs, true = ref["traj_observed"], ref["traj_true"]
    H = true.shape[0]
    t_obs = np.arange(-obs.shape[0] + 1, 1) / rate
    t_fut = np.arange(1, H + 1) / rate
    colours = dict(zip(traj, plotting.colours(len(traj))))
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
    plotting.legend_below(fig, *axes[0][0].get_legend_handles_labels(), ncol=6)
    return fig
