"""Moved to :mod:`mas_rukf_env.train.learn.sb3_loop` (this path is deprecated)."""

import sys
import warnings

from .learn import sb3_loop as _new

warnings.warn(
    "mas_rukf_env.train.sb3_loop moved to mas_rukf_env.train.learn.sb3_loop", DeprecationWarning, stacklevel=2
)
sys.modules[__name__] = _new
