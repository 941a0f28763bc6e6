"""Moved to :mod:`mas_rukf_env.train.learn.checkpoints` (this path is deprecated)."""

import sys
import warnings

from .learn import checkpoints as _new

warnings.warn(
    "mas_rukf_env.train.checkpoints moved to mas_rukf_env.train.learn.checkpoints",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = _new
