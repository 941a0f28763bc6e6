"""Moved to :mod:`mas_rukf_env.train.study.evaluate` (this path is deprecated)."""

import sys
import warnings

from .study import evaluate as _new

warnings.warn(
    "mas_rukf_env.train.evaluate moved to mas_rukf_env.train.study.evaluate", DeprecationWarning, stacklevel=2
)
sys.modules[__name__] = _new
