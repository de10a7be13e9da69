"""``dvbench perf kalman``: the batched Kalman engine against filterpy, window by window.

::

    dvbench perf kalman [--n-windows 1000] [--t-obs 20] [--horizon 20]
                        [--imm-windows 100] [--repeat 3] [--seed 0] [--json]

On ``n_windows`` observation windows of the synthetic surgical task (two arms, six
target axes, mm), with a constant-velocity model of the six axes (12 states, 6
observations), it times in one process:

- ``filterpy_s``: filterpy's ``KalmanFilter``, one window at a time (``update`` the
  first row, ``predict``/``update`` the rest, ``predict`` ``horizon`` times);
- ``batched_s``: :func:`dvbase.kalman.filter_forecast` on the same 12-state model
  for all windows at once (means (N, H, 6) and covariances (N, H, 6, 6));
- ``batched_per_axis_s``: the same forecasts with one 2-state model per axis, the
  way the predictors run it;

and reports ``speedup = filterpy_s / batched_s`` and ``max_abs_diff``, the largest
difference of means and covariances between filterpy and the engine. The IMM of
hold, CV and CA per axis (what ``kf-imm`` runs) is timed the same way on
``imm_windows`` windows against filterpy's ``IMMEstimator`` (on standardized
series, as ``kf-imm`` runs it; ``imm_max_rel_diff`` is the difference over the
largest value, since far-horizon covariances are large). Each time is the best
of ``repeat`` runs with one BLAS thread on both sides; the machine may be shared,
so compare the ratios.

With ``--json`` the last line is one JSON object with the keys ``n_windows``,
``filterpy_s``, ``batched_s``, ``speedup``, ``max_abs_diff`` and the ``batched_per_axis_*``
and ``imm_*`` figures.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def jigsaws_like_windows(n_windows: int, t_obs: int, seed: int = 0) -> np.ndarray:
    """Observed target windows of the synthetic task, evenly spread.

    Parameters
    ----------
    n_windows, t_obs : int
    seed : int, default 0

    Returns
    -------
    ndarray, shape (n_windows, t_obs, 6)
    """
    from dvbase.data import make_windows
    from dvbase.data.synthetic import make_synthetic

    ts = make_synthetic(n_users=2, trials_per_user=2, seed=seed, video=False)
    w = make_windows(ts, t_obs=t_obs, horizon=0)
    if len(w) < n_windows:
        ts = make_synthetic(n_users=8, trials_per_user=3, seed=seed, video=False)
        w = make_windows(ts, t_obs=t_obs, horizon=0)
    if len(w) < n_windows:
        raise ValueError(f"the synthetic set has only {len(w)} windows of {t_obs} rows; ask for fewer")
    idx = np.linspace(0, len(w) - 1, n_windows).round().astype(int)
    return np.ascontiguousarray(w.subset(idx).targets, dtype=np.float64)


def _best(f, repeat: int):
    """Best wall time of ``repeat`` runs of ``f`` and its result.

    Both sides run with one BLAS thread: their products are tiny, and on a busy
    machine BLAS threads spin-wait and slow filterpy's ``np.dot`` calls tenfold,
    which would flatter the engine.
    """
    from threadpoolctl import threadpool_limits

    times, out = [], None
    with threadpool_limits(1, user_api="blas"):
        for _ in range(repeat):
            t = time.perf_counter()
            out = f()
            times.append(time.perf_counter() - t)
    return min(times), out


def time_cv(z: np.ndarray, horizon: int, repeat: int) -> dict:
    """filterpy against the engine, constant velocity, all windows (see the module docstring).

    Parameters
    ----------
    z : ndarray, shape (N, T, 6)
        Observed target windows.
    horizon : int
    repeat : int
        Best of this many runs.
    """
    from scipy.linalg import block_diag

    from dvbase.kalman import ConstantVelocity, filter_forecast
    from dvbase.kalman.filterpy_loops import kf_loop

    N, T, r = z.shape
    axis = ConstantVelocity(q=2000.0, r=0.05, v0_std=20.0, dt=0.1)  # mm, s: surgical-tool scale
    ss = axis.state_space().tile(r)
    P0 = block_diag(*[axis.prior_cov()] * r)
    x0 = np.zeros((N, ss.n))
    x0[:, ::axis.n] = z[:, 0]

    fp_s, (fp_mean, fp_cov, _) = _best(lambda: kf_loop(ss, z, x0, P0, horizon, loglik=False), repeat)
    b_s, fc = _best(lambda: filter_forecast(ss, z, x0, P0, horizon), max(repeat, 5))

    ss1, P01 = axis.state_space(), axis.prior_cov()
    z1 = np.ascontiguousarray(z.transpose(0, 2, 1)).reshape(N * r, T, 1)
    x01 = np.zeros((N * r, axis.n))
    x01[:, 0] = z1[:, 0, 0]

    def per_axis():
        f = filter_forecast(ss1, z1, x01, P01, horizon)
        mean = f.mean[:, :, 0].reshape(N, r, horizon).transpose(0, 2, 1)
        cov = np.zeros((N, horizon, r, r))
        cov[:, :, np.arange(r), np.arange(r)] = f.cov[:, :, 0, 0].reshape(N, r, horizon).transpose(0, 2, 1)
        return mean, cov

    a_s, (a_mean, a_cov) = _best(per_axis, max(repeat, 5))
    diff = max(np.abs(fc.mean - fp_mean).max(), np.abs(fc.cov - fp_cov).max())
    diff_axis = max(np.abs(a_mean - fp_mean).max(), np.abs(a_cov - fp_cov).max())
    return {"filterpy_s": fp_s, "batched_s": b_s, "speedup": fp_s / b_s, "max_abs_diff": float(diff),
            "batched_per_axis_s": a_s, "speedup_per_axis": fp_s / a_s,
            "max_abs_diff_per_axis": float(diff_axis)}


def time_imm(z: np.ndarray, horizon: int, repeat: int) -> dict:
    """filterpy's IMMEstimator against the batched IMM, hold/CV/CA per axis.

    Parameters
    ----------
    z : ndarray, shape (N, T, 6)
        Observed target windows.
    horizon : int
    repeat : int
        Best of this many runs.
    """
    from dvbase.kalman import ConstantAcceleration, ConstantVelocity, Hold, IMMModel, imm_filter, imm_forecast
    from dvbase.kalman.filterpy_loops import imm_loop

    N, T, r = z.shape
    # standardized series and parameters, as kf-imm runs them (unit: each axis's RMS step)
    dt, rr = 0.1, 0.01
    imm = IMMModel((Hold(q_pos=1 / dt, r=rr, dt=dt), ConstantVelocity(q=0.1 / dt ** 3, r=rr, dt=dt),
                    ConstantAcceleration(q=0.01 / dt ** 5, r=rr, dt=dt)), p_stay=0.9, v0_std=1 / dt,
                   a0_std=10 / dt ** 2)
    sss, M, mu0 = imm.state_spaces(), imm.transition(), imm.mode_probs0()
    K, n = len(sss), imm.n
    scale = np.sqrt(np.mean(np.diff(z, axis=1) ** 2, axis=(0, 1)))
    zs = np.ascontiguousarray((z / scale).transpose(0, 2, 1)).reshape(N * r, T, 1)
    x0 = np.zeros((N * r, K, n))
    x0[:, :, 0] = zs[:, 0, 0][:, None]
    P0 = np.broadcast_to(imm.prior_cov(), (K, n, n)).copy()

    def batched():
        st = imm_filter(sss, M, zs, x0, P0, mu0)
        mean, cov, _ = imm_forecast(sss, M, st, horizon)
        return mean, cov, st.mu

    fp_s, (fm, fcov, fmu) = _best(lambda: imm_loop(sss, M, mu0, zs, x0, P0, horizon), repeat)
    b_s, (bm, bcov, bmu) = _best(batched, max(repeat, 5))
    diff = max(np.abs(bm - fm).max(), np.abs(bcov - fcov).max(), np.abs(bmu - fmu).max())
    rel = max(np.abs(bm - fm).max() / np.abs(fm).max(), np.abs(bcov - fcov).max() / np.abs(fcov).max())
    return {"imm_n_windows": N, "imm_n_series": N * r, "imm_filterpy_s": fp_s, "imm_batched_s": b_s,
            "imm_speedup": fp_s / b_s, "imm_max_abs_diff": float(diff), "imm_max_rel_diff": float(rel),
            "imm_max_cov": float(np.abs(fcov).max())}


def build_parser() -> argparse.ArgumentParser:
    """The ``dvbench perf kalman`` argument parser."""
    p = argparse.ArgumentParser(prog="dvbench perf kalman",
                                description="Time the batched Kalman engine against filterpy's per-window loop.")
    p.add_argument("--n-windows", type=int, default=1000)
    p.add_argument("--t-obs", type=int, default=20)
    p.add_argument("--horizon", type=int, default=20)
    p.add_argument("--imm-windows", type=int, default=100,
                   help="windows for the IMM comparison (x 6 axes; 0 skips it)")
    p.add_argument("--repeat", type=int, default=3, help="runs per timing (the best counts)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="end with one JSON line")
    return p


def main(argv=None) -> int:
    """``dvbench perf kalman [options]``: print the timings; returns the exit code."""
    args = build_parser().parse_args(argv)
    for name in ("n_windows", "t_obs", "horizon", "repeat"):
        if getattr(args, name) < 1:
            print(f"dvbench perf kalman: error: --{name.replace('_', '-')} must be >= 1")
            return 2
    if args.imm_windows < 0:
        print("dvbench perf kalman: error: --imm-windows must be >= 0")
        return 2
    z = jigsaws_like_windows(max(args.n_windows, args.imm_windows), args.t_obs, args.seed)
    out = {"n_windows": args.n_windows, "t_obs": args.t_obs, "horizon": args.horizon}
    out.update(time_cv(z[:args.n_windows], args.horizon, args.repeat))
    print(f"CV, {args.n_windows} windows x {args.t_obs} steps, horizon {args.horizon}, 6 axes "
          f"(12 states, 6 observations):")
    print(f"  filterpy loop      {out['filterpy_s']:9.4f} s")
    print(f"  batched            {out['batched_s']:9.4f} s   speedup {out['speedup']:7.1f}x   "
          f"max |diff| {out['max_abs_diff']:.2e}")
    print(f"  batched, per axis  {out['batched_per_axis_s']:9.4f} s   speedup {out['speedup_per_axis']:7.1f}x   "
          f"max |diff| {out['max_abs_diff_per_axis']:.2e}")
    if args.imm_windows:
        out.update(time_imm(z[:args.imm_windows], args.horizon, args.repeat))
        print(f"IMM (hold, CV, CA) per axis, {args.imm_windows} windows x 6 axes:")
        print(f"  filterpy loop      {out['imm_filterpy_s']:9.4f} s")
        print(f"  batched            {out['imm_batched_s']:9.4f} s   speedup {out['imm_speedup']:7.1f}x   "
              f"max |diff| {out['imm_max_abs_diff']:.2e} (relative {out['imm_max_rel_diff']:.1e}: "
              f"covariances reach {out['imm_max_cov']:.3g})")
    print("(best of --repeat runs in one process; on a shared machine compare the ratios)")
    if args.json:
        print(json.dumps({k: (float(f"{v:.6g}") if isinstance(v, float) else v) for k, v in out.items()}))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
