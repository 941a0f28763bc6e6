"""Moved to :mod:`mas_rukf_env.train.study.eval_figures` (this path is deprecated)."""

import sys
import warnings

from .study import eval_figures as _new

warnings.warn(
    "mas_rukf_env.train.eval_figures moved to mas_rukf_env.train.study.eval_figures",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = _new
