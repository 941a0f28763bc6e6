"""Moved to :mod:`mas_rukf_env.train.study.headroom` (this path is deprecated)."""

import sys
import warnings

from .study import headroom as _new

warnings.warn(
    "mas_rukf_env.train.headroom moved to mas_rukf_env.train.study.headroom", DeprecationWarning, stacklevel=2
)
sys.modules[__name__] = _new
