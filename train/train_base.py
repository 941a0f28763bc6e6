"""Moved to :mod:`mas_rukf_env.train.learn.train_base` (this path is deprecated)."""

import sys
import warnings

from .learn import train_base as _new

warnings.warn(
    "mas_rukf_env.train.train_base moved to mas_rukf_env.train.learn.train_base",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = _new
