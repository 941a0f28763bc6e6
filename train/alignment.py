"""Moved to :mod:`mas_rukf_env.train.study.alignment` (this path is deprecated)."""

import sys
import warnings

from .study import alignment as _new

warnings.warn(
    "mas_rukf_env.train.alignment moved to mas_rukf_env.train.study.alignment",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = _new
