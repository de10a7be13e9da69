"""``dvbench perf online``: latency per tick of streaming daVinciNet and ``rnn-filter``, CPU, batch 1.

For each method it fits the predictor briefly on a small synthetic set with the
method's ``paper`` architecture (latency depends on the layer sizes, not on how
long the model trained), then streams a held-out synthetic trial through
:class:`davincinet.online.OnlinePredictor` (the whole-history recogniser
``rnn-filter``: :class:`davincinet.recognizer.RecognizerStream`, one GRU step per
row; ``tcn-filter``: :class:`davincinet.tcn_filter.TCNFilterStream`, one column of every
causal convolution per row) and times every tick that makes a forecast (``time.perf_counter``; frames are
rendered before the clock starts, so decoding is not counted). It prints the median and the 99th percentile per
method and dtype, next to the issue's targets (p99 < 10 ms for davincinet-kin,
< 50 ms for the full model with the small backbone; 100 ms is the real-time budget
at 10 Hz; p99 < 5 ms for tcn-filter).

::

    dvbench perf online [--methods davincinet-kin davincinet rnn-filter] [--ticks 300]
                        [--dtype float32 float64] [--backbone small-cnn] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

TARGETS_MS = {"davincinet-kin": 10.0, "davincinet": 50.0, "tcn-filter": 5.0}


def _fit_small(method: str, seed: int, backbone: str = "small-cnn"):
    from sklearn.base import clone

    from davincinet.training import limit_threads
    from dvbase.data.synthetic import make_synthetic

    from .. import registry

    limit_threads()
    data = make_synthetic(n_users=3, trials_per_user=1, seed=seed, cycles=(4, 4), image_size=128)
    spec = registry.get(method)
    params = spec.params("paper")
    params.update(epochs=1, train_stride=10, valid_stride=10, progress=False, estimator_crossfit=0,
                  random_state=seed)
    if "backbone" in params:  # the paper preset's EfficientNet-Lite0 unless told otherwise
        params["backbone"] = backbone
    if params.get("estimator") is not None:
        params["estimator"] = clone(params["estimator"]).set_params(epochs=1)
    users = data.users()
    pred = spec.make("paper", **params).fit(data.select(users=users[:2]), None)
    return pred, data.select(users=users[2])[0]


WARMUP_TICKS = 5
"""Forecasting ticks left out of the statistics: the first forecasts warm the allocator up."""


def stream(online, trial, n: int) -> tuple[list, list]:
    """Feed a trial's first ``n`` rows to an online predictor, timing each tick that forecasts.

    Frames are rendered before the clock starts, so decoding is not counted.

    Parameters
    ----------
    online : davincinet.online.OnlinePredictor
        Fresh (or :meth:`~davincinet.online.OnlinePredictor.reset`).
    trial : Trial
    n : int
        Rows to feed, at most ``len(trial)``.

    Returns
    -------
    times_s : list of float
        Seconds of each forecasting tick, in order.
    forecasts : list of OnlineForecast
        What those ticks returned (rows ``t_obs - 1 .. n - 1``).
    """
    frames = None
    if online.needs_frames:  # render before timing
        frames = [f for _, f in trial.video.read_many(trial.frame_index[:n])]
    times, forecasts = [], []
    for t in range(n):
        frame = None if frames is None else frames[t]
        ev = None if trial.events is None else trial.events[t]
        t0 = time.perf_counter()
        fc = online.step(trial.kinematics[t], trial.targets[t], frame, ev)
        dt = time.perf_counter() - t0
        if fc.trajectory is not None or fc.states is not None:
            times.append(dt)
            forecasts.append(fc)
    return times, forecasts


def latency_row(method: str, dtype: str, backbone: str | None, times_s) -> dict:
    """The reported row of one method and dtype: tick latencies after :data:`WARMUP_TICKS`, in ms.

    Parameters
    ----------
    method : str
    dtype : str
    backbone : str or None
        Frame backbone of a vision method, None for a method without video.
    times_s : sequence of float
        Seconds of each forecasting tick (:func:`stream`).

    Returns
    -------
    dict
        ``method, dtype, backbone, ticks, median_ms, p99_ms, max_ms, target_ms``: the
        target (:data:`TARGETS_MS`) applies to a method without video or with the
        small backbone only.
    """
    times = np.asarray(times_s[WARMUP_TICKS:]) * 1e3
    return {"method": method, "dtype": dtype, "backbone": backbone, "ticks": int(len(times)),
            "median_ms": float(np.median(times)), "p99_ms": float(np.percentile(times, 99)),
            "max_ms": float(times.max()),
            "target_ms": TARGETS_MS.get(method) if backbone in (None, "small-cnn") else None}


def measure(method: str, ticks: int = 300, dtype: str = "float64", seed: int = 0,
            backbone: str = "small-cnn") -> dict:
    """Latency per forecasting tick of one method, in ms.

    Parameters
    ----------
    method : str
        A registered daVinciNet method.
    ticks : int, default 300
    dtype : {"float64", "float32"}
    seed : int, default 0
    backbone : str, default "small-cnn"
        Frame backbone of the vision methods (the issue's target is for the small one).

    Returns
    -------
    dict
        ``method, dtype, backbone, ticks, median_ms, p99_ms, max_ms, target_ms``
        (``backbone`` is None for a method without video), see :func:`latency_row`.
    """
    from davincinet.online import OnlinePredictor
    from davincinet.recognizer import RNNFilter

    from .. import registry

    if issubclass(registry.get(method).factory, RNNFilter):  # rnn-filter, tcn-filter
        return _measure_recognizer(method, ticks, dtype, seed)
    pred, trial = _fit_small(method, seed, backbone)
    online = OnlinePredictor(pred, dtype=dtype)
    n = min(int(ticks) + online.T + WARMUP_TICKS, len(trial))
    times, _ = stream(online, trial, n)
    used = backbone if online.needs_frames else None  # _fit_small gave every vision method this one
    return latency_row(method, dtype, used, times)


def _measure_recognizer(method: str, ticks: int, dtype: str, seed: int) -> dict:
    """:func:`measure` of a whole-history recogniser: one stream step per row.

    ``rnn-filter``: :class:`~davincinet.recognizer.RecognizerStream` (one GRU step);
    ``tcn-filter``: :class:`~davincinet.tcn_filter.TCNFilterStream` (one column of every
    convolution).
    """
    from davincinet.recognizer import RecognizerStream
    from davincinet.tcn_filter import TCNFilter, TCNFilterStream
    from davincinet.training import limit_threads
    from dvbase.data.synthetic import make_synthetic

    from .. import registry

    limit_threads()
    data = make_synthetic(n_users=3, trials_per_user=1, seed=seed, cycles=(4, 4), video=False)
    users = data.users()
    pred = registry.get(method).make("paper", epochs=1, random_state=seed).fit(data.select(users=users[:2]))
    trial = data.select(users=users[2])[0]
    stream_ = (TCNFilterStream if isinstance(pred, TCNFilter) else RecognizerStream)(pred, dtype)
    times = []
    for t in range(min(int(ticks) + WARMUP_TICKS, len(trial))):
        t0 = time.perf_counter()
        stream_.step(trial.kinematics[t], trial.targets[t])
        times.append(time.perf_counter() - t0)
    return latency_row(method, dtype, None, times)


def main(argv=None) -> int:
    """``dvbench perf online [options]``: print latency per tick; returns the exit code."""
    ap = argparse.ArgumentParser(prog="dvbench perf online", description=__doc__.split("\n\n")[0])
    ap.add_argument("--methods", nargs="*", default=["davincinet-kin", "davincinet"])
    ap.add_argument("--ticks", type=int, default=300, help="forecasting ticks timed per method")
    ap.add_argument("--dtype", nargs="*", default=["float32", "float64"], choices=["float32", "float64"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backbone", default="small-cnn",
                    help="frame backbone of the vision methods (default small-cnn; efficientnet-lite0 needs "
                         "the vision extra)")
    ap.add_argument("--json", help="also write the rows to this file")
    args = ap.parse_args(argv)
    import torch

    rows = []
    for m in args.methods:
        for dt in args.dtype:
            rows.append(measure(m, args.ticks, dt, args.seed, args.backbone))
    print(f"online latency per tick, CPU, batch 1, torch {torch.__version__}, "
          f"{torch.get_num_threads()} thread(s), {platform.processor() or platform.machine()}")
    print("(the machine is shared with other jobs: figures vary from run to run)")
    print(f"{'method':<16} {'dtype':<8} {'backbone':<18} {'ticks':>5} {'median ms':>10} {'p99 ms':>8} "
          f"{'max ms':>8} {'target p99':>10}")
    for r in rows:
        tgt = "-" if r["target_ms"] is None else f"< {r['target_ms']:g}"
        ok = "" if r["target_ms"] is None else ("  met" if r["p99_ms"] < r["target_ms"] else "  MISSED")
        print(f"{r['method']:<16} {r['dtype']:<8} {r['backbone'] or '-':<18} {r['ticks']:>5} "
              f"{r['median_ms']:>10.2f} {r['p99_ms']:>8.2f} {r['max_ms']:>8.2f} {tgt:>10}{ok}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0
