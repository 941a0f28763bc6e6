"""Moved to :mod:`mas_rukf_env.train.study.stats` (this path is deprecated)."""

import sys
import warnings

from .study import stats as _new

warnings.warn(
    "mas_rukf_env.train.stats moved to mas_rukf_env.train.study.stats", DeprecationWarning, stacklevel=2
)
sys.modules[__name__] = _new
