"""Command-line tools: reproduction, training, evaluation, benchmarks.

:mod:`~mas_rukf_env.train.learn` makes runs (``mas-rukf train``), :mod:`~mas_rukf_env.train.study`
compares them (``evaluate``, ``reproduce``, ``headroom``, ``alignment``); the command line
(``cli``), the sweep and its jobs, the benchmark and the small commands stay at the top.
"""
