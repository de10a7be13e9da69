"""Training: seeds, threads, the joint loss, and one early-stopping loop for every net.

The joint loss of daVinciNet (per window, averaged over the batch)::

    L = sum_h mean_i (y^_hi - y_hi)^2  +  state_weight * sum_h CE(p^_h, s_h)

with trajectory values in scaled units (offsets from the last observed position
divided by the per-variable displacement scale fit on training users), so the two
terms are of comparable size and ``state_weight = 1`` is the default. With
``step_weighting="balanced"`` (the default) step h's squared error is divided by
s_h^2, the training RMS of that step's target in these units, so that every horizon
counts alike (unweighted, the 2-s steps outweigh the 0.1-s ones about 50 times and
the short-term forecasts are left imprecise). With the
probabilistic head the L2 term is replaced by the Gaussian negative log-likelihood
``sum_h mean_i (log var_hi + (y^_hi - y_hi)^2 / var_hi) / 2``. Unlabeled future
frames are left out of the cross-entropy.
"""

from __future__ import annotations

import copy
import sys
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np
import torch
import torch.nn.functional as F

from dvbase.data.trial import UNLABELED

LOGVAR_RANGE = (-12.0, 8.0)
"""Clamp of the log-variance head (scaled units), so a variance never under/overflows."""


DEFAULT_THREADS = 1
"""Intra-op threads for these small recurrent nets. Measured on the shared 2-core machine
(load ~7): one training step took 0.15 s with 1 thread and 0.5-15 s with 2, whose
OpenMP workers wait on each other when the cores are oversubscribed."""


def limit_threads(n: int = DEFAULT_THREADS) -> None:
    """Use at most ``n`` intra-op threads (the machine is shared)."""
    if torch.get_num_threads() > n:
        torch.set_num_threads(int(n))


def seed_torch(seed: int) -> None:
    """Seed torch's global generator (model initialisation, dropout)."""
    torch.manual_seed(int(seed) % (2 ** 63))


def split_seed(seed: int, *names: str) -> int:
    """A child seed of ``seed`` for a named purpose (deterministic, independent streams)."""
    ss = np.random.SeedSequence([int(seed)] + [sum(ord(c) * 31 ** i for i, c in enumerate(n)) for n in names])
    return int(ss.generate_state(1)[0])


def trajectory_loss(out: torch.Tensor, y: torch.Tensor, probabilistic: bool,
                    step_weights: torch.Tensor | None = None, norm: str = "l2") -> torch.Tensor:
    """L2 or L1 (or Gaussian NLL) summed over steps, averaged over batch and variables.

    Parameters
    ----------
    out : Tensor, shape (B, H, r) or (B, H, 2r)
    y : Tensor, shape (B, H, r)
    probabilistic : bool
        ``out`` holds means and log-variances: Gaussian NLL.
    step_weights : Tensor, shape (H',), optional
        Weight of each step's squared error, H' >= H (the first H are used; not used
        by the NLL, which scales itself by the predicted variances).
    norm : {"l2", "l1"}, default "l2"
        Squared errors (the paper), or absolute errors (what the benchmark's MAE
        measures); with ``"l1"`` each step's error is weighted by the square root of
        its ``step_weights`` entry (a weight 1 / s_h^2 becomes 1 / s_h).

    Returns
    -------
    Tensor, shape ()
    """
    r = y.shape[2]
    if probabilistic:
        mean, logvar = out[..., :r], out[..., r:].clamp(*LOGVAR_RANGE)
        per = 0.5 * (logvar + (mean - y) ** 2 * torch.exp(-logvar))
        return per.mean(dim=(0, 2)).sum()
    if norm not in ("l2", "l1"):
        raise ValueError(f"norm must be 'l2' or 'l1', got {norm!r}")
    err = out - y
    per = (err ** 2 if norm == "l2" else err.abs()).mean(dim=(0, 2))
    if step_weights is not None and norm == "l1":
        step_weights = step_weights.sqrt()
    if step_weights is not None:
        if step_weights.ndim != 1 or step_weights.shape[0] < per.shape[0]:
            raise ValueError(f"step_weights has shape {tuple(step_weights.shape)}; it needs one weight "
                             f"for each of the {per.shape[0]} horizon steps")
        per = per * step_weights[:per.shape[0]]
    return per.sum()


