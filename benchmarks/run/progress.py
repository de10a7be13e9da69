"""The job report of a run on stderr: a tqdm bar on a terminal, one plain line per job otherwise."""

from __future__ import annotations

import sys
import time


def stderr_is_terminal() -> bool:
    """Whether ``sys.stderr`` is a terminal now (not a file, a pipe or a captured stream)."""
    return _is_terminal(sys.stderr)


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):  # no such stream, or a closed one
        return False


def format_duration(seconds: float) -> str:
    """A duration as a log line shows it: ``"40 s"``, ``"14 min"``, ``"2 h 05 min"``."""
    s = max(0.0, float(seconds))
    if s < 59.5:
        return f"{s:.0f} s"
    minutes = int(round(s / 60))
    if minutes < 60:
        return f"{minutes} min"
    return f"{minutes // 60} h {minutes % 60:02d} min"


class JobProgress:
    """The report of a run's jobs: one tqdm bar on a terminal, one plain line per job otherwise.

    On a terminal the bar shows the job running (when jobs run in this process) or
    just finished, and tqdm's ETA. Elsewhere (``dvbench run > log 2>&1``, a pipe, a
    captured stream) there is no bar, whose carriage-return updates would fill the
    log: each finished job writes one line and flushes it at once::

        [12/64] gru/B/seed0 ok 21.3 s (ETA 14 min)
        [13/64] kf-cv/C FAILED 0.4 s (ETA 13 min): RuntimeError: ...

    The ETA is the wall time per job finished so far in this execution, times the
    jobs left; the last line says how long the execution took instead.

    Parameters
    ----------
    total : int
        Jobs of the run (or study).
    done : int, default 0
        Of them, finished before this execution (a resumed run).
    enabled : bool, default True
        False: nothing at all (``-q``).
    stream : file, optional
        Where to write; default ``sys.stderr`` as it is when the report starts.
    terminal : bool, optional
        A bar (True) or lines (False); default: whether ``stream`` is a terminal.
    label : str, optional
        Written before the count, ``[Suturing 12/64]`` (the task of a run of several).
    """

    def __init__(self, total: int, done: int = 0, enabled: bool = True, stream=None,
                 terminal: bool | None = None, label: str | None = None):
        self.stream = sys.stderr if stream is None else stream
        self.total, self.n, self.enabled = int(total), int(done), bool(enabled)
        self.terminal = _is_terminal(self.stream) if terminal is None else bool(terminal)
        self._t0, self._finished = time.perf_counter(), 0
        self.bar = None
        self.label = f"{label} " if label else ""
        if self.enabled and self.terminal:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, initial=self.n, desc=f"{self.label}jobs", unit="job", file=self.stream,
                            dynamic_ncols=True)

    def start(self, name: str) -> None:
        """Job ``name`` starts (called where jobs run one at a time, in this process)."""
        if self.bar is not None:
            self.bar.set_postfix_str(f"{name} running")

    def finish(self, name: str, ok: bool, seconds: float | None = None, error: str | None = None) -> None:
        """Count a finished job: advance the bar, or write and flush its line.

        Parameters
        ----------
        name : str
            The job's name (``method/fold``, ``method/fold/seedK``).
        ok : bool
            False: the job failed.
        seconds : float, optional
            How long it ran.
        error : str, optional
            Its traceback, when it failed (the line shows the last line of it).
        """
        self.n += 1
        self._finished += 1
        if self.bar is not None:
            self.bar.set_postfix_str(f"{name} {'ok' if ok else 'FAILED'}", refresh=False)
            self.bar.update(1)
        elif self.enabled:
            self.stream.write(self.line(name, ok, seconds, error) + "\n")
            self.stream.flush()

    def line(self, name: str, ok: bool, seconds: float | None = None, error: str | None = None) -> str:
        """The log line of a job that just finished, the ``n``-th of ``total``.

        Parameters
        ----------
        name, ok, seconds, error
            As for :meth:`finish`.
        """
        elapsed = time.perf_counter() - self._t0
        left = max(self.total - self.n, 0)
        when = (f"ETA {format_duration(elapsed / max(self._finished, 1) * left)}" if left
                else f"done in {format_duration(elapsed)}")
        took = f" {seconds:.1f} s" if seconds is not None else ""
        text = f"[{self.label}{self.n}/{self.total}] {name} {'ok' if ok else 'FAILED'}{took} ({when})"
        last = [ln.strip() for ln in (error or "").splitlines() if ln.strip()]
        if not ok and last:
            why = last[-1]
            text += ": " + (why if len(why) <= 160 else why[:157] + "...")
        return text

    def close(self) -> None:
        """End the bar (lines need nothing)."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None
