"""Write this folder's metrics.csv and manifest.json from two JIGSAWS results folders.

The fixture of tests/test_paper.py: the 1 s rows (horizon step 10) that
docs/reproduce.md's comparison with the daVinciNet paper is made from, as a small
results folder that ``dvbench report`` reads like any run's. Trajectory rows (and the
state heads of the learned methods) come from a paper-preset run of the learned
methods (``--learned``); the classical state methods' rows from a run of the
classical methods (``--classical``; their hyperparameters are the same in the quick
and paper presets). Both runs must be of the same copy (the same dataset
fingerprint). Run it from the repository root, then redraw the page's table with
``python tests/test_paper.py``::

    python tests/data/paper_comparison/make_fixture.py --learned RUN --classical RUN
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))

from benchmarks.results import atomic_write_text, metrics_csv_text, read_metrics, sort_key  # noqa: E402

STEP = 10
TRAJECTORY_METRICS = ("rmse", "mae", "mape")
LEARNED = ("hold", "kf-singer", "kf-imm", "davincinet-kin", "davincinet-kin-literal", "davincinet-scene",
           "davincinet", "davincinet-state-q", "davincinet-state-est", "gru", "gru-kf")
CLASSICAL = ("prior", "markov", "semi-markov", "hmm", "hsmm", "persist-oracle", "markov-oracle",
             "semi-markov-oracle")


def keep(row: dict) -> bool:
    """A 1 s trajectory error or a 1 s state accuracy."""
    if row["horizon_step"] != STEP:
        return False
    return (row["task"] == "trajectory" and row["metric"] in TRAJECTORY_METRICS) or \
        (row["task"] == "state" and row["metric"] == "accuracy")


def load(folder: Path, methods: tuple) -> tuple[list[dict], dict]:
    manifest = json.loads((folder / "manifest.json").read_text())
    if manifest.get("status") != "complete":
        raise SystemExit(f"{folder}/manifest.json: status {manifest.get('status')!r}, not 'complete'")
    rows = [r for r in read_metrics(folder / "metrics.csv") if r["method"] in methods and keep(r)]
    return rows, manifest


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--learned", type=Path, required=True)
    p.add_argument("--classical", type=Path, required=True)
    args = p.parse_args(argv)
    learned, lman = load(args.learned, LEARNED)
    classical, cman = load(args.classical, CLASSICAL)
    if lman["dataset"]["fingerprint"] != cman["dataset"]["fingerprint"]:
        raise SystemExit("the two runs are of different copies (dataset fingerprints differ)")
    rows = sorted(learned + classical, key=sort_key)
    have = {r["method"] for r in rows}
    info = {**{m: i for m, i in cman["method_info"].items() if m in have},
            **{m: i for m, i in lman["method_info"].items() if m in have}}
    order = [m for m in lman["methods"] + cman["methods"] if m in have]
    from benchmarks import registry  # the registry's order, as a run of every method lists them

    names = registry.names()
    order = sorted(dict.fromkeys(order), key=lambda m: names.index(m) if m in names else len(names))
    manifest = {
        "status": "complete",
        "note": "fixture of tests/test_paper.py: the 1 s rows of two runs, see make_fixture.py",
        "sources": {str(k): {"folder": str(f), "git_commit": m.get("git_commit"), "preset": m["config"]["preset"],
                             "methods": sorted({r["method"] for r in rs})}
                    for k, f, m, rs in (("learned", args.learned, lman, learned),
                                        ("classical", args.classical, cman, classical))},
        "config": {**{k: lman["config"][k] for k in ("preset", "t_obs", "rate_hz", "validation", "seed", "seeds")},
                   "dataset": "jigsaws:JIGSAWS/Suturing", "horizons": [STEP]},
        "methods": order,
        "method_info": {m: {k: v for k, v in info[m].items() if k in ("description", "tasks", "oracle", "seeds")}
                        for m in order},
        "folds": lman["folds"],
        "dataset": {**{k: lman["dataset"][k] for k in ("name", "fingerprint", "n_trials", "users", "frames",
                                                         "rate_hz", "target_names", "state_names")},
                    "spec": "jigsaws:JIGSAWS/Suturing"},
        "seed": lman["seed"],
        "seeds": lman.get("seeds"),
    }
    atomic_write_text(HERE / "metrics.csv", metrics_csv_text(rows, seeded=True))
    atomic_write_text(HERE / "manifest.json", json.dumps(manifest, indent=1) + "\n")
    print(f"wrote {len(rows)} rows of {len(order)} methods to {HERE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