def state_loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Cross-entropy summed over steps, averaged over the labeled windows of each step.

    Parameters
    ----------
    logits : Tensor, shape (B, H, K)
    labels : Tensor of int, shape (B, H); -1 = unlabeled

    Returns
    -------
    Tensor, shape ()
        A step with no labeled window contributes zero.
    """
    B, H, K = logits.shape
    ce = F.cross_entropy(logits.reshape(B * H, K), labels.reshape(B * H).clamp(min=0),
                         reduction="none").reshape(B, H)
    mask = (labels != UNLABELED).to(ce.dtype)
    return ((ce * mask).sum(dim=0) / mask.sum(dim=0).clamp(min=1.0)).sum()


@dataclass
class FitHistory:
    """What a training loop did.

    Attributes
    ----------
    train_loss, valid_loss : list of float
        Per epoch (valid empty without validation data).
    best_epoch : int
        1-based epoch whose weights were kept (0: the untrained model's, where a
        predictor counts it as a candidate).
    stopped_early : bool
    valid_loss0 : float or None
        The untrained model's validation score, where a predictor measured it.
    """

    train_loss: list = field(default_factory=list)
    valid_loss: list = field(default_factory=list)
    best_epoch: int = 0
    stopped_early: bool = False
    valid_loss0: float | None = None

    def to_dict(self) -> dict:
        """The fields as plain lists and scalars (what a checkpoint stores); ``FitHistory(**d)`` inverts it."""
        return {"train_loss": list(self.train_loss), "valid_loss": list(self.valid_loss),
                "best_epoch": self.best_epoch, "stopped_early": self.stopped_early,
                "valid_loss0": self.valid_loss0}


def fit_module(module: torch.nn.Module, *, batches: Callable[[np.random.Generator], Iterable],
               loss_fn: Callable[[object], torch.Tensor], valid_fn: Callable[[], float] | None = None,
               epochs: int = 30, lr: float = 1e-3, weight_decay: float = 0.0, patience: int = 5,
               grad_clip: float | None = 1.0, seed: int = 0, progress: bool = True,
               desc: str = "training") -> FitHistory:
    """Adam with early stopping on a validation loss; keeps the best weights.

    Parameters
    ----------
    module : nn.Module
        Trained in place; on return it holds the weights of the best epoch (lowest
        validation loss, or the last epoch without validation) and is in eval mode.
    batches : callable
        ``batches(rng)`` yields the epoch's batches, in an order drawn from ``rng``.
    loss_fn : callable
        ``loss_fn(batch)`` -> scalar training loss.
    valid_fn : callable, optional
        ``valid_fn()`` -> validation loss (called in eval mode, without gradients).
    epochs : int
        At most this many passes.
    lr : float
        Adam's learning rate.
    weight_decay : float
        Adam's (L2) weight decay.
    patience : int
        Stop after this many epochs without a better validation loss.
    grad_clip : float or None, default 1.0
        Clip the gradients' total norm to this before each step; None or 0: no clipping.
    seed : int
        Seeds the batch order.
    progress : bool
        Report each epoch's losses on stderr: a tqdm bar on a terminal; elsewhere (a
        log file, a pipe) one plain line per epoch, flushed at once, with no
        carriage-return updates.
    desc : str
        Label of the bar and of the error raised on a non-finite loss.

    Returns
    -------
    FitHistory

    Raises
    ------
    FloatingPointError
        A training loss is NaN or infinite.
    """
    from tqdm import tqdm

    if int(epochs) < 1:
        raise ValueError(f"epochs must be >= 1, got {epochs}")
    rng = np.random.default_rng(seed)
    params = [p for p in module.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=lr, weight_decay=weight_decay)
    hist = FitHistory()
    best, best_state, bad = np.inf, None, 0
    lines = bool(progress) and not _stderr_is_terminal()  # a log gets lines, not bar updates
    bar = tqdm(range(int(epochs)), desc=desc, unit="epoch", disable=not progress or lines, dynamic_ncols=True,
               leave=False)
    for epoch in bar:
        hist.train_loss.append(_train_epoch(module, opt, params, batches, rng, loss_fn, grad_clip, desc, epoch))
        post = {"loss": f"{hist.train_loss[-1]:.4g}"}
        if valid_fn is not None:
            module.eval()
            with torch.no_grad():
                v = float(valid_fn())
            hist.valid_loss.append(v)
            post["valid"] = f"{v:.4g}"
            if v < best - 1e-9:
                best, best_state, bad = v, copy.deepcopy(module.state_dict()), 0
                hist.best_epoch = epoch + 1
            else:
                bad += 1
        else:
            hist.best_epoch = epoch + 1
        bar.set_postfix(post)
        if lines:
            _line(f"{desc} epoch {epoch + 1}/{int(epochs)}: " + ", ".join(f"{k} {v}" for k, v in post.items()))
        if valid_fn is not None and bad >= patience:
            hist.stopped_early = True
            if lines:
                _line(f"{desc} stopped early after epoch {epoch + 1}; best epoch {hist.best_epoch}")
            break
    bar.close()
    if best_state is not None:
        module.load_state_dict(best_state)
    module.eval()
    return hist


def _train_epoch(module, opt, params: list, batches, rng, loss_fn, grad_clip, desc: str, epoch: int) -> float:
    """One pass of the optimiser over the batches of ``batches(rng)`` (epoch ``epoch``, 0-based); the mean loss."""
    module.train()
    total, n = 0.0, 0
    for batch in batches(rng):
        opt.zero_grad(set_to_none=True)
        loss = loss_fn(batch)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"{desc}: the training loss became {loss.item()} at epoch {epoch + 1}; "
                                     "lower lr or check the inputs")
        loss.backward()
        if grad_clip:
            torch.nn.utils.clip_grad_norm_(params, grad_clip)
        opt.step()
        total += float(loss.detach())
        n += 1
    return total / max(n, 1)


def _stderr_is_terminal() -> bool:
    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError, OSError):  # no stderr, or a closed one
        return False


def _line(text: str) -> None:
    """One progress line on stderr, flushed at once."""
    sys.stderr.write(text + "\n")
    sys.stderr.flush()


def shuffled_batches(n: int, batch_size: int, rng: np.random.Generator):
    """Index arrays of a random permutation of ``range(n)`` cut into batches.

    Parameters
    ----------
    n : int
        Number of items.
    batch_size : int
        Items per batch (the last batch may be smaller).
    rng : numpy.random.Generator

    Returns
    -------
    list of ndarray of int, each of shape (M,)
        Every index once; M = ``batch_size``, except for the last batch.
    """
    order = rng.permutation(n)
    return [order[s:s + batch_size] for s in range(0, n, batch_size)]


def chunked_batches(n: int, batch_size: int, chunk: int, rng: np.random.Generator):
    """Batches made of runs of ``chunk`` consecutive indices, the runs in random order.

    Consecutive windows share most of their frames, so a batch of runs needs a
    fraction of the frame embeddings of a batch of scattered windows (what makes
    training a backbone end to end affordable on a CPU). ``chunk <= 1`` is
    :func:`shuffled_batches`.

    Parameters
    ----------
    n : int
        Number of items (windows, in row order).
    batch_size : int
        Items per batch: ``max(1, batch_size // chunk)`` runs are joined.
    chunk : int
        Run length. The runs' boundaries start at a random offset each call, so
        the same windows are not always batched together.
    rng : numpy.random.Generator

    Returns
    -------
    list of ndarray of int, each of shape (M,)
        Every index once; M <= ``max(1, batch_size // chunk) * chunk`` (the runs
        cut at 0 and at ``n``, and the last batch, may be shorter).
    """
    if chunk <= 1:
        return shuffled_batches(n, batch_size, rng)
    start = -int(rng.integers(chunk))  # a new partition into runs every epoch
    runs = [np.arange(max(s, 0), min(s + chunk, n)) for s in range(start, n, chunk)]
    runs = [r for r in runs if len(r)]
    order = rng.permutation(len(runs))
    per = max(1, batch_size // chunk)
    return [np.concatenate([runs[i] for i in order[k:k + per]]) for k in range(0, len(order), per)]
