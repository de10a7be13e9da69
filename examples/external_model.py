"""A model outside the registry on dvbench's windows: export, train, forecast, submit, score.

::

    python examples/external_model.py --dataset synthetic --out /tmp/ext \\
        [--against RUN_DIR] [--methods hold kf-singer hsmm] [--config FILE.toml] \\
        [--t-obs 20] [--horizons 1-20] [--epochs 8] [--seed 0]

1. ``dvbench windows export --inputs`` writes every LOUO fold's evaluation windows
   (OUT/windows.csv), the rows a causal predictor may read (OUT/windows.inputs.csv) and
   the sidecar (OUT/windows.json: protocol, fingerprint, column meanings).
2. For each fold a tiny torch model (an MLP: the observed path and the last kinematics
   in, the displacement from the last position and the state logits of every step out)
   is trained on the fold's ``train_users`` only, and its epoch is chosen on the fold's
   ``valid_user``, both named in the sidecar: never on the held-out user. Training data
   comes from the dataset itself, futures and labels included: those users are the
   model's to learn from.
3. The held-out user's windows are forecast from the inputs file alone: window
   ``(trial, t)`` reads rows ``t - T_obs + 1 .. t`` of its trial, nothing later and no
   label.
4. The forecasts are written as a submission with the standard library only, as a
   model in any framework would write it: OUT/submission.csv (``fold, trial_id, t,
   step, mean_<target>, var_<target>, p_<state>``) and OUT/submission.json (method,
   dataset fingerprint, protocol).
5. ``dvbench score`` checks it and scores it beside the ``--against`` run's methods,
   into OUT/score/ (summary.md, leakage.md, tables/, figures/).

See docs/external.md for the formats and the rules.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from benchmarks.cli import main as dvbench
from dvbase.data import make_windows

TARGET_SCALE_MM = 10.0  # displacements are learnt in cm: unit-ish scale


class TinyNet(nn.Module):
    """Observed path and last kinematics in; per-step displacement and state logits out.

    Parameters
    ----------
    n_in : int
        Input features.
    horizon, r, K : int
        Steps, targets and states out.
    hidden : int
        Width of the hidden layer.
    """

    def __init__(self, n_in: int, horizon: int, r: int, K: int, hidden: int = 64):
        super().__init__()
        self.horizon, self.r, self.K = horizon, r, K
        self.body = nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.move = nn.Linear(hidden, horizon * r)
        self.state = nn.Linear(hidden, horizon * K)
        nn.init.zeros_(self.move.weight)  # the untrained model is `hold`
        nn.init.zeros_(self.move.bias)

    def forward(self, x):
        """Displacements (B, H, r) in cm and state logits (B, H, K)."""
        z = self.body(x)
        return (self.move(z).view(-1, self.horizon, self.r), self.state(z).view(-1, self.horizon, self.K))


def features(kin: np.ndarray, tg: np.ndarray, scale: tuple) -> np.ndarray:
    """Inputs of the net from observed rows only: the path relative to its last point, the last kinematics.

    Parameters
    ----------
    kin : ndarray, shape (N, T_obs, l)
    tg : ndarray, shape (N, T_obs, r)
    scale : (ndarray, ndarray)
        Mean and std of the kinematics over the training users, shape (l,) each.
    """
    rel = (tg - tg[:, -1:]) / TARGET_SCALE_MM
    last = (kin[:, -1] - scale[0]) / scale[1]
    return np.concatenate([rel.reshape(len(tg), -1), last], axis=1).astype(np.float32)


def _batches(n: int, size: int, rng):
    order = rng.permutation(n)
    for s in range(0, n, size):
        yield order[s:s + size]


def fit_fold(train, valid, t_obs: int, horizon: int, K: int, *, epochs: int, seed: int, hidden: int):
    """Train on the training users, keep the epoch with the lowest validation loss.

    Parameters
    ----------
    train, valid : TrialSet
        The fold's training users and its validation user.
    t_obs, horizon, K : int
    epochs, seed, hidden : int

    Returns
    -------
    net, scale, var
        The net, the kinematics' (mean, std), and the validation residual variance
        per step and target, shape (H, r), mm^2.
    """
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    w, v = make_windows(train, t_obs, horizon), make_windows(valid, t_obs, horizon)
    kin = np.concatenate([t.kinematics for t in train])
    scale = (kin.mean(axis=0), kin.std(axis=0) + 1e-6)

    def data(win):
        x = torch.from_numpy(features(np.asarray(win.kinematics), np.asarray(win.targets), scale))
        dy = (np.asarray(win.future_targets) - np.asarray(win.targets)[:, -1:]) / TARGET_SCALE_MM
        return (x, torch.from_numpy(np.nan_to_num(dy).astype(np.float32)),
                torch.from_numpy(np.array(win.future_states, dtype=np.int64)))  # a copy: the windows are read-only

    (x, dy, s), (xv, dyv, sv) = data(w), data(v)
    net = TinyNet(x.shape[1], horizon, dy.shape[2], K, hidden)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    ce = nn.CrossEntropyLoss(ignore_index=-1)

    def loss(xb, dyb, sb):
        move, logits = net(xb)
        return nn.functional.l1_loss(move, dyb) + 0.1 * ce(logits.reshape(-1, K), sb.reshape(-1))

    best, best_state = float("inf"), None
    for _ in range(epochs):
        net.train()
        for idx in _batches(len(x), 256, rng):
            opt.zero_grad()
            loss(x[idx], dy[idx], s[idx]).backward()
            opt.step()
        net.eval()
        with torch.no_grad():
            lv = float(loss(xv, dyv, sv))
        if lv < best:  # the epoch is chosen on the validation user, never on the held-out one
            best, best_state = lv, {k: t.clone() for k, t in net.state_dict().items()}
    net.load_state_dict(best_state)
    with torch.no_grad():
        res = (net(xv)[0] - dyv).numpy() * TARGET_SCALE_MM
    return net, scale, np.maximum(res.var(axis=0), 1e-4)


def read_inputs(path: Path, side: dict) -> dict:
    """The inputs file as ``trial_id -> (kinematics (n, l), targets (n, r))``, rows in order.

    Parameters
    ----------
    path : Path
        The export's ``.inputs.csv``.
    side : dict
        The export's sidecar.
    """
    kin_names, tg_names = side["dataset"]["kinematic_names"], side["dataset"]["target_names"]
    rows: dict = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            rows.setdefault(r["trial_id"], []).append(
                (int(r["row"]), [float(r[n]) for n in kin_names], [float(r[n]) for n in tg_names]))
    out = {}
    for trial, items in rows.items():
        items.sort()
        assert [i[0] for i in items] == list(range(len(items))), f"rows of {trial} are not 0 .. n-1"
        out[trial] = (np.array([i[1] for i in items]), np.array([i[2] for i in items]))
    return out


def read_windows(path: Path) -> dict:
    """The windows file as ``fold -> [(trial_id, t), ...]`` in the file's order."""
    out: dict = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            out.setdefault(r["fold"], []).append((r["trial_id"], int(r["t"])))
    return out


