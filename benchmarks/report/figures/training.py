"""``fig_training_curves``: validation score against epoch of every learned job (matplotlib)."""

from __future__ import annotations

from matplotlib.figure import Figure

from . import plotting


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
        colours = dict(zip(folds, plotting.colours(len(folds))))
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
