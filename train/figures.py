"""Moved to :mod:`mas_rukf_env.train.study.figures` (this path is deprecated)."""

import sys
import warnings

from .study import figures as _new

warnings.warn(
    "mas_rukf_env.train.figures moved to mas_rukf_env.train.study.figures", DeprecationWarning, stacklevel=2
)
sys.modules[__name__] = _new
