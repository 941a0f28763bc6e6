"""Comparing runs: ``mas-rukf evaluate``, ``reproduce``, ``headroom`` and ``alignment``.

The commands' modules over what they share: ``selection`` (the best-cell rule and the
fixed-cell scan), ``stats`` (every interval), ``figures`` and the evaluation's tables and
figures. They read the runs that :mod:`mas_rukf_env.train.learn` makes.
"""
