"""Moved to :mod:`mas_rukf_env.train.study.eval_tables` (this path is deprecated)."""

import sys
import warnings

from .study import eval_tables as _new

warnings.warn(
    "mas_rukf_env.train.eval_tables moved to mas_rukf_env.train.study.eval_tables",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = _new
