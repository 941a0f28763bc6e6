"""Moved to :mod:`mas_rukf_env.train.learn.tabular_loop` (this path is deprecated)."""

import sys
import warnings

from .learn import tabular_loop as _new

warnings.warn(
    "mas_rukf_env.train.tabular_loop moved to mas_rukf_env.train.learn.tabular_loop",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = _new
