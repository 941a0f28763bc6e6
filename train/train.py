"""Moved to :mod:`mas_rukf_env.train.learn.train` (this path is deprecated)."""

import sys
import warnings

from .learn import train as _new

warnings.warn(
    "mas_rukf_env.train.train moved to mas_rukf_env.train.learn.train", DeprecationWarning, stacklevel=2
)
sys.modules[__name__] = _new