def observed(inputs: dict, windows: list, t_obs: int) -> tuple[np.ndarray, np.ndarray]:
    """The observed rows of each window: ``t - t_obs + 1 .. t`` of its trial, nothing later.

    Parameters
    ----------
    inputs : dict
        :func:`read_inputs`.
    windows : list of (str, int)
        ``(trial_id, t)`` of each window.
    t_obs : int

    Returns
    -------
    kin : ndarray, shape (N, t_obs, l)
    tg : ndarray, shape (N, t_obs, r)
    """
    kin = np.stack([inputs[trial][0][t - t_obs + 1:t + 1] for trial, t in windows])
    tg = np.stack([inputs[trial][1][t - t_obs + 1:t + 1] for trial, t in windows])
    return kin, tg


def write_submission_csv(path: Path, rows) -> None:
    """The submission table, with the standard library (what any language would do).

    Parameters
    ----------
    path : Path
    rows : iterable of list
        The header first, then one row per (window, step).
    """
    with open(path, "w", newline="") as f:
        csv.writer(f, lineterminator="\n").writerows(rows)


def submission_rows(side: dict, per_fold: dict):
    """Header and rows: ``fold, trial_id, t, step, mean_<target>, var_<target>, p_<state>``.

    Parameters
    ----------
    side : dict
        The export's sidecar.
    per_fold : dict
        ``fold -> (windows, mean (N, H, r), var (H, r), probs (N, H, K))``.
    """
    targets, states = side["dataset"]["target_names"], side["dataset"]["state_names"]
    yield (["fold", "trial_id", "t", "step"] + [f"mean_{n}" for n in targets] + [f"var_{n}" for n in targets]
           + [f"p_{s}" for s in states])
    for fold, (windows, mean, var, probs) in per_fold.items():
        for i, (trial, t) in enumerate(windows):
            for h in range(mean.shape[1]):
                yield ([fold, trial, t, h + 1] + [f"{v:.4f}" for v in mean[i, h]] + [f"{v:.5g}" for v in var[h]]
                       + [f"{p:.6g}" for p in probs[i, h]])


