"""Moved to :mod:`mas_rukf_env.train.study.schedule_study` (this path is deprecated)."""

import sys
import warnings

from .study import schedule_study as _new

warnings.warn(
    "mas_rukf_env.train.schedule_study moved to mas_rukf_env.train.study.schedule_study",
    DeprecationWarning,
    stacklevel=2,
)
if __name__ == "__main__":
    _new.main()
else:
    sys.modules[__name__] = _new
