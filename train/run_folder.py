"""Moved to :mod:`mas_rukf_env.train.learn.run_folder` (this path is deprecated)."""

import sys
import warnings

from .learn import run_folder as _new

warnings.warn(
    "mas_rukf_env.train.run_folder moved to mas_rukf_env.train.learn.run_folder",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = _new
