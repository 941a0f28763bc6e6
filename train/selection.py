"""Moved to :mod:`mas_rukf_env.train.study.selection` (this path is deprecated)."""

import sys
import warnings

from .study import selection as _new

warnings.warn(
    "mas_rukf_env.train.selection moved to mas_rukf_env.train.study.selection",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = _new
