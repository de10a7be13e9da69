"""What a run's manifest records about where it ran: package versions, the git commit, the host."""

from __future__ import annotations

import os
import platform
import resource
import socket
import subprocess
import sys
from pathlib import Path


def versions() -> dict:
    """The versions of Python and of the packages a run depends on (None: not installed)."""
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for dist in ("dvbench", "numpy", "scipy", "scikit-learn", "filterpy", "hmmlearn", "torch",
                 "opencv-python-headless", "matplotlib", "joblib", "distributed", "tqdm"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = None
    return out


def git(*args) -> str | None:
    """``git ARGS`` in this package's folder: its stdout, or None outside a checkout."""
    try:
        here = Path(__file__).resolve().parent
        r = subprocess.run(["git", *args], cwd=here, capture_output=True, text=True, timeout=5)
        return r.stdout.strip() if r.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def git_commit() -> str | None:
    """The commit of the checkout this package is in, or None."""
    return git("rev-parse", "HEAD") or None


def host() -> dict:
    """Host name, platform, CPU count and interpreter of this process."""
    return {"hostname": socket.gethostname(), "platform": platform.platform(),
            "cpus": os.cpu_count(), "python": sys.executable}


def peak_rss_mb() -> float:
    """Peak resident memory of this process (the jobs' too when they run here), MiB.

    Worker processes are not counted: ``dvbench perf suite`` measures them.
    """
    scale = 1 / 1024 if sys.platform != "darwin" else 1 / 1024 ** 2  # ru_maxrss: KiB on Linux
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale, 1)


def source_state() -> dict:
    """The git commit and dirty flag of the code as it is now (read when a run starts)."""
    return {"git_commit": git_commit(),
            "git_dirty": bool(git("status", "--porcelain", "--untracked-files=no"))}
