"""Making runs: ``mas-rukf train`` and what a run folder holds.

:mod:`~mas_rukf_env.train.learn.train` (``run_train``, ``load_run``) over the modules it shares
with the rest of ``train/``: ``train_base`` (``TrainArgs``, constants, labels), ``hyperparams``,
``checkpoints``, ``run_folder``, and the two learning loops ``sb3_loop`` and ``tabular_loop``.
Nothing here imports :mod:`mas_rukf_env.train.study` or the command line.
"""
