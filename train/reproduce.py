"""Moved to :mod:`mas_rukf_env.train.study.reproduce` (this path is deprecated)."""

import sys
import warnings

from .study import reproduce as _new

warnings.warn(
    "mas_rukf_env.train.reproduce moved to mas_rukf_env.train.study.reproduce",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = _new
