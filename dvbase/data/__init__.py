"""The one data interface: trials, windows, splits and loaders."""

from .errors import DataFormatError, DataQuirkWarning
from .jigsaws import load_jigsaws
from .splits import Fold, leave_one_user_out
from .synthetic import make_synthetic
from .table import load_table
from .trial import UNLABELED, Trial, TrialSet
from .video import ArrayFrameSource, FrameSource, VideoFileSource
from .windows import Windows, make_windows

__all__ = [
    "UNLABELED", "Trial", "TrialSet", "Windows", "make_windows", "Fold", "leave_one_user_out",
    "load_jigsaws", "load_table", "make_synthetic", "DataFormatError", "DataQuirkWarning",
    "FrameSource", "VideoFileSource", "ArrayFrameSource",
]
