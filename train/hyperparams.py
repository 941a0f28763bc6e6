"""Moved to :mod:`mas_rukf_env.train.learn.hyperparams` (this path is deprecated)."""

import sys
import warnings

from .learn import hyperparams as _new

warnings.warn(
    "mas_rukf_env.train.hyperparams moved to mas_rukf_env.train.learn.hyperparams",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = _new