def parse_args(argv=None):
    """The example's options (``--help`` lists them)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--dataset", default="synthetic", help="synthetic, jigsaws:PATH or table:SPEC")
    p.add_argument("--out", required=True, help="folder for the export, the submission and the scores")
    p.add_argument("--against", help="a finished `dvbench run` folder to score beside")
    p.add_argument("--methods", nargs="*", help="only these methods of --against")
    p.add_argument("--config", help="a `dvbench run` TOML file (e.g. a small [synthetic] set)")
    p.add_argument("--t-obs", default="20")
    p.add_argument("--horizons", default="1-20")
    p.add_argument("--rate-hz", default="10")
    p.add_argument("--epochs", type=int, default=8)
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--name", default="tiny-mlp", help="the submission's name in the tables")
    return p.parse_args(argv)


def main(argv=None) -> int:
    """Export, train per fold, forecast from the export, submit, score; returns dvbench score's exit code."""
    args = parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()

    # 1. the windows of every fold, and what a causal predictor may read
    export = ["windows", "export", "--dataset", args.dataset, "--t-obs", args.t_obs, "--horizons", args.horizons,
              "--rate-hz", args.rate_hz, "--inputs", "--out", str(out / "windows.csv")]
    if dvbench(export + (["--config", args.config] if args.config else [])) != 0:
        return 2
    side = json.loads((out / "windows.json").read_text())
    proto, ds = side["protocol"], side["dataset"]
    t_obs, horizon, K = proto["t_obs"], proto["horizon"], len(ds["state_names"])
    inputs, windows = read_inputs(out / "windows.inputs.csv", side), read_windows(out / "windows.csv")

    # 2. training data: the dataset itself, the fold's training and validation users only
    from benchmarks.external.windows import load_trials

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        trials = load_trials(ds["spec"], proto["rate_hz"], ds.get("synthetic"))
    assert trials.fingerprint() == ds["fingerprint"], "the dataset changed since the export"

    per_fold = {}
    for f in proto["folds"]:
        train, valid = trials.select(users=f["train_users"]), trials.select(users=f["valid_user"])
        net, scale, var = fit_fold(train, valid, t_obs, horizon, K, epochs=args.epochs, seed=args.seed,
                                   hidden=args.hidden)
        # 3. forecast the held-out user's windows from the export's rows <= t alone
        kin, tg = observed(inputs, windows[f["fold"]], t_obs)
        with torch.no_grad():
            move, logits = net(torch.from_numpy(features(kin, tg, scale)))
        mean = tg[:, -1:] + move.numpy().astype(np.float64) * TARGET_SCALE_MM
        probs = torch.softmax(logits, dim=-1).numpy().astype(np.float64)
        per_fold[f["fold"]] = (windows[f["fold"]], mean, var, probs)
        print(f"fold {f['fold']}: trained on {', '.join(f['train_users'])}, epoch chosen on {f['valid_user']}, "
              f"{len(mean)} windows forecast", flush=True)

    # 4. the submission and its sidecar
    sub = out / "submission.csv"
    write_submission_csv(sub, submission_rows(side, per_fold))
    meta = {"format": "dvbench-submission/1", "method": args.name, "oracle": False,
            "description": "examples/external_model.py: a 2-layer MLP, kinematics only, trained per fold",
            "dataset_fingerprint": ds["fingerprint"], "protocol": proto,
            "dataset": {k: ds[k] for k in ("spec", "name", "fingerprint", "synthetic") if k in ds}}
    (out / "submission.json").write_text(json.dumps(meta, indent=1) + "\n")
    print(f"wrote {sub} and {sub.with_suffix('.json')} ({time.time() - t0:.1f} s)", flush=True)

    # 5. score it beside the run's methods
    score = ["score", str(sub), "--out", str(out / "score")]
    if args.against:
        score += ["--against", args.against] + (["--methods", *args.methods] if args.methods else [])
    return dvbench(score)


if __name__ == "__main__":
    sys.exit(main())
