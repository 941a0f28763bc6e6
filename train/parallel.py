"""The one way the commands map a job function over worker processes, with a progress bar.

``mas-rukf evaluate``, ``mas-rukf reproduce`` and ``mas-rukf alignment`` hand their episode jobs
(plain dicts, so that they pickle) to :func:`pmap`; results come back in the jobs' order, so a
run with one worker and a run with several give the same rows.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

__all__ = ["pmap"]


def pmap(
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    workers: int,
    desc: str,
    *,
    unit: str = "run",
    bar: bool = True,
    initializer: Callable[..., None] | None = None,
    initargs: tuple[Any, ...] = (),
) -> list[Any]:
    """``[fn(j) for j in jobs]``, in this process for ``workers <= 1``, else over a pool of
    ``workers`` processes (one job per task). ``initializer(*initargs)`` runs once in every
    worker, or here before the first job when serial. ``bar``: a tqdm bar named ``desc``."""
    from tqdm import tqdm

    if workers <= 1:
        if initializer is not None:
            initializer(*initargs)
        return [fn(j) for j in tqdm(jobs, desc=desc, unit=unit, disable=not bar)]
    with ProcessPoolExecutor(max_workers=workers, initializer=initializer, initargs=initargs) as ex:
        return list(
            tqdm(ex.map(fn, jobs, chunksize=1), total=len(jobs), desc=desc, unit=unit, disable=not bar)
        )
