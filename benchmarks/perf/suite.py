"""``dvbench perf suite``: wall time and peak memory of whole suite runs.

Each measured run goes in a fresh subprocess (so its peak resident memory is its
own) into a fresh results folder and model cache (so every fit is timed), without
the report. By default it measures the classical methods (every registered method
whose predictor lives in ``dvbase``) on the dataset as it is and, for a JIGSAWS copy,
on a 39-trial, 8-user emulation of the full Suturing release: the trials plus ten of
them copied under the users H and I (timing only: a copy in training leaks its
original's user, so the scores of the emulation mean nothing).

::

    dvbench perf suite --dataset jigsaws:PATH [--methods M ...] [--preset quick|paper]
                       [--horizons 1-20] [--jobs N] [--folds B ...] [--no-emulation] [--json]

The last line with ``--json`` is one JSON object: ``{"runs": [{label, n_trials,
n_users, n_windows, methods, wall_s, cpu_s, jobs_s, peak_rss_mb}, ...]}``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

EMULATED_USERS = ("H", "I")


def classical_methods() -> list[str]:
    """Registered methods whose predictor is defined in ``dvbase`` (no torch)."""
    from .. import registry

    return [s.name for s in registry.all_specs() if getattr(s.factory, "__module__", "").startswith("dvbase")]


def emulate_full_suturing(trials, n_copies: int = 10):
    """The trials plus ``n_copies`` of them re-labelled as users H and I.

    39 trials of 8 users from the 29 trials of 6 users of the shared copy, for timing.

    Parameters
    ----------
    trials : TrialSet
    n_copies : int, default 10
    """
    from dvbase.data import TrialSet

    copies = []
    donors = [t for t in trials][:n_copies]
    for i, t in enumerate(donors):
        user = EMULATED_USERS[i * len(EMULATED_USERS) // max(1, len(donors))]
        copies.append(t.replace(trial_id=f"{t.trial_id.split('_')[0]}_{user}{i + 1:03d}", user=user))
    return TrialSet(list(trials) + copies, name=f"{trials.name}-emulated-{len(trials) + len(copies)}",
                    state_names=trials.state_names)


def _child(spec: dict) -> dict:
    """One measured run (in the subprocess)."""
    import warnings

    from dvbase.data import make_windows

    from ..config import resolve_config
    from ..run.suite import execute, plan_run

    warnings.simplefilter("ignore")
    config = resolve_config({"dataset": spec["dataset"], "methods": spec["methods"], "preset": spec["preset"],
                             "horizons": spec["horizons"], "jobs": spec["jobs"], "out": spec["out"],
                             "folds": spec.get("folds"), "report": False})
    t0 = time.perf_counter()
    plan = plan_run(config, progress=False)
    if spec["emulate"]:
        plan = plan_run(config, trials=emulate_full_suturing(plan.trials), progress=False)
    man = execute(plan).manifest
    wall = time.perf_counter() - t0
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    rss = max(me.ru_maxrss, kids.ru_maxrss) / 1024
    cpu = me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime
    n_windows = len(make_windows(plan.trials, t_obs=config.t_obs, horizon=max(config.horizons)))
    return {"label": spec["label"], "dataset": plan.trials.name, "n_trials": len(plan.trials),
            "n_users": len(plan.trials.users()), "n_windows": n_windows, "methods": plan.methods,
            "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
            "jobs_s": round(sum(v or 0 for v in man["timings_s"]["jobs"].values()), 2),
            "failed": sorted(man["failed"]), "peak_rss_mb": round(rss, 1)}


def _measure(spec: dict) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.perf.suite", "--child", json.dumps(spec)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"measured run {spec['label']} failed:\n{r.stderr[-4000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    """``dvbench perf suite [options]``: print wall, CPU and memory; returns the exit code."""
    p = argparse.ArgumentParser(prog="dvbench perf suite", description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", default="synthetic", help="synthetic, jigsaws:PATH or table:SPEC")
    p.add_argument("--methods", nargs="*", help="default: the classical methods (predictors in dvbase)")
    p.add_argument("--preset", default="quick")
    p.add_argument("--horizons", default="1-20")
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--folds", nargs="*", help="only the folds that hold out these users (default: all)")
    p.add_argument("--no-emulation", action="store_true", help="skip the 39-trial emulation of a JIGSAWS copy")
    p.add_argument("--json", action="store_true", help="last line: one JSON object")
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(_child(json.loads(args.child))))
        return 0
    methods = args.methods or classical_methods()
    runs = [("as is", False)]
    if args.dataset.startswith("jigsaws:") and not args.no_emulation:
        runs.append(("39-trial emulation", True))
    results = []
    with tempfile.TemporaryDirectory(prefix="dvbench-perf-") as tmp:
        for label, emulate in runs:
            spec = {"label": label, "dataset": args.dataset, "methods": methods, "preset": args.preset,
                    "horizons": args.horizons, "jobs": args.jobs, "emulate": emulate,
                    "folds": args.folds or None,
                    "out": str(Path(tmp) / f"run-{len(results)}")}
            results.append(_measure(spec))
    print(f"dvbench perf suite: preset {args.preset}, horizons {args.horizons}, jobs {args.jobs}, "
          f"folds {','.join(args.folds) if args.folds else 'all'}, "
          f"{os.cpu_count()} CPUs (a shared machine: timings vary with its load)")
    print(f"methods: {' '.join(methods)}")
    print(f"{'run':<20} {'trials':>6} {'users':>5} {'windows':>8} {'wall s':>8} {'CPU s':>8} {'jobs s':>8} "
          f"{'peak MB':>8}")
    for r in results:
        print(f"{r['label']:<20} {r['n_trials']:>6} {r['n_users']:>5} {r['n_windows']:>8} {r['wall_s']:>8.1f} "
              f"{r['cpu_s']:>8.1f} {r['jobs_s']:>8.1f} {r['peak_rss_mb']:>8.0f}"
              + (f"  failed: {r['failed']}" if r["failed"] else ""))
    print("wall s: the whole run (loading, planning, jobs, metrics.csv); CPU s: user + system time of the "
          "run's process and its workers; jobs s: the sum of the jobs' own times")
    if args.json:
        print(json.dumps({"runs": results}))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
